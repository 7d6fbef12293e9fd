#include "worker/cli/render_commands.h"

#include <tbb/global_control.h>
#include <tbb/task_arena.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "common/image_io.h"
#include "common/importer.h"
#include "common/minmax_grid.h"
#include "common/scene.h"
#include "worker/node/dataserver_brick_source.h"
#include "worker/render/open_source.h"
#include "worker/render/vdb_brick_source.h"
#include "worker/render/renderer.h"
#include "worker/render/sample_ceiling.h"
#include "worker/render/store_brick_source.h"
#include "worker/study/metrics.h"
#include "worker/study/quality.h"

namespace brickray::cli {
namespace {

using Clock = std::chrono::steady_clock;

struct RenderArgs {
  std::string scene;
  std::string png;
  std::string exr;
  int threads = 0;
  int tile = 16;
  bool stats = false;
  bool noHierarchy = false;
  int repeat = 1;
  int orbit = 0;
  std::string dataserver;  // Unix socket of the node's DataServer: read the volume through it
};

// OUT.png → OUT_007.png; a printf pattern (OUT_%03d.png) is used as it is.
std::string framePath(const std::string& path, int i) {
  char buf[4096];
  if (path.find('%') != std::string::npos) {
    std::snprintf(buf, sizeof buf, path.c_str(), i);
    return buf;
  }
  const std::filesystem::path p(path);
  std::snprintf(buf, sizeof buf, "_%03d", i);
  return (p.parent_path() / (p.stem().string() + buf + p.extension().string())).string();
}

int runRender(const RenderArgs& a) {
  const auto tStart = Clock::now();
  auto scene = loadScene(a.scene);
  if (!scene) return fail(scene.error());
  // render.quality.target: the fastest settings the volume's quality model predicts to meet it.
  std::string qualityLine;
  if (scene->quality.given()) {
    const QualityTarget target = scene->quality;  // the chosen scene has settings instead
    auto choice = study::resolveQuality(a.scene, *scene, [](const std::string& line) {
      std::fprintf(stderr, "quality: %s\n", line.c_str());
    });
    if (!choice) return fail(choice.error());
    qualityLine = choice->summary(target);
    std::printf("quality     %s\n", qualityLine.c_str());
  }
  const double tScene = secondsSince(tStart);

  const auto tLoad0 = Clock::now();
  Result<std::unique_ptr<render::BrickSource>> opened = Error{};
  worker::DataServerBrickSource* node = nullptr;
  if (!a.dataserver.empty()) {
    auto ds = worker::DataServerBrickSource::connect(a.dataserver);
    if (!ds) return fail(ds.error());
    node = ds->get();
    opened = std::unique_ptr<render::BrickSource>(std::move(ds).value());
  } else {
    opened = render::openBrickSource(*scene);
  }
  if (!opened) return fail(opened.error());
  render::BrickSource& source = **opened;
  // The DataServer's counters (hits, misses, loads, traffic) for this run.
  auto printNodeStats = [&] {
    if (!node) return;
    auto st = node->client().stats();
    if (st) std::printf("dataserver  %s\n", dataserver::formatStats(*st).c_str());
  };
  const double tLoad = secondsSince(tLoad0);
  const VolumeInfo& info = source.info();
  render::RenderCache cache;  // frames of one scene share the value selector and the transfer function
  render::FrameOptions fopt;
  fopt.cache = &cache;
  fopt.tileSize = a.tile;
  fopt.useHierarchy = !a.noHierarchy;

  const int threads = a.threads > 0 ? a.threads : tbb::this_task_arena::max_concurrency();
  // oneTBB caps workers at the core count unless told otherwise: --threads N means N.
  tbb::global_control parallelism(tbb::global_control::max_allowed_parallelism, size_t(threads));
  tbb::task_arena arena(threads);
  Result<render::FrameResult> frame = Error{};
  if (a.orbit > 0) {
    // An untimed first frame builds the grid and touches the volume; then the timed orbit.
    arena.execute([&] { frame = render::renderFrame(*scene, source, fopt); });
    if (!frame) return fail(frame.error());
    std::vector<double> ms;
    Scene view = *scene;
    for (int i = 0; i < a.orbit; ++i) {
      view.camera = orbitCamera(scene->camera, i, a.orbit);
      arena.execute([&] { frame = render::renderFrame(view, source, fopt); });
      if (!frame) return fail(frame.error());
      if (auto st = source.error(); !st) return fail(st.error());
      ms.push_back(frame->renderSeconds * 1e3);
      const std::string out = framePath(a.png, i);
      if (auto st = writePng(frame->image, out); !st) return fail(st.error());
      if (!a.exr.empty())
        if (auto st = writeExr(frame->image, framePath(a.exr, i)); !st) return fail(st.error());
      std::printf("frame %d %.3f\n", i, ms.back());
      std::fflush(stdout);
    }
    std::sort(ms.begin(), ms.end());
    std::printf("median %.3f\n", ms[ms.size() / 2]);
    std::printf("wrote %d frames %s .. %s (%dx%d, %d thread(s))\n", a.orbit, framePath(a.png, 0).c_str(),
                framePath(a.png, a.orbit - 1).c_str(), scene->width, scene->height, threads);
    if (a.stats) printNodeStats();
    return 0;
  }
  arena.execute([&] { frame = render::renderFrame(*scene, source, fopt); });
  if (!frame) return fail(frame.error());
  if (auto st = source.error(); !st) return fail(st.error());
  // --repeat: the same frame again (grid already built) for a steadier trace time.
  std::vector<double> traceTimes{frame->renderSeconds - source.gridBuildSeconds()};
  for (int i = 1; i < a.repeat; ++i) {
    Result<render::FrameResult> again = Error{};
    arena.execute([&] { again = render::renderFrame(*scene, source, fopt); });
    if (!again) return fail(again.error());
    traceTimes.push_back(again->renderSeconds);
  }
  std::sort(traceTimes.begin(), traceTimes.end());
  const double traceMedian = traceTimes[traceTimes.size() / 2];

  const auto tWrite0 = Clock::now();
  if (auto st = writePng(frame->image, a.png); !st) return fail(st.error());
  const double tPng = secondsSince(tWrite0);
  double tExr = 0.0;
  if (!a.exr.empty()) {
    const auto t0 = Clock::now();
    if (auto st = writeExr(frame->image, a.exr); !st) return fail(st.error());
    tExr = secondsSince(t0);
  }

  std::printf("wrote %s (%dx%d)\n", std::filesystem::absolute(a.png).string().c_str(), scene->width, scene->height);
  if (!a.exr.empty())
    std::printf("wrote %s (%s, float)\n", std::filesystem::absolute(a.exr).string().c_str(),
                frame->image.value.empty() ? "R G B A Z" : "R G B A Z value");

  if (a.stats) {
    const render::RenderStats& s = frame->stats;
    std::printf("volume      %s: %lldx%lldx%lld %s, %lld time step(s), showing %lld\n", info.sourcePath.c_str(),
                (long long)info.dims.x, (long long)info.dims.y, (long long)info.dims.z, voxelTypeName(info.sourceType),
                (long long)info.timesteps, (long long)scene->timestep);
    if (const auto* vdb = dynamic_cast<const render::VdbBrickSource*>(&source))
      std::printf("            OpenVDB in place: %lld active voxels, tree %.2f MiB; bricks made %lld (%lld uniform), "
                  "%.2f MiB of voxels held (dense float: %.2f MiB)\n",
                  (long long)vdb->volume().activeVoxels(), double(vdb->volume().treeBytes()) / 1048576.0,
                  (long long)vdb->bricksMade(), (long long)vdb->uniformBricks(), double(vdb->bytesHeld()) / 1048576.0,
                  double(info.voxelsPerStep()) * 4.0 / 1048576.0);
    const RenderMode m = scene->mode;
    std::printf("scene       %s", frame->mode.c_str());
    std::printf(", %zu slice(s), %d thread(s), tile %d\n", scene->slices.size(), threads, a.tile);
    // The frame used a grid when it walked nodes; a store's sidecar grid is loaded, not built.
    if (source.gridsBuilt() > 0 || s.nodesVisited > 0) {
      const MinMaxGrid& g = source.grid(scene->timestep);
      const double share = 100.0 * double(g.bytes()) / double(info.sourceBytesPerStep());
      std::printf("%s min/max grid for time step %lld: %d level(s), %lld nodes, %zu bytes (%.3f%% of %lld voxel bytes)\n",
                  source.gridsBuilt() > 0 ? "built      " : "loaded     ", (long long)scene->timestep, g.levelCount(), (long long)g.nodeCount(), g.bytes(), share,
                  (long long)info.sourceBytesPerStep());
      for (int l = 0; l < g.levelCount(); ++l) {
        const Vec3l& d = g.levelDims(l);
        std::printf("              level %d: %lldx%lldx%lld nodes of %lld^3 cells\n", l, (long long)d.x, (long long)d.y,
                    (long long)d.z, (long long)g.nodeCells(l));
      }
    } else {
      std::printf("built       no min/max grid (%s)\n", a.noHierarchy ? "--no-hierarchy" : "no ray entered the volume");
    }
    const auto tf = cache.currentTransferFunction();
    std::string tfLine = "no transfer function";
    if (tf)
      tfLine = std::string("transfer function (") + std::to_string(tf->colorPoints().size()) + " colour, " +
               std::to_string(tf->opacityPoints().size()) + " opacity points), " +
               (tf->hasRangeMaxTable() ? "its max-opacity table" : "no max-opacity table (colours only)");
    if (frame->selectorBytes > 0)
      tfLine += "; a value selector of " + std::to_string(frame->selectorBytes) + " bytes (active nodes, leaf distances, cell bits)";
    if (frame->surfaces.empty())
      std::printf("            no Embree device (the scene has no surfaces); %s\n", tfLine.c_str());
    else
      std::printf("surfaces    %s; %s\n", frame->surfaces.c_str(), tfLine.c_str());
    if (s.samplesTaken > 0) {
      std::printf("samples     %lld taken (%.1f per ray entering the volume)", (long long)s.samplesTaken,
                  s.raysEnteringVolume > 0 ? double(s.samplesTaken) / double(s.raysEnteringVolume) : 0.0);
      if (s.sampleRuns > 0)
        std::printf(", in %lld runs (%.1f samples per run)", (long long)s.sampleRuns,
                    double(s.samplesTaken) / double(s.sampleRuns));
      if (s.laneSteps > 0)
        std::printf(", packet lanes %.1f%% busy", 100.0 * double(s.samplesTaken) / double(s.laneSteps));
      std::printf("\n");
    }
    if (frame->levels > 1) {
      std::printf("lod         %s\n", frame->lod.c_str());
      std::printf("%s", render::levelShares(s, frame->levels, "            ").c_str());
    }
    if (frame->progressive)
      std::printf("progressive first pass (render.lod.wait resident) in %.1f ms, %.2f%% of rays at their level of "
                  "detail; %lld ray(s) rendered again waiting for their bricks (the image is the exact frame)\n",
                  frame->firstPassSeconds * 1e3, 100.0 * frame->firstPassCompleteness, (long long)frame->exactPassRays);
    std::printf("rays        %lld cast, %lld culled by the active leaves' projection, %lld entered the volume",
                (long long)s.raysCast, (long long)s.raysCulled, (long long)s.raysEnteringVolume);
    if (m == RenderMode::kIso) std::printf(", %lld hit", (long long)s.raysHit);
    std::printf("\n");
    std::printf("nodes       %lld visited, %lld skipped\n", (long long)s.nodesVisited, (long long)s.nodesSkipped);
    if (m == RenderMode::kIso || s.cellsVisited > 0)
      std::printf("cells       %lld visited, %lld skipped by corner range, %lld intersected\n", (long long)s.cellsVisited,
                (long long)s.cellsSkipped, (long long)s.cellsIntersected);
    const double tGrid = source.gridBuildSeconds();
    std::printf("time        scene %.1f ms, load %.1f ms, grid build %.1f ms, trace %.1f ms, png %.1f ms, exr %.1f ms\n",
                tScene * 1e3, tLoad * 1e3, tGrid * 1e3, (frame->renderSeconds - tGrid) * 1e3, tPng * 1e3, tExr * 1e3);
    if (a.repeat > 1)
      std::printf("repeat      %d frames: trace median %.2f ms, min %.2f ms, max %.2f ms\n", a.repeat, traceMedian * 1e3,
                  traceTimes.front() * 1e3, traceTimes.back() * 1e3);
    if (traceMedian > 0) {
      std::printf("rate        %.2f M rays/s (%.2f M rays/s per thread)%s\n", double(s.raysCast) / traceMedian * 1e-6,
                  double(s.raysCast) / traceMedian * 1e-6 / threads, a.repeat > 1 ? ", from the median" : "");
      if (s.samplesTaken > 0)
        std::printf("            %.1f M samples/s (%.1f M samples/s per thread)\n",
                    double(s.samplesTaken) / traceMedian * 1e-6, double(s.samplesTaken) / traceMedian * 1e-6 / threads);
      // Cycles of the time-stamp counter (its rate, not the core's clock) per unit of work, over
      // every thread's time: a thread's share of the trace median.
      if (const double hz = render::tscHz(); hz > 0) {
        const double cycles = traceMedian * hz * threads;
        std::printf("cost        %.1f TSC cycles per sample, %.1f per node visit, %.0f per ray entering the volume "
                    "(TSC %.2f GHz, %d thread(s))\n",
                    s.samplesTaken > 0 ? cycles / double(s.samplesTaken) : 0.0,
                    s.nodesVisited > 0 ? cycles / double(s.nodesVisited) : 0.0,
                    s.raysEnteringVolume > 0 ? cycles / double(s.raysEnteringVolume) : 0.0, hz * 1e-9, threads);
      }
    }
    printNodeStats();
  }
  return 0;
}

// The scene's transfer function resolved against its volume, as JSON (linear RGB colours,
// values in data units; opacity per opacityUnitDistance world units): for other tools.
int runTf(const std::string& scenePath) {
  auto scene = loadScene(scenePath);
  if (!scene) return fail(scene.error());
  auto opened = render::openBrickSource(*scene);
  if (!opened) return fail(opened.error());
  double lo, hi;
  (*opened)->valueRange(lo, hi);
  auto tf = resolveTransferFunction(scene->transferFunction, lo, hi);
  if (!tf) return fail(tf.error());
  const Vec3d sp = (*opened)->info().spacing();
  std::printf("{\n  \"colors\": [");
  const auto& c = tf->colorPoints();
  for (size_t i = 0; i < c.size(); ++i)
    std::printf("%s[%.9g, %.9g, %.9g, %.9g]", i ? ", " : "", c[i].value, c[i].rgb.x, c[i].rgb.y, c[i].rgb.z);
  std::printf("],\n  \"opacity\": [");
  const auto& o = tf->opacityPoints();
  for (size_t i = 0; i < o.size(); ++i) std::printf("%s[%.9g, %.9g]", i ? ", " : "", o[i].value, o[i].alpha);
  std::printf("],\n  \"opacityUnitDistance\": %.9g,\n  \"valueRange\": [%.9g, %.9g]\n}\n",
              std::min({sp.x, sp.y, sp.z}), lo, hi);
  return 0;
}

// --levels: "auto" → 0, else a level count in [1, 30].

// brickray compare A B: how far image B is from image A (the reference): brickray's PSNR (8-bit
// sRGB, as the PNGs; study/metrics.h) and the PSNR over linear RGB (peak 1; colour as read: EXR
// linear, PNG decoded to linear), the largest linear channel error, and
// with depth in both (EXR Z) the share of pixels whose hit/miss agrees and the depth error
// where both hit. Exit 0; 1 when an image cannot be read or the sizes differ.
int compareImages(const std::string& a, const std::string& b, bool json) {
  auto ia = readImage(a);
  if (!ia) return fail(ia.error());
  auto ib = readImage(b);
  if (!ib) return fail(ib.error());
  if (ia->width != ib->width || ia->height != ib->height)
    return fail(invalidArgument(b + " is " + std::to_string(ib->width) + "x" + std::to_string(ib->height) + ", " + a +
                                " is " + std::to_string(ia->width) + "x" + std::to_string(ia->height)));
  const size_t n = ia->pixelCount();
  const study::RgbError rgb = study::rgbError(*ia, *ib);
  const double psnr = rgb.psnr(), psnrLinear = rgb.psnrLinear(), maxErr = rgb.maxError;
  study::SurfaceError surf;
  surf.add(*ia, *ib, 1.0);  // world units
  const size_t agree = size_t(surf.pixels - surf.missed - surf.spurious), bothHit = surf.depth.size();
  const size_t hitsA = size_t(surf.refHits);
  const double agreePct = 100.0 * double(agree) / double(n);
  std::vector<double>& depthErr = surf.depth;
  const double dMed = study::quantile(depthErr, 0.5);
  const double dP99 = study::quantile(depthErr, 0.99);
  const double dMax = study::quantile(depthErr, 1.0);
  if (json) {
    nlohmann::json j{{"psnr", std::isfinite(psnr) ? nlohmann::json(psnr) : nlohmann::json("inf")},
                     {"psnrLinear", std::isfinite(psnrLinear) ? nlohmann::json(psnrLinear) : nlohmann::json("inf")},
                     {"maxError", maxErr},
                     {"pixels", n},
                     {"hitMissAgreement", agreePct / 100.0},
                     {"hitsReference", hitsA},
                     {"bothHit", bothHit},
                     {"depthErrorMedian", dMed},
                     {"depthErrorP99", dP99},
                     {"depthErrorMax", dMax}};
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf("psnr        %.2f dB (8-bit sRGB, peak 255); %.2f dB linear RGB (peak 1), max error %.4f\n", psnr,
                psnrLinear, maxErr);
    std::printf("hit/miss    %.3f%% of %zu pixels agree (%zu hits in the reference, %zu in both)\n", agreePct, n, hitsA,
                bothHit);
    if (!depthErr.empty())
      std::printf("depth       error where both hit: median %.4g, p99 %.4g, max %.4g (world units)\n", dMed, dP99, dMax);
  }
  return 0;
}


}  // namespace

std::vector<Command> addRenderCommands(CLI::App& app) {
  auto ra = std::make_shared<RenderArgs>();
  auto tfScene = std::make_shared<std::string>();
  auto cmp = std::make_shared<std::pair<std::string, std::string>>();
  auto cmpJson = std::make_shared<bool>(false);
  CLI::App* render = app.add_subcommand("render", "Render a scene JSON file to a PNG (and optionally an EXR)");
  render->add_option("scene", ra->scene, "Scene JSON file (keys documented in README.md)")->required();
  render->add_option("-o,--output", ra->png, "Output PNG (8-bit sRGB, straight alpha)")->required();
  render->add_option("--exr", ra->exr, "Also write linear float RGBA + Z (depth, +inf on a miss) to this EXR, + value (mip/minip: the extremum, xray: the integral of mu)");
  render->add_option("--threads", ra->threads, "Render threads (default: all cores)")->check(CLI::Range(1, 1024));
  render->add_option("--tile", ra->tile, "Tile edge in pixels (does not change the pixels)")->check(CLI::Range(1, 4096));
  render->add_flag("--stats", ra->stats, "Print what was built, rays, nodes and cells visited/skipped, phase times");
  render->add_option("--repeat", ra->repeat, "Render the frame N times and report the median trace time (with --stats)")
      ->check(CLI::Range(1, 100000));
  render->add_flag("--no-hierarchy", ra->noHierarchy,
                   "No space skipping: iso walks every cell, volume modes take every sample (reference, slow)");
  render->add_option("--orbit", ra->orbit,
                     "Render N frames orbiting lookAt about the up axis (after one untimed warm-up frame); "
                     "-o OUT.png becomes OUT_000.png ... (or a printf pattern); prints 'frame I MS' and 'median MS'")
      ->check(CLI::Range(1, 100000));
  render->add_option("--dataserver", ra->dataserver,
                     "Read the volume through the node's DataServer listening on this Unix socket (its store, "
                     "not volume.path; bricks from its shared-memory cache)");

  CLI::App* tfCmd = app.add_subcommand("tf", "Print a scene's transfer function, resolved against its volume, as JSON");
  tfCmd->add_option("scene", *tfScene, "Scene JSON file")->required();

  CLI::App* compareCmd = app.add_subcommand(
      "compare", "Compare an image with a reference: PSNR (linear RGB), and from EXR depth the hit/miss agreement and "
                 "depth error");
  compareCmd->add_option("reference", cmp->first, "Reference image (PNG or EXR; EXR for depth)")->required();
  compareCmd->add_option("image", cmp->second, "Image to compare (same size)")->required();
  compareCmd->add_flag("--json", *cmpJson, "Print one JSON object instead of text");
  return {Command{render, [ra] { return runRender(*ra); }}, Command{tfCmd, [tfScene] { return runTf(*tfScene); }},
          Command{compareCmd, [cmp, cmpJson] { return compareImages(cmp->first, cmp->second, *cmpJson); }}};
}

}  // namespace brickray::cli

// brickray: the user-facing command line.
//   brickray render SCENE.json -o OUT.png [--exr OUT.exr] [--threads N] [--stats] [--orbit N] ...
//   brickray info VOLUME
//   brickray tf SCENE.json
//   brickray ingest INPUT... -o STORE.zarr [--brick 64] [--zstd-level N] [--levels auto|N]
//   brickray index STORE.zarr
//   brickray cluster up|down ...
//   brickray client --master HOST:PORT SCENE.json [--orbit N] [--timesteps A:B] [-o DIR]
// Bad input ends the command with a message and exit status 1 (2 for usage errors); the
// libraries below never exit.
#include "common/last_resort.h"
#include <tbb/global_control.h>
#include <tbb/task_arena.h>

#include <CLI/CLI.hpp>
#include <unistd.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <vector>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>

#include "common/image_io.h"
#include "common/importer.h"
#include "common/minmax_grid.h"
#include "common/scene.h"
#include "dataserver/ingest.h"
#include "dataserver/tiff_source.h"
#include "dataserver/vdb_source.h"
#include "worker/cli/client_command.h"
#include "worker/cli/cluster_command.h"
#include "worker/node/dataserver_brick_source.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/store_brick_source.h"
#include "worker/render/renderer.h"

namespace {

using namespace brickray;
using Clock = std::chrono::steady_clock;

double secondsSince(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

int fail(const Error& e) {
  std::fprintf(stderr, "brickray: error: %s\n", e.message.c_str());
  return 1;
}

// The scene's volume as a brick source: a Zarr store (a folder with zarr.json) is read
// brick by brick; a file is loaded by its importer and held in memory.
Result<std::unique_ptr<render::BrickSource>> openSource(const Scene& scene) {
  std::error_code ec;
  if (std::filesystem::is_directory(scene.volumePath, ec) &&
      std::filesystem::exists(std::filesystem::path(scene.volumePath) / "zarr.json", ec)) {
    auto s = render::StoreBrickSource::open(scene.volumePath);
    if (!s) return s.error();
    return std::unique_ptr<render::BrickSource>(std::move(s).value());
  }
  auto volume = loadVolume(scene.volumePath, scene.import);
  if (!volume) return volume.error();
  return std::unique_ptr<render::BrickSource>(
      new render::InMemoryBrickSource(std::make_shared<const Volume>(std::move(volume).value())));
}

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
    opened = openSource(*scene);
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
    std::printf("            no Embree device (the scene has no surfaces); %s\n", tfLine.c_str());
    if (s.samplesTaken > 0)
      std::printf("samples     %lld taken (%.1f per ray entering the volume)\n", (long long)s.samplesTaken,
                  s.raysEnteringVolume > 0 ? double(s.samplesTaken) / double(s.raysEnteringVolume) : 0.0);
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
  auto opened = openSource(*scene);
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
Result<int> parseLevels(const std::string& text) {
  if (text == "auto") return 0;
  char* end = nullptr;
  const long n = std::strtol(text.c_str(), &end, 10);
  if (text.empty() || *end != '\0' || n < 1 || n > 30)
    return invalidArgument("--levels '" + text + "': expected auto or a level count in [1, 30]");
  return int(n);
}

std::function<void(int64_t, int64_t)> progressBar(const char* unit) {
  if (!isatty(2)) return {};
  return [unit](int64_t done, int64_t all) {
    const int width = 40, fill = int(width * done / std::max<int64_t>(all, 1));
    std::fprintf(stderr, "\r[%s%s] %3d%%  %s %lld/%lld", std::string(size_t(fill), '#').c_str(),
                 std::string(size_t(width - fill), '.').c_str(), int(100 * done / std::max<int64_t>(all, 1)), unit,
                 (long long)done, (long long)all);
    if (done == all) std::fprintf(stderr, "\n");
  };
}

// Inputs: volume files (streamed where the format allows; otherwise held in memory while they
// are written) or "procedural:NAME:N[:uint8|float32]", generated slice by slice (never held
// whole).
int runIngest(const std::vector<std::string>& inputs, const std::string& out, int64_t brick, int level,
              const std::string& vdbGrid, const std::string& levelsText) {
  auto levels = parseLevels(levelsText);
  if (!levels) return fail(levels.error());
  std::vector<std::unique_ptr<ingest::SlabSource>> sources;
  for (const std::string& in : inputs) {
    if (in.rfind("procedural:", 0) == 0) {
      std::string rest = in.substr(11), name, size, type = "uint8";
      const size_t a = rest.find(':');
      name = rest.substr(0, a);
      if (a != std::string::npos) {
        size = rest.substr(a + 1);
        const size_t b = size.find(':');
        if (b != std::string::npos) {
          type = size.substr(b + 1);
          size = size.substr(0, b);
        }
      }
      char* end = nullptr;
      const long long n = size.empty() ? 0 : std::strtoll(size.c_str(), &end, 10);
      if (size.empty() || *end != '\0' || n < 2 || n > 65536)
        return fail(invalidArgument("input '" + in + "': expected procedural:NAME:N[:uint8|float32] with N in [2, 65536]"));
      auto vt = parseVoxelType(type);
      if (!vt) return fail(Error{vt.error().code, "input '" + in + "': " + vt.error().message});
      auto src = ingest::proceduralSource(name, n, *vt);
      if (!src) return fail(Error{src.error().code, "input '" + in + "': " + src.error().message});
      sources.push_back(std::move(src).value());
      continue;
    }
    std::error_code ec;
    if (endsWithIgnoringCase(in, ".tif") || endsWithIgnoringCase(in, ".tiff") || std::filesystem::is_directory(in, ec)) {
      auto src = ingest::tiffSource(in);
      if (!src) return fail(src.error());
      sources.push_back(std::move(src).value());
      continue;
    }
    if (endsWithIgnoringCase(in, ".vdb")) {
      auto src = ingest::vdbSource(in, vdbGrid);
      if (!src) return fail(src.error());
      sources.push_back(std::move(src).value());
      continue;
    }
    if (endsWithIgnoringCase(in, ".nrrd") || endsWithIgnoringCase(in, ".nhdr")) {  // streamed where it can be
      std::string note;
      auto src = ingest::nrrdSource(in, &note);
      if (!src) return fail(src.error());
      if (!note.empty()) std::fprintf(stderr, "note: %s\n", note.c_str());
      sources.push_back(std::move(src).value());
      continue;
    }
    if (endsWithIgnoringCase(in, ".nii") || endsWithIgnoringCase(in, ".nii.gz")) {  // streamed
      auto src = ingest::niftiSource(in);
      if (!src) return fail(src.error());
      sources.push_back(std::move(src).value());
      continue;
    }
    if (endsWithIgnoringCase(in, ".raw")) {  // streamed slab by slab
      auto src = ingest::rawSource(in);
      if (!src) return fail(src.error());
      sources.push_back(std::move(src).value());
      continue;
    }
    auto volume = loadVolume(in, {});
    if (!volume) return fail(volume.error());
    sources.push_back(ingest::volumeSource(std::make_shared<const Volume>(std::move(volume).value())));
  }
  std::vector<ingest::SlabSource*> raw;
  for (auto& s : sources) raw.push_back(s.get());
  ingest::Options opt;
  opt.brick = brick;
  opt.zstdLevel = level;
  opt.levels = *levels;
  opt.progress = progressBar("slab");
  auto sum = ingest::ingest(raw, out, opt);
  if (!sum) return fail(sum.error());
  const double mbIn = double(sum->bytesIn) / 1e6, mbOut = double(sum->bytesOut) / 1e6;
  std::printf("ingested %s: %lld time step(s), %d level(s), %lld chunks of %lld^3, %.1f MB in, %.1f MB out (ratio %.2f), "
              "%.2f s, %.1f MB/s\n",
              std::filesystem::absolute(out).string().c_str(), (long long)sum->timesteps, sum->levels,
              (long long)sum->chunks, (long long)brick, mbIn, mbOut, mbOut > 0 ? mbIn / mbOut : 0.0, sum->seconds,
              sum->seconds > 0 ? mbIn / sum->seconds : 0.0);
  return 0;
}

int runInfo(const std::string& path, const ImportOptions& options) {
  auto volume = loadVolume(path, options);
  if (!volume) return fail(volume.error());
  const VolumeInfo& info = volume->info();
  std::printf("file        %s\n", info.sourcePath.c_str());
  std::printf("dims        %lld x %lld x %lld, %lld time step(s)\n", (long long)info.dims.x, (long long)info.dims.y,
              (long long)info.dims.z, (long long)info.timesteps);
  std::printf("type        %s (held as float32)\n", voxelTypeName(info.sourceType));
  const Vec3d sp = info.spacing();
  std::printf("spacing     %g %g %g%s\n", sp.x, sp.y, sp.z, info.axisAligned() ? "" : " (oblique axes)");
  std::printf("origin      %g %g %g\n", info.origin.x, info.origin.y, info.origin.z);
  // World-space box of the voxel centres (the corners of the index box mapped by the axes).
  Vec3d corners[8];
  info.indexBoxCorners({0, 0, 0}, Vec3d(info.dims - Vec3l(1, 1, 1)), corners);
  Vec3d lo = corners[0], hi = corners[0];
  for (const Vec3d& w : corners) {
    lo = vmin(lo, w);
    hi = vmax(hi, w);
  }
  const Vec3d centre = (lo + hi) * 0.5;
  std::printf("bounds      %g %g %g .. %g %g %g (world), centre %g %g %g\n", lo.x, lo.y, lo.z, hi.x, hi.y, hi.z,
              centre.x, centre.y, centre.z);
  for (int64_t t = 0; t < info.timesteps; ++t) {
    const MinMaxGrid g = MinMaxGrid::build(volume->step(t).data(), info.dims);
    std::printf("range[%lld]   %g .. %g (finite values)\n", (long long)t, g.valueMin(), g.valueMax());
    if (t == 2 && info.timesteps > 4) {
      std::printf("...\n");
      t = info.timesteps - 2;
    }
  }
  return 0;
}

// brickray compare A B: how far image B is from image A (the reference): PSNR over linear RGB
// (peak 1; colour as read: EXR linear, PNG decoded to linear), the largest channel error, and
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
  double se = 0.0, maxErr = 0.0;
  for (size_t i = 0; i < n; ++i)
    for (int c = 0; c < 3; ++c) {
      const double d = double(ia->rgba[i * 4 + size_t(c)]) - double(ib->rgba[i * 4 + size_t(c)]);
      se += d * d;
      maxErr = std::max(maxErr, std::abs(d));
    }
  const double mse = se / double(3 * n);
  const double psnr = mse > 0.0 ? 10.0 * std::log10(1.0 / mse) : std::numeric_limits<double>::infinity();
  size_t agree = 0, bothHit = 0, hitsA = 0;
  std::vector<double> depthErr;
  for (size_t i = 0; i < n; ++i) {
    const bool ha = std::isfinite(ia->depth[i]), hb = std::isfinite(ib->depth[i]);
    agree += ha == hb ? 1 : 0;
    hitsA += ha ? 1 : 0;
    if (ha && hb) {
      ++bothHit;
      depthErr.push_back(std::abs(double(ia->depth[i]) - double(ib->depth[i])));
    }
  }
  std::sort(depthErr.begin(), depthErr.end());
  const double agreePct = 100.0 * double(agree) / double(n);
  const double dMed = depthErr.empty() ? 0.0 : depthErr[depthErr.size() / 2];
  const double dP99 = depthErr.empty() ? 0.0 : depthErr[std::min(depthErr.size() - 1, depthErr.size() * 99 / 100)];
  const double dMax = depthErr.empty() ? 0.0 : depthErr.back();
  if (json) {
    nlohmann::json j{{"psnr", std::isfinite(psnr) ? nlohmann::json(psnr) : nlohmann::json("inf")},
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
    std::printf("psnr        %.2f dB (linear RGB, peak 1), max error %.4f\n", psnr, maxErr);
    std::printf("hit/miss    %.3f%% of %zu pixels agree (%zu hits in the reference, %zu in both)\n", agreePct, n, hitsA,
                bothHit);
    if (!depthErr.empty())
      std::printf("depth       error where both hit: median %.4g, p99 %.4g, max %.4g (world units)\n", dMed, dP99, dMax);
  }
  return 0;
}

}  // namespace

static int run(int argc, char** argv) {
  CLI::App app{"brickray: ray-traced iso-surfaces, volume rendering, MIP, X-ray and slices of large volumes"};
  app.require_subcommand(1);

  RenderArgs ra;
  CLI::App* render = app.add_subcommand("render", "Render a scene JSON file to a PNG (and optionally an EXR)");
  render->add_option("scene", ra.scene, "Scene JSON file (keys documented in README.md)")->required();
  render->add_option("-o,--output", ra.png, "Output PNG (8-bit sRGB, straight alpha)")->required();
  render->add_option("--exr", ra.exr, "Also write linear float RGBA + Z (depth, +inf on a miss) to this EXR, + value (mip/minip: the extremum, xray: the integral of mu)");
  render->add_option("--threads", ra.threads, "Render threads (default: all cores)")->check(CLI::Range(1, 1024));
  render->add_option("--tile", ra.tile, "Tile edge in pixels (does not change the pixels)")->check(CLI::Range(1, 4096));
  render->add_flag("--stats", ra.stats, "Print what was built, rays, nodes and cells visited/skipped, phase times");
  render->add_option("--repeat", ra.repeat, "Render the frame N times and report the median trace time (with --stats)")
      ->check(CLI::Range(1, 100000));
  render->add_flag("--no-hierarchy", ra.noHierarchy,
                   "No space skipping: iso walks every cell, volume modes take every sample (reference, slow)");
  render->add_option("--orbit", ra.orbit,
                     "Render N frames orbiting lookAt about the up axis (after one untimed warm-up frame); "
                     "-o OUT.png becomes OUT_000.png ... (or a printf pattern); prints 'frame I MS' and 'median MS'")
      ->check(CLI::Range(1, 100000));
  render->add_option("--dataserver", ra.dataserver,
                     "Read the volume through the node's DataServer listening on this Unix socket (its store, "
                     "not volume.path; bricks from its shared-memory cache)");

  std::string tfScene;
  CLI::App* tfCmd = app.add_subcommand("tf", "Print a scene's transfer function, resolved against its volume, as JSON");
  tfCmd->add_option("scene", tfScene, "Scene JSON file")->required();

  std::string infoPath;
  std::vector<int64_t> rawDims;
  std::vector<double> rawSpacing;
  std::string rawType;
  int64_t rawTimesteps = 0;
  bool rawBigEndian = false;
  CLI::App* info = app.add_subcommand("info", "Print a volume's dimensions, type, spacing, world bounds and value range");
  info->add_option("volume", infoPath, "Volume file (.raw, .nrrd/.nhdr, .nii/.nii.gz) or procedural:NAME[:N]")->required();
  info->add_option("--dims", rawDims, "raw: voxels X Y Z (instead of the name_XxYxZ_type.raw convention)")
      ->expected(3)
      ->check(CLI::PositiveNumber);
  info->add_option("--type", rawType, "raw: voxel type (uint8, int8, uint16, int16, uint32, int32, float32, float64)");
  info->add_option("--spacing", rawSpacing, "raw: voxel spacing SX SY SZ")->expected(3)->check(CLI::PositiveNumber);
  info->add_option("--timesteps", rawTimesteps, "raw: time steps stored back to back")->check(CLI::PositiveNumber);
  info->add_flag("--big-endian", rawBigEndian, "raw: multi-byte values are big-endian");

  std::vector<std::string> ingestInputs;
  std::string ingestOut;
  int64_t ingestBrick = 64;
  int ingestLevel = 3;
  CLI::App* ingestCmd = app.add_subcommand("ingest", "Write volumes (time steps in order) to a bricked Zarr v3 store");
  ingestCmd->add_option("inputs", ingestInputs,
                        "Volume files (.raw, .nrrd/.nhdr, .nii/.nii.gz; 4D ones give several time steps), TIFF (a multi-page .tif or a folder of .tif slices), OpenVDB (.vdb, a float or double grid densified over its active box) or "
                        "procedural:NAME:N[:uint8|float32] (generated slice by slice)")
      ->required();
  ingestCmd->add_option("-o,--output", ingestOut, "The store folder to create (must not exist or be empty)")->required();
  ingestCmd->add_option("--brick", ingestBrick, "Chunk (brick) edge in voxels, a power of two (default 64)");
  ingestCmd->add_option("--zstd-level", ingestLevel, "zstd level (default 3)")->check(CLI::Range(0, 22));
  std::string ingestGrid;
  ingestCmd->add_option("--grid", ingestGrid, ".vdb inputs: the grid to read (default: the first float or double grid)");
  std::string ingestLevels = "auto";
  ingestCmd->add_option("--levels", ingestLevels,
                        "Levels of detail: auto (halve until the volume fits one brick) or N; with more than one the "
                        "store is an OME-Zarr 0.5 image group, level k in STORE/k, each the 2x2x2 mean of the one "
                        "below; 1 writes a single Zarr v3 array")
      ->capture_default_str();

  std::string indexStore, indexLevels;
  CLI::App* indexCmd = app.add_subcommand(
      "index", "Compute the min/max grid sidecars (minmax/tN.grid) of a store written by another tool, every level; "
               "with --levels, add levels of detail first");
  indexCmd->add_option("store", indexStore,
                       "A Zarr v3 array folder ((Z, Y, X) or (T, Z, Y, X), codecs bytes [+ zstd]) or an OME-Zarr image "
                       "group of them")
      ->required();
  indexCmd->add_option("--levels", indexLevels,
                       "Add levels (2x2x2 means, from the coarsest there is) until the store has auto or N of them; a "
                       "plain array moves to STORE/0 and STORE becomes an OME-Zarr 0.5 group");

  cli::ClusterCommand cluster = cli::addClusterCommand(app);

  cli::ClientArgs ca;
  std::string cmpA, cmpB;
  bool cmpJson = false;
  CLI::App* compareCmd = app.add_subcommand(
      "compare", "Compare an image with a reference: PSNR (linear RGB), and from EXR depth the hit/miss agreement and "
                 "depth error");
  compareCmd->add_option("reference", cmpA, "Reference image (PNG or EXR; EXR for depth)")->required();
  compareCmd->add_option("image", cmpB, "Image to compare (same size)")->required();
  compareCmd->add_flag("--json", cmpJson, "Print one JSON object instead of text");
  CLI::App* clientCmd = app.add_subcommand(
      "client", "Stream frames of a scene from a running cluster (brickray-master): an orbit and/or a time series; "
                "writes DIR/orbit_NNN.png, DIR/time_NNN.png, DIR/summary.json and prints latency, fps and brick traffic");
  clientCmd->add_option("--master", ca.master, "Master host:port (as printed by 'brickray cluster up')")->required();
  clientCmd->add_option("--token-file", ca.tokenFile,
                        "File (mode 0600) with the master's client token (brickray cluster up writes RUN/token); "
                        "default: $BRICKRAY_TOKEN");
  clientCmd->add_option("--tls-ca", ca.tlsCa,
                        "PEM CA certificate the master's certificate must be signed by (TLS; brickray cluster up "
                        "--tls writes RUN/tls/ca.pem); without it the connection is plain");
  clientCmd->add_option("scene", ca.scene, "Scene JSON file (volume.path names the dataset; see --dataset)")->required();
  clientCmd->add_option("--dataset", ca.dataset,
                        "Dataset name (default: the master's only dataset, or the one named like volume.path)");
  clientCmd->add_option("--orbit", ca.orbit, "Stream N frames orbiting lookAt about up (the views of render --orbit)")
      ->check(CLI::Range(1, 100000));
  clientCmd->add_option("--timesteps", ca.timesteps, "Stream time steps A, A+S, ... below B (A:B or A:B:S)");
  clientCmd->add_option("--frames", ca.frames, "Without --orbit/--timesteps: stream the scene's view N times")
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  clientCmd->add_option("-o,--output", ca.outDir, "Folder for the frames and summary.json")->capture_default_str();
  clientCmd->add_option("--encoding", ca.encoding, "Frame encoding: png (8-bit sRGB), jpeg, or raw (float RGBA+Z, zstd)")
      ->check(CLI::IsMember({"png", "jpeg", "raw"}))
      ->capture_default_str();
  clientCmd->add_option("--jpeg-quality", ca.jpegQuality, "JPEG quality")->check(CLI::Range(1, 100))->capture_default_str();
  clientCmd->add_flag("--exr", ca.exr, "With --encoding raw: also write linear float EXRs");
  clientCmd->add_flag("--discard", ca.discard, "Receive the frames but write none of them (benchmarks); summary.json still");
  clientCmd->add_option("--pipeline", ca.pipeline, "Frame requests kept in flight (1: one at a time)")
      ->check(CLI::Range(1, 2))
      ->capture_default_str();
  clientCmd->add_option("--connect-timeout-ms", ca.connectTimeoutMs, "Give up when the master cannot be reached within this")
      ->check(CLI::Range(1, 86400000))
      ->capture_default_str();
  clientCmd->add_option("--frame-timeout-ms", ca.frameTimeoutMs, "Give up when a frame takes longer than this")
      ->check(CLI::Range(1, 86400000))
      ->capture_default_str();

  cli::StatusArgs sa;
  CLI::App* statusCmd = app.add_subcommand(
      "status", "Print a running master's workers and sessions as JSON (with --wait-workers N, once N are registered)");
  statusCmd->add_option("--master", sa.master, "Master host:port (its client port)")->required();
  statusCmd->add_option("--token-file", sa.tokenFile, "File (mode 0600) with the master's client token; default: $BRICKRAY_TOKEN");
  statusCmd->add_option("--tls-ca", sa.tlsCa, "PEM CA certificate the master's certificate must be signed by (TLS)");
  statusCmd->add_option("--wait-workers", sa.waitWorkers, "Wait until this many workers are registered")
      ->check(CLI::Range(0, 100000));
  statusCmd->add_option("--timeout-ms", sa.timeoutMs, "Give up after this long (exit 1)")
      ->check(CLI::Range(1, 86400000))
      ->capture_default_str();

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);  // prints help (status 0) or the usage error
    return rc == 0 ? 0 : 2;
  }
  if (*render) return runRender(ra);
  if (*compareCmd) return compareImages(cmpA, cmpB, cmpJson);
  if (*clientCmd) return cli::runClient(ca);
  if (*statusCmd) return cli::runStatus(sa);
  if (cluster.command && *cluster.command) return cluster.run();
  if (*tfCmd) return runTf(tfScene);
  if (*ingestCmd) return runIngest(ingestInputs, ingestOut, ingestBrick, ingestLevel, ingestGrid, ingestLevels);
  if (*indexCmd) {
    const auto t0 = Clock::now();
    if (!indexLevels.empty()) {
      auto levels = parseLevels(indexLevels);
      if (!levels) return fail(levels.error());
      auto added = ingest::addLevels(indexStore, *levels, progressBar("slab"));
      if (!added) return fail(added.error());
      std::printf("%s: %d level(s) before, %d now (%lld chunks written), grids of every level written (%.2f s)\n",
                  indexStore.c_str(), added->before, added->after, (long long)added->chunks, secondsSince(t0));
      return 0;
    }
    auto n = ingest::index(indexStore);
    if (!n) return fail(n.error());
    std::printf("indexed %s: %lld time step(s), grids in minmax/ of every level (%.2f s)\n", indexStore.c_str(),
                (long long)*n, secondsSince(t0));
    return 0;
  }
  if (*info) {
    ImportOptions options;
    if (!rawDims.empty()) options.dims = Vec3l{rawDims[0], rawDims[1], rawDims[2]};
    if (!rawSpacing.empty()) options.spacing = Vec3d{rawSpacing[0], rawSpacing[1], rawSpacing[2]};
    if (!rawType.empty()) {
      auto type = parseVoxelType(rawType);
      if (!type) return fail(Error{type.error().code, "--type: " + type.error().message});
      options.type = type.value();
    }
    if (rawTimesteps > 0) options.timesteps = rawTimesteps;
    options.bigEndian = rawBigEndian;
    return runInfo(infoPath, options);
  }
  return 2;
}

int main(int argc, char** argv) {
  return brickray::guardedMain("brickray", [&] { return run(argc, argv); });
}

// brickray_render_bench: figures of the iso-surface render core (Google Benchmark).
//
//   render/VOLUME/METHOD/threads:N   primary rays per second of a 512x512 frame, steady state of
//                                    a moving camera (iso-derived data reused; items_per_second;
//                                    counter Mrays/s/thread = rays / s / N, hit_share = share of
//                                    rays that hit the surface)
//   grid_build/VOLUME/threads:N      MinMaxGrid::build over the whole time step (counters
//                                    grid_bytes, grid_share_% = grid bytes / voxel bytes · 100)
//   iso_change/VOLUME/threads:N      from a new iso-value to a finished 512x512 frame: a new
//                                    IsoTracer (inside renderFrame) on the already built grid,
//                                    deriving its per-iso traversal data anew;
//                                    one iteration visits four values in turn (counter time/change
//                                    = seconds per change and frame)
//
// Volumes: embryo 256³ uint8 from the real-data folder (../shared/data or $BRICKRAY_DATA_DIR;
// skipped with an error when absent), iso 40, the view of the golden scene
// tests/golden/scenes/embryo_marmitt.json rendered at 512x512; and Marschner–Lobb 256³
// (procedural, float32, on [−1, 1]³), iso 0.5, a 3/4 view that fills most of the image.
// Volume loading, sampling and the first grid build happen once, outside every timed loop.
// Times are wall-clock (UseRealTime): the work runs on a oneTBB arena of N threads.
//
// Extra flags (before the Google Benchmark ones):
//   --write_views=DIR   write the 512x512 frames the render benchmarks time, as PNGs, and exit
// Environment: BRICKRAY_BENCH_THREADS="1,2" (default) picks the arena sizes.
#include <benchmark/benchmark.h>
#include <tbb/task_arena.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "common/image_io.h"
#include "common/importer.h"
#include "common/minmax_grid.h"
#include "common/procedural.h"
#include "common/scene.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/renderer.h"
#include "worker/render/sample_ceiling.h"

namespace brickray::bench {
namespace {

namespace fs = std::filesystem;

constexpr int kFrameSize = 512;

std::string dataDir() {
  if (const char* env = std::getenv("BRICKRAY_DATA_DIR"); env && *env) return env;
  return BRICKRAY_DATA_DIR;
}

// One benchmark volume: the volume, its source (grid built once) and the benchmark view.
struct Subject {
  std::string name;
  std::string error;  // non-empty: the volume could not be prepared; benchmarks skip with it
  std::shared_ptr<const Volume> volume;
  std::unique_ptr<render::InMemoryBrickSource> source;
  Scene scene;                   // 512x512, iso value and view; method set per benchmark
  std::vector<double> isoCycle;  // iso_change values
};

std::string readText(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void finish(Subject& s) {
  s.source = std::make_unique<render::InMemoryBrickSource>(s.volume);
  (void)s.source->grid(s.scene.timestep);  // the grid is reused by every frame
}

Subject makeEmbryo() {
  Subject s;
  s.name = "embryo";
  const fs::path scenePath = fs::path(BRICKRAY_SOURCE_DIR) / "tests/golden/scenes/embryo_marmitt.json";
  if (!fs::is_directory(dataDir())) {
    s.error = "real data folder not found (" + dataDir() + " or $BRICKRAY_DATA_DIR): embryo skipped";
    return s;
  }
  auto scene = parseScene(readText(scenePath), dataDir());
  if (!scene) {
    s.error = scenePath.string() + ": " + scene.error().message;
    return s;
  }
  s.scene = *scene;
  s.scene.width = s.scene.height = kFrameSize;
  auto volume = loadVolume(s.scene.volumePath, s.scene.import);
  if (!volume) {
    s.error = volume.error().message;
    return s;
  }
  s.volume = std::make_shared<const Volume>(std::move(volume).value());
  s.isoCycle = {30.0, 40.0, 50.0, 60.0};
  finish(s);
  return s;
}

Subject makeMarschnerLobb() {
  Subject s;
  s.name = "ml256";
  s.volume = std::make_shared<const Volume>(sampleOnUnitCube(marschnerLobbField(), 256));
  Scene& sc = s.scene;
  sc.camera.type = CameraDesc::Type::kPerspective;
  sc.camera.eye = {0.9, -3.5, 3.3};
  sc.camera.lookAt = {0.0, 0.0, -0.1};
  sc.camera.up = {0.0, 0.0, 1.0};
  sc.camera.fovy = 29.0;
  sc.width = sc.height = kFrameSize;
  sc.iso = {IsoSurfaceDesc{0.5, {0.9f, 0.9f, 0.9f}}};
  sc.background[0] = 0.08f, sc.background[1] = 0.09f, sc.background[2] = 0.11f;
  s.isoCycle = {0.35, 0.45, 0.5, 0.55};
  finish(s);
  return s;
}

// Prepared on first use (a filter that selects nothing loads nothing).
Subject& embryo() {
  static Subject s = makeEmbryo();
  return s;
}
Subject& marschnerLobb() {
  static Subject s = makeMarschnerLobb();
  return s;
}

// Frames of one benchmark share a TraversalCache, as the frames of a session do: the render
// benchmark measures the steady state of a moving camera (iso-derived data reused), and each
// step of the iso-change benchmark pays for deriving it anew.
Result<render::FrameResult> renderIn(tbb::task_arena& arena, const Scene& scene, render::BrickSource& source,
                                     render::RenderCache& cache) {
  Result<render::FrameResult> frame = Error{};
  render::FrameOptions options;
  options.cache = &cache;
  arena.execute([&] { frame = render::renderFrame(scene, source, options); });
  return frame;
}

void renderBench(benchmark::State& state, Subject& (*subject)(), IsoMethod method, int threads) {
  Subject& s = subject();
  if (!s.error.empty()) {
    state.SkipWithError(s.error.c_str());
    return;
  }
  Scene scene = s.scene;
  scene.isoMethod = method;
  tbb::task_arena arena(threads);
  render::RenderCache cache;
  render::RenderStats stats;
  for (auto _ : state) {
    auto frame = renderIn(arena, scene, *s.source, cache);
    if (!frame) {
      state.SkipWithError(frame.error().message.c_str());
      return;
    }
    stats = frame->stats;
    benchmark::DoNotOptimize(frame->image.rgba.data());
  }
  const double rays = double(scene.width) * double(scene.height) * double(state.iterations());
  state.SetItemsProcessed(int64_t(rays));
  state.counters["Mrays/s/thread"] = benchmark::Counter(rays * 1e-6 / threads, benchmark::Counter::kIsRate);
  state.counters["hit_share"] = double(stats.raysHit) / double(stats.raysCast);
}

void gridBench(benchmark::State& state, Subject& (*subject)(), int threads) {
  Subject& s = subject();
  if (!s.error.empty()) {
    state.SkipWithError(s.error.c_str());
    return;
  }
  const VolumeInfo& info = s.volume->info();
  const float* voxels = s.volume->step(s.scene.timestep).data();
  tbb::task_arena arena(threads);
  size_t bytes = 0;
  for (auto _ : state) {
    arena.execute([&] {
      MinMaxGrid g = MinMaxGrid::build(voxels, info.dims);
      bytes = g.bytes();
      benchmark::DoNotOptimize(bytes);
    });
  }
  state.SetItemsProcessed(int64_t(info.voxelsPerStep()) * int64_t(state.iterations()));  // voxels/s
  state.counters["grid_bytes"] = double(bytes);
  state.counters["grid_share_%"] = 100.0 * double(bytes) / double(info.sourceBytesPerStep());
  state.SetLabel(std::string(voxelTypeName(info.sourceType)) + " voxels");
}

void isoChangeBench(benchmark::State& state, Subject& (*subject)(), int threads) {
  Subject& s = subject();
  if (!s.error.empty()) {
    state.SkipWithError(s.error.c_str());
    return;
  }
  Scene scene = s.scene;
  tbb::task_arena arena(threads);
  render::RenderCache cache;
  // One iteration changes the value to each of the cycle in turn, so every run sees them all.
  for (auto _ : state) {
    for (double iso : s.isoCycle) {
      scene.iso[0].value = iso;                        // the change ...
      auto frame = renderIn(arena, scene, *s.source, cache);  // ... to a finished frame
      if (!frame) {
        state.SkipWithError(frame.error().message.c_str());
        return;
      }
      benchmark::DoNotOptimize(frame->image.rgba.data());
    }
  }
  const double changes = double(s.isoCycle.size()) * double(state.iterations());
  // kIsRate | kInvert: seconds per change (printed with an SI prefix, e.g. 70.1ms).
  state.counters["time/change"] =
      benchmark::Counter(changes, benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
  std::string values;
  for (double v : s.isoCycle) values += (values.empty() ? "" : " ") + std::to_string(v).substr(0, 4);
  state.SetLabel("marmitt, iso " + values + " in turn");
}

// The machine's sample ceiling (sample_ceiling.h): one core, the best Highway target.
void ceilingBench(benchmark::State& state, BrickType type, bool dvr) {
  render::CeilingFigures f;
  double samples = 0, ticks = 0, seconds = 0;
  for (auto _ : state) {
    f = dvr ? render::measureDvrLoop(type, 0.25) : render::measureSampleCeiling(type, 0.25);
    state.SetIterationTime(f.seconds);
    samples += double(f.samples);
    ticks += f.tscTicks;
    seconds += f.seconds;
    benchmark::DoNotOptimize(f.checksum);
  }
  state.SetItemsProcessed(int64_t(samples));
  state.counters["Msamples/s"] = samples / seconds * 1e-6;
  state.counters["tsc_cycles/sample"] = samples > 0 ? ticks / samples : 0.0;
  state.counters["tsc_GHz"] = f.tscHz * 1e-9;
  state.SetLabel(f.target + ", " + std::to_string(f.lanes) + " lanes, " + brickTypeName(type));
}

// A 512x512 frame (the embryo's DVR benchmark view) encoded as the master encodes frames for
// clients: lossless PNG (image_io.h's encodePng: brickray's strip-parallel writer), and JPEG 90
// (what the browser gets while the camera moves), on an arena of N threads.
void encodeBench(benchmark::State& state, bool png, int threads) {
  static const Result<Image> frame = [] () -> Result<Image> {
    const fs::path scenePath = fs::path(BRICKRAY_SOURCE_DIR) / "scripts/scenes/embryo_dvr.json";
    if (!fs::is_directory(dataDir())) return notFound("real data folder not found (" + dataDir() + "): encode skipped");
    auto scene = parseScene(readText(scenePath), scenePath.parent_path().string());
    if (!scene) return scene.error();
    auto volume = loadVolume(scene->volumePath, scene->import);
    if (!volume) return volume.error();
    render::InMemoryBrickSource src(std::make_shared<const Volume>(std::move(volume).value()));
    auto f = render::renderFrame(*scene, src, render::FrameOptions{});
    if (!f) return f.error();
    return std::move(f->image);
  }();
  if (!frame) {
    state.SkipWithError(frame.error().message.c_str());
    return;
  }
  tbb::task_arena arena(threads);
  size_t bytes = 0;
  for (auto _ : state) {
    arena.execute([&] {
      auto b = png ? encodePng(*frame) : encodeJpeg(*frame, 90);
      if (!b) state.SkipWithError(b.error().message.c_str());
      if (b.ok()) bytes = b.value().size();
      benchmark::DoNotOptimize(bytes);
    });
  }
  state.counters["size_kB"] = double(bytes) / 1024.0;
  state.SetLabel(std::to_string(frame->width) + "x" + std::to_string(frame->height) + (png ? " png" : " jpeg 90"));
}

std::vector<int> threadCounts() {
  std::vector<int> out;
  const char* env = std::getenv("BRICKRAY_BENCH_THREADS");
  std::stringstream ss(env && *env ? env : "1,2");
  std::string item;
  while (std::getline(ss, item, ','))
    if (const int n = std::atoi(item.c_str()); n > 0) out.push_back(n);
  if (out.empty()) out = {1, 2};
  return out;
}

void registerAll() {
  struct Vol {
    const char* name;
    Subject& (*subject)();
  };
  const Vol vols[] = {{"embryo", embryo}, {"ml256", marschnerLobb}};
  const IsoMethod methods[] = {IsoMethod::kMarmitt, IsoMethod::kNeubauer, IsoMethod::kCardano};
  const std::vector<int> threads = threadCounts();
  for (bool png : {true, false})
    for (int n : threads)
      benchmark::RegisterBenchmark((std::string("encode/") + (png ? "png" : "jpeg") + "/threads:" + std::to_string(n)).c_str(),
                                   encodeBench, png, n)
          ->UseRealTime()
          ->Unit(benchmark::kMillisecond);
  for (bool dvr : {false, true})
    for (BrickType t : {BrickType::kUInt8, BrickType::kUInt16, BrickType::kFloat32})
      benchmark::RegisterBenchmark((std::string(dvr ? "dvr_loop/" : "ceiling/") + brickTypeName(t)).c_str(), ceilingBench,
                                   t, dvr)
          ->UseManualTime()
          ->Iterations(3)
          ->Unit(benchmark::kMillisecond);
  for (const Vol& v : vols)
    for (IsoMethod m : methods)
      for (int n : threads) {
        const std::string name =
            std::string("render/") + v.name + "/" + isoMethodName(m) + "/threads:" + std::to_string(n);
        benchmark::RegisterBenchmark(name.c_str(), renderBench, v.subject, m, n)
            ->UseRealTime()
            ->Unit(benchmark::kMillisecond);
      }
  for (const Vol& v : vols)
    for (int n : threads) {
      const std::string name = std::string("grid_build/") + v.name + "/threads:" + std::to_string(n);
      benchmark::RegisterBenchmark(name.c_str(), gridBench, v.subject, n)->UseRealTime()->Unit(benchmark::kMillisecond);
    }
  for (const Vol& v : vols)
    for (int n : threads) {
      const std::string name = std::string("iso_change/") + v.name + "/threads:" + std::to_string(n);
      benchmark::RegisterBenchmark(name.c_str(), isoChangeBench, v.subject, n)
          ->UseRealTime()
          ->Unit(benchmark::kMillisecond);
    }
}

// --write_views=DIR: the frames the render benchmarks time, to check the framing by eye.
int writeViews(const std::string& dir) {
  fs::create_directories(dir);
  tbb::task_arena arena;
  int status = 0;
  for (Subject* s : {&embryo(), &marschnerLobb()}) {
    if (!s->error.empty()) {
      std::fprintf(stderr, "%s: %s\n", s->name.c_str(), s->error.c_str());
      status = 1;
      continue;
    }
    render::RenderCache cache;
    auto frame = renderIn(arena, s->scene, *s->source, cache);
    if (!frame) {
      std::fprintf(stderr, "%s: %s\n", s->name.c_str(), frame.error().message.c_str());
      status = 1;
      continue;
    }
    const std::string path = (fs::path(dir) / (s->name + ".png")).string();
    if (auto st = writePng(frame->image, path); !st) {
      std::fprintf(stderr, "%s\n", st.error().message.c_str());
      status = 1;
      continue;
    }
    std::printf("wrote %s (%.1f%% of the rays hit)\n", path.c_str(),
                100.0 * double(frame->stats.raysHit) / double(frame->stats.raysCast));
  }
  return status;
}

}  // namespace
}  // namespace brickray::bench

int main(int argc, char** argv) {
  std::vector<char*> args;
  std::string viewsDir;
  for (int i = 0; i < argc; ++i) {
    if (std::strncmp(argv[i], "--write_views=", 14) == 0)
      viewsDir = argv[i] + 14;
    else
      args.push_back(argv[i]);
  }
  if (!viewsDir.empty()) return brickray::bench::writeViews(viewsDir);

  int n = int(args.size());
  benchmark::Initialize(&n, args.data());
  if (benchmark::ReportUnrecognizedArguments(n, args.data())) return 2;
  benchmark::AddCustomContext(
      "embryo", "embryo 256^3 uint8 (real data), iso 40, view of tests/golden/scenes/embryo_marmitt.json");
  benchmark::AddCustomContext("ml256", "Marschner-Lobb 256^3 float32 (procedural, alpha 0.25, f_M 6), iso 0.5");
  benchmark::AddCustomContext("frame", "512x512, tile 16, Blinn-Phong shading, min/max grid on");
  brickray::bench::registerAll();
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}

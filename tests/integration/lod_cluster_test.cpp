// Levels of detail and loading ahead through the cluster (real processes on loopback): frames
// at render.lod auto equal the single-process render of the pyramid for any workers, nodes and
// cache sizes; a time series played with the next step loaded ahead is unchanged, and the
// DataServer reports the bricks loaded ahead and used.
#include "tests/integration/cluster_fixture.h"

namespace {

using namespace brickray;
using namespace brickray::test::cluster;

// The embryo as a pyramid (OME-Zarr group, levels 256 → 128 → 64 → 32 → 16 … with 32³ bricks),
// named "embryo" too: ingested once per test process.
const std::string& embryoPyramid() {
  static const std::string store = [] {
    std::filesystem::create_directories(test::tempDir() + "/lod");
    return ingestEmbryo(test::tempDir() + "/lod/embryo.zarr", 0);
  }();
  return store;
}

// Whether a coarse level (k ≥ 1) has a count.
bool coarseUsed(const std::vector<uint64_t>& v) {
  return std::any_of(v.begin() + std::min<ptrdiff_t>(1, ptrdiff_t(v.size())), v.end(), [](uint64_t x) { return x > 0; });
}

// render.lod auto through the cluster: every frame equals the single-process render of the
// pyramid, for any workers and nodes and cache sizes (bricks of every level fetched from their
// owners through 64 MiB caches, or evicted under way through 6 MiB ones), and its stats name
// the levels, their shares and their bricks.
TEST(Cluster, LevelsOfDetailGiveTheSingleProcessRenderForAnyWorkersAndNodes) {
  BRICKRAY_REQUIRE_DATA();
  const std::vector<std::string> modes{"iso", "dvr", "mip"};
  std::vector<std::string> scenes;
  std::vector<Image> refs;
  auto source = render::StoreBrickSource::open(embryoPyramid());
  ASSERT_TRUE(source.ok()) << source.error().toString();
  ASSERT_GE((*source)->levelCount(), 4);
  for (const auto& m : modes) {
    json j = json::parse(sceneJson(m, 160, 120));
    j["volume"]["path"] = embryoPyramid();
    scenes.push_back(j.dump());
    auto scene = parseScene(scenes.back(), "");
    ASSERT_TRUE(scene.ok());
    auto frame = render::renderFrame(*scene, **source, {});
    ASSERT_TRUE(frame.ok()) << frame.error().toString();
    test::expectNonTrivial(frame->image, "the single-process lod reference (" + m + ")");
    int64_t coarse = 0;
    for (int k = 1; k < render::RenderStats::kLevels; ++k) coarse += frame->stats.levelSamples[k] + frame->stats.levelHits[k];
    EXPECT_GT(coarse, 0) << m << ": this view should read a coarse level\n" << render::levelShares(frame->stats, 8, "  ");
    refs.push_back(frame->image);
  }
  struct Setup {
    int workers, nodes;
    const char* cache;
  };
  for (const Setup& setup : {Setup{1, 1, "64M"}, Setup{3, 2, "64M"}, Setup{2, 2, "6M"}}) {
    const int workers = setup.workers, nodes = setup.nodes;
    Cluster c(nodes, workers, {}, 32, embryoPyramid(), setup.cache);
    const std::string what = std::to_string(workers) + " worker(s) on " + std::to_string(nodes) + " node(s), " +
                             setup.cache + " caches";
    for (size_t i = 0; i < modes.size(); ++i) {
      const master::ClientFrame f = renderVia(c, scenes[i]);
      expectSame(decode(f), refs[i], what + ", lod auto " + modes[i]);
      const auto& shares = modes[i] == "iso" ? f.stats.levelHits : f.stats.levelSamples;
      EXPECT_TRUE(coarseUsed(shares)) << what << ", " << modes[i];
      EXPECT_TRUE(coarseUsed(f.stats.levelBricks)) << what << ", " << modes[i];
    }
    if (std::string(setup.cache) == "6M") {  // the small caches did evict while rendering
      uint64_t evictions = 0;
      for (int n = 0; n < nodes; ++n) {
        auto st = dataserver::fetchStats(c.dataserverAddress(n));
        ASSERT_TRUE(st.ok()) << st.error().toString();
        evictions += st->evictions;
      }
      EXPECT_GT(evictions, 0u) << what;
    }
  }
}

// Playing a time series through the cluster: after each tile of step t the worker asks its
// DataServer to load step t+1's bricks at the same places ahead; the frames are still the
// single-process renders, and the DataServer reports bricks loaded ahead and later used.
TEST(Cluster, PrefetchLoadsTheNextTimeStepAheadAndNeverChangesAPixel) {
  // 48³ × 4 steps, a blob moving along x; 16³ bricks (27 per step).
  VolumeInfo info;
  info.dims = {48, 48, 48};
  info.timesteps = 4;
  info.sourceType = VoxelType::kUInt8;
  std::vector<std::vector<float>> steps;
  for (int64_t t = 0; t < info.timesteps; ++t) {
    std::vector<float> v(size_t(48 * 48 * 48));
    for (int64_t z = 0; z < 48; ++z)
      for (int64_t y = 0; y < 48; ++y)
        for (int64_t x = 0; x < 48; ++x) {
          const double dx = double(x) - 16.0 - 4.0 * double(t), dy = double(y) - 24.0, dz = double(z) - 24.0;
          v[size_t(x + 48 * (y + 48 * z))] = float(std::max(0.0, 250.0 - 0.6 * (dx * dx + dy * dy + dz * dz)));
        }
    steps.push_back(std::move(v));
  }
  auto vol = std::make_shared<const Volume>(info, std::move(steps));
  auto src = ingest::volumeSource(vol);
  ingest::Options o;
  o.brick = 16;
  const std::string store = test::tempDir() + "/blob.zarr";
  ASSERT_TRUE(ingest::ingest({src.get()}, store, o).ok());
  auto source = render::StoreBrickSource::open(store);
  ASSERT_TRUE(source.ok()) << source.error().toString();
  Cluster c(1, 1, {}, 16, store);
  for (int64_t t = 0; t < info.timesteps; ++t) {
    json scene = {{"volume", {{"path", store}, {"timestep", t}}},
                  {"camera", {{"eye", {110, -60, 90}}, {"lookAt", {23.5, 23.5, 23.5}}, {"up", {0, 0, 1}}}},
                  {"image", {{"width", 64}, {"height", 64}}},
                  {"transferFunction", {{"colormap", "viridis"}, {"opacity", {{20, 0.0}, {250, 0.6}}}}},
                  {"render", {{"mode", "dvr"}}}};
    auto parsed = parseScene(scene.dump(), "");
    ASSERT_TRUE(parsed.ok());
    auto ref = render::renderFrame(*parsed, **source, {});
    ASSERT_TRUE(ref.ok());
    test::expectNonTrivial(ref->image, "the blob at step " + std::to_string(t), 0.02);
    auto f = c.client().renderFrame("blob", scene.dump(), master::FrameEncoding::kRawZstd);
    ASSERT_TRUE(f.ok()) << f.error().toString();
    expectSame(decode(*f), ref->image, "step " + std::to_string(t) + " with prefetch");
  }
  auto st = dataserver::fetchStats(c.dataserverAddress(0));
  ASSERT_TRUE(st.ok()) << st.error().toString();
  EXPECT_GT(st->prefetchLoads, 0u);
  EXPECT_GT(st->prefetchUsed, 0u);
  EXPECT_LE(st->prefetchUsed, st->prefetchLoads);
}

}  // namespace

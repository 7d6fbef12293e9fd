// Levels of detail and loading ahead through the cluster (real processes on loopback): frames
// at render.lod auto equal the single-process render of the pyramid for any workers, nodes and
// cache sizes; a time series played with the next step loaded ahead is unchanged, and the
// DataServer reports the bricks loaded ahead and used; progressive frames from cold caches
// converge to the exact frame bit for bit.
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

// The single-process render of a scene on the pyramid.
Image pyramidReference(const std::string& text) {
  auto scene = parseScene(text, "");
  auto source = render::StoreBrickSource::open(embryoPyramid());
  if (!scene || !source) {
    ADD_FAILURE() << "cannot render the reference";
    return {};
  }
  auto frame = render::renderFrame(*scene, **source, {});
  if (!frame) {
    ADD_FAILURE() << frame.error().toString();
    return {};
  }
  test::expectNonTrivial(frame->image, "the single-process reference on the pyramid");
  return frame->image;
}

// Progressive frames (render.lod.wait resident) from cold caches: the first frame of a request
// comes without waiting for bricks (rays fall back to coarser levels; its completeness below
// 1), the next ones refine it, and the last one is the exact frame, equal to the single-process
// render bit for bit; once the bricks are resident in the node's cache a request is answered
// by the exact frame alone (two nodes' caches may each still miss what the other node's
// workers read before). A request whose exact pass a newer view gave up is answered (superseded) after at
// least one frame of its own, and the newest request's last frame is exact.
TEST(Cluster, ProgressiveFramesFromColdCachesConvergeToTheExactFrameBitForBit) {
  BRICKRAY_REQUIRE_DATA();
  for (const int nodes : {1, 2})
  for (const std::string mode : {"dvr", "iso"}) {
    SCOPED_TRACE(std::to_string(nodes) + " node(s), " + mode);
    json j = json::parse(sceneJson(mode, 160, 120));
    j["volume"]["path"] = embryoPyramid();
    j["render"]["lod"] = {{"wait", "resident"}};
    const std::string text = j.dump();
    const Image ref = pyramidReference(text);  // in process: both passes, the exact frame
    ASSERT_GT(ref.width, 0);
    Cluster c(nodes, 2, {}, 32, embryoPyramid(), "64M");
    auto s = rawSession(c, text);
    ASSERT_TRUE(s.ok()) << s.error().toString();
    // Every frame of one request, up to the last (refining false).
    auto framesOf = [&](uint64_t request) {
      std::vector<master::ClientFrame> out;
      for (;;) {
        auto f = (*s)->nextFrame(60s);
        EXPECT_TRUE(f.ok()) << f.error().toString();
        if (!f) return out;
        EXPECT_EQ(f->requestId, request);
        out.push_back(*f);
        if (!f->refining) return out;
      }
    };
    ASSERT_TRUE((*s)->requestFrame(1).ok());
    const std::vector<master::ClientFrame> cold = framesOf(1);
    ASSERT_GE(cold.size(), 2u) << mode << ": a cold cache gives a progressive frame first";
    EXPECT_LT(cold.front().stats.completeness, 1.0) << mode;
    for (size_t i = 0; i < cold.size(); ++i) {
      EXPECT_EQ(cold[i].refining, i + 1 < cold.size()) << mode << " frame " << i;
      EXPECT_GE(cold[i].stats.completeness, 0.0) << mode;
      if (i > 0) EXPECT_GE(cold[i].stats.completeness, cold[i - 1].stats.completeness) << mode << " frame " << i;
      test::expectNonTrivial(decode(cold[i]), mode + " progressive frame " + std::to_string(i), 0.02);
    }
    EXPECT_FALSE(cold.back().superseded);
    EXPECT_EQ(cold.back().stats.completeness, 1.0) << mode;
    expectSame(decode(cold.back()), ref, mode + ": the last frame from cold caches");
    // Warm: the exact frame at once.
    ASSERT_TRUE((*s)->requestFrame(2).ok());
    const std::vector<master::ClientFrame> warm = framesOf(2);
    ASSERT_FALSE(warm.empty());
    if (nodes == 1) EXPECT_EQ(warm.size(), 1u) << mode;
    EXPECT_EQ(warm.back().stats.completeness, 1.0);
    expectSame(decode(warm.back()), ref, mode + ": warm");
    // A close-up (level 0's bricks, not resident yet), then at once another view: the first
    // request may be superseded, and is answered either way.
    const std::vector<double> eye = j["camera"]["eye"], at = j["camera"]["lookAt"];
    std::vector<double> closer(3);
    for (int a = 0; a < 3; ++a) closer[size_t(a)] = at[size_t(a)] + 0.3 * (eye[size_t(a)] - at[size_t(a)]);
    master::ViewChange v;
    v.eye = Vec3d{closer[0], closer[1], closer[2]};
    ASSERT_TRUE((*s)->updateView(v).ok());
    ASSERT_TRUE((*s)->requestFrame(3).ok());
    auto first = (*s)->nextFrame(60s);
    ASSERT_TRUE(first.ok()) << first.error().toString();
    EXPECT_EQ(first->requestId, 3u);
    v.eye = Vec3d{closer[0] + 20.0, closer[1], closer[2]};
    ASSERT_TRUE((*s)->updateView(v).ok());
    ASSERT_TRUE((*s)->requestFrame(4).ok());
    bool answered3 = !first->refining, superseded3 = false;
    int frames3 = 1;
    std::vector<master::ClientFrame> last;
    while (true) {
      auto f = (*s)->nextFrame(60s);
      ASSERT_TRUE(f.ok()) << f.error().toString();
      if (f->requestId == 3) {
        ASSERT_FALSE(answered3) << "a frame for request 3 after its last";
        answered3 = !f->refining;
        superseded3 = f->superseded;
        ++frames3;
        if (f->superseded) EXPECT_TRUE(f->image.empty());
        continue;
      }
      EXPECT_EQ(f->requestId, 4u);
      EXPECT_TRUE(answered3) << "request 3 answered before request 4's frames";
      last.push_back(*f);
      if (!f->refining) break;
    }
    EXPECT_FALSE(last.back().superseded);
    EXPECT_EQ(last.back().stats.completeness, 1.0);
    std::printf("%d node(s), %s: the close-up's request was answered by %d frame(s)%s; the next view's by %zu\n",
                nodes, mode.c_str(), frames3, superseded3 ? ", its exact pass superseded" : ", the last exact",
                last.size());
    json far = j;
    far["camera"]["eye"] = {closer[0] + 20.0, closer[1], closer[2]};
    expectSame(decode(last.back()), pyramidReference(far.dump()), mode + ": the newest view's last frame");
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

// MasterCore without gRPC: in-test workers pull WorkItems, render a synthetic image and send
// each tile's pixels as tile_planes bytes; the composed frames must equal the synthetic image
// bit for bit, whatever the tile order, the number of workers, losses, failures and duplicates.
#include "tests/master/master_core_fixture.h"

namespace brickray::master {
namespace {

using namespace std::chrono_literals;
using namespace coretest;
using Clock = std::chrono::steady_clock;

// ---------------------------------------------------------------------------------------------
// One worker, whole frames

TEST(MasterCore, OneWorkerComposesTheFrameExactly) {
  MasterCore core(withTile(32));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{100, 70, 3, false};  // 4 x 3 tiles, the last column and row partial
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  ASSERT_TRUE(drive({&a}, frames, f));
  expectFrame(frames, f, p, 32);
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->image.value.empty());
  EXPECT_EQ(r->stats.workers, 1u);
  EXPECT_EQ(r->stats.tilesReissued, 0u);
  EXPECT_DOUBLE_EQ(r->stats.workerMs, 12 * 1.5);
  EXPECT_EQ(core.framesRendered(), 1u);
  const std::vector<WorkerInfo> ws = core.workers();
  ASSERT_EQ(ws.size(), 1u);
  EXPECT_EQ(ws[0].name, "alpha");
  EXPECT_EQ(ws[0].tilesDone, 12u);
  EXPECT_EQ(a.taskLog().size(), 12u);
}

// Progressive frames: the first pass's tasks do not wait for bricks (exact false); when its last
// tile is in and some tiles had rays on coarser levels, `progress` gets that frame (its
// completeness the share of rays at their level), those tiles are issued again waiting
// (exact, not counted as re-issues; a result that is still coarse reopens its tile), and `done`
// gets the frame of exact tiles. Without `progress`, every task waits.
// A frame names the tile that kept it waiting longest (issue to result) and its worker: what a
// late frame waited for.
TEST(MasterCore, AFrameNamesItsSlowestTileAndItsWorker) {
  MasterCore core(withTile(32));
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta");
  const FrameParams p{64, 32, 3, false};  // 2 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> ta = a.take(), tb = b.take();
  ASSERT_TRUE(ta && tb);
  a.deliver(*ta);
  std::this_thread::sleep_for(120ms);
  b.deliver(*tb);
  ASSERT_TRUE(frames.waitAll({f}));
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->stats.slowestTile, tb->tile);
  EXPECT_EQ(r->stats.slowestTileWorker, "beta");
  EXPECT_GE(r->stats.slowestTileMs, 120.0);
  EXPECT_LT(r->stats.slowestTileMs, 60000.0);
}

TEST(MasterCore, ProgressiveFramesShowTheFirstPassThenRenderCoarseTilesAgainExactly) {
  MasterCore core(withTile(32));
  Frames frames, progress;
  FakeWorker a(core, "alpha");
  const FrameParams p{64, 64, 5, false}, coarse{64, 64, 6, false};  // 2 x 2 tiles
  const Image coarseImage = synthetic(coarse);
  const uint64_t n = 32 * 32;
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback(), 7, progress.callback());
  Image shown = synthetic(p);  // what the first pass composes: tiles 0 and 3 coarse
  for (int i = 0; i < 4; ++i) {
    std::optional<TileTask> t = a.take();
    ASSERT_TRUE(t);
    EXPECT_FALSE(a.lastExact()) << "tile " << t->tile << " of the first pass";
    const bool isCoarse = t->tile == 0 || t->tile == 3;
    if (isCoarse) {
      const PixelRect r = a.rect(*t);
      for (int y = r.y; y < r.y + r.height; ++y)
        for (int x = r.x; x < r.x + r.width; ++x) {
          std::memcpy(shown.pixel(x, y), coarseImage.pixel(x, y), 4 * sizeof(float));
          shown.depthAt(x, y) = coarseImage.depthAt(x, y);
        }
    }
    TileStats st{1.0, n, 2 * n};
    st.raysCoarsened = isCoarse ? n / 4 : 0;
    core.tileDone(a.id(), t->frame, t->tile, a.pixels(*t, isCoarse ? &coarseImage : nullptr), false, st);
  }
  ASSERT_EQ(progress.calls(f), 1);
  EXPECT_FALSE(frames.has(f)) << "the exact pass is still to come";
  {
    const Result<FrameOutput>& r = progress.result(f);
    ASSERT_TRUE(r.ok()) << r.error().toString();
    expectSameImage(r->image, shown);
    EXPECT_DOUBLE_EQ(r->stats.completeness, 1.0 - double(2 * n / 4) / double(4 * n));
  }
  // The exact pass: tiles 0 and 3 only, waiting; a coarse result (a late copy) reopens its tile.
  std::vector<int> again;
  for (int i = 0; i < 3; ++i) {
    std::optional<TileTask> t = a.take();
    ASSERT_TRUE(t) << "exact-pass task " << i;
    EXPECT_TRUE(a.lastExact());
    again.push_back(t->tile);
    TileStats st{1.0, n, 2 * n};
    st.raysCoarsened = i == 0 ? 1 : 0;
    core.tileDone(a.id(), t->frame, t->tile, a.pixels(*t, i == 0 ? &coarseImage : nullptr), false, st);
  }
  EXPECT_EQ(again[0], again[2]) << "the coarse result's tile came back";
  std::sort(again.begin(), again.end());
  EXPECT_EQ(again, (std::vector<int>{0, 0, 3}));
  ASSERT_TRUE(frames.has(f));
  EXPECT_EQ(frames.calls(f), 1);
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  expectSameImage(r->image, synthetic(p));
  EXPECT_EQ(r->stats.rays, 4 * n) << "each tile's rays once, from the result in the image";
  EXPECT_EQ(r->stats.samples, 7 * 2 * n) << "the samples of every pass: the work done";
  EXPECT_DOUBLE_EQ(r->stats.completeness, 1.0);
  EXPECT_EQ(r->stats.tilesReissued, 1u) << "only the coarse exact-pass result's re-issue counts";
  EXPECT_FALSE(a.take()) << "nothing left";

  // Without `progress` the same frame waits from the start, and one callback brings it.
  const FrameId g = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback(), 8);
  for (int i = 0; i < 4; ++i) {
    std::optional<TileTask> t = a.take();
    ASSERT_TRUE(t);
    EXPECT_TRUE(a.lastExact());
    a.deliver(*t);
  }
  expectFrame(frames, g, p, 32);
  EXPECT_EQ(progress.calls(g), 0);
}

// With no worker connected, a frame that has waited noWorkerGrace fails UNAVAILABLE saying
// so; younger frames wait, and while a worker is connected nothing fails.
TEST(MasterCore, FramesFailInPlainWordsWhenNoWorkerIsConnected) {
  CoreOptions o = withTile(32);
  o.noWorkerGrace = 1000ms;
  MasterCore core(o);
  Frames frames;
  const FrameParams p{64, 64, 1, false};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  const auto t0 = Clock::now();
  EXPECT_EQ(core.failFramesWithoutWorkers(t0), 0) << "not waited long enough";
  {
    FakeWorker a(core, "alpha");
    EXPECT_EQ(core.failFramesWithoutWorkers(t0 + 5s), 0) << "a worker is connected";
    core.removeWorker(a.id());
  }
  // The grace counts from the last worker's leaving, and from the frame's submission.
  EXPECT_EQ(core.failFramesWithoutWorkers(Clock::now() + 500ms), 0);
  const FrameId g = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  EXPECT_EQ(core.failFramesWithoutWorkers(Clock::now() + 1100ms), 2);
  ASSERT_TRUE(frames.has(f));
  ASSERT_TRUE(frames.has(g));
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().code, ErrorCode::kUnavailable);
  EXPECT_NE(r.error().message.find("no worker has been connected to the master for 1 s"), std::string::npos)
      << r.error().message;
  EXPECT_EQ(frames.calls(f), 1);
}

TEST(MasterCore, AFrameWithAValueChannelKeepsIt) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{40, 24, 9, true};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  ASSERT_TRUE(drive({&a}, frames, f));
  expectFrame(frames, f, p, 16);
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->hasValue);
  EXPECT_EQ(r->image.value.size(), size_t(40 * 24));
}

TEST(MasterCore, SeveralQueuedFramesAllComposeExactly) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha", 2);
  std::vector<std::pair<FrameId, FrameParams>> submitted;
  for (int i = 0; i < 4; ++i) {
    const FrameParams p{48, 32, 10 + i, i % 2 == 1};
    submitted.emplace_back(core.submitFrame(7, p.width, p.height, sceneFor(p), frames.callback()), p);
  }
  ASSERT_TRUE(drive({&a}, frames, submitted.back().first));
  ASSERT_TRUE(frames.waitAll({submitted[0].first, submitted[1].first, submitted[2].first}, 1s));
  for (const auto& [f, p] : submitted) expectFrame(frames, f, p, 16);
  EXPECT_EQ(core.framesRendered(), 4u);
}

// ---------------------------------------------------------------------------------------------
// Specs and forget

// The spec and every task of a frame carry the scene version it was submitted with (every
// task is also checked by FakeWorker::take to carry its spec's version and its rectangle).
TEST(MasterCore, TheSceneVersionTravelsWithTheSpecAndEveryTask) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p1{40, 20, 1, false}, p2{20, 40, 2, false};
  const FrameId f1 = core.submitFrame(1, p1.width, p1.height, sceneFor(p1), frames.callback(), 41);
  const FrameId f2 = core.submitFrame(1, p2.width, p2.height, sceneFor(p2), frames.callback(), 42);
  std::map<FrameId, std::set<uint64_t>> versions;
  const auto deadline = Clock::now() + kTimeout;
  while (!frames.has(f2) && Clock::now() < deadline) {
    std::optional<WorkItem> item = core.nextWork(a.id(), 1ms);
    ASSERT_TRUE(item);
    if (item->spec) {
      EXPECT_EQ(item->spec->sceneVersion, item->spec->frame == f1 ? 41u : 42u);
    }
    if (!item->task) continue;
    versions[item->task->frame].insert(item->sceneVersion);
    const FrameParams& p = item->task->frame == f1 ? p1 : p2;
    Image img = synthetic(p);
    auto bytes = encodePlanes(img, item->rect);
    ASSERT_TRUE(bytes.ok()) << bytes.error().toString();
    core.tileDone(a.id(), item->task->frame, item->task->tile, toString(*bytes), false,
                  TileStats{1.0, uint64_t(item->rect.width) * uint64_t(item->rect.height),
                            2 * uint64_t(item->rect.width) * uint64_t(item->rect.height)});
  }
  EXPECT_EQ(versions[f1], std::set<uint64_t>{41});
  EXPECT_EQ(versions[f2], std::set<uint64_t>{42});
  expectFrame(frames, f1, p1, 16);
  expectFrame(frames, f2, p2, 16);
}

TEST(MasterCore, OnlyTheFirstWorkItemOfAFrameCarriesTheSpec) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p1{64, 64, 1, false}, p2{20, 20, 2, true};
  const FrameId f1 = core.submitFrame(1, p1.width, p1.height, sceneFor(p1), frames.callback());
  ASSERT_TRUE(drive({&a}, frames, f1));
  const FrameId f2 = core.submitFrame(1, p2.width, p2.height, sceneFor(p2), frames.callback());
  ASSERT_TRUE(drive({&a}, frames, f2));

  EXPECT_EQ(a.specs(f1), 1);
  EXPECT_EQ(a.specs(f2), 1);
  EXPECT_EQ(a.specJson(f1), sceneFor(p1));
  EXPECT_EQ(a.specJson(f2), sceneFor(p2));
  std::map<FrameId, std::vector<bool>> withSpec;
  for (const auto& t : a.taskLog()) withSpec[t.task.frame].push_back(t.withSpec);
  ASSERT_EQ(withSpec[f1].size(), 16u);
  ASSERT_EQ(withSpec[f2].size(), 4u);
  for (FrameId f : {f1, f2}) {
    EXPECT_TRUE(withSpec[f].front()) << "frame " << f;
    for (size_t i = 1; i < withSpec[f].size(); ++i) EXPECT_FALSE(withSpec[f][i]) << "frame " << f << " task " << i;
  }
  expectFrame(frames, f1, p1, 16);
  expectFrame(frames, f2, p2, 16);
}

TEST(MasterCore, WorkersThatGotTheSpecAreToldToForgetAFinishedFrame) {
  MasterCore core(withTile(32));
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta"), idle(core, "idle");
  const FrameParams p{64, 32, 4, false};  // 2 tiles: one for a, one for b
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> ta = a.take(), tb = b.take();
  ASSERT_TRUE(ta && tb);
  a.deliver(*ta);
  EXPECT_FALSE(frames.has(f));
  b.deliver(*tb);
  ASSERT_TRUE(frames.has(f));
  expectFrame(frames, f, p, 32);

  EXPECT_FALSE(a.take());
  EXPECT_FALSE(b.take());
  EXPECT_FALSE(idle.take());
  EXPECT_EQ(a.forgotten(), std::vector<FrameId>{f});
  EXPECT_EQ(b.forgotten(), std::vector<FrameId>{f});
  EXPECT_TRUE(idle.forgotten().empty());
  EXPECT_FALSE(a.knows(f));
  // Once only.
  EXPECT_FALSE(a.take());
  EXPECT_EQ(a.forgotten().size(), 1u);
}

// ---------------------------------------------------------------------------------------------
// Several workers

TEST(MasterCore, TwoWorkersShareAFrame) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta");
  const FrameParams p{96, 64, 5, true};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  ASSERT_TRUE(drive({&a, &b}, frames, f));
  expectFrame(frames, f, p, 16);
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->stats.workers, 2u);
  EXPECT_EQ(r->stats.tilesReissued, 0u);
  const std::vector<WorkerInfo> ws = core.workers();
  ASSERT_EQ(ws.size(), 2u);
  EXPECT_GT(ws[0].tilesDone, 0u);
  EXPECT_GT(ws[1].tilesDone, 0u);
  EXPECT_EQ(ws[0].tilesDone + ws[1].tilesDone, 24u);
  EXPECT_EQ(a.specs(f), 1);
  EXPECT_EQ(b.specs(f), 1);
}

TEST(MasterCore, WorkerThreadsRenderManyFramesExactly) {
  MasterCore core(withTile(16));
  Frames frames;
  std::vector<std::unique_ptr<FakeWorker>> ws;
  for (int i = 0; i < 4; ++i) ws.push_back(std::make_unique<FakeWorker>(core, "w" + std::to_string(i), 1 + i % 2));
  WorkerThreads threads(core);
  for (auto& w : ws) threads.start(*w);

  std::vector<std::pair<FrameId, FrameParams>> submitted;
  std::vector<FrameId> ids;
  int totalTiles = 0;
  for (int i = 0; i < 8; ++i) {
    const FrameParams p{17 + 23 * i, 90 - 7 * i, 100 + i, i % 3 == 0};
    const FrameId f = core.submitFrame(i % 2, p.width, p.height, sceneFor(p), frames.callback());
    submitted.emplace_back(f, p);
    ids.push_back(f);
    totalTiles += tilesOf(p.width, p.height, 16);
  }
  ASSERT_TRUE(frames.waitAll(ids)) << frames.framesCalledBack() << " of " << ids.size() << " frames called back";
  threads.join();
  for (const auto& [f, p] : submitted) expectFrame(frames, f, p, 16);
  EXPECT_EQ(core.framesRendered(), 8u);
  uint64_t done = 0;
  for (const WorkerInfo& w : core.workers()) done += w.tilesDone;
  EXPECT_EQ(done, uint64_t(totalTiles));
}

// ---------------------------------------------------------------------------------------------
// Frame sizes that do not divide into tiles

struct OddSize {
  int width, height, tile;
};

class MasterCoreOddSize : public ::testing::TestWithParam<OddSize> {};

TEST_P(MasterCoreOddSize, PartialEdgeTilesComposeExactly) {
  const OddSize s = GetParam();
  MasterCore core(withTile(s.tile));
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta", 2);
  for (bool value : {false, true}) {
    const FrameParams p{s.width, s.height, 20 + int(value), value};
    const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
    ASSERT_TRUE(drive({&a, &b}, frames, f));
    expectFrame(frames, f, p, s.tile);
  }
}

INSTANTIATE_TEST_SUITE_P(Sizes, MasterCoreOddSize,
                         ::testing::Values(OddSize{70, 33, 32}, OddSize{1, 1, 32}, OddSize{33, 1, 32},
                                           OddSize{1, 65, 32}, OddSize{10, 10, 32}, OddSize{65, 64, 64},
                                           OddSize{7, 5, 1}, OddSize{129, 31, 16}),
                         [](const ::testing::TestParamInfo<OddSize>& info) {
                           return std::to_string(info.param.width) + "x" + std::to_string(info.param.height) +
                                  "_tile" + std::to_string(info.param.tile);
                         });

}  // namespace
}  // namespace brickray::master

namespace brickray::master {
namespace {

TEST(MasterCore, EndingASessionCancelsItsFramesAndFreesItsAffinity) {
  MasterCore core(CoreOptions{});
  int callbacks = 0;
  auto count = [&](FrameId, Result<FrameOutput>) { ++callbacks; };
  core.submitFrame(9, 64, 64, "{}", count);
  core.submitFrame(10, 64, 64, "{}", count);
  EXPECT_EQ(core.affinityCount(), 2u);
  core.endAffinity(9);
  EXPECT_EQ(core.affinityCount(), 1u);
  // A worker now only sees session 10's frame.
  const WorkerId w = core.addWorker("w", 0, 8);
  auto item = core.nextWork(w, std::chrono::milliseconds(100));
  ASSERT_TRUE(item && item->spec);
  EXPECT_EQ(item->spec->frame, 2);
  core.endAffinity(10);
  EXPECT_EQ(core.affinityCount(), 0u);
  EXPECT_EQ(callbacks, 0) << "cancelled frames get no callback";
}

}  // namespace
}  // namespace brickray::master

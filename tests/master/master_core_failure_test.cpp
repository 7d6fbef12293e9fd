// MasterCore when tiles go wrong: workers that leave, fail, send bad bytes, answer late or twice,
// deadlines that expire, cancelled frames, stop; the frames that do complete are still exact
// (split from master_core_test.cpp, whose helpers it shares: master_core_fixture.h).
#include "tests/master/master_core_fixture.h"

namespace brickray::master {
namespace {

using namespace std::chrono_literals;
using namespace coretest;
using Clock = std::chrono::steady_clock;

// ---------------------------------------------------------------------------------------------
// Losing workers, failures, bad bytes

TEST(MasterCore, RemovingAWorkerMidFrameReissuesItsTiles) {
  CoreOptions o = withTile(16);
  o.tileDeadline = std::chrono::minutes(10);  // only the removal can re-issue within the test
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha", 3), b(core, "beta");
  const FrameParams p{64, 48, 6, false};  // 12 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::vector<TileTask> held;
  for (int i = 0; i < 3; ++i) {
    std::optional<TileTask> t = a.take();
    ASSERT_TRUE(t);
    held.push_back(*t);
  }
  for (int i = 0; i < 2; ++i) {
    std::optional<TileTask> t = b.take();
    ASSERT_TRUE(t);
    b.deliver(*t);
  }
  core.removeWorker(a.id());
  core.removeWorker(a.id());  // idempotent
  EXPECT_FALSE(a.take());
  EXPECT_TRUE(a.closed());
  ASSERT_TRUE(drive({&b}, frames, f));
  expectFrame(frames, f, p, 16);
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->stats.tilesReissued, 3u);
  EXPECT_EQ(r->stats.workers, 1u);
  std::set<int> reissued;
  for (const auto& t : b.taskLog())
    if (t.task.attempt > 0) reissued.insert(t.task.tile);
  EXPECT_EQ(reissued, (std::set<int>{held[0].tile, held[1].tile, held[2].tile}));
  // The removed worker's late results change nothing.
  for (const TileTask& t : held) a.deliver(t);
  EXPECT_EQ(frames.calls(f), 1);
  ASSERT_EQ(core.workers().size(), 1u);
  EXPECT_EQ(core.workers()[0].name, "beta");
}

TEST(MasterCore, AFailedTileIsReissued) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{32, 32, 7, false};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> t = a.take();
  ASSERT_TRUE(t);
  core.tileFailed(a.id(), f, t->tile, "out of memory");
  std::optional<TileTask> again = a.take();
  ASSERT_TRUE(again);
  EXPECT_EQ(again->tile, t->tile);
  EXPECT_EQ(again->attempt, 1);
  a.deliver(*again);
  ASSERT_TRUE(drive({&a}, frames, f));
  expectFrame(frames, f, p, 16);
  ASSERT_TRUE(frames.result(f).ok());
  EXPECT_EQ(frames.result(f)->stats.tilesReissued, 1u);
}

TEST(MasterCore, ATileFailingMaxTileFailuresTimesFailsTheFrame) {
  CoreOptions o = withTile(16);
  o.maxTileFailures = 3;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "w-bad");
  const FrameParams p{48, 32, 8, false};  // 6 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  int failures = 0;
  const auto deadline = Clock::now() + kTimeout;
  while (!frames.has(f) && Clock::now() < deadline) {
    std::optional<TileTask> t = a.take();
    if (!t) continue;
    if (t->tile != 4) {
      a.deliver(*t);
      continue;
    }
    EXPECT_EQ(t->attempt, failures);
    EXPECT_FALSE(frames.has(f)) << "failed after " << failures << " failures";
    ++failures;
    core.tileFailed(a.id(), f, 4, "disk on fire");
  }
  ASSERT_TRUE(frames.has(f));
  EXPECT_EQ(failures, 3);
  EXPECT_EQ(frames.calls(f), 1);
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().code, ErrorCode::kInternal);
  for (const char* part : {"tile 4", "3 times", "w-bad", "disk on fire"})
    EXPECT_NE(r.error().message.find(part), std::string::npos) << r.error().message << " lacks " << part;
  EXPECT_EQ(core.framesRendered(), 0u);
  // The failed frame is gone: forgotten by the worker, later results and failures ignored.
  EXPECT_FALSE(a.take());
  EXPECT_EQ(a.forgotten(), std::vector<FrameId>{f});
  core.tileDone(a.id(), f, 0, "whatever", false, {});
  core.tileFailed(a.id(), f, 4, "again");
  EXPECT_EQ(frames.calls(f), 1);
}

TEST(MasterCore, OneFailureFailsTheFrameWhenMaxTileFailuresIsOne) {
  CoreOptions o = withTile(32);
  o.maxTileFailures = 1;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{64, 64, 1, false};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> t = a.take();
  ASSERT_TRUE(t);
  core.tileFailed(a.id(), f, t->tile, "boom");
  ASSERT_TRUE(frames.has(f));
  ASSERT_FALSE(frames.result(f).ok());
  EXPECT_NE(frames.result(f).error().message.find("tile " + std::to_string(t->tile)), std::string::npos);
}

TEST(MasterCore, BadPixelBytesCountAsAFailureAndDoNotCorruptTheImage) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{40, 40, 12, true};  // 9 tiles, partial ones at the right and bottom
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());

  // Each kind of bad bytes for the first tiles handed out; each must come back as a re-issue.
  std::vector<std::pair<const char*, std::function<std::string(const TileTask&)>>> bad = {
      {"not zstd", [](const TileTask&) { return std::string("definitely not a zstd frame"); }},
      {"empty", [](const TileTask&) { return std::string(); }},
      {"truncated", [&](const TileTask& t) {
         std::string s = a.pixels(t);
         return s.substr(0, s.size() / 2);
       }},
      {"trailing bytes", [&](const TileTask& t) { return a.pixels(t) + "xyz"; }},
      {"too small a rectangle", [&](const TileTask& t) {
         const PixelRect r = a.rect(t);
         Image other = synthetic(p);
         auto bytes = encodePlanes(other, PixelRect{r.x, r.y, 1, 1});
         return bytes.ok() ? toString(*bytes) : std::string();
       }},
      {"valid zstd of garbage", [](const TileTask&) {
         std::vector<uint8_t> junk(1000, 0x5a);
         auto bytes = zstdCompress(junk.data(), junk.size(), 1);
         return bytes.ok() ? toString(*bytes) : std::string();
       }},
  };
  int reissues = 0;
  for (auto& [what, make] : bad) {
    std::optional<TileTask> t = a.take();
    ASSERT_TRUE(t) << what;
    a.deliverBytes(*t, make(*t), true);
    EXPECT_FALSE(frames.has(f)) << what;
    std::optional<TileTask> again = a.take();
    ASSERT_TRUE(again) << what;
    EXPECT_EQ(again->tile, t->tile) << what << ": the tile is re-issued first";
    EXPECT_EQ(again->attempt, 1) << what;
    ++reissues;
    a.deliver(*again);
  }
  // The value flag must match the bytes: bytes without the value plane sent as having one.
  {
    std::optional<TileTask> t = a.take();
    ASSERT_TRUE(t);
    Image noValue = synthetic(p);
    noValue.value.clear();
    a.deliverBytes(*t, a.pixels(*t, &noValue), true);
    std::optional<TileTask> again = a.take();
    ASSERT_TRUE(again);
    EXPECT_EQ(again->tile, t->tile);
    ++reissues;
    a.deliver(*again);
  }
  ASSERT_TRUE(drive({&a}, frames, f));
  expectFrame(frames, f, p, 16);
  ASSERT_TRUE(frames.result(f).ok());
  EXPECT_EQ(frames.result(f)->stats.tilesReissued, uint32_t(reissues));
}

TEST(MasterCore, GarbageForAnAlreadyCompletedTileLeavesItsPixels) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{32, 16, 13, false};  // 2 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> first = a.take();
  ASSERT_TRUE(first);
  a.deliver(*first);
  a.deliverBytes(*first, "garbage", false);
  const std::string half = a.pixels(*first).substr(0, 10);
  a.deliverBytes(*first, half, false);
  ASSERT_TRUE(drive({&a}, frames, f));
  expectFrame(frames, f, p, 16);
}

TEST(MasterCore, RepeatedBadBytesFailTheFrameNamingTheTile) {
  CoreOptions o = withTile(16);
  o.maxTileFailures = 2;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{32, 32, 2, false};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> t = a.take();
  ASSERT_TRUE(t);
  a.deliverBytes(*t, "garbage", false);
  std::optional<TileTask> again = a.take();
  ASSERT_TRUE(again);
  EXPECT_EQ(again->tile, t->tile);
  EXPECT_FALSE(frames.has(f));
  a.deliverBytes(*again, "garbage", false);
  ASSERT_TRUE(frames.has(f));
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error().message.find("tile " + std::to_string(t->tile) + " failed 2 times"), std::string::npos)
      << r.error().message;
  EXPECT_NE(r.error().message.find("tile pixels"), std::string::npos) << r.error().message;
}

// ---------------------------------------------------------------------------------------------
// Cancelling, duplicates, stopping

TEST(MasterCore, ACancelledFrameGetsNoCallbackAndLateResultsAreIgnored) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha", 2);
  const FrameParams p{32, 32, 3, false};  // 4 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> t1 = a.take(), t2 = a.take();
  ASSERT_TRUE(t1 && t2);
  core.cancelFrame(f);
  a.deliver(*t1);
  core.tileFailed(a.id(), f, t2->tile, "too late anyway");
  core.cancelFrame(f);  // again: nothing happens
  EXPECT_FALSE(a.take());
  EXPECT_EQ(a.forgotten(), std::vector<FrameId>{f});
  for (int i = 0; i < 5; ++i) EXPECT_FALSE(a.take()) << "a task of a cancelled frame";

  // A frame cancelled before anyone took a tile is never sent.
  const FrameId unseen = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  core.cancelFrame(unseen);
  // The worker's slots are free again: the next frame renders normally.
  const FrameParams p2{50, 20, 4, true};
  const FrameId f2 = core.submitFrame(1, p2.width, p2.height, sceneFor(p2), frames.callback());
  ASSERT_TRUE(drive({&a}, frames, f2));
  expectFrame(frames, f2, p2, 16);
  // Callbacks run on the thread that delivers the last tile or fails the frame (this one), so
  // a callback of the cancelled frames would have come already.
  EXPECT_FALSE(frames.has(f));
  EXPECT_FALSE(frames.has(unseen));
  EXPECT_EQ(frames.framesCalledBack(), 1u);
  EXPECT_EQ(a.specs(unseen), 0);
  EXPECT_EQ(core.framesRendered(), 1u);
}

TEST(MasterCore, DuplicateResultsOfAnExpiredTileAreHarmless) {
  CoreOptions o = withTile(32);
  o.tileDeadline = 1ms;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta");
  const FrameParams p{64, 32, 5, true};  // 2 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> ta = a.take();
  ASSERT_TRUE(ta);
  sleepPastDeadline(o.tileDeadline);
  std::optional<TileTask> tb = b.take();  // the expired tile comes first
  ASSERT_TRUE(tb);
  EXPECT_EQ(tb->tile, ta->tile);
  EXPECT_EQ(tb->attempt, 1);
  a.deliver(*ta);
  b.deliver(*tb);  // the duplicate
  a.deliver(*ta);  // and once more
  EXPECT_FALSE(frames.has(f));
  ASSERT_TRUE(drive({&a, &b}, frames, f));
  expectFrame(frames, f, p, 32);
  ASSERT_TRUE(frames.result(f).ok());
  EXPECT_GE(frames.result(f)->stats.tilesReissued, 1u);
  // After the frame, duplicates are dropped without a second callback.
  b.deliver(*tb);
  a.deliver(*ta);
  EXPECT_EQ(frames.calls(f), 1);
}

TEST(MasterCore, SlowWorkersWithATinyDeadlineStillComposeExactFrames) {
  CoreOptions o = withTile(8);
  o.tileDeadline = 1ms;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha", 2), b(core, "beta"), c(core, "gamma", 3);
  WorkerThreads threads(core);
  threads.start(a, 2ms);
  threads.start(b, 3ms);
  threads.start(c, 1ms);
  std::vector<std::pair<FrameId, FrameParams>> submitted;
  std::vector<FrameId> ids;
  for (int i = 0; i < 3; ++i) {
    const FrameParams p{30 + 11 * i, 21 - 4 * i, 40 + i, i == 1};
    const FrameId f = core.submitFrame(3, p.width, p.height, sceneFor(p), frames.callback());
    submitted.emplace_back(f, p);
    ids.push_back(f);
  }
  ASSERT_TRUE(frames.waitAll(ids));
  threads.join();
  for (const auto& [f, p] : submitted) expectFrame(frames, f, p, 8);
}

TEST(MasterCore, StopEndsNextWorkForEveryWorker) {
  MasterCore core(withTile(16));
  FakeWorker a(core, "alpha"), b(core, "beta");
  auto waiting = std::async(std::launch::async, [&] { return core.nextWork(a.id(), 30s); });
  waitUntilBlocked(core, 1);
  core.stop();
  ASSERT_EQ(waiting.wait_for(10s), std::future_status::ready) << "a waiting nextWork was not woken by stop()";
  EXPECT_FALSE(waiting.get());
  EXPECT_FALSE(core.nextWork(b.id(), 0ms));
  EXPECT_FALSE(core.nextWork(b.id(), 10s));
  // Even with work queued.
  Frames frames;
  core.submitFrame(1, 16, 16, sceneFor({16, 16, 0, false}), frames.callback());
  EXPECT_FALSE(core.nextWork(a.id(), 0ms));
}

TEST(MasterCore, RemovingAWorkerEndsItsNextWork) {
  MasterCore core(withTile(16));
  FakeWorker a(core, "alpha"), b(core, "beta");
  auto waiting = std::async(std::launch::async, [&] { return core.nextWork(a.id(), 30s); });
  waitUntilBlocked(core, 1);
  core.removeWorker(a.id());
  ASSERT_EQ(waiting.wait_for(10s), std::future_status::ready) << "a waiting nextWork was not woken by removeWorker()";
  EXPECT_FALSE(waiting.get());
  // The other worker is unaffected: an empty item on timeout.
  std::optional<WorkItem> item = core.nextWork(b.id(), 1ms);
  ASSERT_TRUE(item);
  EXPECT_TRUE(item->empty());
}

TEST(MasterCore, AWaitingWorkerIsWokenByANewFrame) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  auto waiting = std::async(std::launch::async, [&] { return core.nextWork(a.id(), 30s); });
  waitUntilBlocked(core, 1);
  const FrameParams p{16, 16, 1, false};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  ASSERT_EQ(waiting.wait_for(10s), std::future_status::ready) << "submitFrame did not wake a waiting nextWork";
  std::optional<WorkItem> item = waiting.get();
  ASSERT_TRUE(item);
  ASSERT_TRUE(item->task);
  EXPECT_EQ(item->task->frame, f);
  ASSERT_TRUE(item->spec);
  EXPECT_EQ(item->spec->sceneJson, sceneFor(p));
}

// ---------------------------------------------------------------------------------------------
// DESIGN.md "Distribution": the first result wins, duplicates are dropped.

// A late copy that differs from the accepted result (another render of the same tile) must not
// replace it in the frame.
TEST(MasterCore, ALaterDuplicateDoesNotOverwriteTheFirstResult) {
  CoreOptions o = withTile(32);
  o.tileDeadline = 1ms;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta");
  const FrameParams p{64, 32, 5, false};  // 2 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> ta = a.take();
  ASSERT_TRUE(ta);
  sleepPastDeadline(o.tileDeadline);
  std::optional<TileTask> tb = b.take();
  ASSERT_TRUE(tb);
  ASSERT_EQ(tb->tile, ta->tile);
  b.deliver(*tb);  // the first result: accepted
  Image different = synthetic(FrameParams{p.width, p.height, p.seed + 1, false});
  a.deliverBytes(*ta, a.pixels(*ta, &different), false);  // a late, different copy: dropped
  ASSERT_TRUE(drive({&b}, frames, f));
  expectFrame(frames, f, p, 32);
}

// A failure reported by a late copy of a tile whose result is already in is not a failure of
// the tile: the frame has every pixel of it.
TEST(MasterCore, FailuresOfLateCopiesOfACompletedTileDoNotFailTheFrame) {
  CoreOptions o = withTile(32);
  o.tileDeadline = 1ms;
  o.maxTileFailures = 3;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta"), c(core, "gamma"), d(core, "delta");
  const FrameParams p{64, 32, 6, false};  // 2 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::vector<std::pair<FakeWorker*, TileTask>> copies;
  for (FakeWorker* w : {&a, &b, &c, &d}) {
    std::optional<TileTask> t = w->take();
    ASSERT_TRUE(t) << w->name();
    if (!copies.empty()) {
      ASSERT_EQ(t->tile, copies.front().second.tile) << w->name() << " got another tile";
    }
    EXPECT_EQ(t->attempt, int(copies.size()));
    copies.emplace_back(w, *t);
    sleepPastDeadline(o.tileDeadline);
  }
  const int tile = copies.front().second.tile;
  d.deliver(copies.back().second);  // the tile is complete
  for (FakeWorker* w : {&a, &b, &c}) core.tileFailed(w->id(), f, tile, "deadline exceeded");
  ASSERT_TRUE(drive({&d}, frames, f));
  expectFrame(frames, f, p, 32);
}


}  // namespace
}  // namespace brickray::master

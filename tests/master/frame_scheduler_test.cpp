#include "master/frame_scheduler.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <map>
#include <random>
#include <set>
#include <utility>
#include <vector>

namespace brickray::master {
namespace {

using std::chrono::milliseconds;
using Time = SchedulerClock::time_point;

constexpr milliseconds kDeadline{1000};
const Time t0{};  // the scheduler never reads the clock, so any origin works

FrameScheduler makeScheduler() { return FrameScheduler(SchedulerOptions{kDeadline}); }

// Takes tasks for w until next() refuses; returns their tiles.
std::vector<int> drainTiles(FrameScheduler& s, WorkerId w, Time now = t0) {
  std::vector<int> tiles;
  while (std::optional<TileTask> t = s.next(w, now)) tiles.push_back(t->tile);
  return tiles;
}

// One worker with capacity 1 renders the whole frame; returns the issue order.
std::vector<int> renderAlone(FrameScheduler& s, WorkerId w, FrameId f) {
  std::vector<int> order;
  while (std::optional<TileTask> t = s.next(w, t0)) {
    EXPECT_EQ(t->frame, f);
    order.push_back(t->tile);
    EXPECT_TRUE(s.complete(w, t->frame, t->tile));
  }
  return order;
}

TEST(FrameScheduler, OneWorkerGetsEveryTileOnceAndFinishes) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 1);
  s.addFrame(7, 8, 8, 0);
  EXPECT_EQ(s.tilesRemaining(7), 64);
  EXPECT_FALSE(s.frameDone(7));

  std::multiset<int> seen;
  int remaining = 64;
  while (std::optional<TileTask> t = s.next(1, t0)) {
    EXPECT_EQ(t->frame, 7);
    EXPECT_EQ(t->attempt, 0);
    seen.insert(t->tile);
    EXPECT_TRUE(s.complete(1, t->frame, t->tile));
    EXPECT_EQ(s.tilesRemaining(7), --remaining);
  }
  ASSERT_EQ(seen.size(), 64u);
  for (int tile = 0; tile < 64; ++tile) EXPECT_EQ(seen.count(tile), 1u) << "tile " << tile;
  EXPECT_TRUE(s.frameDone(7));
  EXPECT_EQ(s.tilesRemaining(7), 0);
  EXPECT_EQ(s.inFlight(1), 0);
  EXPECT_FALSE(s.next(1, t0));
}

TEST(FrameScheduler, WorkerNeverExceedsCapacity) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 3);
  s.addFrame(1, 4, 4, 0);
  std::vector<int> first = drainTiles(s, 1);
  ASSERT_EQ(first.size(), 3u);
  EXPECT_EQ(s.inFlight(1), 3);
  EXPECT_FALSE(s.next(1, t0));

  EXPECT_TRUE(s.complete(1, 1, first[1]));
  EXPECT_EQ(s.inFlight(1), 2);
  EXPECT_TRUE(s.next(1, t0));
  EXPECT_EQ(s.inFlight(1), 3);
  EXPECT_FALSE(s.next(1, t0));

  // Lowering the capacity below the tiles held stops new issues until enough come back.
  s.addWorker(1, 1);
  EXPECT_EQ(s.inFlight(1), 3);
  EXPECT_FALSE(s.next(1, t0));
  // A capacity below 1 counts as 1.
  s.addWorker(2, 0);
  EXPECT_TRUE(s.next(2, t0));
  EXPECT_FALSE(s.next(2, t0));
}

TEST(FrameScheduler, FirstFrameFollowsMortonOrder) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 1);
  s.addFrame(1, 4, 4, 0);
  // (x,y) in Z order: (0,0) (1,0) (0,1) (1,1) (2,0) (3,0) (2,1) (3,1) (0,2) ... as y*4+x.
  const std::vector<int> z4x4 = {0, 1, 4, 5, 2, 3, 6, 7, 8, 9, 12, 13, 10, 11, 14, 15};
  EXPECT_EQ(renderAlone(s, 1, 1), z4x4);

  // Non-square: codes of tiles outside the 3x2 grid are skipped.
  s.addFrame(2, 3, 2, 1);
  EXPECT_EQ(renderAlone(s, 1, 2), (std::vector<int>{0, 1, 3, 4, 2, 5}));
}

TEST(FrameScheduler, AffinityGivesWorkersTheirPreviousTiles) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 1);
  s.addWorker(2, 1);
  const int64_t session = 42;

  // Frame 1: the two workers alternate, so each renders every other tile on the curve.
  s.addFrame(1, 4, 4, session);
  std::set<int> mine[3];
  for (int i = 0; i < 8; ++i) {
    for (WorkerId w : {1, 2}) {
      std::optional<TileTask> t = s.next(w, t0);
      ASSERT_TRUE(t);
      mine[w].insert(t->tile);
      ASSERT_TRUE(s.complete(w, 1, t->tile));
    }
  }
  ASSERT_TRUE(s.frameDone(1));
  ASSERT_EQ(mine[1].size(), 8u);
  ASSERT_EQ(mine[2].size(), 8u);
  s.retireFrame(1);  // affinity survives retirement
  EXPECT_FALSE(s.frameDone(1));

  // Frame 2: alternating again, each gets back exactly its own tiles, in Morton order.
  s.addFrame(2, 4, 4, session);
  std::vector<int> got[3];
  for (int i = 0; i < 8; ++i) {
    for (WorkerId w : {1, 2}) {
      std::optional<TileTask> t = s.next(w, t0);
      ASSERT_TRUE(t);
      got[w].push_back(t->tile);
      ASSERT_TRUE(s.complete(w, 2, t->tile));
    }
  }
  for (WorkerId w : {1, 2}) {
    EXPECT_EQ(std::set<int>(got[w].begin(), got[w].end()), mine[w]) << "worker " << w;
    EXPECT_TRUE(std::is_sorted(got[w].begin(), got[w].end(), [](int a, int b) {
      const std::vector<int> z = {0, 1, 4, 5, 2, 3, 6, 7, 8, 9, 12, 13, 10, 11, 14, 15};
      return std::find(z.begin(), z.end(), a) < std::find(z.begin(), z.end(), b);
    }));
  }
  s.retireFrame(2);

  // Frame 3: worker 1 alone takes its own 8 tiles first, then worker 2's (they are left over).
  s.addFrame(3, 4, 4, session);
  std::vector<int> order = renderAlone(s, 1, 3);
  ASSERT_EQ(order.size(), 16u);
  EXPECT_EQ(std::set<int>(order.begin(), order.begin() + 8), mine[1]);
  EXPECT_EQ(std::set<int>(order.begin() + 8, order.end()), mine[2]);

  // Another session has no affinity: plain Morton order.
  s.addFrame(4, 4, 4, session + 1);
  EXPECT_EQ(renderAlone(s, 2, 4), (std::vector<int>{0, 1, 4, 5, 2, 3, 6, 7, 8, 9, 12, 13, 10, 11, 14, 15}));
}

TEST(FrameScheduler, TilesOfAGoneWorkerGoToOthersBeforeLiveWorkersTiles) {
  FrameScheduler s = makeScheduler();
  for (WorkerId w : {1, 2, 3}) s.addWorker(w, 1);
  s.addFrame(1, 4, 4, 0);
  std::set<int> mine[4];
  for (int round = 0; round < 16; ++round) {
    const WorkerId w = 1 + round % 3;
    std::optional<TileTask> t = s.next(w, t0);
    ASSERT_TRUE(t);
    mine[w].insert(t->tile);
    ASSERT_TRUE(s.complete(w, 1, t->tile));
  }
  ASSERT_TRUE(s.frameDone(1));
  EXPECT_EQ(s.removeWorker(3), 0);  // nothing in flight

  s.addFrame(2, 4, 4, 0);
  std::vector<int> order = renderAlone(s, 1, 2);
  ASSERT_EQ(order.size(), 16u);
  const size_t own = mine[1].size();
  const size_t orphaned = mine[3].size();
  EXPECT_EQ(std::set<int>(order.begin(), order.begin() + own), mine[1]);
  EXPECT_EQ(std::set<int>(order.begin() + own, order.begin() + own + orphaned), mine[3]);
  EXPECT_EQ(std::set<int>(order.begin() + own + orphaned, order.end()), mine[2]);
}

TEST(FrameScheduler, AffinityFollowsResultsThatArriveAfterTheNextFrameWasAdded) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 16);
  s.addWorker(2, 16);
  s.addFrame(1, 4, 4, 5);
  std::vector<TileTask> tasks;
  for (int i = 0; i < 8; ++i) {
    for (WorkerId w : {1, 2}) tasks.push_back(*s.next(w, t0));
  }
  // Frame 2 arrives while frame 1 is still in flight; results come afterwards.
  s.addFrame(2, 4, 4, 5);
  std::set<int> mine[3];
  for (size_t i = 0; i < tasks.size(); ++i) {
    const WorkerId w = 1 + static_cast<WorkerId>(i % 2);
    mine[w].insert(tasks[i].tile);
    ASSERT_TRUE(s.complete(w, 1, tasks[i].tile));
  }
  std::vector<int> got1 = drainTiles(s, 1);
  EXPECT_EQ(std::set<int>(got1.begin(), got1.begin() + 8), mine[1]);
}

TEST(FrameScheduler, RemoveWorkerRequeuesItsTilesFirstAndTheyComplete) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 2);
  s.addWorker(2, 1);
  s.addFrame(1, 4, 4, 0);
  std::optional<TileTask> a = s.next(1, t0);
  std::optional<TileTask> b = s.next(1, t0);
  ASSERT_TRUE(a && b);
  EXPECT_EQ(s.workerCount(), 2);
  EXPECT_EQ(s.removeWorker(1), 2);
  EXPECT_EQ(s.workerCount(), 1);
  EXPECT_EQ(s.inFlight(1), 0);
  EXPECT_FALSE(s.next(1, t0));  // gone

  std::optional<TileTask> r1 = s.next(2, t0);
  ASSERT_TRUE(r1);
  EXPECT_EQ(r1->tile, a->tile);
  EXPECT_EQ(r1->attempt, 1);
  EXPECT_TRUE(s.complete(2, 1, r1->tile));
  std::optional<TileTask> r2 = s.next(2, t0);
  ASSERT_TRUE(r2);
  EXPECT_EQ(r2->tile, b->tile);
  EXPECT_EQ(r2->attempt, 1);
  EXPECT_TRUE(s.complete(2, 1, r2->tile));

  std::vector<int> rest = renderAlone(s, 2, 1);
  EXPECT_EQ(rest.size(), 14u);
  EXPECT_EQ(std::count(rest.begin(), rest.end(), a->tile), 0);
  EXPECT_TRUE(s.frameDone(1));
  // A result from the removed worker that was already on the wire is now a duplicate.
  EXPECT_FALSE(s.complete(1, 1, a->tile));
}

TEST(FrameScheduler, ExpireReissuesAndTheFirstResultWins) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 1);
  s.addWorker(2, 1);
  s.addFrame(1, 2, 2, 0);
  std::optional<TileTask> slow = s.next(1, t0);
  ASSERT_TRUE(slow);

  EXPECT_EQ(s.expire(t0 + kDeadline - milliseconds(1)), 0);
  EXPECT_EQ(s.expire(t0 + kDeadline), 1);  // issued exactly at now - deadline: due
  EXPECT_EQ(s.expire(t0 + 5 * kDeadline), 0);  // already re-queued once for this issue
  EXPECT_EQ(s.inFlight(1), 1);              // the late worker keeps its slot...
  EXPECT_FALSE(s.next(1, t0 + kDeadline));  // ...so it takes nothing more

  std::optional<TileTask> again = s.next(2, t0 + kDeadline);
  ASSERT_TRUE(again);
  EXPECT_EQ(again->tile, slow->tile);
  EXPECT_EQ(again->attempt, 1);

  EXPECT_TRUE(s.complete(1, 1, slow->tile));   // late original arrives first: kept
  EXPECT_EQ(s.inFlight(1), 0);                 // and its slot is free again
  EXPECT_FALSE(s.complete(2, 1, again->tile));  // the re-issued copy is the duplicate
  EXPECT_EQ(s.inFlight(2), 0);
  EXPECT_EQ(s.tilesRemaining(1), 3);
}

TEST(FrameScheduler, ReissuedCopyCanWinAndTheLateOriginalIsDropped) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 1);
  s.addWorker(2, 1);
  s.addFrame(1, 1, 1, 0);
  std::optional<TileTask> slow = s.next(1, t0);
  ASSERT_TRUE(slow);
  EXPECT_EQ(s.expire(t0 + kDeadline), 1);
  std::optional<TileTask> again = s.next(2, t0 + kDeadline);
  ASSERT_TRUE(again);
  EXPECT_TRUE(s.complete(2, 1, again->tile));
  EXPECT_TRUE(s.frameDone(1));
  EXPECT_EQ(s.inFlight(1), 1);
  EXPECT_FALSE(s.complete(1, 1, slow->tile));
  EXPECT_EQ(s.inFlight(1), 0);
}

TEST(FrameScheduler, ReissuedCopyExpiresToo) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 1);
  s.addWorker(2, 1);
  s.addWorker(3, 1);
  s.addFrame(1, 1, 1, 0);
  ASSERT_TRUE(s.next(1, t0));
  EXPECT_EQ(s.expire(t0 + kDeadline), 1);
  std::optional<TileTask> second = s.next(2, t0 + kDeadline);
  ASSERT_TRUE(second);
  EXPECT_EQ(s.expire(t0 + kDeadline + kDeadline / 2), 0);
  EXPECT_EQ(s.expire(t0 + 2 * kDeadline), 1);
  std::optional<TileTask> third = s.next(3, t0 + 2 * kDeadline);
  ASSERT_TRUE(third);
  EXPECT_EQ(third->attempt, 2);
}

TEST(FrameScheduler, LateResultWhileRequeuedCancelsTheReissue) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 1);
  s.addWorker(2, 4);
  s.addFrame(1, 2, 1, 0);
  std::optional<TileTask> slow = s.next(1, t0);
  ASSERT_TRUE(slow);
  EXPECT_EQ(s.expire(t0 + kDeadline), 1);
  EXPECT_TRUE(s.complete(1, 1, slow->tile));  // arrives before anyone took the re-queued copy
  std::vector<int> rest = drainTiles(s, 2);
  EXPECT_EQ(rest, (std::vector<int>{1 - slow->tile}));
  EXPECT_EQ(s.nextDeadline(), t0 + kDeadline);  // only worker 2's tile is pending
}

TEST(FrameScheduler, ExpiredTileGoesToAnotherWorkerBeforeItsLateHolder) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 2);
  s.addFrame(1, 2, 1, 0);
  std::optional<TileTask> held = s.next(1, t0);
  ASSERT_TRUE(held);
  EXPECT_EQ(held->tile, 0);
  EXPECT_EQ(s.expire(t0 + kDeadline), 1);
  // Worker 1 is still (late) rendering tile 0: it gets the fresh tile, not its own copy back.
  std::optional<TileTask> fresh = s.next(1, t0 + kDeadline);
  ASSERT_TRUE(fresh);
  EXPECT_EQ(fresh->tile, 1);
  EXPECT_TRUE(s.complete(1, 1, 1));
  // With nothing else to do and nobody else asking, it gets tile 0 again (its result may be lost).
  std::optional<TileTask> back = s.next(1, t0 + kDeadline);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->tile, 0);
  EXPECT_EQ(back->attempt, 1);
  EXPECT_EQ(s.inFlight(1), 2);
  EXPECT_TRUE(s.complete(1, 1, 0));
  EXPECT_FALSE(s.complete(1, 1, 0));
  EXPECT_EQ(s.inFlight(1), 0);
  EXPECT_TRUE(s.frameDone(1));
}

TEST(FrameScheduler, FailRequeuesAtTheFront) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 2);
  s.addWorker(2, 1);
  s.addFrame(1, 4, 4, 0);
  std::optional<TileTask> a = s.next(1, t0);
  std::optional<TileTask> b = s.next(1, t0);
  ASSERT_TRUE(a && b);

  s.fail(2, 1, b->tile);  // worker 2 does not hold it: ignored
  EXPECT_EQ(s.inFlight(1), 2);

  s.fail(1, 1, b->tile);
  EXPECT_EQ(s.inFlight(1), 1);
  std::optional<TileTask> r = s.next(2, t0);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->tile, b->tile);
  EXPECT_EQ(r->attempt, 1);

  ASSERT_TRUE(s.complete(2, 1, r->tile));
  ASSERT_TRUE(s.complete(1, 1, a->tile));
  std::vector<int> rest = renderAlone(s, 2, 1);
  EXPECT_EQ(rest.size(), 14u);
  for (int tile : {a->tile, b->tile}) EXPECT_EQ(std::count(rest.begin(), rest.end(), tile), 0);
  EXPECT_TRUE(s.frameDone(1));
}

// A progressive frame's exact pass: completed tiles reopened are issued again (before any
// other frame's tiles), their next result counts once, and the frame is done again after it.
TEST(FrameScheduler, ReopenedTilesAreIssuedAgainAndCompleteOnce) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 1);
  s.addFrame(1, 2, 2, 0);
  EXPECT_FALSE(s.reopen(1, 0)) << "a tile not completed is not reopened";
  EXPECT_EQ(renderAlone(s, 1, 1).size(), 4u);
  ASSERT_TRUE(s.frameDone(1));
  s.addFrame(2, 2, 2, 0);
  EXPECT_TRUE(s.reopen(1, 3));
  EXPECT_TRUE(s.reopen(1, 1));
  EXPECT_FALSE(s.reopen(1, 1)) << "already reopened";
  EXPECT_FALSE(s.reopen(1, 4)) << "outside the frame";
  EXPECT_FALSE(s.reopen(9, 0)) << "an unknown frame";
  EXPECT_FALSE(s.frameDone(1));
  EXPECT_EQ(s.tilesRemaining(1), 2);
  // Frame 1 is older than frame 2: its reopened tiles come first, in reopen order.
  std::optional<TileTask> a = s.next(1, t0);
  ASSERT_TRUE(a);
  EXPECT_EQ(a->frame, 1);
  EXPECT_EQ(a->tile, 3);
  EXPECT_EQ(a->attempt, 1);
  EXPECT_TRUE(s.complete(1, 1, 3));
  EXPECT_FALSE(s.complete(1, 1, 3)) << "a duplicate";
  std::optional<TileTask> b = s.next(1, t0);
  ASSERT_TRUE(b);
  EXPECT_EQ(b->frame, 1);
  EXPECT_EQ(b->tile, 1);
  EXPECT_TRUE(s.complete(1, 1, 1));
  EXPECT_TRUE(s.frameDone(1));
  std::optional<TileTask> c = s.next(1, t0);
  ASSERT_TRUE(c);
  EXPECT_EQ(c->frame, 2);
  s.cancelFrame(1);
  EXPECT_FALSE(s.reopen(1, 0)) << "a cancelled frame";
}

TEST(FrameScheduler, FailIsLeftToAnotherCopyThatCanStillDeliver) {
  FrameScheduler s = makeScheduler();
  for (WorkerId w : {1, 2, 3}) s.addWorker(w, 1);
  s.addFrame(1, 2, 1, 0);
  ASSERT_EQ(s.next(1, t0)->tile, 0);
  ASSERT_EQ(s.expire(t0 + kDeadline), 1);
  ASSERT_EQ(s.next(2, t0 + kDeadline)->tile, 0);
  // The late original fails while the re-issued copy is within its deadline: nothing re-queued.
  s.fail(1, 1, 0);
  EXPECT_EQ(s.inFlight(1), 0);
  std::optional<TileTask> other = s.next(3, t0 + kDeadline);
  ASSERT_TRUE(other);
  EXPECT_EQ(other->tile, 1);
  // A failure of a tile that is already delivered re-queues nothing either.
  ASSERT_TRUE(s.complete(2, 1, 0));
  ASSERT_TRUE(s.next(1, t0 + kDeadline) == std::nullopt);
  EXPECT_EQ(s.expire(t0 + 3 * kDeadline), 1);  // tile 1 on worker 3
  ASSERT_EQ(s.next(1, t0 + 3 * kDeadline)->tile, 1);
  s.fail(1, 1, 1);  // worker 3's expired copy cannot be counted on: re-queued
  std::optional<TileTask> retry = s.next(2, t0 + 3 * kDeadline);
  ASSERT_TRUE(retry);
  EXPECT_EQ(retry->tile, 1);
  EXPECT_EQ(retry->attempt, 2);
  EXPECT_TRUE(s.complete(3, 1, 1));  // the first copy wins after all
  EXPECT_FALSE(s.complete(2, 1, 1));
  EXPECT_TRUE(s.frameDone(1));
}

TEST(FrameScheduler, CancelFrameDropsQueuedTilesAndRejectsResults) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 2);
  s.addFrame(1, 4, 4, 0);
  std::optional<TileTask> a = s.next(1, t0);
  std::optional<TileTask> b = s.next(1, t0);
  ASSERT_TRUE(a && b);
  ASSERT_TRUE(s.complete(1, 1, a->tile));
  a = s.next(1, t0);
  ASSERT_TRUE(a);

  s.cancelFrame(1);
  EXPECT_EQ(s.inFlight(1), 0);
  EXPECT_FALSE(s.next(1, t0));
  EXPECT_FALSE(s.complete(1, 1, a->tile));
  EXPECT_FALSE(s.complete(1, 1, b->tile));
  EXPECT_FALSE(s.frameDone(1));
  EXPECT_EQ(s.nextDeadline(), std::nullopt);
  EXPECT_EQ(s.expire(t0 + 10 * kDeadline), 0);

  s.addFrame(2, 1, 1, 0);
  std::optional<TileTask> c = s.next(1, t0);
  ASSERT_TRUE(c);
  EXPECT_EQ(c->frame, 2);
  EXPECT_FALSE(s.next(1, t0));

  s.retireFrame(1);
  EXPECT_EQ(s.tilesRemaining(1), 0);
  s.cancelFrame(1);  // already gone
  EXPECT_TRUE(s.complete(1, 2, c->tile));
}

TEST(FrameScheduler, RetiringAnUnfinishedFrameCancelsIt) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 4);
  s.addFrame(1, 4, 4, 0);
  std::optional<TileTask> a = s.next(1, t0);
  ASSERT_TRUE(a);
  s.retireFrame(1);
  EXPECT_EQ(s.inFlight(1), 0);
  EXPECT_FALSE(s.next(1, t0));
  EXPECT_FALSE(s.complete(1, 1, a->tile));
}

TEST(FrameScheduler, FramesAreServedOldestFirst) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 8);
  s.addFrame(20, 2, 2, 1);  // ids need not be in arrival order
  s.addFrame(10, 2, 2, 2);
  std::vector<TileTask> tasks;
  while (std::optional<TileTask> t = s.next(1, t0)) tasks.push_back(*t);
  ASSERT_EQ(tasks.size(), 8u);
  for (int i = 0; i < 4; ++i) EXPECT_EQ(tasks[i].frame, 20);
  for (int i = 4; i < 8; ++i) EXPECT_EQ(tasks[i].frame, 10);

  // A failed tile of the older frame goes before newer frames' tiles.
  s.addFrame(30, 1, 1, 3);
  s.fail(1, 20, tasks[2].tile);
  std::optional<TileTask> r = s.next(1, t0);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->frame, 20);
  EXPECT_EQ(r->tile, tasks[2].tile);
  std::optional<TileTask> n = s.next(1, t0);
  EXPECT_FALSE(n);  // at capacity (8)
  ASSERT_TRUE(s.complete(1, 10, tasks[4].tile));
  n = s.next(1, t0);
  ASSERT_TRUE(n);
  EXPECT_EQ(n->frame, 30);
}

TEST(FrameScheduler, UnknownWorkersAndFramesAreHarmless) {
  FrameScheduler s = makeScheduler();
  EXPECT_FALSE(s.next(9, t0));
  EXPECT_FALSE(s.complete(9, 9, 0));
  s.fail(9, 9, 0);
  EXPECT_EQ(s.removeWorker(9), 0);
  s.cancelFrame(9);
  s.retireFrame(9);
  EXPECT_FALSE(s.frameDone(9));
  EXPECT_EQ(s.tilesRemaining(9), 0);
  EXPECT_EQ(s.inFlight(9), 0);
  EXPECT_EQ(s.workerCount(), 0);
  EXPECT_EQ(s.expire(t0), 0);
  EXPECT_EQ(s.nextDeadline(), std::nullopt);

  // Inadmissible frames are ignored; a known id is not replaced.
  s.addFrame(1, 0, 4, 0);
  s.addFrame(2, 4, -1, 0);
  s.addFrame(3, FrameScheduler::kMaxTilesPerFrame, 2, 0);
  EXPECT_EQ(s.tilesRemaining(1) + s.tilesRemaining(2) + s.tilesRemaining(3), 0);
  s.addFrame(4, 2, 2, 0);
  s.addFrame(4, 8, 8, 0);
  EXPECT_EQ(s.tilesRemaining(4), 4);

  s.addWorker(1, 1);
  EXPECT_FALSE(s.complete(1, 4, 0));   // not issued
  EXPECT_FALSE(s.complete(1, 4, -1));  // out of range
  EXPECT_FALSE(s.complete(1, 4, 4));
  s.fail(1, 4, 0);  // not held
  std::optional<TileTask> t = s.next(1, t0);
  ASSERT_TRUE(t);
  EXPECT_FALSE(s.complete(1, 99, t->tile));  // wrong frame: slot stays
  EXPECT_EQ(s.inFlight(1), 1);
  EXPECT_TRUE(s.complete(1, 4, t->tile));
  EXPECT_EQ(s.tilesRemaining(4), 3);
}

TEST(FrameScheduler, NextDeadlineIsTheEarliestPendingTile) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 4);
  s.addFrame(1, 4, 4, 0);
  EXPECT_EQ(s.nextDeadline(), std::nullopt);
  std::optional<TileTask> a = s.next(1, t0);
  std::optional<TileTask> b = s.next(1, t0 + milliseconds(300));
  ASSERT_TRUE(a && b);
  EXPECT_EQ(s.nextDeadline(), t0 + kDeadline);
  ASSERT_TRUE(s.complete(1, 1, a->tile));
  EXPECT_EQ(s.nextDeadline(), t0 + milliseconds(300) + kDeadline);
  // An expired copy's deadline is handled; the re-issue carries the next one.
  EXPECT_EQ(s.expire(t0 + milliseconds(300) + kDeadline), 1);
  EXPECT_EQ(s.nextDeadline(), std::nullopt);
  s.addWorker(2, 1);
  std::optional<TileTask> c = s.next(2, t0 + milliseconds(2000));
  ASSERT_TRUE(c);
  EXPECT_EQ(c->tile, b->tile);
  EXPECT_EQ(s.nextDeadline(), t0 + milliseconds(2000) + kDeadline);
  // Once the tile is delivered, the late copy still on worker 1 carries no deadline.
  ASSERT_TRUE(s.complete(2, 1, b->tile));
  EXPECT_EQ(s.inFlight(1), 1);
  EXPECT_EQ(s.nextDeadline(), std::nullopt);
}

// Random interleavings of the whole API against a model: each tile of each frame is accepted
// exactly once, attempts count issues, and capacities hold.
TEST(FrameScheduler, RandomScheduleAcceptsEachTileExactlyOnce) {
  for (uint32_t seed = 1; seed <= 40; ++seed) {
    SCOPED_TRACE(seed);
    std::mt19937 rng(seed);
    auto chance = [&](int percent) { return std::uniform_int_distribution<int>(0, 99)(rng) < percent; };
    auto pick = [&](size_t n) { return std::uniform_int_distribution<size_t>(0, n - 1)(rng); };

    FrameScheduler s = makeScheduler();
    Time now = t0;
    std::map<WorkerId, int> capacity;
    std::map<WorkerId, std::vector<TileTask>> held;  // what each worker is rendering
    std::map<WorkerId, std::vector<TileTask>> lost;  // results that never come (slots stay held)
    std::vector<std::pair<WorkerId, TileTask>> orphans;  // results still on the wire from removed workers
    std::map<std::pair<FrameId, int>, int> accepted, issued;
    std::map<FrameId, int> size;       // live frames (not cancelled)
    std::set<FrameId> cancelled;
    WorkerId nextWorker = 1;
    FrameId nextFrame = 1;

    auto addWorker = [&] {
      const int cap = 1 + static_cast<int>(pick(4));
      capacity[nextWorker] = cap;
      held[nextWorker];
      s.addWorker(nextWorker++, cap);
    };
    auto addFrame = [&] {
      const int tx = 1 + static_cast<int>(pick(6)), ty = 1 + static_cast<int>(pick(6));
      size[nextFrame] = tx * ty;
      s.addFrame(nextFrame++, tx, ty, static_cast<int64_t>(pick(2)));
    };
    auto deliver = [&](WorkerId w, const TileTask& t) {
      const bool kept = s.complete(w, t.frame, t.tile);
      if (kept) ++accepted[{t.frame, t.tile}];
      EXPECT_FALSE(kept && cancelled.count(t.frame) != 0);
    };
    auto take = [&](WorkerId w) {
      std::optional<TileTask> t = s.next(w, now);
      if (!t) return;
      EXPECT_EQ(t->attempt, issued[std::make_pair(t->frame, t->tile)]++);
      held[w].push_back(*t);
      EXPECT_LE(s.inFlight(w), capacity[w]);
    };

    for (int i = 0; i < 3; ++i) addWorker();
    for (int i = 0; i < 3; ++i) addFrame();

    for (int step = 0; step < 600; ++step) {
      const int op = static_cast<int>(pick(100));
      if (held.empty()) addWorker();
      auto it = std::next(held.begin(), static_cast<long>(pick(held.size())));
      const WorkerId w = it->first;
      std::vector<TileTask>& mine = it->second;
      if (op < 40) {
        take(w);
      } else if (op < 65 && !mine.empty()) {  // a result, in any order
        const size_t k = pick(mine.size());
        const TileTask t = mine[k];
        mine.erase(mine.begin() + static_cast<long>(k));
        deliver(w, t);
        EXPECT_EQ(s.inFlight(w), static_cast<int>(mine.size() + lost[w].size()));
      } else if (op < 72 && !mine.empty()) {
        const size_t k = pick(mine.size());
        s.fail(w, mine[k].frame, mine[k].tile);
        mine.erase(mine.begin() + static_cast<long>(k));
      } else if (op < 76 && !mine.empty()) {  // a result lost on the way: only expire() helps
        const size_t k = pick(mine.size());
        lost[w].push_back(mine[k]);
        mine.erase(mine.begin() + static_cast<long>(k));
      } else if (op < 80) {
        for (const TileTask& t : mine) {
          if (chance(30)) orphans.emplace_back(w, t);
        }
        s.removeWorker(w);
        EXPECT_EQ(s.inFlight(w), 0);
        held.erase(it);
        lost.erase(w);
        capacity.erase(w);
      } else if (op < 84) {
        addWorker();
      } else if (op < 87) {
        addFrame();
      } else if (op < 88) {  // cancel or retire a frame; its results are rejected from now on
        auto f = std::next(size.begin(), static_cast<long>(pick(size.size())));
        const bool done = s.frameDone(f->first);
        chance(50) ? s.retireFrame(f->first) : s.cancelFrame(f->first);
        if (!done) {
          cancelled.insert(f->first);
          auto ofFrame = [&](const TileTask& t) { return t.frame == f->first; };
          for (auto* tasks : {&held, &lost}) {  // a cancelled frame's slots are freed
            for (auto& entry : *tasks) {
              std::vector<TileTask>& v = entry.second;
              v.erase(std::remove_if(v.begin(), v.end(), ofFrame), v.end());
            }
          }
          for (int tile = 0; tile < f->second; ++tile) accepted.erase({f->first, tile});
        } else {
          for (int tile = 0; tile < f->second; ++tile) EXPECT_EQ((accepted[{f->first, tile}]), 1);
        }
        size.erase(f);
        if (size.empty()) addFrame();
      } else if (op < 93 && !orphans.empty()) {
        const size_t k = pick(orphans.size());
        deliver(orphans[k].first, orphans[k].second);
        orphans.erase(orphans.begin() + static_cast<long>(k));
      } else {
        now += milliseconds(static_cast<int>(pick(700)));
        s.expire(now);
      }
    }

    // Drain: lost results are eventually re-issued; a fresh worker covers slots lost for good.
    addWorker();
    for (int round = 0; round < 200; ++round) {
      bool allDone = true;
      for (const auto& f : size) allDone = allDone && s.frameDone(f.first);
      if (allDone) break;
      now += kDeadline;
      s.expire(now);
      for (auto& entry : held) {
        while (s.inFlight(entry.first) < capacity[entry.first]) {
          const size_t before = entry.second.size();
          take(entry.first);
          if (entry.second.size() == before) break;
        }
        for (const TileTask& t : entry.second) deliver(entry.first, t);
        entry.second.clear();
      }
    }
    for (const auto& f : size) {
      EXPECT_TRUE(s.frameDone(f.first)) << "frame " << f.first;
      for (int tile = 0; tile < f.second; ++tile) {
        EXPECT_EQ((accepted[{f.first, tile}]), 1) << "frame " << f.first << " tile " << tile;
      }
    }
    for (const auto& o : orphans) deliver(o.first, o.second);  // all late: duplicates
    for (const auto& f : size) {
      for (int tile = 0; tile < f.second; ++tile) EXPECT_EQ((accepted[{f.first, tile}]), 1);
    }
    EXPECT_EQ(s.nextDeadline(), std::nullopt);
  }
}

}  // namespace
}  // namespace brickray::master

namespace brickray::master {
namespace {

TEST(FrameScheduler, ForgettingAKeyDropsItsAffinityAndCancelsItsFrames) {
  FrameScheduler s = makeScheduler();
  s.addWorker(1, 4);
  s.addFrame(1, 2, 2, 5);  // key 5: finished, leaves affinity behind
  while (auto t = s.next(1, t0)) EXPECT_TRUE(s.complete(1, t->frame, t->tile));
  s.retireFrame(1);
  s.addFrame(2, 2, 2, 5);  // key 5: still live
  s.addFrame(3, 2, 2, 6);  // another session
  EXPECT_EQ(s.keyCount(), 2u);
  auto held = s.next(1, t0);
  ASSERT_TRUE(held);
  EXPECT_EQ(held->frame, 2);
  s.forgetKey(5);
  EXPECT_EQ(s.keyCount(), 1u);
  EXPECT_FALSE(s.complete(1, 2, held->tile)) << "a result for a forgotten session's frame";
  // Only the other session's frame is served now.
  std::set<FrameId> frames;
  while (auto t = s.next(1, t0)) {
    frames.insert(t->frame);
    s.complete(1, t->frame, t->tile);
  }
  EXPECT_EQ(frames, std::set<FrameId>{3});
  EXPECT_TRUE(s.frameDone(3));
  s.forgetKey(42);  // unknown: harmless
  EXPECT_EQ(s.keyCount(), 1u);
}

}  // namespace
}  // namespace brickray::master

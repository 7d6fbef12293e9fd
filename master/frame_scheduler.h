#pragma once

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <map>
#include <optional>
#include <unordered_map>
#include <vector>

namespace brickray::master {

using WorkerId = int64_t;
using FrameId = int64_t;
using SchedulerClock = std::chrono::steady_clock;

struct TileTask {
  FrameId frame = 0;
  int tile = 0;     // row-major index over the frame's tile grid
  int attempt = 0;  // 0 for the first issue, 1.. for re-issues
};

struct SchedulerOptions {
  std::chrono::milliseconds tileDeadline{10000};  // a tile not returned within this is re-issued
};

// Which tile of which frame each worker renders next (DESIGN.md "Distribution"): workers pull,
// frames are served oldest first, a worker is preferred for the tiles it rendered in the previous
// frame of the same affinity key, lost or late tiles are re-issued and the first result wins.
//
// Pure bookkeeping: no I/O, no clock reads (callers pass `now`), no threads. Not synchronized:
// the caller serializes every call (the master holds one mutex around it).
// Ids are opaque to the scheduler; a FrameId must not be reused for a different frame.
// Cost: next() is O(F + O + R·C) amortized, F frames with queued tiles, O affinity owners of the
// frame, R re-queued tiles, C the worker's capacity; memory is O(tiles) per frame and per key.
class FrameScheduler {
 public:
  // Admission limit: addFrame ignores frames with tilesX*tilesY outside [1, kMaxTilesPerFrame].
  static constexpr int kMaxTilesPerFrame = 1 << 20;

  explicit FrameScheduler(SchedulerOptions options = {});
  // A worker that can hold `capacity` (>= 1; smaller counts as 1) tiles in flight. Adding a known
  // worker again only changes its capacity (its in-flight tiles stay).
  void addWorker(WorkerId w, int capacity);
  // The worker is gone: its in-flight tiles that are not yet completed go back to the FRONT of
  // their frames' queues (re-issued first). Returns how many were re-queued. A tile that another
  // worker holds a copy of within its deadline is left to that copy and not counted.
  int removeWorker(WorkerId w);
  // A new frame of tilesX*tilesY tiles. Frames with the same affinityKey (one client session)
  // share tile->worker affinity: the scheduler prefers to give worker w the tiles w rendered in
  // the previous frame of that key. A known FrameId or an inadmissible size is ignored. A key
  // whose tile grid changes starts over without affinity.
  void addFrame(FrameId f, int tilesX, int tilesY, int64_t affinityKey);
  // Forget a frame (outdated scene version, session gone): queued tiles vanish; later results for
  // it are rejected by complete(); in-flight slots of workers are freed.
  void cancelFrame(FrameId f);
  // The next task for w, or nullopt when w is at capacity, unknown, or nothing is queued.
  std::optional<TileTask> next(WorkerId w, SchedulerClock::time_point now);
  // A result for (f, tile) from w. True when it is the first result for that tile (the caller
  // keeps it), false for a duplicate, a cancelled/unknown frame or a tile not issued (to any
  // worker). Always frees the matching in-flight slot of w.
  bool complete(WorkerId w, FrameId f, int tile);
  // w could not render (f, tile): frees its slot and re-queues the tile at the front (unless
  // already completed, already queued, or another copy is in flight within its deadline).
  // Ignored when w holds no such slot.
  // Returns true when the report counts: w held the slot and the tile is not completed yet.
  bool fail(WorkerId w, FrameId f, int tile);
  // Re-queues (at the front) every in-flight tile issued at or before now - tileDeadline that is
  // not completed and not already re-queued since; the late worker keeps its slot until its
  // result comes or it is removed (a slow worker then takes fewer tiles). Returns how many were
  // re-queued.
  int expire(SchedulerClock::time_point now);
  // A completed tile of a live frame is to be rendered again (a progressive frame's exact pass):
  // it is queued at the front as if lost, and its next result counts as its first. Returns
  // false (and does nothing) for an unknown or cancelled frame or a tile not completed.
  bool reopen(FrameId f, int tile);
  bool frameDone(FrameId f) const;      // every tile completed (false for unknown frames)
  int tilesRemaining(FrameId f) const;  // tiles not yet completed (0 for unknown)
  // Removes a finished or cancelled frame's bookkeeping (affinity from it is kept for the next
  // frame of its key). An unfinished frame is cancelled first. Slots of late duplicate copies of
  // a finished frame stay with their workers until their results come or the worker is removed.
  void retireFrame(FrameId f);
  // The key's session is over: its affinity is dropped (frames of it still live are cancelled
  // first), so a long-running master keeps no state per past session.
  void forgetKey(int64_t affinityKey);
  size_t keyCount() const { return keys_.size(); }
  // Earliest deadline of an in-flight, uncompleted tile whose deadline has not yet been handled
  // by expire(); nullopt when there is none.
  std::optional<SchedulerClock::time_point> nextDeadline() const;
  int inFlight(WorkerId w) const;  // slots held, late (expired) copies included
  int workerCount() const;

 private:
  struct Slot {
    FrameId frame = 0;
    int tile = 0;
    SchedulerClock::time_point issuedAt;
    bool expired = false;  // expire() has handled this copy's deadline
  };
  struct Worker {
    int capacity = 1;
    std::vector<Slot> slots;  // in issue order
  };
  struct TileState {
    int rank = 0;              // position in the frame's Morton order
    int issues = 0;            // times issued so far = the next TileTask::attempt
    int pending = 0;           // in-flight copies not yet expired
    bool completed = false;
    bool queued = false;       // waiting in Frame::requeued
    std::optional<WorkerId> affinity;  // who rendered it in the latest earlier frame of the key
    uint64_t affinitySeq = 0;          // Frame::seq that set `affinity` (0: none)
  };
  // Tiles in Morton order with a cursor that only moves forward past tiles no longer eligible.
  struct TileList {
    std::vector<int> tiles;
    size_t cursor = 0;
  };
  struct Frame {
    uint64_t seq = 0;  // arrival order, from 1
    int tilesX = 0;
    int tilesY = 0;
    int64_t affinityKey = 0;
    bool cancelled = false;
    int remaining = 0;      // tiles not completed
    int unissued = 0;       // tiles never issued
    int requeuedCount = 0;  // tiles with TileState::queued
    std::vector<TileState> tiles;  // by row-major tile index
    std::vector<int> order;        // Morton order
    size_t orderCursor = 0;        // order[< cursor] are all issued
    std::deque<int> requeued;      // served before any never-issued tile; entries with !queued are stale
    std::map<WorkerId, TileList> byOwner;  // never-issued tiles by affinity
    TileList unowned;                      // never-issued tiles without affinity
  };
  struct AffinityKeyState {
    int tilesX = 0;
    int tilesY = 0;
    std::vector<std::optional<WorkerId>> owner;  // latest accepted result per tile
    std::vector<uint64_t> ownerSeq;              // Frame::seq of that result
    std::vector<FrameId> frames;                 // its frames not yet cancelled or retired
  };

  Frame* liveFrame(FrameId f);
  const Frame* liveFrame(FrameId f) const;
  static bool holds(const Worker& worker, FrameId f, int tile);
  // Frees w's first slot for (f, tile); false when it has none.
  bool releaseSlot(WorkerId w, FrameId f, int tile);
  void dropPending(const Slot& slot);
  // Re-queues when no copy of the tile can still deliver it; true when it did.
  bool requeueIfLost(Frame& frame, int tile);
  std::optional<int> takeRequeued(Frame& frame, FrameId f, const Worker& worker, bool allowHeld);
  std::optional<int> headOf(Frame& frame, TileList& list, std::optional<WorkerId> owner);
  int takeFresh(Frame& frame, WorkerId w);
  TileTask issue(Frame& frame, FrameId f, Worker& worker, int tile, SchedulerClock::time_point now);
  void recordAffinity(const Frame& frame, int tile, WorkerId w);
  void forgetFrameInKey(const Frame& frame, FrameId f);

  SchedulerOptions options_;
  uint64_t seq_ = 0;
  std::map<WorkerId, Worker> workers_;  // ordered: deterministic scans
  std::unordered_map<FrameId, Frame> frames_;
  std::vector<FrameId> frameOrder_;  // live (not cancelled) frames, oldest first
  std::unordered_map<int64_t, AffinityKeyState> keys_;
};

}  // namespace brickray::master

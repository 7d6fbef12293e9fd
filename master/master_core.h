// The master without gRPC (DESIGN.md: FrameScheduler → Compositor): frames of all sessions
// are split into tiles and handed to connected workers by the FrameScheduler; tile results
// are composed into the frame's image, and the frame's owner is called back when its last
// tile arrives. master_service.cpp turns streams into these calls.
//
// Thread safety: every method may be called from any thread. Callbacks run on the thread
// that delivered the last tile (or failed the frame), with no lock held.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/image.h"
#include "common/tile_planes.h"
#include "master/frame_scheduler.h"

namespace brickray::master {

struct CoreOptions {
  int tile = 64;                                  // tile edge in pixels
  std::chrono::milliseconds tileDeadline{10000};  // re-issue a tile not back within this
  int maxTileFailures = 3;                        // a tile failing this often fails its frame
  // A frame waiting this long while no worker is connected fails (UNAVAILABLE, saying so).
  std::chrono::milliseconds noWorkerGrace{5000};
};

// Per level of detail (empty for single-level stores).
struct LevelCounts {
  std::vector<uint64_t> samples, hits, bricks;
  void add(const LevelCounts& o) {
    auto sum = [](std::vector<uint64_t>& a, const std::vector<uint64_t>& b) {
      if (a.size() < b.size()) a.resize(b.size(), 0);
      for (size_t i = 0; i < b.size(); ++i) a[i] += b[i];
    };
    sum(samples, o.samples);
    sum(hits, o.hits);
    sum(bricks, o.bricks);
  }
};

struct TileStats {
  double renderMs = 0.0;
  uint64_t rays = 0, samples = 0;
  LevelCounts levels;
  uint64_t raysCoarsened = 0;  // progressive frames: rays coarser than their level (not resident)
};

struct FrameRunStats {
  double renderMs = 0.0;  // submitted .. last tile composed
  double workerMs = 0.0;  // sum over accepted tiles of the workers' render time
  uint32_t tiles = 0, tilesReissued = 0, workers = 0;
  uint64_t rays = 0, samples = 0;
  LevelCounts levels;
  // Share of the frame's rays at their level of detail (1: exact; progressive frames below 1
  // until their exact pass).
  double completeness = 1.0;
  // The accepted tile that took longest from its issue to its result, and its worker: what a
  // frame that was late waited for (a worker cut off, a slow node).
  double slowestTileMs = 0.0;
  int slowestTile = -1;
  std::string slowestTileWorker;
};

struct FrameOutput {
  Image image;
  bool hasValue = false;
  FrameRunStats stats;
};

// What a worker is to do next: forget finished frames, learn a frame, render a tile.
struct WorkItem {
  std::vector<FrameId> forget;
  struct Spec {
    FrameId frame = 0;
    std::string sceneJson;
    int tile = 64;
    uint64_t sceneVersion = 0;
  };
  std::optional<Spec> spec;     // sent before the first task of a frame
  std::optional<TileTask> task;
  PixelRect rect;               // the task's pixels
  uint64_t sceneVersion = 0;    // the task's frame's scene version
  bool exact = true;            // wait for every brick (false: a progressive frame's first pass)
  bool empty() const { return forget.empty() && !spec && !task; }
};

struct WorkerInfo {
  std::string name;
  int node = 0;
  int capacity = 1;
  uint64_t tilesDone = 0;
};

// A latency histogram with fixed bounds (seconds), for /metrics.
struct LatencyHistogram {
  static constexpr double kBounds[] = {0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30};
  static constexpr size_t kBuckets = sizeof(kBounds) / sizeof(kBounds[0]) + 1;  // the last is +Inf
  uint64_t counts[kBuckets] = {};
  double sum = 0;
  void observe(double seconds) {
    size_t i = 0;
    while (i + 1 < kBuckets && seconds > kBounds[i]) ++i;
    ++counts[i];
    sum += seconds;
  }
};

// What the core counts since it started (brickray-master /metrics).
struct CoreMetrics {
  // Frames by outcome: rendered, failed (a tile failed too often), unavailable (no worker),
  // cancelled (dropped by its session or superseded).
  uint64_t framesRendered = 0, framesFailed = 0, framesUnavailable = 0, framesCancelled = 0;
  uint64_t progressFrames = 0;  // first-pass frames shown before the exact one
  // Tiles by outcome: done (placed), failed (a worker reported an error or bad bytes),
  // duplicate (a late or second copy, dropped), reissued (sent to another worker).
  uint64_t tilesDone = 0, tilesFailed = 0, tilesDuplicate = 0, tilesReissued = 0;
  LatencyHistogram frameSeconds;  // submit to the last tile
  LatencyHistogram tileSeconds;   // issue to result, placed tiles
  size_t framesInCore = 0;
};

class MasterCore {
 public:
  using FrameCallback = std::function<void(FrameId, Result<FrameOutput>)>;

  explicit MasterCore(CoreOptions options);
  const CoreOptions& options() const { return options_; }

  // Workers.
  WorkerId addWorker(const std::string& name, int node, int capacity);
  void removeWorker(WorkerId w);  // idempotent; its tiles in flight are re-issued
  // Waits up to `timeout` for work for w; an empty item on timeout, nullopt once w is
  // removed or the core stopped.
  std::optional<WorkItem> nextWork(WorkerId w, std::chrono::milliseconds timeout);
  // A tile's pixels (tile_planes.h encoding). Duplicates and results for cancelled frames
  // are dropped; bytes that do not decode count as a failure of the tile.
  void tileDone(WorkerId w, FrameId f, int tile, const std::string& pixels, bool hasValue, const TileStats& stats);
  void tileFailed(WorkerId w, FrameId f, int tile, const std::string& error);

  // Frames. `sceneJson` is what workers render (validated by the caller); `affinity` groups
  // the frames of one session for tile→worker affinity. `done` is called exactly once
  // unless the frame is cancelled.
  //
  // With `progress` (progressive frames, render.lod.wait resident) the first pass's tiles do
  // not wait for bricks: when its last tile arrives and some rays were rendered coarser than
  // their level (TileStats::raysCoarsened), `progress` gets that frame (its completeness below
  // 1) and the tiles with coarser rays are rendered again, waiting for their bricks (the exact
  // pass); `progress` gets the frame again at most every kProgressInterval while they arrive,
  // and `done` gets the exact frame. Without `progress`, every tile waits for its bricks.
  FrameId submitFrame(int64_t affinity, int width, int height, const std::string& sceneJson, FrameCallback done,
                      uint64_t sceneVersion = 0, FrameCallback progress = nullptr);
  static constexpr std::chrono::milliseconds kProgressInterval{250};
  // Drops a frame: no callback; late tiles are ignored.
  void cancelFrame(FrameId f);
  // The session of `affinity` ended: its frames are cancelled and its affinity state freed.
  void endAffinity(int64_t affinity);
  size_t affinityCount() const;

  // Fails (UNAVAILABLE, in plain words) every frame that has waited noWorkerGrace while no
  // worker was connected; returns how many. The service calls it periodically.
  int failFramesWithoutWorkers(std::chrono::steady_clock::time_point now);

  std::vector<WorkerInfo> workers() const;
  uint64_t framesRendered() const;
  CoreMetrics metrics() const;
  // Calls of nextWork now blocked waiting for work (idle workers).
  int waitingWorkers() const;
  // Wakes every waiter; nextWork returns nullopt from now on.
  void stop();

 private:
  struct Job {
    int width = 0, height = 0, tilesX = 0, tilesY = 0;
    std::string sceneJson;
    uint64_t sceneVersion = 0;
    int64_t affinity = 0;
    Image image;
    bool hasValue = false;
    FrameCallback done;
    std::chrono::steady_clock::time_point start;
    FrameRunStats stats;
    std::set<WorkerId> contributors;
    std::map<int, int> failures;
    // Progressive frames.
    FrameCallback progress;
    bool refining = false;                    // the exact pass is on
    std::vector<uint64_t> tileRays, tileCoarsened;  // by tile: the result placed in the image
    std::set<int> refineIssued;               // tiles issued in the exact pass (re-issues count after)
    std::chrono::steady_clock::time_point lastProgress;
    std::map<std::pair<int, WorkerId>, std::chrono::steady_clock::time_point> issuedAt;  // by (tile, worker)
  };
  // The frame as composed so far, for `progress` or `done`; lock held.
  FrameOutput outputLocked(Job& job, bool copy) const;
  struct Worker {
    WorkerInfo info;
    std::set<FrameId> specSent;
    std::vector<FrameId> forget;
  };
  // Removes a frame's state (scheduler, job, the workers' specs); lock held.
  void retireLocked(FrameId f);

  CoreOptions options_;
  mutable std::mutex mutex_;
  std::condition_variable changed_;
  FrameScheduler scheduler_;
  std::map<FrameId, Job> jobs_;
  std::map<WorkerId, Worker> workers_;
  FrameId nextFrame_ = 1;
  std::chrono::steady_clock::time_point noWorkersSince_ = std::chrono::steady_clock::now();
  WorkerId nextWorker_ = 1;
  uint64_t framesRendered_ = 0;
  CoreMetrics metrics_;
  int waiting_ = 0;
  bool stopped_ = false;
};

}  // namespace brickray::master

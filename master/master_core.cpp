#include "master/master_core.h"

#include <algorithm>
#include <cstdio>

namespace brickray::master {

using Clock = std::chrono::steady_clock;

MasterCore::MasterCore(CoreOptions options)
    : options_(options), scheduler_(SchedulerOptions{options.tileDeadline}) {}

WorkerId MasterCore::addWorker(const std::string& name, int node, int capacity) {
  std::lock_guard<std::mutex> lock(mutex_);
  const WorkerId w = nextWorker_++;
  Worker& wk = workers_[w];
  wk.info = WorkerInfo{name, node, std::max(1, capacity), 0};
  scheduler_.addWorker(w, wk.info.capacity);
  changed_.notify_all();
  return w;
}

void MasterCore::removeWorker(WorkerId w) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (workers_.erase(w) == 0) return;
  if (workers_.empty()) noWorkersSince_ = Clock::now();
  scheduler_.removeWorker(w);
  changed_.notify_all();
}

std::optional<WorkItem> MasterCore::nextWork(WorkerId w, std::chrono::milliseconds timeout) {
  std::unique_lock<std::mutex> lock(mutex_);
  const auto deadline = Clock::now() + timeout;
  for (;;) {
    auto it = workers_.find(w);
    if (stopped_ || it == workers_.end()) return std::nullopt;
    const auto now = Clock::now();
    scheduler_.expire(now);
    WorkItem item;
    item.forget.swap(it->second.forget);
    if (auto task = scheduler_.next(w, now)) {
      Job& job = jobs_.at(task->frame);
      if (it->second.specSent.insert(task->frame).second)
        item.spec = WorkItem::Spec{task->frame, job.sceneJson, options_.tile, job.sceneVersion};
      // A tile's first issue in the exact pass is not a re-issue.
      if (task->attempt > 0 && !(job.refining && job.refineIssued.insert(task->tile).second)) {
        ++job.stats.tilesReissued;
        ++metrics_.tilesReissued;
      }
      item.exact = !job.progress || job.refining;
      job.issuedAt[{task->tile, w}] = now;
      item.task = task;
      item.rect = tileRect(job.width, job.height, options_.tile, task->tile);
      item.sceneVersion = job.sceneVersion;
      return item;
    }
    if (!item.empty() || now >= deadline) return item;
    // Wake for new frames and freed capacity, and at the next tile deadline.
    auto until = deadline;
    if (auto d = scheduler_.nextDeadline()) until = std::min(until, *d + std::chrono::milliseconds(1));
    ++waiting_;
    changed_.wait_until(lock, until);
    --waiting_;
  }
}

void MasterCore::retireLocked(FrameId f) {
  scheduler_.cancelFrame(f);
  scheduler_.retireFrame(f);
  jobs_.erase(f);
  for (auto& [id, wk] : workers_)
    if (wk.specSent.erase(f)) wk.forget.push_back(f);
  changed_.notify_all();
}

void MasterCore::tileDone(WorkerId w, FrameId f, int tile, const std::string& pixels, bool hasValue,
                          const TileStats& stats) {
  std::unique_lock<std::mutex> lock(mutex_);
  auto jt = jobs_.find(f);
  if (jt == jobs_.end() || tile < 0 || tile >= jt->second.tilesX * jt->second.tilesY) {
    ++metrics_.tilesDuplicate;        // of a frame that is gone
    scheduler_.complete(w, f, tile);  // frees the worker's slot
    changed_.notify_all();
    return;
  }
  Job& job = jt->second;
  // Decompress first: bytes that do not decode are a failed tile. Only the first result for the
  // tile is placed in the frame (a late copy must not overwrite it).
  const PixelRect rect = tileRect(job.width, job.height, options_.tile, tile);
  auto planes = decompressPlanes(pixels.data(), pixels.size(), rect.width, rect.height, hasValue);
  if (!planes) {
    lock.unlock();
    tileFailed(w, f, tile, planes.error().message);
    return;
  }
  if (!scheduler_.complete(w, f, tile)) {  // a duplicate, or a tile not issued
    ++metrics_.tilesDuplicate;
    changed_.notify_all();
    return;
  }
  placePlanes(*planes, rect.x, rect.y, job.image);
  ++metrics_.tilesDone;
  if (auto it = job.issuedAt.find({tile, w}); it != job.issuedAt.end()) {
    const double ms = std::chrono::duration<double, std::milli>(Clock::now() - it->second).count();
    metrics_.tileSeconds.observe(ms / 1000.0);
    if (ms > job.stats.slowestTileMs) {
      job.stats.slowestTileMs = ms;
      job.stats.slowestTile = tile;
      auto wt = workers_.find(w);
      job.stats.slowestTileWorker = wt != workers_.end() ? wt->second.info.name : std::to_string(w);
    }
  }
  job.hasValue = job.hasValue || hasValue;
  job.stats.workerMs += stats.renderMs;
  job.stats.samples += stats.samples;
  job.stats.levels.add(stats.levels);
  job.tileRays[size_t(tile)] = stats.rays;
  job.tileCoarsened[size_t(tile)] = stats.raysCoarsened;
  job.contributors.insert(w);
  if (auto wt = workers_.find(w); wt != workers_.end()) ++wt->second.info.tilesDone;
  changed_.notify_all();
  // A late copy of a first-pass tile that arrived in the exact pass: that tile is not exact.
  if (job.refining && stats.raysCoarsened > 0) scheduler_.reopen(f, tile);
  if (!scheduler_.frameDone(f)) {
    if (!job.refining) return;
    // The exact pass: the frame as it stands, at most every kProgressInterval.
    if (Clock::now() - job.lastProgress < kProgressInterval) return;
    job.lastProgress = Clock::now();
    FrameOutput out = outputLocked(job, true);
    FrameCallback progress = job.progress;
    ++metrics_.progressFrames;
    lock.unlock();
    progress(f, std::move(out));
    return;
  }
  if (job.progress && !job.refining) {
    bool coarse = false;
    for (uint64_t c : job.tileCoarsened) coarse = coarse || c > 0;
    if (coarse) {
      // The first pass is in: show it, and render its tiles with coarser rays again, waiting.
      FrameOutput out = outputLocked(job, true);
      job.refining = true;
      job.lastProgress = Clock::now();
      for (int t = 0; t < job.tilesX * job.tilesY; ++t)
        if (job.tileCoarsened[size_t(t)] > 0) scheduler_.reopen(f, t);
      changed_.notify_all();
      FrameCallback progress = job.progress;
      ++metrics_.progressFrames;
      lock.unlock();
      progress(f, std::move(out));
      return;
    }
  }

  FrameOutput out = outputLocked(job, false);
  FrameCallback done = std::move(job.done);
  ++framesRendered_;
  ++metrics_.framesRendered;
  metrics_.frameSeconds.observe(std::chrono::duration<double>(Clock::now() - job.start).count());
  retireLocked(f);
  lock.unlock();
  done(f, std::move(out));
}

FrameOutput MasterCore::outputLocked(Job& job, bool copy) const {
  FrameOutput out;
  if (copy)
    out.image = job.image;
  else
    out.image = std::move(job.image);
  out.hasValue = job.hasValue;
  out.stats = job.stats;
  uint64_t rays = 0, coarsened = 0;
  for (size_t t = 0; t < job.tileRays.size(); ++t) {
    rays += job.tileRays[t];
    coarsened += job.tileCoarsened[t];
  }
  out.stats.rays = rays;
  out.stats.completeness = rays > 0 ? 1.0 - double(coarsened) / double(rays) : 1.0;
  out.stats.tiles = uint32_t(job.tilesX * job.tilesY);
  out.stats.workers = uint32_t(job.contributors.size());
  out.stats.renderMs = std::chrono::duration<double, std::milli>(Clock::now() - job.start).count();
  return out;
}

void MasterCore::tileFailed(WorkerId w, FrameId f, int tile, const std::string& error) {
  std::unique_lock<std::mutex> lock(mutex_);
  auto jt = jobs_.find(f);
  if (jt == jobs_.end()) {
    scheduler_.complete(w, f, tile);
    changed_.notify_all();
    return;
  }
  Job& job = jt->second;
  // Only a report for a tile still open counts (not one of a late copy of a finished tile).
  if (!scheduler_.fail(w, f, tile)) {
    changed_.notify_all();
    return;
  }
  ++metrics_.tilesFailed;
  if (++job.failures[tile] < options_.maxTileFailures) {
    changed_.notify_all();
    return;
  }
  FrameCallback done = std::move(job.done);
  ++metrics_.framesFailed;
  const std::string name = workers_.count(w) ? workers_[w].info.name : std::to_string(w);
  retireLocked(f);
  lock.unlock();
  done(f, Error{ErrorCode::kInternal, "tile " + std::to_string(tile) + " failed " +
                                          std::to_string(options_.maxTileFailures) + " times (last on worker " +
                                          name + "): " + error});
}

FrameId MasterCore::submitFrame(int64_t affinity, int width, int height, const std::string& sceneJson,
                                FrameCallback done, uint64_t sceneVersion, FrameCallback progress) {
  std::lock_guard<std::mutex> lock(mutex_);
  const FrameId f = nextFrame_++;
  Job& job = jobs_[f];
  job.width = width;
  job.height = height;
  job.tilesX = tilesAlong(width, options_.tile);
  job.tilesY = tilesAlong(height, options_.tile);
  job.sceneJson = sceneJson;
  job.sceneVersion = sceneVersion;
  job.affinity = affinity;
  job.image = Image(width, height);
  job.done = std::move(done);
  job.progress = std::move(progress);
  job.tileRays.assign(size_t(job.tilesX * job.tilesY), 0);
  job.tileCoarsened.assign(size_t(job.tilesX * job.tilesY), 0);
  job.start = Clock::now();
  scheduler_.addFrame(f, job.tilesX, job.tilesY, affinity);
  changed_.notify_all();
  return f;
}

void MasterCore::cancelFrame(FrameId f) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (jobs_.count(f)) {
    ++metrics_.framesCancelled;
    retireLocked(f);
  }
}

void MasterCore::endAffinity(int64_t affinity) {
  std::lock_guard<std::mutex> lock(mutex_);
  std::vector<FrameId> mine;
  for (const auto& [f, job] : jobs_)
    if (job.affinity == affinity) mine.push_back(f);
  for (FrameId f : mine) retireLocked(f);
  metrics_.framesCancelled += mine.size();
  scheduler_.forgetKey(affinity);
}

size_t MasterCore::affinityCount() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return scheduler_.keyCount();
}

int MasterCore::failFramesWithoutWorkers(Clock::time_point now) {
  std::vector<std::pair<FrameId, FrameCallback>> failed;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (!workers_.empty() || now - noWorkersSince_ < options_.noWorkerGrace) return 0;
    for (auto& [f, job] : jobs_)
      if (now - job.start >= options_.noWorkerGrace) failed.emplace_back(f, std::move(job.done));
    for (const auto& [f, done] : failed) retireLocked(f);
    metrics_.framesUnavailable += failed.size();
  }
  const double s = double(options_.noWorkerGrace.count()) / 1000.0;
  char buf[64];
  std::snprintf(buf, sizeof buf, "%g s", s);
  for (auto& [f, done] : failed)
    done(f, unavailable(std::string("no worker has been connected to the master for ") + buf +
                        ", so the frame cannot be rendered: start brickray-worker --master <this master's address> "
                        "(or see why the workers stopped in their logs)"));
  return int(failed.size());
}

std::vector<WorkerInfo> MasterCore::workers() const {
  std::lock_guard<std::mutex> lock(mutex_);
  std::vector<WorkerInfo> out;
  for (const auto& [id, wk] : workers_) out.push_back(wk.info);
  return out;
}

CoreMetrics MasterCore::metrics() const {
  std::lock_guard<std::mutex> lock(mutex_);
  CoreMetrics m = metrics_;
  m.framesInCore = jobs_.size();
  return m;
}

uint64_t MasterCore::framesRendered() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return framesRendered_;
}

int MasterCore::waitingWorkers() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return waiting_;
}

void MasterCore::stop() {
  std::lock_guard<std::mutex> lock(mutex_);
  stopped_ = true;
  changed_.notify_all();
}

}  // namespace brickray::master

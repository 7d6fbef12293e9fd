#include "master/frame_scheduler.h"

#include <algorithm>
#include <utility>

namespace brickray::master {

namespace {

// Spreads the low 32 bits of v to the even bits of the result.
uint64_t spreadBits(uint32_t v) {
  uint64_t x = v;
  x = (x | (x << 16)) & 0x0000FFFF0000FFFFull;
  x = (x | (x << 8)) & 0x00FF00FF00FF00FFull;
  x = (x | (x << 4)) & 0x0F0F0F0F0F0F0F0Full;
  x = (x | (x << 2)) & 0x3333333333333333ull;
  x = (x | (x << 1)) & 0x5555555555555555ull;
  return x;
}

// Row-major tile indices sorted along the Z-order curve, x in the low bit: (0,0) (1,0) (0,1)
// (1,1) (2,0) ... Tiles outside the grid simply have no code, so non-square grids work.
std::vector<int> mortonOrder(int tilesX, int tilesY) {
  std::vector<std::pair<uint64_t, int>> coded;
  coded.reserve(static_cast<size_t>(tilesX) * tilesY);
  for (int ty = 0; ty < tilesY; ++ty) {
    for (int tx = 0; tx < tilesX; ++tx) {
      coded.emplace_back(spreadBits(tx) | (spreadBits(ty) << 1), ty * tilesX + tx);
    }
  }
  std::sort(coded.begin(), coded.end());
  std::vector<int> order;
  order.reserve(coded.size());
  for (const auto& c : coded) order.push_back(c.second);
  return order;
}

}  // namespace

FrameScheduler::FrameScheduler(SchedulerOptions options) : options_(options) {}

// ---- workers

void FrameScheduler::addWorker(WorkerId w, int capacity) { workers_[w].capacity = std::max(1, capacity); }

int FrameScheduler::removeWorker(WorkerId w) {
  auto it = workers_.find(w);
  if (it == workers_.end()) return 0;
  const std::vector<Slot> slots = std::move(it->second.slots);
  workers_.erase(it);
  // Release every copy first, so a tile held twice by w is re-queued once, then re-queue in
  // issue order (the oldest lost tile is re-issued first).
  for (const Slot& s : slots) dropPending(s);
  int requeued = 0;
  for (const Slot& s : slots) {
    if (Frame* fr = liveFrame(s.frame)) requeued += requeueIfLost(*fr, s.tile) ? 1 : 0;
  }
  return requeued;
}

int FrameScheduler::inFlight(WorkerId w) const {
  auto it = workers_.find(w);
  return it == workers_.end() ? 0 : static_cast<int>(it->second.slots.size());
}

int FrameScheduler::workerCount() const { return static_cast<int>(workers_.size()); }

// ---- frames

void FrameScheduler::addFrame(FrameId f, int tilesX, int tilesY, int64_t affinityKey) {
  if (frames_.count(f) != 0) return;
  if (tilesX <= 0 || tilesY <= 0 || static_cast<int64_t>(tilesX) * tilesY > kMaxTilesPerFrame) return;
  const int n = tilesX * tilesY;

  Frame fr;
  fr.seq = ++seq_;
  fr.tilesX = tilesX;
  fr.tilesY = tilesY;
  fr.affinityKey = affinityKey;
  fr.remaining = n;
  fr.unissued = n;
  fr.tiles.resize(n);
  fr.order = mortonOrder(tilesX, tilesY);
  for (int i = 0; i < n; ++i) fr.tiles[fr.order[i]].rank = i;

  // Affinity snapshot from earlier frames of the key; recordAffinity() keeps it current while
  // those frames still deliver results.
  AffinityKeyState& key = keys_[affinityKey];
  if (key.tilesX != tilesX || key.tilesY != tilesY) {
    key.tilesX = tilesX;
    key.tilesY = tilesY;
    key.owner.assign(n, std::nullopt);
    key.ownerSeq.assign(n, 0);
  }
  for (int t = 0; t < n; ++t) {
    fr.tiles[t].affinity = key.owner[t];
    fr.tiles[t].affinitySeq = key.ownerSeq[t];
  }
  for (int t : fr.order) {
    const std::optional<WorkerId>& owner = fr.tiles[t].affinity;
    (owner ? fr.byOwner[*owner] : fr.unowned).tiles.push_back(t);
  }
  key.frames.push_back(f);
  frameOrder_.push_back(f);
  frames_.emplace(f, std::move(fr));
}

void FrameScheduler::cancelFrame(FrameId f) {
  Frame* fr = liveFrame(f);
  if (fr == nullptr) return;
  for (auto& entry : workers_) {
    std::vector<Slot>& slots = entry.second.slots;
    slots.erase(std::remove_if(slots.begin(), slots.end(), [f](const Slot& s) { return s.frame == f; }), slots.end());
  }
  forgetFrameInKey(*fr, f);
  frameOrder_.erase(std::remove(frameOrder_.begin(), frameOrder_.end(), f), frameOrder_.end());
  // Keep only what the const queries need (remaining); the per-tile state can go.
  fr->cancelled = true;
  fr->unissued = 0;
  fr->requeuedCount = 0;
  fr->tiles = {};
  fr->order = {};
  fr->requeued = {};
  fr->byOwner = {};
  fr->unowned = {};
}

void FrameScheduler::retireFrame(FrameId f) {
  auto it = frames_.find(f);
  if (it == frames_.end()) return;
  if (!it->second.cancelled) {
    if (it->second.remaining > 0) {
      cancelFrame(f);
    } else {
      forgetFrameInKey(it->second, f);
      frameOrder_.erase(std::remove(frameOrder_.begin(), frameOrder_.end(), f), frameOrder_.end());
    }
  }
  frames_.erase(f);
}

bool FrameScheduler::frameDone(FrameId f) const {
  auto it = frames_.find(f);
  return it != frames_.end() && it->second.remaining == 0;
}

int FrameScheduler::tilesRemaining(FrameId f) const {
  auto it = frames_.find(f);
  return it == frames_.end() ? 0 : it->second.remaining;
}

// ---- issuing

std::optional<TileTask> FrameScheduler::next(WorkerId w, SchedulerClock::time_point now) {
  auto wit = workers_.find(w);
  if (wit == workers_.end()) return std::nullopt;
  Worker& worker = wit->second;
  if (static_cast<int>(worker.slots.size()) >= worker.capacity) return std::nullopt;

  // Oldest frame with queued tiles first; within it re-queued tiles, then never-issued ones.
  for (FrameId f : frameOrder_) {
    Frame& fr = frames_.at(f);
    if (fr.unissued + fr.requeuedCount == 0) continue;
    if (std::optional<int> t = takeRequeued(fr, f, worker, /*allowHeld=*/false)) return issue(fr, f, worker, *t, now);
    if (fr.unissued > 0) return issue(fr, f, worker, takeFresh(fr, w), now);
  }
  // Only tiles w itself holds late copies of are left. Hand one back rather than idle: its
  // first result may have been lost, and nobody else is asking.
  for (FrameId f : frameOrder_) {
    Frame& fr = frames_.at(f);
    if (fr.requeuedCount == 0) continue;
    if (std::optional<int> t = takeRequeued(fr, f, worker, /*allowHeld=*/true)) return issue(fr, f, worker, *t, now);
  }
  return std::nullopt;
}

std::optional<int> FrameScheduler::takeRequeued(Frame& frame, FrameId f, const Worker& worker, bool allowHeld) {
  for (size_t i = 0; i < frame.requeued.size();) {
    const int t = frame.requeued[i];
    if (!frame.tiles[t].queued) {  // completed by a late result while queued
      frame.requeued.erase(frame.requeued.begin() + i);
      continue;
    }
    // A worker is not given back a tile it is still (late) rendering while others can be.
    if (!allowHeld && holds(worker, f, t)) {
      ++i;
      continue;
    }
    frame.requeued.erase(frame.requeued.begin() + i);
    frame.tiles[t].queued = false;
    --frame.requeuedCount;
    return t;
  }
  return std::nullopt;
}

std::optional<int> FrameScheduler::headOf(Frame& frame, TileList& list, std::optional<WorkerId> owner) {
  // Entries go stale when their tile is issued or its affinity moves (it is then also appended to
  // the new owner's list), so skipping them for good loses nothing.
  while (list.cursor < list.tiles.size()) {
    const TileState& ts = frame.tiles[list.tiles[list.cursor]];
    if (ts.issues == 0 && ts.affinity == owner) return list.tiles[list.cursor];
    ++list.cursor;
  }
  return std::nullopt;
}

int FrameScheduler::takeFresh(Frame& frame, WorkerId w) {
  // (1) A tile w rendered in the previous frame of this key: its bricks are in w's cache.
  auto own = frame.byOwner.find(w);
  if (own != frame.byOwner.end()) {
    if (std::optional<int> t = headOf(frame, own->second, w)) return *t;
  }
  // (2) A tile no live worker is waiting for, earliest on the curve.
  std::optional<int> best;
  auto consider = [&](TileList& list, std::optional<WorkerId> owner) {
    std::optional<int> t = headOf(frame, list, owner);
    if (t && (!best || frame.tiles[*t].rank < frame.tiles[*best].rank)) best = t;
  };
  consider(frame.unowned, std::nullopt);
  for (auto& entry : frame.byOwner) {
    if (entry.first != w && workers_.count(entry.first) == 0) consider(entry.second, entry.first);
  }
  if (best) return *best;
  // (3) The first never-issued tile (the caller checked there is one).
  while (frame.tiles[frame.order[frame.orderCursor]].issues > 0) ++frame.orderCursor;
  return frame.order[frame.orderCursor];
}

TileTask FrameScheduler::issue(Frame& frame, FrameId f, Worker& worker, int tile, SchedulerClock::time_point now) {
  TileState& ts = frame.tiles[tile];
  if (ts.issues == 0) --frame.unissued;
  TileTask task{f, tile, ts.issues};
  ++ts.issues;
  ++ts.pending;
  worker.slots.push_back(Slot{f, tile, now, false});
  return task;
}

// ---- results

bool FrameScheduler::complete(WorkerId w, FrameId f, int tile) {
  releaseSlot(w, f, tile);
  Frame* fr = liveFrame(f);
  if (fr == nullptr || tile < 0 || tile >= static_cast<int>(fr->tiles.size())) return false;
  TileState& ts = fr->tiles[tile];
  if (ts.issues == 0 || ts.completed) return false;
  ts.completed = true;
  --fr->remaining;
  if (ts.queued) {  // a late first result beat the re-issue; its stale queue entry is skipped
    ts.queued = false;
    --fr->requeuedCount;
  }
  recordAffinity(*fr, tile, w);
  return true;
}

bool FrameScheduler::reopen(FrameId f, int tile) {
  Frame* fr = liveFrame(f);
  if (fr == nullptr || tile < 0 || tile >= static_cast<int>(fr->tiles.size())) return false;
  TileState& ts = fr->tiles[tile];
  if (!ts.completed) return false;
  ts.completed = false;
  ++fr->remaining;
  ts.queued = true;
  ++fr->requeuedCount;
  fr->requeued.push_back(tile);
  return true;
}

bool FrameScheduler::fail(WorkerId w, FrameId f, int tile) {
  if (!releaseSlot(w, f, tile)) return false;
  Frame* fr = liveFrame(f);
  if (!fr) return false;
  const bool open = !fr->tiles[size_t(tile)].completed;
  requeueIfLost(*fr, tile);
  return open;
}

int FrameScheduler::expire(SchedulerClock::time_point now) {
  const SchedulerClock::time_point cutoff = now - options_.tileDeadline;
  struct Late {
    SchedulerClock::time_point issuedAt;
    FrameId frame;
    int tile;
  };
  std::vector<Late> late;
  for (auto& entry : workers_) {
    for (Slot& s : entry.second.slots) {
      if (s.expired || s.issuedAt > cutoff) continue;
      dropPending(s);
      s.expired = true;
      late.push_back({s.issuedAt, s.frame, s.tile});
    }
  }
  // Oldest issue first, so re-issue order does not depend on worker ids.
  std::stable_sort(late.begin(), late.end(), [](const Late& a, const Late& b) { return a.issuedAt < b.issuedAt; });
  int requeued = 0;
  for (const Late& l : late) {
    if (Frame* fr = liveFrame(l.frame)) requeued += requeueIfLost(*fr, l.tile) ? 1 : 0;
  }
  return requeued;
}

std::optional<SchedulerClock::time_point> FrameScheduler::nextDeadline() const {
  std::optional<SchedulerClock::time_point> earliest;
  for (const auto& entry : workers_) {
    for (const Slot& s : entry.second.slots) {
      if (s.expired) continue;
      const Frame* fr = liveFrame(s.frame);
      if (fr == nullptr || fr->tiles[s.tile].completed) continue;
      const SchedulerClock::time_point d = s.issuedAt + options_.tileDeadline;
      if (!earliest || d < *earliest) earliest = d;
    }
  }
  return earliest;
}

// ---- helpers

FrameScheduler::Frame* FrameScheduler::liveFrame(FrameId f) {
  auto it = frames_.find(f);
  return it == frames_.end() || it->second.cancelled ? nullptr : &it->second;
}

const FrameScheduler::Frame* FrameScheduler::liveFrame(FrameId f) const {
  auto it = frames_.find(f);
  return it == frames_.end() || it->second.cancelled ? nullptr : &it->second;
}

bool FrameScheduler::holds(const Worker& worker, FrameId f, int tile) {
  return std::any_of(worker.slots.begin(), worker.slots.end(),
                     [&](const Slot& s) { return s.frame == f && s.tile == tile; });
}

bool FrameScheduler::releaseSlot(WorkerId w, FrameId f, int tile) {
  auto wit = workers_.find(w);
  if (wit == workers_.end()) return false;
  std::vector<Slot>& slots = wit->second.slots;
  auto it = std::find_if(slots.begin(), slots.end(), [&](const Slot& s) { return s.frame == f && s.tile == tile; });
  if (it == slots.end()) return false;
  dropPending(*it);
  slots.erase(it);
  return true;
}

void FrameScheduler::dropPending(const Slot& slot) {
  if (slot.expired) return;  // already dropped when it expired
  if (Frame* fr = liveFrame(slot.frame)) --fr->tiles[slot.tile].pending;
}

bool FrameScheduler::requeueIfLost(Frame& frame, int tile) {
  TileState& ts = frame.tiles[tile];
  if (ts.completed || ts.queued || ts.pending > 0) return false;
  ts.queued = true;
  ++frame.requeuedCount;
  frame.requeued.push_back(tile);
  return true;
}

void FrameScheduler::recordAffinity(const Frame& frame, int tile, WorkerId w) {
  auto kit = keys_.find(frame.affinityKey);
  if (kit == keys_.end()) return;
  AffinityKeyState& key = kit->second;
  const bool sameGrid = key.tilesX == frame.tilesX && key.tilesY == frame.tilesY;
  if (sameGrid && frame.seq >= key.ownerSeq[tile]) {
    key.owner[tile] = w;
    key.ownerSeq[tile] = frame.seq;
  }
  // Later frames of the key that are already queued follow the newest earlier result.
  for (FrameId gid : key.frames) {
    Frame& g = frames_.at(gid);
    if (g.seq <= frame.seq || g.tilesX != frame.tilesX || g.tilesY != frame.tilesY) continue;
    TileState& gt = g.tiles[tile];
    if (frame.seq < gt.affinitySeq) continue;
    const bool moved = gt.affinity != w;
    gt.affinity = w;
    gt.affinitySeq = frame.seq;
    if (moved && gt.issues == 0) g.byOwner[w].tiles.push_back(tile);
  }
}

void FrameScheduler::forgetKey(int64_t affinityKey) {
  auto kit = keys_.find(affinityKey);
  if (kit == keys_.end()) return;
  const std::vector<FrameId> live = kit->second.frames;
  for (FrameId f : live) retireFrame(f);
  keys_.erase(affinityKey);
}

void FrameScheduler::forgetFrameInKey(const Frame& frame, FrameId f) {
  auto kit = keys_.find(frame.affinityKey);
  if (kit == keys_.end()) return;
  std::vector<FrameId>& frames = kit->second.frames;
  frames.erase(std::remove(frames.begin(), frames.end(), f), frames.end());
}

}  // namespace brickray::master

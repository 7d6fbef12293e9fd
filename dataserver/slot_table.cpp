#include "dataserver/slot_table.h"

#include <algorithm>

#include <thread>

namespace brickray::dataserver {

SlotTable::SlotTable(const Segment& segment, ChunkLoader& loader, std::chrono::milliseconds pinWait)
    : segment_(segment),
      loader_(loader),
      pinWait_(pinWait),
      retention_(segment.slots(), 0),
      chances_(segment.slots(), 0),
      prefetched_(segment.slots(), 0) {}

void SlotTable::notePrefetchUse(uint32_t s) const {
  // Lock held.
  if (!prefetched_[s] || !segment_.slot(s).referenced.load(std::memory_order_relaxed)) return;
  prefetched_[s] = 0;
  --prefetchedUnused_;
  ++stats_.prefetchUsed;
}

Result<uint32_t> SlotTable::attach(int32_t pid) {
  std::lock_guard<std::mutex> lock(mutex_);
  for (uint32_t c = 1; c < kMaxClients; ++c) {
    ClientEntry& e = segment_.client(c);
    if (e.pid.load() == 0) {
      e.hits.store(0);
      for (auto& h : e.levelHits) h.store(0);
      e.pid.store(pid == 0 ? -1 : pid);
      ++stats_.clients;
      return c;
    }
  }
  return resourceExhausted("the DataServer serves at most " + std::to_string(kMaxClients - 1) +
                           " attached worker processes");
}

void SlotTable::detach(uint32_t client) {
  if (client == 0 || client >= kMaxClients) return;
  std::lock_guard<std::mutex> lock(mutex_);
  ClientEntry& e = segment_.client(client);
  if (e.pid.load() == 0) return;
  for (uint32_t s = 0; s < segment_.slots(); ++s) stats_.reclaimedPins += segment_.slot(s).pins[client].exchange(0);
  stats_.hits += e.hits.exchange(0);
  for (int l = 0; l < kStatLevels; ++l) stats_.levels[l].hits += e.levelHits[l].exchange(0);
  e.pid.store(0);
  --stats_.clients;
  changed_.notify_all();
}

int SlotTable::statLevel(int64_t key) const { return std::clamp(loader_.level(key), 0, kStatLevels - 1); }

SlotStats SlotTable::stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  SlotStats s = stats_;
  for (uint32_t c = 1; c < kMaxClients; ++c)
    if (segment_.client(c).pid.load() != 0) {
      s.hits += segment_.client(c).hits.load(std::memory_order_relaxed);
      for (int l = 0; l < kStatLevels; ++l) s.levels[l].hits += segment_.client(c).levelHits[l].load(std::memory_order_relaxed);
    }
  for (uint32_t i = 0; i < segment_.slots(); ++i) {
    const SlotHeader& h = segment_.slot(i);
    const uint32_t st = h.state.load();
    const int64_t key = h.key.load();
    if (key >= 0 && (st == kReady || st == kDecoded || st == kFinishing)) ++s.levels[statLevel(key)].slotsUsed;
  }
  for (uint32_t i = 0; i < segment_.slots(); ++i) notePrefetchUse(i);
  s.prefetchUsed = stats_.prefetchUsed;
  s.slotsUsed = used_;
  return s;
}

bool SlotTable::unpinned(uint32_t s) const {
  const SlotHeader& h = segment_.slot(s);
  for (uint32_t c = 0; c < kMaxClients; ++c)
    if (h.pins[c].load(std::memory_order_seq_cst) != 0) return false;
  return true;
}

// Dekker's pattern with pinIfReady (shm_segment.h): state first, then the pins.
bool SlotTable::tryEvict(uint32_t s) {
  SlotHeader& h = segment_.slot(s);
  uint32_t st = h.state.load();
  if (st != kReady && st != kDecoded) return false;
  if (!h.state.compare_exchange_strong(st, kEvicting, std::memory_order_seq_cst)) return false;
  if (!unpinned(s)) {
    h.state.store(st, std::memory_order_seq_cst);
    return false;
  }
  const int64_t key = h.key.load();
  segment_.directory(key).store(-1, std::memory_order_release);
  h.key.store(-1);
  ++stats_.evictions;
  ++stats_.levels[statLevel(key)].evictions;
  return true;
}

Result<int32_t> SlotTable::allocate(std::unique_lock<std::mutex>& lock) {
  const uint32_t n = segment_.slots();
  const auto deadline = std::chrono::steady_clock::now() + pinWait_;
  for (;;) {
    // Two sweeps: the first clears reference bits, the second finds what they protected.
    for (uint64_t i = 0; i < uint64_t(2 + maxRetention_) * n; ++i) {
      const uint32_t s = hand_;
      hand_ = (hand_ + 1) % n;
      SlotHeader& h = segment_.slot(s);
      const uint32_t st = h.state.load();
      if (st == kFree) {
        h.state.store(kEvicting);  // reserved until the caller sets it loading
        ++used_;
        return int32_t(s);
      }
      if (st != kReady && st != kDecoded) continue;
      notePrefetchUse(s);
      if (h.referenced.exchange(0, std::memory_order_relaxed)) {
        chances_[s] = retention_[s];
        continue;
      }
      if (chances_[s] > 0) {
        --chances_[s];
        continue;
      }
      if (tryEvict(s)) {
        if (prefetched_[s]) {  // loaded ahead and never used
          prefetched_[s] = 0;
          --prefetchedUnused_;
        }
        return int32_t(s);
      }
    }
    // Every slot is pinned or busy. Clients release pins in shared memory without telling the
    // server, so poll until the deadline.
    if (std::chrono::steady_clock::now() >= deadline)
      return resourceExhausted("all " + std::to_string(n) + " slots of the brick cache are pinned or loading; "
                               "raise --cache-bytes (a frame needs a few slots per render thread)");
    ++stats_.waitingForSlot;
    changed_.wait_for(lock, std::chrono::milliseconds(1));
    --stats_.waitingForSlot;
  }
}

namespace {
// The slots this thread's prefetch() call filled (the brick and the neighbours decoded for its
// far layer), recorded by ensureDecoded while the call runs; null otherwise.
thread_local std::vector<int32_t>* tlsAheadSlots = nullptr;
}  // namespace

Result<int32_t> SlotTable::ensureDecoded(int64_t key, std::unique_lock<std::mutex>& lock) {
  for (;;) {
    const int32_t s = segment_.directory(key).load();
    if (s >= 0) {
      SlotHeader& h = segment_.slot(uint32_t(s));
      const uint32_t st = h.state.load();
      if (st == kDecoded || st == kFinishing || st == kReady) {
        h.pins[0].fetch_add(1);
        // The server reading a neighbour is recent use for CLOCK, but not a client's use of a
        // brick loaded ahead (that reference bit is left for the client's pin).
        if (!prefetched_[size_t(s)]) h.referenced.store(1, std::memory_order_relaxed);
        return s;
      }
      changed_.wait(lock);  // loading
      continue;
    }
    auto slot = allocate(lock);
    if (!slot) return slot.error();
    if (tlsAheadSlots) tlsAheadSlots->push_back(*slot);
    SlotHeader& h = segment_.slot(uint32_t(*slot));
    h.pins[0].fetch_add(1);
    h.key.store(key);
    h.state.store(kLoading);
    h.referenced.store(1, std::memory_order_relaxed);
    retention_[size_t(*slot)] = chances_[size_t(*slot)] = uint8_t(std::clamp(loader_.retention(key), 0, 7));
    maxRetention_ = std::max<int>(maxRetention_, retention_[size_t(*slot)]);
    segment_.directory(key).store(*slot, std::memory_order_release);
    lock.unlock();
    Status st = loader_.loadInterior(key, segment_.data(uint32_t(*slot)));
    lock.lock();
    if (!st) {
      segment_.directory(key).store(-1);
      h.key.store(-1);
      h.state.store(kFree);
      --used_;
      serverUnpin(*slot);
      ++stats_.failedLoads;
      changed_.notify_all();
      return st.error();
    }
    h.state.store(kDecoded);
    ++stats_.loads;
    ++stats_.levels[statLevel(key)].loads;
    changed_.notify_all();
    return *slot;
  }
}

Result<int32_t> SlotTable::acquire(int64_t key, uint32_t client) {
  if (key < 0 || key >= segment_.keys())
    return outOfRange("brick key " + std::to_string(key) + " is outside the dataset (0 … " +
                      std::to_string(segment_.keys() - 1) + ")");
  if (client == 0 || client >= kMaxClients || segment_.client(client).pid.load() == 0)
    return notFound("client " + std::to_string(client) + " is not attached");
  std::unique_lock<std::mutex> lock(mutex_);
  ++stats_.misses;
  ++stats_.levels[statLevel(key)].misses;
  return acquireFor(key, client, lock);
}

Status SlotTable::load(int64_t key) {
  if (key < 0 || key >= segment_.keys())
    return outOfRange("brick key " + std::to_string(key) + " is outside the dataset (0 … " +
                      std::to_string(segment_.keys() - 1) + ")");
  std::unique_lock<std::mutex> lock(mutex_);
  const int32_t there = segment_.directory(key).load();
  if (there >= 0 && segment_.slot(uint32_t(there)).state.load() == kReady) return okStatus();
  ++stats_.misses;
  ++stats_.levels[statLevel(key)].misses;
  auto s = acquireFor(key, 0, lock);  // pinned for the server (client 0) …
  if (!s) return s.error();
  serverUnpin(*s);  // … and released: it stays ready, unpinned, referenced
  changed_.notify_all();
  return okStatus();
}

Result<bool> SlotTable::prefetch(int64_t key, double maxShare) {
  if (key < 0 || key >= segment_.keys())
    return outOfRange("brick key " + std::to_string(key) + " is outside the dataset (0 … " +
                      std::to_string(segment_.keys() - 1) + ")");
  std::unique_lock<std::mutex> lock(mutex_);
  const int32_t there = segment_.directory(key).load();
  if (there >= 0 && segment_.slot(uint32_t(there)).state.load() == kReady) return true;
  const double cap = maxShare * double(segment_.slots());
  // (The last brick's neighbours may take the count past the cap by up to 7 slots.)
  if (double(prefetchedUnused_ + 1) > cap) {
    // Clients pin in shared memory without telling the server: count their uses first.
    for (uint32_t i = 0; i < segment_.slots(); ++i) notePrefetchUse(i);
    if (double(prefetchedUnused_ + 1) > cap) {
      ++stats_.prefetchSkipped;
      return false;
    }
  }
  std::vector<int32_t> filled;
  tlsAheadSlots = &filled;
  auto s = acquireFor(key, 0, lock);  // pinned for the server (client 0) …
  tlsAheadSlots = nullptr;
  if (!s) return s.error();
  // Every slot this call filled (and the brick's own, when it was decoded but not finished)
  // counts against the share until a client uses it or it is evicted.
  if (there >= 0) filled.push_back(*s);
  for (int32_t f : filled) {
    SlotHeader& h = segment_.slot(uint32_t(f));
    const uint32_t st = h.state.load();
    if (prefetched_[size_t(f)] || (st != kReady && st != kDecoded)) continue;
    prefetched_[size_t(f)] = 1;
    ++prefetchedUnused_;
    ++stats_.prefetchLoads;
    h.referenced.store(0, std::memory_order_relaxed);  // a client's pin sets it again
    // Unreferenced until then, it would be the first to go: it survives the most sweeps
    // instead (the share bounds how many slots this protects).
    chances_[size_t(f)] = 7;
    maxRetention_ = 7;
  }
  serverUnpin(*s);  // … and released: it stays ready, unpinned
  changed_.notify_all();
  return true;
}

Result<int32_t> SlotTable::acquireFor(int64_t key, uint32_t client, std::unique_lock<std::mutex>& lock) {
  bool prefetched = false;
  for (;;) {
    const int32_t s = segment_.directory(key).load();
    if (s >= 0) {
      SlotHeader& h = segment_.slot(uint32_t(s));
      const uint32_t st = h.state.load();
      if (st == kReady) {
        h.pins[client].fetch_add(1);
        h.referenced.store(1, std::memory_order_relaxed);
        return s;
      }
      if (st == kDecoded) {
        // Step 2, by this thread: pin the brick and its neighbours, copy the far layer.
        h.state.store(kFinishing);
        h.pins[0].fetch_add(1);
        int64_t nk[7];
        const int n = loader_.neighbours(key, nk);
        int32_t ns[7];
        int got = 0;
        Status neighboursOk = okStatus();
        for (; got < n; ++got) {
          auto r = ensureDecoded(nk[got], lock);
          if (!r) {
            neighboursOk = r.error();
            break;
          }
          ns[got] = *r;
        }
        if (neighboursOk) {
          lock.unlock();
          uint8_t* brick = segment_.data(uint32_t(s));
          loader_.clearFaces(key, brick);
          for (int i = 0; i < n; ++i) loader_.copyFace(key, brick, nk[i], segment_.data(uint32_t(ns[i])));
          lock.lock();
        }
        for (int i = 0; i < got; ++i) serverUnpin(ns[i]);
        h.state.store(neighboursOk ? kReady : kDecoded);
        serverUnpin(s);
        changed_.notify_all();
        if (!neighboursOk) return neighboursOk.error();
        continue;
      }
      if (st == kLoading || st == kFinishing) {
        changed_.wait(lock);
        continue;
      }
    }
    if (!prefetched) {
      // Everything this brick will read that is not cached, announced in one batch.
      int64_t want[8];
      int m = 0;
      if (s < 0) want[m++] = key;
      int64_t nk[7];
      const int n = loader_.neighbours(key, nk);
      for (int i = 0; i < n; ++i)
        if (segment_.directory(nk[i]).load() < 0) want[m++] = nk[i];
      prefetched = true;
      if (m > 0) {
        lock.unlock();
        loader_.prefetch(want, m);
        lock.lock();
        continue;
      }
    }
    if (s < 0) {
      auto r = ensureDecoded(key, lock);
      if (!r) return r.error();
      serverUnpin(*r);  // it stays in the directory: the loop finishes it
    }
  }
}

}  // namespace brickray::dataserver

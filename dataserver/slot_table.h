// The DataServer's side of the shared-memory cache: which chunk lives in which slot, loading
// (once per chunk however many clients ask at once), CLOCK eviction of unpinned slots, and
// releasing the pins of clients that went away. Eviction is CLOCK with a per-brick retention
// (ChunkLoader::retention): a slot whose reference bit is clear survives that many more
// sweeps, and a reference restores them, so between bricks of equal recency the ones with
// higher retention (coarser levels) stay. No gRPC: the RPC adapter (server.cpp) calls it,
// and the tests drive it directly with a synthetic ChunkLoader.
//
// Thread safety: every method may be called from any number of threads. One process-local
// mutex guards state changes; loads and face copies run outside it, so slow loads of
// different chunks overlap.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <mutex>
#include <vector>

#include "common/error.h"
#include "dataserver/shm_segment.h"

namespace brickray::dataserver {

// How a slot is filled (common/brick.h's two-step assembly). The DataServer implements it over
// the store and its peers.
class ChunkLoader {
 public:
  virtual ~ChunkLoader() = default;
  // Step 1: chunk `key`'s voxels into the brick's interior. Errors name the chunk.
  virtual Status loadInterior(int64_t key, uint8_t* brick) = 0;
  // The chunks whose interiors brick `key`'s far layer comes from; returns how many (≤ 7).
  virtual int neighbours(int64_t key, int64_t out[7]) = 0;
  // Step 2: zero brick `key`'s far layer, then copy each neighbour's share into it.
  virtual void clearFaces(int64_t key, uint8_t* brick) = 0;
  virtual void copyFace(int64_t key, uint8_t* brick, int64_t neighbour, const uint8_t* neighbourBrick) = 0;
  // Called once per brick load with the keys it will read that are not cached yet (so a
  // remote loader can fetch them in one batch).
  virtual void prefetch(const int64_t* /*keys*/, int /*n*/) {}
  // How many extra CLOCK sweeps an unreferenced brick `key` survives (0 … 7): the DataServer
  // keeps coarse levels of detail longer than fine ones of the same recency.
  virtual int retention(int64_t /*key*/) { return 0; }
  // The level of detail of chunk `key` (0: full resolution), for the per-level counts.
  virtual int level(int64_t /*key*/) { return 0; }
};

// One level of detail's share of the cache's counts.
struct LevelCacheStats {
  uint64_t hits = 0, misses = 0, loads = 0, evictions = 0;
  uint32_t slotsUsed = 0;  // slots holding a brick of the level now
};

struct SlotStats {
  uint64_t hits = 0;      // clients' shared-memory hits (attached and gone)
  uint64_t misses = 0;    // acquire() calls
  uint64_t loads = 0;     // interiors loaded (chunks decoded)
  uint64_t evictions = 0;
  uint64_t failedLoads = 0;
  uint64_t reclaimedPins = 0;
  uint32_t clients = 0;
  uint32_t slotsUsed = 0;
  uint32_t waitingForSlot = 0;  // acquire() calls waiting now because every slot is pinned or busy
  uint64_t prefetchLoads = 0;   // slots prefetch() filled (bricks, and neighbours decoded for their far layers)
  uint64_t prefetchUsed = 0;    // … of which a client pinned later (the prefetch hits)
  uint64_t prefetchSkipped = 0; // prefetch() calls that found its share of the cache full
  LevelCacheStats levels[kStatLevels];  // the counts above by level of detail
};

class SlotTable {
 public:
  // pinWait: how long acquire() waits for a slot when every slot is pinned.
  SlotTable(const Segment& segment, ChunkLoader& loader,
            std::chrono::milliseconds pinWait = std::chrono::milliseconds(30000));

  // A client index for a new worker process (1 … kMaxClients−1).
  Result<uint32_t> attach(int32_t pid);
  // Releases every pin of the client and frees its index (its process is gone or done).
  void detach(uint32_t client);

  // Makes chunk `key` a ready brick and pins it once for `client`; returns the slot.
  Result<int32_t> acquire(int64_t key, uint32_t client);
  // Makes chunk `key` a ready brick without pinning it (the next time step's working set,
  // loaded ahead). The slots it fills (the brick and the neighbours decoded for its far layer)
  // count against `maxShare` of the slots until a client pins them or they are evicted; a key
  // arriving when that share is full is skipped (the last brick's neighbours may exceed it by
  // up to 7 slots). Returns whether the brick is resident now.
  Result<bool> prefetch(int64_t key, double maxShare);
  // Makes chunk `key` a ready brick without pinning it, as a client's acquire() would (no
  // share, counted as a miss): a brick a client asked for without waiting (DataServerCore::loadNow).
  Status load(int64_t key);

  SlotStats stats() const;

 private:
  // Makes `key` at least decoded and pins it for the server (client 0). Lock held on entry
  // and exit (released while loading).
  Result<int32_t> ensureDecoded(int64_t key, std::unique_lock<std::mutex>& lock);
  // A free slot, evicting an unreferenced unpinned one (CLOCK); waits while all are pinned.
  Result<int32_t> allocate(std::unique_lock<std::mutex>& lock);
  bool tryEvict(uint32_t s);
  bool unpinned(uint32_t s) const;
  void serverUnpin(int32_t s) const { segment_.unpin(s, 0); }

  const Segment& segment_;
  ChunkLoader& loader_;
  std::chrono::milliseconds pinWait_;
  mutable std::mutex mutex_;
  std::condition_variable changed_;
  Result<int32_t> acquireFor(int64_t key, uint32_t client, std::unique_lock<std::mutex>& lock);
  // A prefetched slot a client has pinned since (its reference bit set) counts as used.
  void notePrefetchUse(uint32_t s) const;
  std::vector<uint8_t> retention_, chances_;  // by slot
  int statLevel(int64_t key) const;           // loader_.level(key), within kStatLevels
  mutable std::vector<uint8_t> prefetched_;   // by slot: loaded by prefetch(), not pinned by a client yet
  mutable uint32_t prefetchedUnused_ = 0;
  int maxRetention_ = 0;
  uint32_t hand_ = 0;
  uint32_t used_ = 0;
  mutable SlotStats stats_;
};

}  // namespace brickray::dataserver

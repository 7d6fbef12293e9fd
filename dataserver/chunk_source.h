// Where a node gets a chunk's stored bytes: brick ownership and the node's compressed-chunk
// cache (DESIGN.md: owners read the store, the others fetch from owners).
//
// With N DataServers, chunk `key` (time step and chunk id, BrickAssembler::key) is owned by
// node ownerOf(key) = splitmix64(key) mod N. In peer mode an owner reads its chunks from the
// store and the others fetch them from it (as stored: zstd bytes, never recompressed); in
// store mode every node reads the store itself (a shared filesystem).
//
// Stored bytes stay in a byte-bounded LRU cache of process memory, so a chunk is read from the
// store or crosses the network at most once per node while it stays cached (an owner serving
// several peers reads it once). Concurrent requests for one chunk cause one read. Errors are
// not cached: a later request tries again.
//
// No gRPC here: the fetch from a peer is a function the RPC adapter provides.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <functional>
#include <list>
#include <memory>
#include <mutex>
#include <unordered_map>
#include <vector>

#include "common/brick.h"
#include "common/error.h"
#include "common/zarr_store.h"

namespace brickray::dataserver {

enum class FetchMode { kPeer, kStore };

int ownerOf(int64_t key, int nodes);

using StoredChunk = std::shared_ptr<const std::vector<uint8_t>>;  // empty vector: chunk absent

// Fetches `keys` (all owned by `node`) from that node; calls deliver once per key received.
// Returns an error when the node cannot be reached (keys not delivered then fail with it).
using PeerFetch = std::function<Status(int node, const std::vector<int64_t>& keys,
                                       const std::function<void(int64_t, Result<std::vector<uint8_t>>)>& deliver)>;

struct ChunkStats {
  uint64_t storeReads = 0, storeBytes = 0;
  uint64_t peerFetches = 0, bytesIn = 0;
  uint64_t peerWaitMicros = 0;  // time loads waited for an owner's chunk (not loads ahead)
  uint64_t peerServed = 0, bytesOut = 0;
};

// One level of the store as the chunk cache sees it: its array, its brick layout and the first
// key of its chunks. A store's levels number their chunks one after another, finest first
// (level k's key = keyBase_k + BrickAssembler::key), so one key names a chunk of any level.
struct ChunkLevel {
  const zarr::ArrayReader* reader = nullptr;
  const BrickAssembler* assembler = nullptr;
  int64_t keyBase = 0;
  std::string name;  // the level's dataset path in the group ("" for a plain array)
  int level = 0;     // its index, finest first
};

class ChunkSource {
 public:
  ChunkSource(std::vector<ChunkLevel> levels, int node, int nodes, FetchMode mode, PeerFetch peerFetch,
              uint64_t cacheBytes);

  int node() const { return node_; }
  int nodes() const { return nodes_; }
  // The stored bytes of chunk `key`, for this node's own use.
  Result<StoredChunk> get(int64_t key);
  // Fetches the keys that are neither cached nor in flight, one batch per owner node.
  void prefetch(const int64_t* keys, int n);
  // For a peer: a chunk this node owns (FAILED_PRECONDITION when it does not own it).
  Result<StoredChunk> serve(int64_t key, int fromNode);
  // The chunk's Zarr key ("c/0/1/2/3", "1/c/0/1/2" in level 1 of a group) for messages.
  std::string chunkName(int64_t key) const;
  // The level holding `key` and the key within it (null when no level holds it).
  const ChunkLevel* locate(int64_t key, int64_t& local) const;
  ChunkStats stats() const;

 private:
  struct Entry {
    bool ready = false;
    StoredChunk bytes;
    std::list<int64_t>::iterator lru;
  };
  Result<StoredChunk> readStore(int64_t key);
  // Blocks until `key` is ready (or failed) when another thread is getting it; returns true
  // when this thread must get it (an in-flight entry was made). Lock held.
  bool claim(int64_t key, std::unique_lock<std::mutex>& lock, StoredChunk& found);
  void publish(int64_t key, const Result<StoredChunk>& r);
  Result<StoredChunk> getFrom(int64_t key, bool own);

  std::vector<ChunkLevel> levels_;
  int node_, nodes_;
  FetchMode mode_;
  PeerFetch peerFetch_;
  uint64_t capacity_;
  mutable std::mutex mutex_;
  std::condition_variable changed_;
  std::unordered_map<int64_t, Entry> entries_;
  std::unordered_map<int64_t, Error> failures_;  // for waiters of a failed fetch, until they read it
  std::list<int64_t> lru_;  // ready entries, most recent first
  uint64_t bytes_ = 0;
  ChunkStats stats_;
};

}  // namespace brickray::dataserver

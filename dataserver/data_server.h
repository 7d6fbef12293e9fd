// The DataServer of one node, without its RPC layer: the store it serves, the shared-memory
// segment and its slot table, brick ownership and the chunk cache, and the grids. The gRPC
// adapter (rpc_service.h) exposes it; tests can drive it directly.
#pragma once

#include <chrono>
#include <condition_variable>
#include <deque>
#include <thread>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "common/brick.h"
#include "common/multiscale.h"
#include "common/error.h"
#include "common/zarr_store.h"
#include "dataserver/chunk_source.h"
#include "dataserver/shm_segment.h"
#include "dataserver/slot_table.h"
#include "dataserver/stats.h"

namespace brickray::dataserver {

struct DataServerOptions {
  std::string store;                      // Zarr v3 store folder
  uint64_t cacheBytes = uint64_t(1) << 30; // the shared-memory brick cache
  uint64_t chunkCacheBytes = 0;           // stored-bytes cache in process memory; 0: cacheBytes / 4
  int node = 0;                           // this node's index …
  int nodes = 1;                          // … among this many DataServers
  FetchMode fetch = FetchMode::kPeer;
  std::string shmName;                    // "/brickray-…"; empty: "/brickray-ds-<pid>-<node>"
  std::chrono::milliseconds pinWait{30000};
  // Bricks loaded ahead (Prefetch: the next time step's working set) and not pinned by a
  // client yet may hold at most this share of the slots; further keys wait.
  double prefetchShare = 0.5;
};

// One level of the store the DataServer serves (a plain array is one level; an OME-Zarr
// group one per dataset, finest first). Its chunks' keys start at keyBase.
struct ServedLevel {
  std::string name;      // the dataset's path in the group; "" for a plain array
  std::string metaJson;  // its zarr.json
  std::optional<zarr::ArrayReader> reader;
  StoreVolume volume;
  std::optional<BrickAssembler> assembler;
  int64_t keyBase = 0;
  std::vector<std::optional<std::pair<std::vector<uint8_t>, bool>>> grids;  // by time step
};

class DataServerCore final : public ChunkLoader {
 public:
  static Result<std::unique_ptr<DataServerCore>> open(const DataServerOptions& options, PeerFetch peerFetch);

  const DataServerOptions& options() const { return options_; }
  const Segment& segment() const { return segment_; }
  SlotTable& slots() { return *slots_; }
  ChunkSource& chunks() { return *chunks_; }
  // Level 0's array (the whole store when it has one level).
  const zarr::ArrayMeta& meta() const { return levels_[0]->reader->meta(); }
  const std::string& metaJson() const { return levels_[0]->metaJson; }
  const BrickAssembler& assembler() const { return *levels_[0]->assembler; }
  const StoreVolume& volume() const { return levels_[0]->volume; }
  int levelCount() const { return int(levels_.size()); }
  const ServedLevel& level(int k) const { return *levels_[size_t(k)]; }
  bool group() const { return group_; }
  const std::string& groupAttributesJson() const { return groupAttributesJson_; }
  int64_t keys() const { return keys_; }  // over every level

  // Queues bricks to load ahead, in the background and in order, within
  // options().prefetchShare of the cache (at most 16384 queued: the oldest go first).
  void loadAhead(std::vector<int64_t> keys);
  // Queues bricks a frame needs now (progressive frames missed them): loaded before any key
  // loadAhead queued, by the same threads, outside the prefetch share and even with prefetch
  // off (at most 16384 queued: the oldest go first).
  void loadNow(std::vector<int64_t> keys);
  ~DataServerCore() override;

  // Time step t's min/max grid of level k, serialized: the level's sidecar, else computed from
  // its chunks (once; kept in memory).
  Result<std::vector<uint8_t>> grid(int64_t t, bool& computed, int level = 0);

  DataServerStats stats() const;

  // ChunkLoader (keys of every level, ChunkLevel).
  Status loadInterior(int64_t key, uint8_t* brick) override;
  int neighbours(int64_t key, int64_t out[7]) override;
  void clearFaces(int64_t key, uint8_t* brick) override;
  void copyFace(int64_t key, uint8_t* brick, int64_t neighbour, const uint8_t* neighbourBrick) override;
  void prefetch(const int64_t* keys, int n) override { chunks_->prefetch(keys, n); }
  int retention(int64_t key) override;
  int level(int64_t key) override { return retention(key); }  // retention is the level

 private:
  DataServerCore() = default;
  ServedLevel& locate(int64_t key, int64_t& local) const;
  DataServerOptions options_;
  std::vector<std::unique_ptr<ServedLevel>> levels_;
  bool group_ = false;
  std::string groupAttributesJson_ = "{}";
  int64_t keys_ = 0;
  Segment segment_;
  std::unique_ptr<SlotTable> slots_;
  std::unique_ptr<ChunkSource> chunks_;
  std::mutex gridMutex_;
  // The load-ahead queue and its thread.
  void aheadLoop();
  std::mutex aheadMutex_;
  std::condition_variable aheadCv_;
  std::deque<int64_t> ahead_;
  std::deque<int64_t> now_;  // loadNow's keys: served first
  bool stopAhead_ = false;
  std::vector<std::thread> aheadThreads_;  // kAheadThreads loads overlap (store reads, peer fetches, decodes)
};

}  // namespace brickray::dataserver

// The DataServer of one node, without its RPC layer: the store it serves, the shared-memory
// segment and its slot table, brick ownership and the chunk cache, and the grids. The gRPC
// adapter (rpc_service.h) exposes it; tests can drive it directly.
#pragma once

#include <chrono>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "common/brick.h"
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
};

class DataServerCore final : public ChunkLoader {
 public:
  static Result<std::unique_ptr<DataServerCore>> open(const DataServerOptions& options, PeerFetch peerFetch);

  const DataServerOptions& options() const { return options_; }
  const Segment& segment() const { return segment_; }
  SlotTable& slots() { return *slots_; }
  ChunkSource& chunks() { return *chunks_; }
  const zarr::ArrayMeta& meta() const { return reader_->meta(); }
  const std::string& metaJson() const { return metaJson_; }
  const BrickAssembler& assembler() const { return *assembler_; }
  const StoreVolume& volume() const { return volume_; }

  // Time step t's min/max grid, serialized: the store's sidecar, else computed from the store
  // (once; kept in memory).
  Result<std::vector<uint8_t>> grid(int64_t t, bool& computed);

  DataServerStats stats() const;

  // ChunkLoader.
  Status loadInterior(int64_t key, uint8_t* brick) override;
  int neighbours(int64_t key, int64_t out[7]) override;
  void clearFaces(uint8_t* brick) override { assembler_->clearFaces(brick); }
  void copyFace(int64_t key, uint8_t* brick, int64_t neighbour, const uint8_t* neighbourBrick) override;
  void prefetch(const int64_t* keys, int n) override { chunks_->prefetch(keys, n); }

 private:
  DataServerCore() = default;
  DataServerOptions options_;
  std::optional<zarr::ArrayReader> reader_;
  std::string metaJson_;
  StoreVolume volume_;
  std::optional<BrickAssembler> assembler_;
  Segment segment_;
  std::unique_ptr<SlotTable> slots_;
  std::unique_ptr<ChunkSource> chunks_;
  std::mutex gridMutex_;
  std::vector<std::optional<std::pair<std::vector<uint8_t>, bool>>> grids_;
};

}  // namespace brickray::dataserver

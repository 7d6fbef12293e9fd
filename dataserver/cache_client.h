// A worker process's handle on its node's DataServer: attaches over the Unix-domain socket,
// maps the shared-memory segment, and pins bricks (a hit is a few atomic operations in
// shared memory; a miss is one Acquire call, waited on). No gRPC types in this header.
//
// Thread safety: acquire/release/grid/stats may be called from any thread.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "common/error.h"
#include "dataserver/shm_segment.h"
#include "dataserver/stats.h"

namespace brickray::dataserver {

class CacheClient {
 public:
  struct Level {
    std::string name, metaJson;
    int64_t keyBase = 0;
  };
  // Connects to the DataServer listening on `socket`, retrying until `wait` has passed.
  static Result<std::unique_ptr<CacheClient>> connect(const std::string& socket,
                                                      std::chrono::milliseconds wait = std::chrono::seconds(10));
  ~CacheClient();  // detaches: the server releases any pin still held

  const Segment& segment() const { return segment_; }
  uint32_t client() const { return client_; }
  const std::string& storePath() const { return storePath_; }
  const std::string& metaJson() const { return metaJson_; }  // level 0's zarr.json
  const std::vector<Level>& levels() const { return levels_; }
  bool group() const { return group_; }
  const std::string& groupAttributesJson() const { return groupAttributesJson_; }
  int node() const { return node_; }
  int nodes() const { return nodes_; }

  // Pins chunk `key` ready in its slot and returns the slot; release it with release().
  Result<int32_t> acquire(int64_t key);
  // Pins chunk `key` when it is ready in shared memory (a hit), else returns -1 at once.
  int32_t tryAcquire(int64_t key);
  void release(int32_t slot) const { segment_.unpin(slot, client_); }
  const uint8_t* data(int32_t slot) const { return segment_.data(uint32_t(slot)); }

  Result<std::vector<uint8_t>> grid(int64_t t, bool& computed, int level = 0);
  // Asks the DataServer to load these bricks ahead (returns once they are queued); with
  // `demand`, bricks needed now, loaded before those (Prefetch's demand).
  Status prefetch(const std::vector<int64_t>& keys, bool demand = false);
  Result<DataServerStats> stats();

  // Whether the attachment has ended: the DataServer closed the Attach stream (it stopped, or
  // its process died and the socket closed). A lost client's pins and segment are stale: make
  // a new CacheClient (a restarted DataServer has a new segment).
  bool lost() const;
  // Waits until the attachment is lost or `timeout` has passed; returns lost().
  bool waitLost(std::chrono::milliseconds timeout) const;
  // Not lost, and the DataServer answers on the socket within `timeout`.
  bool alive(std::chrono::milliseconds timeout = std::chrono::milliseconds(1000));

 private:
  struct Rpc;
  CacheClient();
  std::unique_ptr<Rpc> rpc_;
  Segment segment_;
  uint32_t client_ = 0;
  std::string storePath_, metaJson_, groupAttributesJson_ = "{}";
  std::vector<Level> levels_;
  bool group_ = false;
  int node_ = 0, nodes_ = 1;
};

}  // namespace brickray::dataserver

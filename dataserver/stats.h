// What a DataServer reports (over gRPC, GetStats, and on exit): one plain struct, converted to
// and from the protobuf message only in rpc_service.cpp.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace brickray::dataserver {

struct DataServerStats {
  uint64_t hits = 0, misses = 0, loads = 0, storeReads = 0, peerFetches = 0, peerServed = 0, evictions = 0;
  uint64_t bytesIn = 0, bytesOut = 0, storeBytes = 0, reclaimedPins = 0, failedLoads = 0;
  uint32_t clients = 0, slots = 0, slotsUsed = 0;
  uint32_t waitingForSlot = 0;  // Acquire calls waiting now for a slot (every slot pinned or loading)
  uint64_t cacheBytes = 0;
  uint64_t prefetchLoads = 0, prefetchUsed = 0, prefetchSkipped = 0;  // bricks loaded ahead, later pinned, left out
  uint64_t peerWaitMicros = 0;  // time loads waited for chunks from their owners
  int32_t node = 0, nodes = 1;
  // By level of detail (the store's levels, finest first); in-process only (not in GetStats).
  struct Level {
    uint64_t hits = 0, misses = 0, loads = 0, evictions = 0, bytes = 0;  // bytes: resident now
  };
  std::vector<Level> levels;
};

// "node 0/3: hits 123, misses 45, … " on one line.
std::string formatStats(const DataServerStats& s);

}  // namespace brickray::dataserver

// A worker process's link to the master (proto/master.proto, service Tiles): pulls tiles,
// renders them on its threads through the render core and the node's BrickSource, and
// returns their pixels. The worker side's one place that converts the Tiles messages; no
// gRPC types in this header.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "worker/render/brick_source.h"

namespace brickray::worker {

struct TileWorkerOptions {
  std::string master;   // host:port
  std::string name;
  int node = 0;
  int threads = 1;
  int capacity = 2;     // tiles in flight
  int tileZstdLevel = 1;  // tile pixels' zstd level (negative: faster, larger)
  // After each tile of time step t, load ahead step t + 1's bricks at the places and levels
  // the tile read first in its frame (BrickSource::prefetchStep).
  bool prefetch = true;
  std::chrono::milliseconds minBackoff{100}, maxBackoff{5000};
  std::string secret;  // the cluster secret the master requires (empty: none)
  // Asked when a tile fails: whether the brick source's DataServer is still there. When it is
  // not, the tile's error is not reported (it says nothing of the tile) and the worker leaves
  // (leave()): the master re-issues its tiles to other workers. Empty: always there.
  std::function<bool()> sourceAlive;
};

class TileWorker {
 public:
  TileWorker(TileWorkerOptions options, render::BrickSource& source);
  ~TileWorker();
  // Serves the master until stop() or leave(): connects, renders tiles, and reconnects with
  // exponential back-off whenever the master goes away. `onConnected` is told each time a
  // stream is up.
  void run(const std::function<void(const std::string&)>& onConnected);
  // Thread-safe; run() returns soon after.
  void stop();
  // Thread-safe: ends the stream with the master (which re-issues this worker's tiles
  // elsewhere) and returns from run(), after the tiles in flight, without reporting them: the
  // brick source is gone.
  void leave();
  bool left() const;
  uint64_t tilesRendered() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace brickray::worker

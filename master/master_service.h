// brickray-master's gRPC layer (proto/master.proto): the one place that converts the
// master's messages. Serves Master (client sessions, one-shot frames, datasets, status) and
// Tiles (workers) on one port, plus the standard health service and server reflection. The
// header has no gRPC types.
#pragma once

#include <chrono>
#include <memory>
#include <string>
#include <vector>

#include "common/error.h"
#include "master/master_core.h"
#include "master/session.h"

namespace brickray::master {

struct MasterServeOptions {
  std::string listen = "127.0.0.1:0";    // clients' host:port (port 0: ephemeral)
  // Workers' host:port (Tiles). Empty: the client host, an ephemeral port.
  std::string workerListen;
  std::vector<DatasetDesc> datasets;     // at least one
  SessionLimits limits;
  CoreOptions core;
  std::vector<std::string> dataservers;  // host:port of each node's DataServer, for brick traffic stats
  int frameZstdLevel = 1;                // RAW_ZSTD frames' zstd level
  int maxSessions = 32;                  // open Connect streams; more are RESOURCE_EXHAUSTED
  int maxSessionsPerClient = 8;          // open Connect streams from one client host
  int framesInFlight = 2;                // a session's frames in the core at once (1 … 8)
  uint64_t maxPixelsPerSecond = 0;       // a session's frame pixels per second; 0: unlimited
  uint64_t sessionMemory = 0;            // a session's frame memory in bytes; 0: the master's
  // Bytes frames may hold while in the core or waiting to be written (their float planes;
  // twice for progressive frames); a frame that would exceed it is RESOURCE_EXHAUSTED.
  // 0: 4 GB or half of what the process can allocate, whichever is less.
  uint64_t frameMemory = 0;
  // Credentials (proto/grpc_util.h): clients must send clientToken on the Master service,
  // workers workerSecret on Tiles; empty: not required (a master on loopback for tests).
  std::string clientToken, workerSecret;
  // host:port of the browser viewer and /metrics (master/web_gateway.h); empty: none.
  std::string httpListen;
};

class MasterServer {
 public:
  virtual ~MasterServer() = default;
  virtual int port() const = 0;        // clients' port (Master)
  virtual int workerPort() const = 0;  // workers' port (Tiles)
  virtual int httpPort() const = 0;    // the viewer's port (0: none)
  virtual MasterCore& core() = 0;
  // Ends sessions and worker streams and returns when every handler is done.
  virtual void shutdown() = 0;
};

Result<std::unique_ptr<MasterServer>> startMaster(const MasterServeOptions& options);

// The dataset of a store (its name, dimensions, time steps, type), read from its zarr.json.
Result<DatasetDesc> describeDataset(const std::string& storePath);

}  // namespace brickray::master

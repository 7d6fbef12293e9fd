// The DataServer's gRPC layer (proto/dataserver.proto): the one place that converts its
// messages. Serves the node's worker processes on a Unix-domain socket and the other nodes on
// TCP, fetches chunks from peers, and adds the standard health service and server reflection.
// The header has no gRPC types.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "common/error.h"
#include "dataserver/data_server.h"

namespace brickray::dataserver {

struct ServeOptions {
  std::string socket;               // Unix-domain socket path for the node's workers (required)
  std::string listen;               // host:port for peers ("127.0.0.1:0": an ephemeral port); may be empty
  std::vector<std::string> peers;   // host:port of every node's DataServer, by node index (nodes > 1)
  // The cluster secret (proto/grpc_util.h): required on every TCP call (FetchChunks, GetStats)
  // and sent to peers. Empty: TCP calls are not authenticated, which is refused unless --listen
  // is a loopback address. Node-local calls (Attach, Acquire, GetGrid, Prefetch) are served only
  // on the Unix socket, which only this server's user may open (mode 0600).
  std::string secret;
};

class RpcServer {
 public:
  virtual ~RpcServer() = default;
  virtual int tcpPort() const = 0;  // 0 without --listen
  virtual DataServerCore& core() = 0;
  // Stops accepting calls, ends attached clients' streams within a second, and returns when
  // every handler is done.
  virtual void shutdown() = 0;
};

Result<std::unique_ptr<RpcServer>> startDataServer(const DataServerOptions& options, const ServeOptions& serve);

// GetStats of any DataServer ("unix:/path" or "host:port", presenting the cluster secret).
Result<DataServerStats> fetchStats(const std::string& address, const std::string& secret = {});

}  // namespace brickray::dataserver

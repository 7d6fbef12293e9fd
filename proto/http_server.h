// A small HTTP/1.1 + WebSocket server (Boost.Beast, from Debian's Boost: header-only, already a
// dependency through Boost.Iostreams, and it speaks both protocols) for what is not gRPC: the
// master's browser viewer and its sessions, and /metrics in Prometheus text format on the master
// and the DataServers. One thread per connection, at most kMaxConnections at once (more are
// answered 503); requests carry no body and at most 8 KiB of headers. No Beast types here.
#pragma once

#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "common/error.h"

namespace brickray {

struct HttpRequest {
  std::string method, target;                  // "GET", "/metrics?x"
  std::string path, query;                     // "/metrics", "x"
  std::map<std::string, std::string> headers;  // lower-case names
  std::string peer;                            // the client's address, "ipv4:1.2.3.4"
  // The value of query parameter `name` ("" when absent), %-decoded.
  std::string queryParam(const std::string& name) const;
};

struct HttpResponse {
  int status = 200;
  std::string contentType = "text/plain; charset=utf-8";
  std::string body;
  std::map<std::string, std::string> headers;  // extra headers
};
HttpResponse textResponse(int status, std::string body);

// One accepted WebSocket. send() blocks until the message is written (so a slow browser slows
// its sender, not the server's memory) and returns false once the socket is closed.
class WebSocketConnection {
 public:
  virtual ~WebSocketConnection() = default;
  virtual bool send(std::string bytes, bool binary) = 0;
  virtual void close() = 0;
};

// What to do with a WebSocket's messages: onMessage on the connection's thread, for each
// message received; onClose once, after the socket has closed (it may block, e.g. to join a
// thread that sends).
struct WebSocketHandlers {
  std::function<void(const std::string& message, bool binary)> onMessage;
  std::function<void()> onClose;
};

class HttpServer {
 public:
  static constexpr int kMaxConnections = 64;
  using Handler = std::function<HttpResponse(const HttpRequest&)>;
  // An upgrade request: handlers for the socket, or an error (UNAUTHENTICATED: 401, NOT_FOUND:
  // 404, RESOURCE_EXHAUSTED: 503, others 400) answered instead.
  using WebSocketAccept =
      std::function<Result<WebSocketHandlers>(const HttpRequest&, std::shared_ptr<WebSocketConnection>)>;

  // Listens on host:port (port 0: ephemeral); plain requests go to `handler`, WebSocket
  // upgrades to `accept` (none: 404).
  static Result<std::unique_ptr<HttpServer>> start(const std::string& listen, Handler handler,
                                                   WebSocketAccept accept = nullptr);
  virtual ~HttpServer() = default;
  virtual int port() const = 0;
  virtual void stop() = 0;  // closes every connection; returns when their threads have ended
};

// GET /metrics answering `metrics()` (text format 0.0.4); with a non-empty `bearer`, only to
// requests carrying "Authorization: Bearer <bearer>". nullopt for any other path.
std::optional<HttpResponse> metricsResponse(const HttpRequest& r, const std::function<std::string()>& metrics,
                                            const std::string& bearer);
// The metrics server of a service: metricsResponse, else 404.
HttpServer::Handler metricsHandler(std::function<std::string()> metrics, std::string bearer);
// Whether `given` equals `secret`, in time independent of where they differ.
bool sameSecret(const std::string& given, const std::string& secret);

// Prometheus text format: "# HELP", "# TYPE", then the samples.
std::string promMetric(const std::string& name, const std::string& type, const std::string& help,
                       const std::string& samples);
std::string promSample(const std::string& name, double value, const std::string& labels = "");
// A histogram's _bucket (cumulative, le="+Inf" last), _sum and _count samples. `bounds` are
// the upper bounds, `counts` one per bound plus one for +Inf (not cumulative).
std::string promHistogram(const std::string& name, const std::vector<double>& bounds,
                          const std::vector<uint64_t>& counts, double sum, const std::string& labels = "");

}  // namespace brickray

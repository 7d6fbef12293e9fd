#include "proto/http_server.h"

#include <sys/socket.h>
#include <sys/time.h>

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>

#include <algorithm>
#include <atomic>
#include <cctype>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <deque>
#include <future>
#include <mutex>
#include <set>
#include <thread>

namespace brickray {

namespace {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;

std::string percentDecode(const std::string& s) {
  std::string out;
  for (size_t i = 0; i < s.size(); ++i) {
    if (s[i] == '+') {
      out += ' ';
    } else if (s[i] == '%' && i + 2 < s.size() && std::isxdigit(uint8_t(s[i + 1])) && std::isxdigit(uint8_t(s[i + 2]))) {
      out += char(std::stoi(s.substr(i + 1, 2), nullptr, 16));
      i += 2;
    } else {
      out += s[i];
    }
  }
  return out;
}

int statusOf(const Error& e) {
  switch (e.code) {
    case ErrorCode::kUnauthenticated: return 401;
    case ErrorCode::kNotFound: return 404;
    case ErrorCode::kResourceExhausted: return 503;
    default: return 400;
  }
}

// A WebSocket on its connection's own io_context: reads run asynchronously on the connection
// thread; send() from any thread posts the write there and waits for it.
class Socket final : public WebSocketConnection, public std::enable_shared_from_this<Socket> {
 public:
  Socket(asio::io_context& io, tcp::socket s)
      : io_(io), ws_(std::move(s)), guard_(asio::make_work_guard(io)), closeTimer_(io) {}

  websocket::stream<beast::tcp_stream>& ws() { return ws_; }

  bool send(std::string bytes, bool binary) override {
    auto done = std::make_shared<std::promise<bool>>();
    auto result = done->get_future();
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (closed_) return false;
      asio::post(io_, [self = shared_from_this(), bytes = std::move(bytes), binary, done]() mutable {
        self->queue_.push_back(Out{std::move(bytes), binary, done});
        self->pump();
      });
    }
    return result.get();
  }

  void close() override {
    std::lock_guard<std::mutex> lock(mutex_);
    if (closed_) return;
    asio::post(io_, [self = shared_from_this()] {
      if (self->closing_) return;
      self->closing_ = true;
      self->ws_.async_close(websocket::close_code::normal, [self](beast::error_code) { self->finish(); });
      // A peer that does not answer the close frame (a frozen page) is cut off after a second.
      self->closeTimer_.expires_after(std::chrono::seconds(1));
      self->closeTimer_.async_wait([self](beast::error_code ec) {
        if (!ec) self->finish();
      });
    });
  }

  void startReading(std::function<void(const std::string&, bool)> onMessage) {
    onMessage_ = std::move(onMessage);
    read();
  }

  // Marks the socket closed: later sends fail at once, queued ones now; io.run() may return.
  void finish() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (closed_) return;
      closed_ = true;
    }
    for (Out& o : queue_) o.done->set_value(false);
    queue_.clear();
    closeTimer_.cancel();
    beast::error_code ec;
    beast::get_lowest_layer(ws_).socket().shutdown(tcp::socket::shutdown_both, ec);
    beast::get_lowest_layer(ws_).socket().close(ec);
    guard_.reset();
    // The stream's own timers (the timeout option's idle and close timers) would keep run()
    // going for up to 30 s: the socket is closed, so the connection thread goes now.
    io_.stop();
  }

 private:
  struct Out {
    std::string bytes;
    bool binary;
    std::shared_ptr<std::promise<bool>> done;
  };

  void read() {
    ws_.async_read(buffer_, [self = shared_from_this()](beast::error_code ec, size_t) {
      if (ec) {
        self->finish();
        return;
      }
      const std::string text = beast::buffers_to_string(self->buffer_.data());
      self->buffer_.consume(self->buffer_.size());
      if (self->onMessage_) self->onMessage_(text, !self->ws_.got_text());
      self->read();
    });
  }

  void pump() {
    if (writing_ || queue_.empty()) return;
    if (closed_) {
      for (Out& o : queue_) o.done->set_value(false);
      queue_.clear();
      return;
    }
    writing_ = true;
    ws_.binary(queue_.front().binary);
    ws_.async_write(asio::buffer(queue_.front().bytes), [self = shared_from_this()](beast::error_code ec, size_t) {
      self->writing_ = false;
      if (self->queue_.empty()) return;  // finish() failed them already
      Out o = std::move(self->queue_.front());
      self->queue_.pop_front();
      o.done->set_value(!ec);
      if (ec) {
        self->finish();
        return;
      }
      self->pump();
    });
  }

  asio::io_context& io_;
  websocket::stream<beast::tcp_stream> ws_;
  asio::executor_work_guard<asio::io_context::executor_type> guard_;
  asio::steady_timer closeTimer_;
  std::mutex mutex_;
  bool closed_ = false;   // mutex_
  bool closing_ = false;  // io thread
  bool writing_ = false;  // io thread
  std::deque<Out> queue_;  // io thread
  beast::flat_buffer buffer_;
  std::function<void(const std::string&, bool)> onMessage_;
};

class Server final : public HttpServer {
 public:
  Server(Handler h, WebSocketAccept a) : handler_(std::move(h)), accept_(std::move(a)), acceptor_(io_) {}
  ~Server() override { stop(); }
  int port() const override { return port_; }

  Status listen(const std::string& address) {
    const size_t colon = address.rfind(':');
    if (colon == std::string::npos) return invalidArgument("'" + address + "' is not host:port");
    std::string host = address.substr(0, colon);
    if (host == "localhost") host = "127.0.0.1";
    if (host.size() > 2 && host.front() == '[' && host.back() == ']') host = host.substr(1, host.size() - 2);
    boost::system::error_code ec;
    const auto ip = asio::ip::make_address(host, ec);
    if (ec) return invalidArgument("'" + address + "': '" + host + "' is not an IP address");
    const std::string portText = address.substr(colon + 1);
    if (portText.empty() || portText.find_first_not_of("0123456789") != std::string::npos || portText.size() > 5 ||
        std::stoi(portText) > 65535)
      return invalidArgument("'" + address + "': '" + portText + "' is not a port");
    const tcp::endpoint ep(ip, uint16_t(std::stoi(portText)));
    acceptor_.open(ep.protocol(), ec);
    if (!ec) acceptor_.bind(ep, ec);  // no SO_REUSEADDR/PORT: a port in use is an error
    if (!ec) acceptor_.listen(64, ec);
    if (ec) return unavailable("cannot listen on " + address + ": " + ec.message());
    port_ = acceptor_.local_endpoint().port();
    thread_ = std::thread([this] { loop(); });
    return okStatus();
  }

  void stop() override {
    if (!thread_.joinable()) return;
    stopping_ = true;
    boost::system::error_code ec;
    // Wake the blocking accept with a connection of our own.
    {
      tcp::socket s(io_);
      s.connect(acceptor_.local_endpoint(), ec);
      thread_.join();
    }
    acceptor_.close(ec);
    std::unique_lock<std::mutex> lock(mutex_);
    for (const auto& s : sockets_) s->close();
    for (int* fd : rawSockets_) ::shutdown(*fd, SHUT_RDWR);
    connectionsDone_.wait(lock, [&] { return connections_ == 0; });
  }

 private:
  void loop() {
    while (!stopping_) {
      auto io = std::make_shared<asio::io_context>();
      tcp::socket socket(*io);
      boost::system::error_code ec;
      acceptor_.accept(socket, ec);
      if (ec || stopping_) continue;
      {
        std::lock_guard<std::mutex> lock(mutex_);
        if (connections_ >= kMaxConnections) {
          const std::string busy =
              "HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain\r\nConnection: close\r\nContent-Length: 42\r\n"
              "\r\nthis server has too many connections open\n";
          asio::write(socket, asio::buffer(busy), ec);
          continue;
        }
        ++connections_;
      }
      std::thread([this, io, s = std::move(socket)]() mutable {
        serve(*io, std::move(s));
        std::lock_guard<std::mutex> lock(mutex_);
        --connections_;
        connectionsDone_.notify_all();
      }).detach();
    }
  }

  void serve(asio::io_context& io, tcp::socket socket) {
    int fd = socket.native_handle();
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (stopping_) return;
      rawSockets_.insert(&fd);
    }
    struct Forget {
      Server& s;
      int* fd;
      ~Forget() {
        std::lock_guard<std::mutex> lock(s.mutex_);
        s.rawSockets_.erase(fd);
      }
    } forget{*this, &fd};
    // A request must not hold its thread: at most 10 s to send it.
    struct timeval tv{10, 0};
    setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    beast::flat_buffer buffer(8192);
    http::request_parser<http::empty_body> parser;
    parser.header_limit(8192);
    parser.body_limit(0);
    boost::system::error_code ec;
    http::read(socket, buffer, parser, ec);
    if (ec) {
      write(socket, textResponse(400, "bad request: " + ec.message() + "\n"));
      return;
    }
    const auto& req = parser.get();
    HttpRequest r;
    r.method = std::string(req.method_string());
    r.target = std::string(req.target());
    const size_t q = r.target.find('?');
    r.path = r.target.substr(0, q);
    if (q != std::string::npos) r.query = r.target.substr(q + 1);
    for (const auto& f : req) {
      std::string name(f.name_string());
      std::transform(name.begin(), name.end(), name.begin(), [](unsigned char c) { return char(std::tolower(c)); });
      r.headers[name] = std::string(f.value());
    }
    {
      boost::system::error_code e2;
      const auto remote = socket.remote_endpoint(e2);
      r.peer = e2 ? "unknown" : (remote.address().is_v4() ? "ipv4:" : "ipv6:") + remote.address().to_string();
    }
    if (websocket::is_upgrade(req)) {
      upgrade(io, std::move(socket), r, req, fd);
      return;
    }
    HttpResponse out;
    try {
      out = handler_(r);
    } catch (const std::exception& e) {
      out = textResponse(500, std::string("internal error: ") + e.what() + "\n");
    }
    write(socket, out, r.method == "HEAD");
  }

  void upgrade(asio::io_context& io, tcp::socket socket, const HttpRequest& r,
               const http::request<http::empty_body>& req, int& fd) {
    if (!accept_) {
      write(socket, textResponse(404, "no WebSocket here\n"));
      return;
    }
    auto sock = std::make_shared<Socket>(io, std::move(socket));
    Result<WebSocketHandlers> handlers = Error{};
    try {
      handlers = accept_(r, sock);
    } catch (const std::exception& e) {
      handlers = internalError(e.what());
    }
    if (!handlers) {
      write(beast::get_lowest_layer(sock->ws()).socket(),
            textResponse(statusOf(handlers.error()), handlers.error().message + "\n"));
      return;
    }
    boost::system::error_code ec;
    sock->ws().set_option(websocket::stream_base::timeout::suggested(beast::role_type::server));
    sock->ws().read_message_max(1 << 20);  // a browser's messages are small JSON
    sock->ws().accept(req, ec);
    if (!ec) {
      struct timeval none{0, 0};
      setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &none, sizeof none);
      {
        std::lock_guard<std::mutex> lock(mutex_);
        sockets_.insert(sock);
        if (stopping_) sock->close();
      }
      sock->startReading(handlers->onMessage);
      io.run();
      std::lock_guard<std::mutex> lock(mutex_);
      sockets_.erase(sock);
    }
    sock->finish();
    // Sends posted before the socket closed run now, and fail.
    io.restart();
    io.poll();
    if (handlers->onClose) handlers->onClose();
  }

  static void write(tcp::socket& socket, const HttpResponse& out, bool head = false) {
    http::response<http::string_body> res;
    res.result(http::status(out.status));
    res.set(http::field::content_type, out.contentType);
    res.set(http::field::server, "brickray");
    res.set("X-Content-Type-Options", "nosniff");
    for (const auto& [k, v] : out.headers) res.set(k, v);
    res.version(11);
    res.keep_alive(false);
    res.body() = out.body;
    res.prepare_payload();
    if (head) res.body().clear();
    boost::system::error_code ec;
    http::write(socket, res, ec);
    socket.shutdown(tcp::socket::shutdown_both, ec);
  }

  Handler handler_;
  WebSocketAccept accept_;
  asio::io_context io_;
  tcp::acceptor acceptor_;
  std::thread thread_;
  std::atomic<bool> stopping_{false};
  int port_ = 0;
  std::mutex mutex_;
  std::condition_variable connectionsDone_;
  int connections_ = 0;
  std::set<std::shared_ptr<Socket>> sockets_;
  std::set<int*> rawSockets_;
};

}  // namespace

std::string HttpRequest::queryParam(const std::string& name) const {
  size_t p = 0;
  while (p <= query.size()) {
    size_t amp = query.find('&', p);
    if (amp == std::string::npos) amp = query.size();
    const std::string kv = query.substr(p, amp - p);
    const size_t eq = kv.find('=');
    if (percentDecode(kv.substr(0, eq)) == name) return eq == std::string::npos ? "" : percentDecode(kv.substr(eq + 1));
    p = amp + 1;
  }
  return "";
}

HttpResponse textResponse(int status, std::string body) {
  return HttpResponse{status, "text/plain; charset=utf-8", std::move(body), {}};
}

Result<std::unique_ptr<HttpServer>> HttpServer::start(const std::string& listen, Handler handler,
                                                      WebSocketAccept accept) {
  auto s = std::make_unique<Server>(std::move(handler), std::move(accept));
  if (Status st = s->listen(listen); !st) return st.error();
  return std::unique_ptr<HttpServer>(std::move(s));
}

bool sameSecret(const std::string& given, const std::string& secret) {
  unsigned diff = given.size() != secret.size();
  for (size_t i = 0; i < secret.size(); ++i)
    diff |= unsigned(uint8_t(i < given.size() ? given[i] : 0) ^ uint8_t(secret[i]));
  return diff == 0;
}

std::optional<HttpResponse> metricsResponse(const HttpRequest& r, const std::function<std::string()>& metrics,
                                            const std::string& bearer) {
  if (r.path != "/metrics") return std::nullopt;
  if (r.method != "GET" && r.method != "HEAD") return textResponse(405, "/metrics answers GET only\n");
  if (!bearer.empty()) {
    auto it = r.headers.find("authorization");
    if (it == r.headers.end() || !sameSecret(it->second, "Bearer " + bearer)) {
      HttpResponse no = textResponse(401, "this /metrics needs the bearer token (Authorization: Bearer TOKEN)\n");
      no.headers["WWW-Authenticate"] = "Bearer";
      return no;
    }
  }
  return HttpResponse{200, "text/plain; version=0.0.4; charset=utf-8", metrics(), {}};
}

HttpServer::Handler metricsHandler(std::function<std::string()> metrics, std::string bearer) {
  return [metrics = std::move(metrics), bearer = std::move(bearer)](const HttpRequest& r) {
    if (auto m = metricsResponse(r, metrics, bearer)) return *m;
    return textResponse(404, "not found: this server has /metrics only\n");
  };
}

std::string promMetric(const std::string& name, const std::string& type, const std::string& help,
                       const std::string& samples) {
  return "# HELP " + name + " " + help + "\n# TYPE " + name + " " + type + "\n" + samples;
}

std::string promSample(const std::string& name, double value, const std::string& labels) {
  char buf[64];
  if (std::isinf(value))
    std::snprintf(buf, sizeof buf, "%s", value > 0 ? "+Inf" : "-Inf");
  else if (std::isnan(value))
    std::snprintf(buf, sizeof buf, "NaN");
  else
    std::snprintf(buf, sizeof buf, "%.17g", value);
  return name + (labels.empty() ? "" : "{" + labels + "}") + " " + buf + "\n";
}

std::string promHistogram(const std::string& name, const std::vector<double>& bounds,
                          const std::vector<uint64_t>& counts, double sum, const std::string& labels) {
  std::string out;
  uint64_t cumulative = 0;
  const std::string sep = labels.empty() ? "" : labels + ",";
  for (size_t i = 0; i <= bounds.size(); ++i) {
    cumulative += i < counts.size() ? counts[i] : 0;
    char le[64];
    if (i < bounds.size())
      std::snprintf(le, sizeof le, "%g", bounds[i]);
    else
      std::snprintf(le, sizeof le, "+Inf");
    out += promSample(name + "_bucket", double(cumulative), sep + "le=\"" + le + "\"");
  }
  out += promSample(name + "_sum", sum, labels);
  out += promSample(name + "_count", double(cumulative), labels);
  return out;
}

}  // namespace brickray

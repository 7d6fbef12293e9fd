// The HTTP/WebSocket server (proto/http_server.h) over real loopback sockets: plain requests,
// limits, the metrics handler's authentication, the Prometheus text helpers, and WebSockets
// (messages both ways, a refused upgrade, a prompt stop with a socket open).
#include "proto/http_server.h"

#include <gtest/gtest.h>

#include <boost/asio/connect.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>

#include <atomic>
#include <chrono>
#include <future>
#include <string>
#include <thread>

namespace brickray {
namespace {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;

struct Reply {
  int status = 0;
  std::string body, contentType, authenticate;
};

Reply get(int port, const std::string& target, const std::string& method = "GET",
          const std::string& authorization = "", size_t extraHeaderBytes = 0) {
  asio::io_context io;
  tcp::socket s(io);
  s.connect(tcp::endpoint(asio::ip::make_address("127.0.0.1"), uint16_t(port)));
  http::request<http::empty_body> req{http::string_to_verb(method), target, 11};
  req.set(http::field::host, "127.0.0.1");
  if (!authorization.empty()) req.set(http::field::authorization, authorization);
  if (extraHeaderBytes) req.set("X-Padding", std::string(extraHeaderBytes, 'x'));
  http::write(s, req);
  beast::flat_buffer buf;
  http::response_parser<http::string_body> parser;
  parser.skip(method == "HEAD");
  beast::error_code ec;
  http::read(s, buf, parser, ec);
  const auto& res = parser.get();
  return Reply{int(res.result_int()), res.body(), std::string(res[http::field::content_type]),
               std::string(res[http::field::www_authenticate])};
}

TEST(HttpServer, AnswersRequestsWithTheHandlersResponseAndParsesTheQuery) {
  auto server = HttpServer::start("127.0.0.1:0", [](const HttpRequest& r) {
    if (r.path != "/echo") return textResponse(404, "no\n");
    return HttpResponse{200, "application/json", "{\"q\":\"" + r.queryParam("q") + "\",\"none\":\"" +
                                                     r.queryParam("missing") + "\",\"peer\":\"" + r.peer + "\"}", {}};
  });
  ASSERT_TRUE(server.ok()) << server.error().toString();
  const int port = (*server)->port();
  ASSERT_GT(port, 0);
  const Reply r = get(port, "/echo?x=1&q=a%20b+c%2F");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.contentType, "application/json");
  EXPECT_EQ(r.body, "{\"q\":\"a b c/\",\"none\":\"\",\"peer\":\"ipv4:127.0.0.1\"}");
  EXPECT_EQ(get(port, "/other").status, 404);
  const Reply head = get(port, "/echo", "HEAD");
  EXPECT_EQ(head.status, 200);
  EXPECT_TRUE(head.body.empty());
  // Headers past 8 KiB are a bad request, and the server goes on serving.
  EXPECT_EQ(get(port, "/echo", "GET", "", 9000).status, 400);
  EXPECT_EQ(get(port, "/echo").status, 200);
  (*server)->stop();
}

TEST(HttpServer, BadOrTakenAddressesAreClearErrors) {
  auto bad = HttpServer::start("nohost:80", [](const HttpRequest&) { return textResponse(200, ""); });
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.error().code, ErrorCode::kInvalidArgument);
  EXPECT_NE(bad.error().message.find("not an IP address"), std::string::npos) << bad.error().message;
  auto noPort = HttpServer::start("127.0.0.1:http", [](const HttpRequest&) { return textResponse(200, ""); });
  ASSERT_FALSE(noPort.ok());
  EXPECT_NE(noPort.error().message.find("not a port"), std::string::npos) << noPort.error().message;
  auto first = HttpServer::start("127.0.0.1:0", [](const HttpRequest&) { return textResponse(200, ""); });
  ASSERT_TRUE(first.ok());
  auto second = HttpServer::start("127.0.0.1:" + std::to_string((*first)->port()),
                                  [](const HttpRequest&) { return textResponse(200, ""); });
  ASSERT_FALSE(second.ok());
  EXPECT_EQ(second.error().code, ErrorCode::kUnavailable);
  EXPECT_NE(second.error().message.find("cannot listen"), std::string::npos) << second.error().message;
}

TEST(HttpServer, MetricsNeedTheirBearerTokenAndAreTextFormat) {
  auto server = HttpServer::start("127.0.0.1:0", metricsHandler([] { return std::string("up 1\n"); }, "s3cret"));
  ASSERT_TRUE(server.ok());
  const int port = (*server)->port();
  const Reply none = get(port, "/metrics");
  EXPECT_EQ(none.status, 401);
  EXPECT_EQ(none.authenticate, "Bearer");
  EXPECT_EQ(get(port, "/metrics", "GET", "Bearer s3cre").status, 401);
  EXPECT_EQ(get(port, "/metrics", "GET", "Bearer s3cret!").status, 401);
  const Reply ok = get(port, "/metrics", "GET", "Bearer s3cret");
  EXPECT_EQ(ok.status, 200);
  EXPECT_EQ(ok.contentType, "text/plain; version=0.0.4; charset=utf-8");
  EXPECT_EQ(ok.body, "up 1\n");
  EXPECT_EQ(get(port, "/other", "GET", "Bearer s3cret").status, 404);
  EXPECT_EQ(get(port, "/metrics", "DELETE", "Bearer s3cret").status, 405);
}

TEST(PrometheusText, HistogramsAreCumulativeWithInfSumAndCount) {
  const std::string h = promHistogram("x_seconds", {0.1, 1}, {2, 3, 1}, 4.5, "node=\"0\"");
  EXPECT_EQ(h,
            "x_seconds_bucket{node=\"0\",le=\"0.1\"} 2\n"
            "x_seconds_bucket{node=\"0\",le=\"1\"} 5\n"
            "x_seconds_bucket{node=\"0\",le=\"+Inf\"} 6\n"
            "x_seconds_sum{node=\"0\"} 4.5\n"
            "x_seconds_count{node=\"0\"} 6\n");
  EXPECT_EQ(promSample("a_total", 3), "a_total 3\n");
  EXPECT_EQ(promMetric("a_total", "counter", "Things.", "a_total 3\n"),
            "# HELP a_total Things.\n# TYPE a_total counter\na_total 3\n");
  EXPECT_TRUE(sameSecret("abc", "abc"));
  EXPECT_FALSE(sameSecret("abd", "abc"));
  EXPECT_FALSE(sameSecret("ab", "abc"));
  EXPECT_FALSE(sameSecret("abcd", "abc"));
}

// A WebSocket server that answers each text message with "echo: " + message from a thread of
// its own (as the viewer's session writer does), and counts closes.
struct EchoServer {
  std::atomic<int> closed{0};
  std::unique_ptr<HttpServer> server;
  EchoServer() {
    auto s = HttpServer::start(
        "127.0.0.1:0", [](const HttpRequest&) { return textResponse(404, ""); },
        [this](const HttpRequest& r, std::shared_ptr<WebSocketConnection> c) -> Result<WebSocketHandlers> {
          if (r.queryParam("token") != "t") return Error{ErrorCode::kUnauthenticated, "no token"};
          WebSocketHandlers h;
          h.onMessage = [c](const std::string& m, bool binary) {
            std::thread([c, m, binary] { c->send("echo: " + m, binary); }).detach();
          };
          h.onClose = [this] { ++closed; };
          return h;
        });
    EXPECT_TRUE(s.ok());
    server = std::move(*s);
  }
};

TEST(HttpServer, WebSocketsCarryMessagesBothWaysAndCloseCleanly) {
  EchoServer echo;
  asio::io_context io;
  websocket::stream<tcp::socket> ws(io);
  ws.next_layer().connect(tcp::endpoint(asio::ip::make_address("127.0.0.1"), uint16_t(echo.server->port())));
  ws.handshake("127.0.0.1", "/session?token=t");
  for (const std::string m : {"one", "two"}) {
    ws.text(true);
    ws.write(asio::buffer(m));
    beast::flat_buffer buf;
    ws.read(buf);
    EXPECT_TRUE(ws.got_text());
    EXPECT_EQ(beast::buffers_to_string(buf.data()), "echo: " + m);
  }
  ws.binary(true);
  ws.write(asio::buffer(std::string("\x01\x02", 2)));
  beast::flat_buffer buf;
  ws.read(buf);
  EXPECT_TRUE(ws.got_binary());
  EXPECT_EQ(beast::buffers_to_string(buf.data()), std::string("echo: \x01\x02", 8));
  ws.close(websocket::close_code::normal);
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (echo.closed.load() == 0 && std::chrono::steady_clock::now() < end)
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  EXPECT_EQ(echo.closed.load(), 1);
}

TEST(HttpServer, ARefusedUpgradeIsAnHttpErrorAndStopClosesOpenSockets) {
  EchoServer echo;
  {
    // Raw, as a browser sends it: Beast's client does not keep a declined handshake's response.
    asio::io_context io;
    tcp::socket s(io);
    s.connect(tcp::endpoint(asio::ip::make_address("127.0.0.1"), uint16_t(echo.server->port())));
    http::request<http::empty_body> req{http::verb::get, "/session?token=wrong", 11};
    req.set(http::field::host, "127.0.0.1");
    req.set(http::field::connection, "Upgrade");
    req.set(http::field::upgrade, "websocket");
    req.set(http::field::sec_websocket_version, "13");
    req.set(http::field::sec_websocket_key, "dGhlIHNhbXBsZSBub25jZQ==");
    http::write(s, req);
    beast::flat_buffer buf;
    http::response<http::string_body> res;
    http::read(s, buf, res);
    EXPECT_EQ(res.result_int(), 401u);
    EXPECT_EQ(res.body(), "no token\n");
  }
  // An idle socket stays open until the server stops; stop() closes it and returns promptly.
  asio::io_context io;
  websocket::stream<tcp::socket> ws(io);
  ws.next_layer().connect(tcp::endpoint(asio::ip::make_address("127.0.0.1"), uint16_t(echo.server->port())));
  ws.handshake("127.0.0.1", "/session?token=t");
  auto reader = std::async(std::launch::async, [&] {
    beast::flat_buffer buf;
    beast::error_code ec;
    ws.read(buf, ec);
    return ec;
  });
  const auto t0 = std::chrono::steady_clock::now();
  echo.server->stop();
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(5));
  ASSERT_EQ(reader.wait_for(std::chrono::seconds(10)), std::future_status::ready);
  EXPECT_TRUE(reader.get()) << "the client sees its socket closed";
  EXPECT_EQ(echo.closed.load(), 1);
}

}  // namespace
}  // namespace brickray

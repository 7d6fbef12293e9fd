#include "master/web_gateway.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <limits>
#include <map>
#include <mutex>
#include <set>
#include <thread>

#include "common/json_depth.h"
#include "common/multiscale.h"
#include "common/volume.h"
#include "common/zarr_store.h"
#include "proto/http_server.h"

namespace brickray::master {
namespace {

using json = nlohmann::json;

const char* codeName(ErrorCode c) {
  switch (c) {
    case ErrorCode::kInvalidArgument: return "INVALID_ARGUMENT";
    case ErrorCode::kNotFound: return "NOT_FOUND";
    case ErrorCode::kResourceExhausted: return "RESOURCE_EXHAUSTED";
    case ErrorCode::kUnauthenticated: return "UNAUTHENTICATED";
    case ErrorCode::kUnavailable: return "UNAVAILABLE";
    case ErrorCode::kDataLoss: return "DATA_LOSS";
    case ErrorCode::kDeadlineExceeded: return "DEADLINE_EXCEEDED";
    default: return "ERROR";
  }
}

HttpResponse jsonResponse(const json& j, int status = 200) {
  return HttpResponse{status, "application/json", j.dump(), {{"Cache-Control", "no-store"}}};
}

HttpResponse errorResponse(const Error& e) {
  const int status = e.code == ErrorCode::kUnauthenticated  ? 401
                     : e.code == ErrorCode::kNotFound        ? 404
                     : e.code == ErrorCode::kResourceExhausted ? 503
                     : e.code == ErrorCode::kInvalidArgument ? 400
                                                             : 500;
  return jsonResponse(json{{"error", e.message}, {"code", codeName(e.code)}}, status);
}

std::optional<Vec3d> vec3(const json& j, const std::string& field) {
  if (!j.contains(field)) return std::nullopt;
  const json& v = j[field];
  if (!v.is_array() || v.size() != 3 || !v[0].is_number() || !v[1].is_number() || !v[2].is_number())
    throw std::invalid_argument("view." + field + ": must be [x, y, z]");
  return Vec3d{v[0].get<double>(), v[1].get<double>(), v[2].get<double>()};
}

// A dataset's value histogram (256 bins over its value range) at time step t, from the
// coarsest level that still has at least 2^18 voxels (the finest when none has): what the
// transfer-function editor draws under its points.
Result<json> computeHistogram(const DatasetDesc& d, int64_t t) {
  auto ms = zarr::openMultiscale(d.store);
  if (!ms) return ms.error();
  size_t pick = 0;
  for (size_t l = 0; l < ms->levels.size(); ++l) {
    auto lay = zarr::volumeLayout(ms->levels[l].meta, ms->levels[l].path);
    if (lay && lay->dims.x * lay->dims.y * lay->dims.z >= (int64_t(1) << 18)) pick = l;
  }
  auto reader = zarr::ArrayReader::open(ms->levels[pick].path);
  if (!reader) return reader.error();
  auto layout = zarr::volumeLayout(reader->meta(), reader->path());
  if (!layout) return layout.error();
  if (t < 0 || t >= layout->timesteps)
    return invalidArgument("timestep: " + std::to_string(t) + " is outside [0, " + std::to_string(layout->timesteps - 1) + "]");
  const Vec3l n = layout->dims;
  const size_t count = size_t(n.x * n.y * n.z);
  if (count > (size_t(1) << 28)) return resourceExhausted("the dataset's coarsest level is too large for a histogram");
  const VoxelType type = reader->meta().dataType;
  std::vector<uint8_t> voxels(count * voxelTypeSize(type));
  if (Status st = zarr::readSlices(*reader, t, 0, n.z, voxels.data()); !st) return st.error();
  std::vector<double> values(count);
  dispatchVoxelType(type, [&](auto zero) {
    using T = decltype(zero);
    const T* p = reinterpret_cast<const T*>(voxels.data());
    for (size_t i = 0; i < count; ++i) values[i] = double(p[i]);
  });
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  for (double v : values)
    if (std::isfinite(v)) lo = std::min(lo, v), hi = std::max(hi, v);
  if (!(lo <= hi)) lo = 0, hi = 1;
  // 256 bins over [binLo, binHi); integer values get bins of a whole number of values each (no
  // empty bins between the values a uint8 volume takes).
  double binLo = lo, binHi = hi > lo ? hi : lo + 1;
  const bool integral = type != VoxelType::kFloat32 && type != VoxelType::kFloat64;
  if (integral) binHi = lo + 256.0 * std::ceil((hi - lo + 1) / 256.0);
  std::vector<uint64_t> bins(256, 0);
  for (double v : values)
    if (std::isfinite(v)) bins[std::min<size_t>(255, size_t((v - binLo) / (binHi - binLo) * 256.0))]++;
  return json{{"dataset", d.name}, {"timestep", t}, {"level", pick}, {"range", {lo, hi}}, {"binRange", {binLo, binHi}}, {"counts", bins}};
}

class Gateway final : public WebGateway {
 public:
  Gateway(const WebGatewayOptions& o, MasterCore& core, FrameBudget& budget, const SessionOptions& so,
          SessionRegistry& registry)
      : options_(o), core_(core), budget_(budget), sessionOptions_(so), registry_(registry) {}
  ~Gateway() override { stop(); }

  Status start() {
    auto server = HttpServer::start(
        options_.listen, [this](const HttpRequest& r) { return handle(r); },
        [this](const HttpRequest& r, std::shared_ptr<WebSocketConnection> c) { return acceptSession(r, std::move(c)); });
    if (!server) return server.error();
    server_ = std::move(*server);
    return okStatus();
  }
  int port() const override { return server_ ? server_->port() : 0; }
  void stop() override {
    if (server_) server_->stop();
    server_.reset();
  }

 private:
  bool authorized(const HttpRequest& r) const {
    if (options_.token.empty()) return true;
    auto it = r.headers.find("authorization");
    if (it != r.headers.end() && sameSecret(it->second, "Bearer " + options_.token)) return true;
    return sameSecret(r.queryParam("token"), options_.token);
  }
  static Error refused() {
    return Error{ErrorCode::kUnauthenticated,
                 "this master needs its client token: open the viewer URL that brickray cluster up printed (it "
                 "carries ?token=…), or add ?token=TOKEN"};
  }

  HttpResponse handle(const HttpRequest& r) {
    if (r.path == "/metrics") {
      if (!options_.metrics) return textResponse(404, "this master has no metrics\n");
      return *metricsResponse(r, options_.metrics, options_.token);
    }
    if (r.method != "GET" && r.method != "HEAD") return textResponse(405, "this server answers GET only\n");
    if (r.path == "/api/datasets") {
      if (!authorized(r)) return errorResponse(refused());
      json list = json::array();
      for (const DatasetDesc& d : sessionOptions_.datasets)
        list.push_back({{"name", d.name},
                        {"dims", {d.dims.x, d.dims.y, d.dims.z}},
                        {"timesteps", d.timesteps},
                        {"type", d.type},
                        {"bounds", {{d.worldLo.x, d.worldLo.y, d.worldLo.z}, {d.worldHi.x, d.worldHi.y, d.worldHi.z}}}});
      return jsonResponse(json{{"datasets", list}});
    }
    if (r.path == "/api/histogram") {
      if (!authorized(r)) return errorResponse(refused());
      return histogram(r.queryParam("dataset"), r.queryParam("timestep"));
    }
    if (r.path == "/api/status") {
      if (!authorized(r)) return errorResponse(refused());
      return jsonResponse(json{{"workers", core_.workers().size()}, {"sessions", registry_.open()},
                               {"framesRendered", core_.framesRendered()}});
    }
    std::string path = r.path;
    if (path == "/" || path == "/viewer" || path == "/viewer/") path = "/index.html";
    if (path.rfind("/viewer/", 0) == 0) path = path.substr(7);
    if (const WebAsset* a = findWebAsset(path))
      return HttpResponse{200, a->contentType, std::string(reinterpret_cast<const char*>(a->data), a->size),
                          {{"Cache-Control", "no-cache"}, {"Content-Security-Policy",
                            "default-src 'self'; img-src 'self' blob: data:; media-src 'self' blob:; "
                            "connect-src 'self' ws: wss:"}}};
    return textResponse(404, "not found: " + r.path + "\n");
  }

  HttpResponse histogram(const std::string& name, const std::string& timestepText) {
    const DatasetDesc* d = nullptr;
    for (const DatasetDesc& x : sessionOptions_.datasets)
      if (x.name == name || (name.empty() && sessionOptions_.datasets.size() == 1)) d = &x;
    if (!d) return errorResponse(notFound("dataset: '" + name + "' is not a dataset of this master"));
    int64_t t = 0;
    if (!timestepText.empty()) {
      char* end = nullptr;
      t = std::strtoll(timestepText.c_str(), &end, 10);
      if (*end != '\0') return errorResponse(invalidArgument("timestep: '" + timestepText + "' is not an integer"));
    }
    const std::string key = d->name + "@" + std::to_string(t);
    {
      std::lock_guard<std::mutex> lock(histMutex_);
      if (auto it = histograms_.find(key); it != histograms_.end()) return jsonResponse(it->second);
    }
    auto h = computeHistogram(*d, t);
    if (!h) return errorResponse(withoutPaths(h.error(), sessionOptions_.datasets, sessionOptions_.dataservers));
    std::lock_guard<std::mutex> lock(histMutex_);
    if (histograms_.size() > 256) histograms_.clear();
    histograms_[key] = *h;
    return jsonResponse(*h);
  }

  // One browser session: the socket's thread hands messages to the session; a writer thread
  // sends what the session hands out, one message at a time (send() waits for the socket, so a
  // slow browser gets the session's back-pressure, as a slow gRPC client does).
  struct Live {
    std::shared_ptr<SessionCore> session;
    std::shared_ptr<WebSocketConnection> socket;
    std::thread writer;
    std::string host;
  };

  Result<WebSocketHandlers> acceptSession(const HttpRequest& r, std::shared_ptr<WebSocketConnection> socket) {
    if (r.path != "/session") return notFound("no WebSocket at " + r.path + " (the viewer's is /session)");
    if (!authorized(r)) return refused();
    const std::string host = r.peer;
    if (Status st = registry_.admit(host); !st) {
      // Said on the socket (a browser cannot read a refused handshake's reason), then closed.
      auto say = std::make_shared<std::thread>();
      WebSocketHandlers h;
      *say = std::thread([socket, e = st.error()] {
        socket->send(json{{"error", e.message}, {"code", codeName(e.code)}, {"fatal", true}}.dump(), false);
        socket->close();
      });
      h.onClose = [say] {
        if (say->joinable()) say->join();
      };
      return h;
    }
    auto live = std::make_shared<Live>();
    live->host = host;
    live->socket = socket;
    live->session = SessionCore::create(core_, sessionOptions_, budget_, registry_.nextId());
    registry_.add(live->session);
    live->writer = std::thread([live] { writeLoop(*live); });
    WebSocketHandlers h;
    h.onMessage = [live](const std::string& text, bool binary) { onMessage(*live, text, binary); };
    h.onClose = [this, live] {
      live->session->end();
      if (live->writer.joinable()) live->writer.join();
      registry_.remove(live->session);
      registry_.leave(live->host);
    };
    return h;
  }

  static void onMessage(Live& l, const std::string& text, bool binary) {
    SessionCore& s = *l.session;
    if (binary) {
      s.reportError(invalidArgument("message: the viewer's messages are JSON text"));
      return;
    }
    bool tooDeep = false;
    const json m = parseJsonWithin(text, tooDeep);
    if (tooDeep) {
      s.reportError(invalidArgument("message: nested deeper than " + std::to_string(kMaxJsonDepth) + " levels"));
      return;
    }
    if (!m.is_object()) {
      s.reportError(invalidArgument("message: not a JSON object"));
      return;
    }
    try {
      if (m.contains("scene")) {
        if (!m["scene"].is_object()) throw std::invalid_argument("scene: must be a JSON object (a merge patch)");
        const std::string dataset = m.contains("dataset") && m["dataset"].is_string() ? m["dataset"].get<std::string>() : "";
        s.applyPatch(dataset, m["scene"].dump());
      } else if (m.contains("view")) {
        const json& v = m["view"];
        if (!v.is_object()) throw std::invalid_argument("view: must be a JSON object");
        ViewChange c;
        c.eye = vec3(v, "eye");
        c.lookAt = vec3(v, "lookAt");
        c.up = vec3(v, "up");
        auto number = [&](const char* k) -> std::optional<double> {
          if (!v.contains(k)) return std::nullopt;
          if (!v[k].is_number()) throw std::invalid_argument(std::string("view.") + k + ": must be a number");
          return v[k].get<double>();
        };
        c.fovy = number("fovy");
        c.height = number("height");
        if (auto t = number("timestep")) {
          if (*t != std::floor(*t) || std::abs(*t) > 1e15) throw std::invalid_argument("view.timestep: must be an integer");
          c.timestep = int64_t(*t);
        }
        s.applyView(c);
      } else if (m.contains("quality")) {
        const json& q = m["quality"];
        if (!q.is_object()) throw std::invalid_argument("quality: must be a JSON object");
        const std::string enc = q.value("encoding", "png");
        if (enc != "png" && enc != "jpeg")
          throw std::invalid_argument("quality.encoding: '" + enc + "' (the viewer takes png or jpeg)");
        int jq = 0;
        if (q.contains("jpegQuality")) {
          if (!q["jpegQuality"].is_number_integer()) throw std::invalid_argument("quality.jpegQuality: must be an integer");
          jq = q["jpegQuality"].get<int>();
        }
        auto fq = checkQuality(enc == "png" ? 0 : 1, jq);
        if (!fq) throw std::invalid_argument(fq.error().message);
        s.setQuality(*fq);
      } else if (m.contains("frame")) {
        if (!m["frame"].is_number_unsigned()) throw std::invalid_argument("frame: must be a request id (an integer ≥ 0)");
        s.request(m["frame"].get<uint64_t>());
      } else {
        throw std::invalid_argument("message: give one of scene, view, quality and frame");
      }
    } catch (const std::exception& e) {
      s.reportError(invalidArgument(e.what()));
    }
  }

  static json statsJson(const FrameOutput& out, double encodeMs, const std::string& quality) {
    const FrameRunStats& st = out.stats;
    return json{{"renderMs", st.renderMs},       {"encodeMs", encodeMs},
                {"workerMs", st.workerMs},       {"tiles", st.tiles},
                {"tilesReissued", st.tilesReissued}, {"workers", st.workers},
                {"rays", st.rays},               {"samples", st.samples},
                {"levelBricks", st.levels.bricks}, {"levelSamples", st.levels.samples},
                {"completeness", st.completeness}, {"slowestTileMs", st.slowestTileMs},
                {"quality", quality}};
  }

  static void writeLoop(Live& l) {
    while (std::optional<SessionEvent> e = l.session->next()) {
      bool ok = true;
      switch (e->kind) {
        case SessionEvent::Kind::kAck:
          ok = l.socket->send(json{{"ack", e->sceneVersion}, {"dataset", e->dataset}}.dump(), false);
          break;
        case SessionEvent::Kind::kError: {
          json j{{"error", e->error.message}, {"code", codeName(e->error.code)}};
          if (e->frameRequest) j["request"] = *e->frameRequest;
          ok = l.socket->send(j.dump(), false);
          break;
        }
        case SessionEvent::Kind::kFrame: {
          json h{{"request", e->requestId}, {"version", e->requestVersion}, {"sequence", e->sequence},
                 {"refining", e->refining}, {"superseded", e->superseded}, {"dropped", e->droppedBefore}};
          std::vector<uint8_t> bytes;
          if (!e->superseded) {
            if (!e->output) {
              json j{{"error", e->output.error().message}, {"code", codeName(e->output.error().code)},
                     {"request", e->requestId}};
              ok = l.socket->send(j.dump(), false);
              break;
            }
            auto img = encodeImage(*e->output, e->quality, 1);
            if (!img) {
              ok = l.socket->send(json{{"error", img.error().message}, {"request", e->requestId}}.dump(), false);
              break;
            }
            bytes = std::move(img->bytes);
            h["encoding"] = e->quality.encoding == FrameEncoding::kJpeg ? "jpeg" : "png";
            h["width"] = e->output->image.width;
            h["height"] = e->output->image.height;
            h["stats"] = statsJson(*e->output, img->encodeMs, e->qualityChoice);
          }
          const std::string header = h.dump();
          std::string msg(4, '\0');
          const uint32_t n = uint32_t(header.size());
          for (int i = 0; i < 4; ++i) msg[size_t(i)] = char((n >> (8 * i)) & 0xff);
          msg += header;
          msg.append(reinterpret_cast<const char*>(bytes.data()), bytes.size());
          e->output = Error{};  // the float planes go before the send waits
          ok = l.socket->send(std::move(msg), true);
          l.session->written(ok);
          break;
        }
      }
      if (!ok) break;
    }
    l.socket->close();
  }

  WebGatewayOptions options_;
  MasterCore& core_;
  FrameBudget& budget_;
  const SessionOptions& sessionOptions_;
  SessionRegistry& registry_;
  std::unique_ptr<HttpServer> server_;
  std::mutex histMutex_;
  std::map<std::string, json> histograms_;
};

}  // namespace

Result<std::unique_ptr<WebGateway>> startWebGateway(const WebGatewayOptions& options, MasterCore& core,
                                                     FrameBudget& budget, const SessionOptions& sessionOptions,
                                                     SessionRegistry& registry) {
  auto g = std::make_unique<Gateway>(options, core, budget, sessionOptions, registry);
  if (Status st = g->start(); !st) return st.error();
  return std::unique_ptr<WebGateway>(std::move(g));
}

}  // namespace brickray::master

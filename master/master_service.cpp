#include "master/master_service.h"

// gRPC and protobuf before anything that may include OpenImageIO (TOOLCHAIN.md).
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>

#include "master.grpc.pb.h"

#include "common/memory.h"
#include "master/frame_budget.h"
#include "master/session_core.h"
#include "master/view_proto.h"
#include "master/web_gateway.h"
#include "proto/http_server.h"

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <deque>
#include <filesystem>
#include <future>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <thread>

#include "common/brick.h"
#include "common/image_io.h"
#include "common/multiscale.h"
#include "common/zarr_store.h"
#include "dataserver/rpc_service.h"
#include "proto/grpc_util.h"

namespace brickray::master {
namespace {

namespace pb = ::brickray::v1;
using Clock = std::chrono::steady_clock;

Result<FrameQuality> fromProto(const pb::Quality& q) { return checkQuality(int(q.encoding()), q.jpeg_quality()); }

// The frame's image in the client's encoding, and the per-frame stats.
Status encodeFrame(const FrameOutput& out, const FrameQuality& q, int zstdLevel, pb::Frame& frame) {
  auto image = encodeImage(out, q, zstdLevel);
  if (!image) return image.error();
  frame.set_width(out.image.width);
  frame.set_height(out.image.height);
  frame.set_encoding(pb::Encoding(int(q.encoding)));
  frame.set_has_value(image->hasValue);
  frame.set_image(image->bytes.data(), image->bytes.size());
  pb::FrameStats* s = frame.mutable_stats();
  s->set_render_ms(out.stats.renderMs);
  s->set_encode_ms(image->encodeMs);
  s->set_worker_ms(out.stats.workerMs);
  s->set_tiles(out.stats.tiles);
  s->set_tiles_reissued(out.stats.tilesReissued);
  s->set_workers(out.stats.workers);
  s->set_rays(out.stats.rays);
  s->set_samples(out.stats.samples);
  for (uint64_t v : out.stats.levels.samples) s->add_level_samples(v);
  for (uint64_t v : out.stats.levels.hits) s->add_level_hits(v);
  for (uint64_t v : out.stats.levels.bricks) s->add_level_bricks(v);
  s->set_completeness(out.stats.completeness);
  s->set_slowest_tile_ms(out.stats.slowestTileMs);
  s->set_slowest_tile(out.stats.slowestTile);
  s->set_slowest_tile_worker(out.stats.slowestTileWorker);
  return okStatus();
}

Error withoutPaths(Error e, const MasterServeOptions& o) { return master::withoutPaths(std::move(e), o.datasets, o.dataservers); }

// An error on the session stream; `frameRequest` when it answers a frame request.
void setError(pb::ServerMessage& m, const Error& e, std::optional<uint64_t> frameRequest) {
  pb::SessionError* err = m.mutable_error();
  err->set_code(int(e.code));
  err->set_message(e.message);
  err->set_frame(frameRequest.has_value());
  if (frameRequest) err->set_request_id(*frameRequest);
}

// Brick traffic of the cluster's DataServers, summed; deltas between two polls are the
// traffic of the frames in between.
struct Traffic {
  uint64_t hits = 0, misses = 0, peerBytes = 0, storeBytes = 0, prefetchLoads = 0, prefetchUsed = 0, peerWaitMicros = 0;
  bool ok = false;
};

Traffic pollTraffic(const std::vector<std::string>& dataservers, const std::string& secret) {
  Traffic t;
  if (dataservers.empty()) return t;
  t.ok = true;
  for (const std::string& a : dataservers) {
    auto s = dataserver::fetchStats(a, secret);
    if (!s) {
      t.ok = false;
      continue;
    }
    t.hits += s->hits;
    t.misses += s->misses;
    t.peerBytes += s->bytesIn;
    t.peerWaitMicros += s->peerWaitMicros;
    t.storeBytes += s->storeBytes;
    t.prefetchLoads += s->prefetchLoads;
    t.prefetchUsed += s->prefetchUsed;
  }
  return t;
}

void describeSession(const SessionCounters& c, pb::SessionInfo& out) {
  out.set_id(uint64_t(c.id));
  out.set_requests(c.requests);
  out.set_frames_rendered(c.framesRendered);
  out.set_frames_written(c.framesWritten);
  out.set_dropped(c.dropped);
  out.set_rendering(c.rendering);
  out.set_pending(c.pending);
  out.set_unwritten(c.unwritten);
}

class Service final : public pb::Master::Service, public pb::Tiles::Service {
 public:
  explicit Service(const MasterServeOptions& o)
      : options_(o),
        core_(o.core),
        budget_(o.frameMemory > 0 ? o.frameMemory : std::min<uint64_t>(4000000000ull, allocatableBytes() / 2)),
        sessionOptions_{o.datasets, o.dataservers, o.limits, o.framesInFlight, o.maxPixelsPerSecond, o.sessionMemory},
        registry_(o.maxSessions, o.maxSessionsPerClient) {
    // Frames do not wait for workers that are not there: see failFramesWithoutWorkers.
    watchdog_ = std::thread([this] {
      std::unique_lock<std::mutex> lock(watchdogMutex_);
      while (!watchdogCv_.wait_for(lock, std::chrono::milliseconds(250), [&] { return stopping_.load(); }))
        core_.failFramesWithoutWorkers(std::chrono::steady_clock::now());
    });
  }
  ~Service() override { stopWatchdog(); }
  MasterCore& core() { return core_; }
  FrameBudget& budget() { return budget_; }
  const SessionOptions& sessionOptions() const { return sessionOptions_; }
  SessionRegistry& registry() { return registry_; }

  // The master's /metrics (Prometheus text format).
  std::string metricsText() {
    const CoreMetrics m = core_.metrics();
    // One counter family labelled by outcome.
    auto byOutcome = [](const char* name, std::initializer_list<std::pair<const char*, uint64_t>> counts) {
      std::string samples;
      for (const auto& [o, v] : counts) samples += promSample(name, double(v), std::string("outcome=\"") + o + "\"");
      return samples;
    };
    std::vector<double> bounds(std::begin(LatencyHistogram::kBounds), std::end(LatencyHistogram::kBounds));
    auto histogram = [&](const char* name, const LatencyHistogram& h) {
      return promHistogram(name, bounds, std::vector<uint64_t>(std::begin(h.counts), std::end(h.counts)), h.sum);
    };
    std::string out;
    out += promMetric("brickray_master_frames_total", "counter",
                      "Frames the core finished, by outcome (rendered, failed: a tile failed too often, unavailable: "
                      "no worker, cancelled: dropped by back-pressure or a closed session)",
                      byOutcome("brickray_master_frames_total", {{"rendered", m.framesRendered},
                                                                 {"failed", m.framesFailed},
                                                                 {"unavailable", m.framesUnavailable},
                                                                 {"cancelled", m.framesCancelled}}));
    out += promMetric("brickray_master_progressive_frames_total", "counter",
                      "First-pass (progressive) frames shown before their exact frame",
                      promSample("brickray_master_progressive_frames_total", double(m.progressFrames)));
    out += promMetric("brickray_master_tiles_total", "counter",
                      "Tile results by outcome (done: placed in a frame, failed, duplicate: a late or second copy "
                      "dropped) and tiles reissued to another worker",
                      byOutcome("brickray_master_tiles_total", {{"done", m.tilesDone},
                                                                {"failed", m.tilesFailed},
                                                                {"duplicate", m.tilesDuplicate},
                                                                {"reissued", m.tilesReissued}}));
    out += promMetric("brickray_master_frame_latency_seconds", "histogram",
                      "Time from a frame's submission to its last tile",
                      histogram("brickray_master_frame_latency_seconds", m.frameSeconds));
    out += promMetric("brickray_master_tile_latency_seconds", "histogram",
                      "Time from a tile's issue to a worker to its result, for placed tiles",
                      histogram("brickray_master_tile_latency_seconds", m.tileSeconds));
    out += promMetric("brickray_master_frames_in_core", "gauge", "Frames being rendered now",
                      promSample("brickray_master_frames_in_core", double(m.framesInCore)));
    out += promMetric("brickray_master_sessions", "gauge", "Client sessions open now (gRPC and browser)",
                      promSample("brickray_master_sessions", double(registry_.open())));
    out += promMetric("brickray_master_workers", "gauge", "Workers connected now",
                      promSample("brickray_master_workers", double(core_.workers().size())));
    out += promMetric("brickray_master_frame_memory_bytes", "gauge",
                      "Bytes held by frames rendering or not yet read (of --frame-memory-mb)",
                      promSample("brickray_master_frame_memory_bytes", double(budget_.used())));
    out += promMetric("brickray_master_frame_memory_limit_bytes", "gauge", "The frame memory limit",
                      promSample("brickray_master_frame_memory_limit_bytes", double(budget_.limit())));
    return out;
  }
  void stopWatchdog() {
    {
      std::lock_guard<std::mutex> lock(watchdogMutex_);
      stopping_ = true;
    }
    watchdogCv_.notify_all();
    if (watchdog_.joinable()) watchdog_.join();
  }
  void stop() {
    stopWatchdog();
    core_.stop();
    std::lock_guard<std::mutex> lock(sessionsMutex_);
    for (auto* c : sessionContexts_) c->TryCancel();
  }

  // ----- workers -----------------------------------------------------------------------
  grpc::Status Work(grpc::ServerContext* ctx, grpc::ServerReaderWriter<pb::MasterMessage, pb::WorkerMessage>* stream) override {
    if (!hasCredentials(*ctx, options_.workerSecret))
      return grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                          "a worker must present the cluster secret (brickray-worker --secret-file)");
    pb::WorkerMessage first;
    if (!stream->Read(&first)) return grpc::Status::OK;
    if (!first.has_hello())
      return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "hello: the first message of a worker must be a WorkerHello");
    const pb::WorkerHello& h = first.hello();
    if (h.capacity() < 1 || h.capacity() > 1024)
      return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                          "hello.capacity: " + std::to_string(h.capacity()) + " is outside [1, 1024]");
    const WorkerId w = core_.addWorker(h.name().empty() ? ctx->peer() : h.name(), h.node(), h.capacity());
    std::fprintf(stderr, "master: worker %s (node %d, %d thread(s), %d in flight) connected\n", h.name().c_str(),
                 h.node(), h.threads(), h.capacity());
    {
      pb::MasterMessage welcome;
      welcome.set_welcome(uint64_t(w));
      if (!stream->Write(welcome)) {
        core_.removeWorker(w);
        return grpc::Status::OK;
      }
    }
    // Results arrive on this thread; tasks leave on the handler's.
    std::thread reader([&] {
      pb::WorkerMessage m;
      while (stream->Read(&m)) {
        if (!m.has_result()) continue;
        const pb::TileResult& r = m.result();
        if (!r.error().empty())
          core_.tileFailed(w, FrameId(r.frame()), r.tile(), r.error());
        else
        {
          TileStats ts{r.render_ms(), r.rays(), r.samples(), {}};
          ts.levels.samples.assign(r.level_samples().begin(), r.level_samples().end());
          ts.levels.hits.assign(r.level_hits().begin(), r.level_hits().end());
          ts.levels.bricks.assign(r.level_bricks().begin(), r.level_bricks().end());
          ts.raysCoarsened = r.rays_coarsened();
          core_.tileDone(w, FrameId(r.frame()), r.tile(), r.pixels(), r.has_value(), ts);
        }
      }
      core_.removeWorker(w);  // its tiles in flight are re-issued to the others
    });
    for (;;) {
      auto item = core_.nextWork(w, std::chrono::milliseconds(500));
      if (!item || ctx->IsCancelled()) break;
      bool ok = true;
      for (FrameId f : item->forget) {
        pb::MasterMessage m;
        m.set_forget(uint64_t(f));
        ok = ok && stream->Write(m);
      }
      if (item->spec) {
        pb::MasterMessage m;
        pb::FrameSpec* s = m.mutable_frame();
        s->set_frame(uint64_t(item->spec->frame));
        s->set_scene(item->spec->sceneJson);
        s->set_tile(item->spec->tile);
        s->set_scene_version(item->spec->sceneVersion);
        ok = ok && stream->Write(m);
      }
      if (item->task) {
        pb::MasterMessage m;
        m.mutable_task()->set_frame(uint64_t(item->task->frame));
        m.mutable_task()->set_tile(item->task->tile);
        m.mutable_task()->set_x(item->rect.x);
        m.mutable_task()->set_y(item->rect.y);
        m.mutable_task()->set_width(item->rect.width);
        m.mutable_task()->set_height(item->rect.height);
        m.mutable_task()->set_scene_version(item->sceneVersion);
        m.mutable_task()->set_exact(item->exact);
        ok = ok && stream->Write(m);
      }
      if (!ok) break;
    }
    core_.removeWorker(w);
    ctx->TryCancel();  // ends the reader's Read
    reader.join();
    std::fprintf(stderr, "master: worker %s disconnected\n", h.name().c_str());
    return grpc::Status::OK;
  }

  // ----- clients -----------------------------------------------------------------------
  // Clients present the master's token (brickray client --token-file, or $BRICKRAY_TOKEN).
  grpc::Status clientRefused(const grpc::ServerContext& ctx) const {
    if (hasCredentials(ctx, options_.clientToken)) return grpc::Status::OK;
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                        "this master needs a client token (brickray client --token-file FILE, or $BRICKRAY_TOKEN; "
                        "brickray cluster up writes it to RUN/token)");
  }

  grpc::Status ListDatasets(grpc::ServerContext* ctx, const pb::ListDatasetsRequest*, pb::ListDatasetsReply* reply) override {
    if (auto st = clientRefused(*ctx); !st.ok()) return st;
    for (const DatasetDesc& d : options_.datasets) {
      pb::Dataset* p = reply->add_datasets();
      p->set_name(d.name);
      p->add_dims(d.dims.x);
      p->add_dims(d.dims.y);
      p->add_dims(d.dims.z);
      p->set_timesteps(d.timesteps);
      p->set_type(d.type);
      for (double v : {d.worldLo.x, d.worldLo.y, d.worldLo.z}) p->add_world_min(v);
      for (double v : {d.worldHi.x, d.worldHi.y, d.worldHi.z}) p->add_world_max(v);
    }
    return grpc::Status::OK;
  }

  grpc::Status GetStatus(grpc::ServerContext* ctx, const pb::StatusRequest*, pb::ClusterStatus* reply) override {
    if (auto st = clientRefused(*ctx); !st.ok()) return st;
    for (const WorkerInfo& w : core_.workers()) {
      pb::WorkerState* s = reply->add_workers();
      s->set_name(w.name);
      s->set_node(w.node);
      s->set_capacity(w.capacity);
      s->set_tiles_done(w.tilesDone);
    }
    reply->set_sessions(registry_.open());
    reply->set_frames_rendered(core_.framesRendered());
    for (const SessionCounters& c : registry_.counters()) describeSession(c, *reply->add_session_info());
    return grpc::Status::OK;
  }

  grpc::Status RenderFrame(grpc::ServerContext* ctx, const pb::RenderFrameRequest* req, pb::Frame* reply) override {
    if (auto st = clientRefused(*ctx); !st.ok()) return st;
    SessionScene scene(options_.datasets, options_.limits);
    if (auto st = scene.applyPatch(req->dataset(), req->scene()); !st) return toGrpc(withoutPaths(st.error(), options_));
    auto hold = budget_.reserve(scene.scene().width, scene.scene().height, false);
    if (!hold) return toGrpc(hold.error());
    const Result<FrameQuality> quality = fromProto(req->quality());
    if (!quality) return toGrpc(quality.error());
    auto promise = std::make_shared<std::promise<Result<FrameOutput>>>();
    auto result = promise->get_future();
    const int64_t affinity = -registry_.nextId();
    const FrameId f = core_.submitFrame(affinity, scene.scene().width, scene.scene().height, scene.sceneJson(),
                                        [promise](FrameId, Result<FrameOutput> out) { promise->set_value(std::move(out)); });
    while (result.wait_for(std::chrono::milliseconds(100)) != std::future_status::ready) {
      if (ctx->IsCancelled() || stopping_) {
        core_.cancelFrame(f);
        core_.endAffinity(affinity);
        return grpc::Status(grpc::StatusCode::CANCELLED, "the frame was cancelled");
      }
    }
    core_.endAffinity(affinity);
    Result<FrameOutput> out = result.get();
    if (!out) return toGrpc(withoutPaths(out.error(), options_));
    if (auto st = encodeFrame(*out, *quality, options_.frameZstdLevel, *reply); !st) return toGrpc(st.error());
    reply->set_sequence(1);
    reply->set_scene_version(scene.version());
    reply->mutable_stats()->set_quality(scene.qualityChoice());
    return grpc::Status::OK;
  }

  grpc::Status Connect(grpc::ServerContext* ctx, grpc::ServerReaderWriter<pb::ServerMessage, pb::ClientMessage>* stream) override;

 private:
  MasterServeOptions options_;
  MasterCore core_;
  std::atomic<bool> stopping_{false};
  std::thread watchdog_;
  std::mutex watchdogMutex_;
  std::condition_variable watchdogCv_;
  FrameBudget budget_;
  SessionOptions sessionOptions_;
  SessionRegistry registry_;
  std::mutex sessionsMutex_;
  std::set<grpc::ServerContext*> sessionContexts_;
};

// One client session over gRPC: a thin adapter over SessionCore (master/session_core.h, where
// the back-pressure rules are). The reader (a thread of its own) turns client messages into
// session calls; this handler's thread encodes what the session hands out and writes it.
grpc::Status Service::Connect(grpc::ServerContext* ctx,
                              grpc::ServerReaderWriter<pb::ServerMessage, pb::ClientMessage>* stream) {
  if (grpc::Status refused = clientRefused(*ctx); !refused.ok()) {
    pb::ServerMessage m;  // said on the stream too, as the answer to the client's first message
    setError(m, Error{ErrorCode::kUnauthenticated, refused.error_message()}, std::nullopt);
    stream->Write(m);
    return refused;
  }
  // A client is its host (every connection from it counts; loopback clients are one).
  const std::string peer = ctx->peer();
  const std::string host = peer.substr(0, peer.rfind(':'));
  if (Status admitted = registry_.admit(host); !admitted) {
    // Said on the stream too: the client reads it as the answer to its first message.
    pb::ServerMessage m;
    setError(m, admitted.error(), std::nullopt);
    stream->Write(m);
    return toGrpc(admitted.error());
  }
  {
    std::lock_guard<std::mutex> lock(sessionsMutex_);
    sessionContexts_.insert(ctx);
  }
  const std::shared_ptr<SessionCore> st =
      SessionCore::create(core_, sessionOptions_, budget_, registry_.nextId());
  registry_.add(st);

  std::thread reader([&] {
    pb::ClientMessage m;
    while (stream->Read(&m)) {
      switch (m.kind_case()) {
        case pb::ClientMessage::kScene:
          st->applyPatch(m.scene().dataset(), m.scene().patch());
          break;
        case pb::ClientMessage::kView:
          st->applyView(viewChangeFromProto(m.view()));
          break;
        case pb::ClientMessage::kQuality:
          if (auto q = fromProto(m.quality()); !q)
            st->reportError(q.error());
          else
            st->setQuality(*q);
          break;
        case pb::ClientMessage::kFrame:
          st->request(m.frame().request_id());
          break;
        default:
          st->reportError(invalidArgument("message: empty ClientMessage (set scene, view, quality or frame)"));
      }
    }
    st->close();
  });

  Traffic last = pollTraffic(options_.dataservers, options_.workerSecret);
  while (std::optional<SessionEvent> e = st->next()) {
    pb::ServerMessage out;
    switch (e->kind) {
      case SessionEvent::Kind::kAck:
        out.mutable_ack()->set_scene_version(e->sceneVersion);
        if (!e->dataset.empty()) out.mutable_ack()->set_dataset(e->dataset);
        break;
      case SessionEvent::Kind::kError:
        setError(out, e->error, e->frameRequest);
        break;
      case SessionEvent::Kind::kFrame: {
        Status encoded = e->superseded ? okStatus()
                         : e->output   ? encodeFrame(*e->output, e->quality, options_.frameZstdLevel, *out.mutable_frame())
                                       : Status(e->output.error());
        if (!encoded) {
          setError(out, withoutPaths(encoded.error(), options_), e->requestId);
          break;
        }
        pb::Frame* f = out.mutable_frame();
        f->set_sequence(e->sequence);
        f->set_request_id(e->requestId);
        f->set_scene_version(e->requestVersion);
        f->set_dropped_before(e->droppedBefore);
        f->set_refining(e->refining);
        f->set_superseded(e->superseded);
        f->mutable_stats()->set_quality(e->qualityChoice);
        const Traffic now = pollTraffic(options_.dataservers, options_.workerSecret);
        if (now.ok && last.ok) {
          f->mutable_stats()->set_brick_hits(now.hits - last.hits);
          f->mutable_stats()->set_brick_misses(now.misses - last.misses);
          f->mutable_stats()->set_peer_bytes(now.peerBytes - last.peerBytes);
          f->mutable_stats()->set_store_bytes(now.storeBytes - last.storeBytes);
          f->mutable_stats()->set_prefetch_loads(now.prefetchLoads - last.prefetchLoads);
          f->mutable_stats()->set_prefetch_used(now.prefetchUsed - last.prefetchUsed);
          f->mutable_stats()->set_peer_wait_ms(double(now.peerWaitMicros - last.peerWaitMicros) / 1000.0);
        }
        last = now;
        break;
      }
    }
    const bool wasFrame = e->kind == SessionEvent::Kind::kFrame;
    const bool written = stream->Write(out);
    e.reset();  // its frame memory goes back now
    if (wasFrame) st->written(written);
    if (!written) break;
  }
  ctx->TryCancel();
  reader.join();
  st->end();
  registry_.remove(st);
  registry_.leave(host);
  std::lock_guard<std::mutex> lock(sessionsMutex_);
  sessionContexts_.erase(ctx);
  return grpc::Status::OK;
}

class Server final : public MasterServer {
 public:
  int port() const override { return port_; }
  int workerPort() const override { return workerPort_; }
  int httpPort() const override { return gateway_ ? gateway_->port() : 0; }
  MasterCore& core() override { return service_->core(); }
  void shutdown() override {
    if (!server_) return;
    if (gateway_) gateway_->stop();
    service_->stop();
    const auto deadline = std::chrono::system_clock::now() + std::chrono::seconds(2);
    server_->Shutdown(deadline);
    if (workerServer_) workerServer_->Shutdown(deadline);
    server_.reset();
    workerServer_.reset();
  }
  ~Server() override { shutdown(); }

  std::unique_ptr<Service> service_;
  std::unique_ptr<grpc::Server> server_, workerServer_;
  std::unique_ptr<WebGateway> gateway_;
  int port_ = 0, workerPort_ = 0;
};

}  // namespace

Result<DatasetDesc> describeDataset(const std::string& storePath) {
  auto ms = zarr::openMultiscale(storePath);
  if (!ms) return ms.error();
  auto vols = describeLevels(*ms);
  if (!vols) return vols.error();
  const StoreVolume* vol = &(*vols)[0];
  DatasetDesc d;
  d.name = datasetName(storePath);
  d.store = std::filesystem::absolute(storePath).lexically_normal().string();
  d.dims = vol->info.dims;
  d.timesteps = vol->info.timesteps;
  d.type = voxelTypeName(vol->info.sourceType);
  Vec3d corners[8];
  vol->info.indexBoxCorners({0, 0, 0}, Vec3d{double(d.dims.x - 1), double(d.dims.y - 1), double(d.dims.z - 1)}, corners);
  d.worldLo = d.worldHi = corners[0];
  for (const Vec3d& c : corners) {
    d.worldLo = {std::min(d.worldLo.x, c.x), std::min(d.worldLo.y, c.y), std::min(d.worldLo.z, c.z)};
    d.worldHi = {std::max(d.worldHi.x, c.x), std::max(d.worldHi.y, c.y), std::max(d.worldHi.z, c.z)};
  }
  return d;
}

Result<std::unique_ptr<MasterServer>> startMaster(const MasterServeOptions& options) {
  if (options.datasets.empty()) return invalidArgument("the master needs at least one dataset (--data)");
  if (options.core.tile < 1 || options.core.tile > 4096)
    return invalidArgument("--tile: " + std::to_string(options.core.tile) + " is outside [1, 4096]");
  auto server = std::make_unique<Server>();
  server->service_ = std::make_unique<Service>(options);
  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  // Clients and workers on separate ports: a client-facing port (which may be exposed) never
  // takes a worker's hello, and the worker port can stay on the cluster's network.
  const std::string workerListen =
      options.workerListen.empty() ? options.listen.substr(0, options.listen.rfind(':')) + ":0" : options.workerListen;
  if (Status st = requireTlsBeyondLoopback(options.listen, "--listen"); !st) return st.error();
  if (Status st = requireTlsBeyondLoopback(workerListen, "--worker-listen"); !st) return st.error();
  if (!isLoopback(options.listen) && options.clientToken.empty())
    return invalidArgument("--listen " + options.listen + " is not a loopback address: clients there must "
                           "authenticate, give --token-file");
  if (!isLoopback(workerListen) && options.workerSecret.empty())
    return invalidArgument("--worker-listen " + workerListen + " is not a loopback address: workers there must "
                           "authenticate, give --secret-file");
  grpc::ServerBuilder workers;
  workers.AddListeningPort(workerListen, listenCredentials(), &server->workerPort_);
  configureServer(workers);
  workers.RegisterService(static_cast<pb::Tiles::Service*>(server->service_.get()));
  server->workerServer_ = workers.BuildAndStart();
  if (!server->workerServer_ || server->workerPort_ == 0)
    return unavailable(listenFailure(workerListen) + " (--worker-listen)");
  grpc::ServerBuilder clients;
  clients.AddListeningPort(options.listen, listenCredentials(), &server->port_);
  configureServer(clients);
  clients.RegisterService(static_cast<pb::Master::Service*>(server->service_.get()));
  server->server_ = clients.BuildAndStart();
  if (!server->server_ || server->port_ == 0) {
    server->workerServer_->Shutdown();
    server->workerServer_.reset();
    return unavailable(listenFailure(options.listen));
  }
  if (!options.httpListen.empty()) {
    WebGatewayOptions w;
    w.listen = options.httpListen;
    w.token = options.clientToken;
    Service* service = server->service_.get();
    w.metrics = [service] { return service->metricsText(); };
    auto gateway = startWebGateway(w, service->core(), service->budget(), service->sessionOptions(), service->registry());
    if (!gateway) {
      server->shutdown();
      return Error{gateway.error().code, "--http: " + gateway.error().message};
    }
    server->gateway_ = std::move(*gateway);
  }
  server->server_->GetHealthCheckService()->SetServingStatus(true);
  server->workerServer_->GetHealthCheckService()->SetServingStatus(true);
  return std::unique_ptr<MasterServer>(std::move(server));
}

}  // namespace brickray::master

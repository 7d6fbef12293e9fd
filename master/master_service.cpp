#include "master/master_service.h"

// gRPC and protobuf before anything that may include OpenImageIO (TOOLCHAIN.md).
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>

#include "master.grpc.pb.h"

#include "common/memory.h"
#include "master/frame_budget.h"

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

struct Quality {
  pb::Encoding encoding = pb::PNG;
  int jpegQuality = 90;
};

Status checkQuality(const pb::Quality& q) {
  if (!pb::Encoding_IsValid(q.encoding()))
    return invalidArgument("quality.encoding: unknown encoding " + std::to_string(int(q.encoding())));
  if (q.jpeg_quality() != 0 && (q.jpeg_quality() < 1 || q.jpeg_quality() > 100))
    return invalidArgument("quality.jpeg_quality: " + std::to_string(q.jpeg_quality()) + " is outside [1, 100]");
  return okStatus();
}

Quality fromProto(const pb::Quality& q) {
  return Quality{q.encoding(), q.jpeg_quality() == 0 ? 90 : q.jpeg_quality()};
}

ViewChange fromProto(const pb::ViewUpdate& v) {
  ViewChange c;
  auto vec = [](const pb::Vec3& p) { return Vec3d{p.x(), p.y(), p.z()}; };
  if (v.has_eye()) c.eye = vec(v.eye());
  if (v.has_look_at()) c.lookAt = vec(v.look_at());
  if (v.has_up()) c.up = vec(v.up());
  if (v.has_fovy()) c.fovy = v.fovy();
  if (v.has_height()) c.height = v.height();
  if (v.has_timestep()) c.timestep = v.timestep();
  return c;
}

// The frame's image in the client's encoding, and the per-frame stats.
Status encodeFrame(const FrameOutput& out, const Quality& q, int zstdLevel, pb::Frame& frame) {
  const auto t0 = Clock::now();
  frame.set_width(out.image.width);
  frame.set_height(out.image.height);
  frame.set_encoding(q.encoding);
  frame.set_has_value(out.hasValue && q.encoding == pb::RAW_ZSTD);
  if (q.encoding == pb::RAW_ZSTD) {
    auto bytes = encodePlanes(out.image, PixelRect{0, 0, out.image.width, out.image.height}, zstdLevel);
    if (!bytes) return bytes.error();
    frame.set_image(bytes->data(), bytes->size());
  } else {
    auto bytes = q.encoding == pb::JPEG ? encodeJpeg(out.image, q.jpegQuality) : encodePng(out.image);
    if (!bytes) return bytes.error();
    frame.set_image(bytes->data(), bytes->size());
  }
  pb::FrameStats* s = frame.mutable_stats();
  s->set_render_ms(out.stats.renderMs);
  s->set_encode_ms(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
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

// What a client may read of an error: the master's paths (the datasets' stores, as given and
// absolute) become the dataset's name, and the DataServers' addresses "node N". Errors name
// chunks and fields within a dataset, never where it lives.
Error withoutPaths(Error e, const MasterServeOptions& o) {
  auto replaceAll = [&](const std::string& from, const std::string& to) {
    if (from.size() < 2) return;
    for (size_t p = e.message.find(from); p != std::string::npos; p = e.message.find(from, p + to.size()))
      e.message.replace(p, from.size(), to);
  };
  for (const DatasetDesc& d : o.datasets) {
    std::vector<std::string> forms{d.store};
    std::error_code ec;
    const std::string abs = std::filesystem::absolute(d.store, ec).lexically_normal().string();
    if (!ec) forms.push_back(abs);
    for (std::string f : forms) {
      while (f.size() > 1 && f.back() == '/') f.pop_back();
      replaceAll(f, "dataset '" + d.name + "'");
    }
  }
  for (size_t n = 0; n < o.dataservers.size(); ++n) replaceAll(o.dataservers[n], "node " + std::to_string(n));
  return e;
}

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

struct SessionState;
void describeSession(SessionState& st, pb::SessionInfo& out);

class Service final : public pb::Master::Service, public pb::Tiles::Service {
 public:
  explicit Service(const MasterServeOptions& o)
      : options_(o),
        core_(o.core),
        budget_(o.frameMemory > 0 ? o.frameMemory : std::min<uint64_t>(4000000000ull, allocatableBytes() / 2)) {
    // Frames do not wait for workers that are not there: see failFramesWithoutWorkers.
    watchdog_ = std::thread([this] {
      std::unique_lock<std::mutex> lock(watchdogMutex_);
      while (!watchdogCv_.wait_for(lock, std::chrono::milliseconds(250), [&] { return stopping_.load(); }))
        core_.failFramesWithoutWorkers(std::chrono::steady_clock::now());
    });
  }
  ~Service() override { stopWatchdog(); }
  MasterCore& core() { return core_; }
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
    reply->set_sessions(sessions_.load());
    reply->set_frames_rendered(core_.framesRendered());
    std::lock_guard<std::mutex> lock(sessionsMutex_);
    for (const auto& [ctx, st] : sessionStates_) describeSession(*st, *reply->add_session_info());
    std::sort(reply->mutable_session_info()->begin(), reply->mutable_session_info()->end(),
              [](const pb::SessionInfo& a, const pb::SessionInfo& b) { return a.id() < b.id(); });
    return grpc::Status::OK;
  }

  grpc::Status RenderFrame(grpc::ServerContext* ctx, const pb::RenderFrameRequest* req, pb::Frame* reply) override {
    if (auto st = clientRefused(*ctx); !st.ok()) return st;
    SessionScene scene(options_.datasets, options_.limits);
    if (auto st = scene.applyPatch(req->dataset(), req->scene()); !st) return toGrpc(withoutPaths(st.error(), options_));
    auto hold = budget_.reserve(scene.scene().width, scene.scene().height, false);
    if (!hold) return toGrpc(hold.error());
    if (auto st = checkQuality(req->quality()); !st) return toGrpc(st.error());
    auto promise = std::make_shared<std::promise<Result<FrameOutput>>>();
    auto result = promise->get_future();
    const int64_t affinity = -int64_t(nextSession_.fetch_add(1)) - 1;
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
    if (auto st = encodeFrame(*out, fromProto(req->quality()), options_.frameZstdLevel, *reply); !st) return toGrpc(st.error());
    reply->set_sequence(1);
    reply->set_scene_version(scene.version());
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
  std::atomic<int> sessions_{0};
  std::map<std::string, int> clientSessions_;  // open sessions by client host (sessionsMutex_)
  FrameBudget budget_;
  std::atomic<int64_t> nextSession_{0};
  std::mutex sessionsMutex_;
  std::set<grpc::ServerContext*> sessionContexts_;
  std::map<grpc::ServerContext*, std::shared_ptr<SessionState>> sessionStates_;
};

// A client's frame request and the scene version it was made at.
struct Request {
  uint64_t id = 0;
  uint64_t version = 0;
};

// A session's state, shared with the frame callbacks (which may run after the handler has
// returned, until the core has let go of them).
struct SessionState : std::enable_shared_from_this<SessionState> {
  SessionState(MasterCore& c, const MasterServeOptions& o, FrameBudget& b, int64_t a)
      : core(c),
        options(o),
        budget(b),
        sessionBudget(o.sessionMemory > 0 ? o.sessionMemory : UINT64_MAX,
                      "this session's frame memory (brickray-master --session-memory-mb)"),
        rate(o.maxPixelsPerSecond),
        kMaxRendering(size_t(std::clamp(o.framesInFlight, 1, 8))),
        affinity(a),
        scene(o.datasets, o.limits) {}

  struct Finished {
    Request request;
    Result<FrameOutput> output = Error{};
    FrameId frame = 0;
    bool refining = false;    // a progressive frame: more follow for the request
    bool superseded = false;  // its exact pass was given up for a newer request (no image)
    FrameBudget::HoldPtr hold;  // its frame memory, until it is written or dropped
  };
  static constexpr size_t kMaxReplies = 64;

  // A frame in the core; `output` is set when it finished before an older one.
  struct Rendering {
    Request request;
    FrameId id = 0;
    std::optional<Result<FrameOutput>> output;
    bool shown = false;  // a progressive frame of it went to `finished`
    FrameBudget::HoldPtr hold;  // its frame memory (the core's image, then the finished frame)
  };
  static constexpr size_t kMaxFinished = 2;

  MasterCore& core;
  const MasterServeOptions& options;  // the service's, which outlives every session
  FrameBudget& budget;                // the service's
  FrameBudget sessionBudget;          // this session's share (--session-memory-mb)
  PixelRate rate;                     // this session's pixels per second
  // Frames in the core at once (--frames-in-flight, default 2: workers start the next frame's
  // tiles while the last tiles of the current one finish; the scheduler serves frames oldest
  // first).
  const size_t kMaxRendering;
  const int64_t affinity;
  std::mutex mutex;
  std::condition_variable cv;
  SessionScene scene;
  Quality quality;
  std::deque<Rendering> rendering;                       // in request order
  std::optional<Request> pending;                        // waiting for room in the core
  std::deque<Finished> finished;                         // in request order, waiting to be written
  std::deque<pb::ServerMessage> replies;                 // acks and errors, bounded
  bool closed = false;
  uint64_t dropped = 0;
  // For GetStatus (SessionInfo): requests received, frames finished by the core, frames
  // written; `writing` while the handler writes a frame outside the lock.
  uint64_t requests = 0, framesRendered = 0, framesWritten = 0;
  bool writing = false;

  // Mutex held for all of these.
  void reply(pb::ServerMessage m) {
    if (replies.size() >= kMaxReplies) replies.pop_front();
    replies.push_back(std::move(m));
    cv.notify_all();
  }
  void replyError(const Error& e, std::optional<uint64_t> frameRequest = std::nullopt) {
    pb::ServerMessage m;
    setError(m, withoutPaths(e, options), frameRequest);
    reply(std::move(m));
  }
  void ack(uint64_t version) {
    pb::ServerMessage a;
    a.mutable_ack()->set_scene_version(version);
    if (scene.hasScene()) a.mutable_ack()->set_dataset(scene.dataset().name);
    reply(std::move(a));
  }
  // Submits r to the core (there is room), or answers it RESOURCE_EXHAUSTED when the master's
  // frame memory cannot hold it.
  void start(Request r) {
    const Scene& s = scene.scene();
    if (!rate.take(uint64_t(s.width) * uint64_t(s.height), PixelRate::Clock::now())) {
      replyError(resourceExhausted("frame request " + std::to_string(r.id) + ": this session asked for more than " +
                                   std::to_string(rate.rate()) +
                                   " pixels per second (brickray-master --max-pixels-per-second); ask for fewer or "
                                   "smaller frames"),
                 r.id);
      return;
    }
    auto sessionHold = sessionBudget.reserve(s.width, s.height, s.lod.wait == LodWait::kResident);
    if (!sessionHold) {
      replyError(sessionHold.error(), r.id);
      return;
    }
    auto hold = budget.reserve(s.width, s.height, s.lod.wait == LodWait::kResident);
    if (!hold) {
      replyError(hold.error(), r.id);
      return;
    }
    // One hold for both budgets: the frame's bytes go back to each when its last copy goes.
    auto both = std::make_shared<std::pair<FrameBudget::HoldPtr, FrameBudget::HoldPtr>>(*hold, *sessionHold);
    const FrameBudget::HoldPtr joint(both, both->first.get());
    std::weak_ptr<SessionState> self = weak_from_this();
    MasterCore::FrameCallback progress;
    if (s.lod.wait == LodWait::kResident)
      progress = [self](FrameId id, Result<FrameOutput> out) {
        if (auto st = self.lock()) st->frameProgress(id, std::move(out));
      };
    const FrameId f = core.submitFrame(
        affinity, s.width, s.height, scene.sceneJson(),
        [self](FrameId id, Result<FrameOutput> out) {
          if (auto st = self.lock()) st->frameDone(id, std::move(out));
        },
        r.version, std::move(progress));
    rendering.push_back(Rendering{r, f, std::nullopt});
    rendering.back().hold = joint;
  }
  void fill() {
    while (!closed && pending && rendering.size() < kMaxRendering) {
      const Request next = *pending;
      pending.reset();
      start(next);
    }
  }
  // Progressive frames not written yet of core frame f (a later frame of it replaces them).
  void dropProgress(FrameId f) {
    finished.erase(std::remove_if(finished.begin(), finished.end(),
                                  [&](const Finished& x) { return x.refining && x.frame == f; }),
                   finished.end());
  }
  // The last frame for a request: an unwritten one gives way when two more are waiting.
  // A superseded answer goes behind the progressive frame that stands for its request, and
  // takes no room (it has no image).
  void finish(Finished x) {
    if (!x.superseded) {
      dropProgress(x.frame);
      if (finished.size() >= kMaxFinished) {
        const Finished& old = finished.front();
        const FrameId f = old.frame;
        const bool shown = old.refining;
        finished.pop_front();
        ++dropped;
        // The superseded answer of a dropped progressive frame would answer with nothing.
        if (shown)
          finished.erase(std::remove_if(finished.begin(), finished.end(),
                                        [&](const Finished& y) { return y.superseded && y.frame == f; }),
                         finished.end());
      }
    }
    finished.push_back(std::move(x));
  }
  // Frames leave in request order.
  void flush() {
    while (!rendering.empty() && rendering.front().output) {
      Finished x{rendering.front().request, std::move(*rendering.front().output), rendering.front().id};
      x.hold = rendering.front().hold;
      finish(std::move(x));
      rendering.pop_front();
    }
    fill();
    cv.notify_all();
  }
  void frameDone(FrameId id, Result<FrameOutput> out) {
    std::lock_guard<std::mutex> lock(mutex);
    auto it = std::find_if(rendering.begin(), rendering.end(), [&](const Rendering& x) { return x.id == id; });
    if (it == rendering.end()) return;
    it->output = std::move(out);
    ++framesRendered;
    flush();
  }
  // A progressive frame (render.lod.wait resident): only the oldest frame in the core shows
  // one (frames leave in request order), replacing its unwritten one, and only into room
  // that no last frame needs.
  void frameProgress(FrameId id, Result<FrameOutput> out) {
    std::lock_guard<std::mutex> lock(mutex);
    if (rendering.empty() || rendering.front().id != id || rendering.front().output) return;
    dropProgress(id);
    if (finished.size() >= kMaxFinished) return;
    finished.push_back(Finished{rendering.front().request, std::move(out), id, true});
    finished.back().hold = rendering.front().hold;
    rendering.front().shown = true;
    // A newer view already waits (a client keeping requests out while the view moves, or a
    // time series playing): it goes first, this request keeps the frame just shown.
    const uint64_t v = rendering.front().request.version;
    if ((rendering.size() > 1 && rendering[1].request.version > v) || (pending && pending->version > v))
      supersedeFront();
    cv.notify_all();
  }
  // Gives up the oldest frame's exact pass (it has been shown): its request is answered by a
  // superseded frame, and the frames behind it may go on.
  void supersedeFront() {
    core.cancelFrame(rendering.front().id);
    Finished x{rendering.front().request, FrameOutput{}, rendering.front().id};
    x.superseded = true;
    finish(std::move(x));
    rendering.pop_front();
    flush();
  }
  void request(uint64_t id) {
    ++requests;
    if (!scene.hasScene()) {
      replyError(invalidArgument("frame: no scene yet (send a scene update first)"), id);
      return;
    }
    const Request r{id, scene.version()};
    // A newer view gives up the exact pass of the oldest frame once it has been shown: the
    // client keeps that progressive frame for its request.
    if (!rendering.empty() && rendering.front().shown && !rendering.front().output &&
        rendering.front().request.version < r.version)
      supersedeFront();
    if (rendering.size() < kMaxRendering) {
      start(r);
      return;
    }
    if (!pending) {
      pending = r;
      return;
    }
    // Over-subscribed: the newest request replaces the waiting one, and the newest frame in
    // the core gives way to it when it shows an outdated scene version.
    ++dropped;
    pending = r;
    Rendering& newest = rendering.back();
    if (!newest.output && newest.request.version < r.version) {
      core.cancelFrame(newest.id);
      ++dropped;
      rendering.pop_back();
      pending.reset();
      start(r);
    }
  }
  void close() {
    closed = true;
    for (const Rendering& x : rendering) core.cancelFrame(x.id);
    rendering.clear();
    pending.reset();
    cv.notify_all();
  }
};

void describeSession(SessionState& st, pb::SessionInfo& out) {
  std::lock_guard<std::mutex> lock(st.mutex);
  out.set_id(uint64_t(st.affinity));
  out.set_requests(st.requests);
  out.set_frames_rendered(st.framesRendered);
  out.set_frames_written(st.framesWritten);
  out.set_dropped(st.dropped);
  out.set_rendering(uint32_t(st.rendering.size()));
  out.set_pending(st.pending.has_value());
  out.set_unwritten(uint32_t(st.finished.size()) + (st.writing ? 1u : 0u));
}

// One client session. The reader (a thread of its own) applies scene changes and frame
// requests; this handler's thread encodes finished frames and writes them.
//
// Back-pressure: per session at most two frames are in the core, one request waits and two
// finished frames wait to be written. A request arriving while another already waits replaces
// it (the replaced one is dropped), and the newest frame in the core is cancelled for it when
// it shows an older scene version; a third finished frame replaces the oldest unwritten one.
// Frames are written in request order. So a client keeping up to three requests out gets
// every frame, a client that reads slowly gets the latest ones, and one that never reads holds
// a handful of frames of master memory, whatever it sends.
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
  {
    std::lock_guard<std::mutex> lock(sessionsMutex_);
    if (clientSessions_[host] >= options_.maxSessionsPerClient) {
      const Error e = resourceExhausted("this master serves at most " + std::to_string(options_.maxSessionsPerClient) +
                                        " sessions at once to one client host (brickray-master "
                                        "--max-sessions-per-client), and that many are open from this one");
      pb::ServerMessage m;
      setError(m, e, std::nullopt);
      stream->Write(m);
      return toGrpc(e);
    }
    ++clientSessions_[host];
  }
  struct Leave {
    Service& s;
    const std::string& host;
    ~Leave() {
      std::lock_guard<std::mutex> lock(s.sessionsMutex_);
      if (--s.clientSessions_[host] <= 0) s.clientSessions_.erase(host);
    }
  } leave{*this, host};
  if (++sessions_ > options_.maxSessions) {
    --sessions_;
    // Said on the stream too: the client reads it as the answer to its first message.
    const Error e = resourceExhausted("this master serves at most " + std::to_string(options_.maxSessions) +
                                      " sessions at once (brickray-master --max-sessions), and that many are open");
    pb::ServerMessage m;
    setError(m, e, std::nullopt);
    stream->Write(m);
    return toGrpc(e);
  }
  {
    std::lock_guard<std::mutex> lock(sessionsMutex_);
    sessionContexts_.insert(ctx);
  }
  auto state = std::make_shared<SessionState>(core_, options_, budget_, nextSession_.fetch_add(1) + 1);
  SessionState& st = *state;
  {
    std::lock_guard<std::mutex> lock(sessionsMutex_);
    sessionStates_[ctx] = state;
  }

  std::thread reader([&] {
    pb::ClientMessage m;
    while (stream->Read(&m)) {
      std::lock_guard<std::mutex> lock(st.mutex);
      switch (m.kind_case()) {
        case pb::ClientMessage::kScene: {
          auto v = st.scene.applyPatch(m.scene().dataset(), m.scene().patch());
          if (v)
            st.ack(*v);
          else
            st.replyError(v.error());
          break;
        }
        case pb::ClientMessage::kView: {
          auto v = st.scene.applyView(fromProto(m.view()));
          if (v)
            st.ack(*v);
          else
            st.replyError(v.error());
          break;
        }
        case pb::ClientMessage::kQuality:
          if (auto q = checkQuality(m.quality()); !q)
            st.replyError(q.error());
          else {
            st.quality = fromProto(m.quality());
            st.ack(st.scene.version());
          }
          break;
        case pb::ClientMessage::kFrame:
          st.request(m.frame().request_id());
          break;
        default:
          st.replyError(invalidArgument("message: empty ClientMessage (set scene, view, quality or frame)"));
      }
    }
    std::lock_guard<std::mutex> lock(st.mutex);
    st.close();
  });

  uint64_t sequence = 0;
  Traffic last = pollTraffic(options_.dataservers, options_.workerSecret);
  for (;;) {
    std::unique_lock<std::mutex> lock(st.mutex);
    st.cv.wait(lock, [&] { return st.closed || !st.finished.empty() || !st.replies.empty(); });
    if (st.closed) break;
    pb::ServerMessage out;
    std::optional<SessionState::Finished> frame;
    if (!st.replies.empty()) {
      out = std::move(st.replies.front());
      st.replies.pop_front();
    } else {
      frame = std::move(st.finished.front());
      st.finished.pop_front();
    }
    const Quality q = st.quality;
    const uint64_t droppedSoFar = st.dropped;
    st.writing = frame.has_value();
    lock.unlock();
    if (frame) {
      Status encoded = frame->superseded ? okStatus()
                       : frame->output   ? encodeFrame(*frame->output, q, options_.frameZstdLevel, *out.mutable_frame())
                                         : Status(frame->output.error());
      if (!encoded) {
        setError(out, withoutPaths(encoded.error(), options_), frame->request.id);
      } else {
        pb::Frame* f = out.mutable_frame();
        f->set_sequence(++sequence);
        f->set_request_id(frame->request.id);
        f->set_scene_version(frame->request.version);
        f->set_dropped_before(droppedSoFar);
        f->set_refining(frame->refining);
        f->set_superseded(frame->superseded);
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
      }
    }
    const bool written = stream->Write(out);
    const bool wasFrame = frame.has_value();
    frame.reset();  // its frame memory goes back now
    lock.lock();
    st.writing = false;
    if (wasFrame && written) ++st.framesWritten;
    lock.unlock();
    if (!written) break;
  }
  ctx->TryCancel();
  reader.join();
  {
    std::lock_guard<std::mutex> lock(st.mutex);
    st.close();
  }
  core_.endAffinity(st.affinity);
  --sessions_;
  std::lock_guard<std::mutex> lock(sessionsMutex_);
  sessionContexts_.erase(ctx);
  sessionStates_.erase(ctx);
  return grpc::Status::OK;
}

class Server final : public MasterServer {
 public:
  int port() const override { return port_; }
  int workerPort() const override { return workerPort_; }
  MasterCore& core() override { return service_->core(); }
  void shutdown() override {
    if (!server_) return;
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
  server->server_->GetHealthCheckService()->SetServingStatus(true);
  server->workerServer_->GetHealthCheckService()->SetServingStatus(true);
  return std::unique_ptr<MasterServer>(std::move(server));
}

}  // namespace brickray::master

#include "master/master_client.h"

#include <grpcpp/grpcpp.h>

#include "master.grpc.pb.h"

#include <condition_variable>
#include <deque>
#include <mutex>
#include <thread>

#include "proto/grpc_util.h"

namespace brickray::master {
namespace {

namespace pb = ::brickray::v1;

ClientFrame fromProto(const pb::Frame& f) {
  ClientFrame c;
  c.sequence = f.sequence();
  c.requestId = f.request_id();
  c.sceneVersion = f.scene_version();
  c.width = f.width();
  c.height = f.height();
  c.encoding = FrameEncoding(int(f.encoding()));
  c.image = f.image();
  c.hasValue = f.has_value();
  c.droppedBefore = f.dropped_before();
  c.refining = f.refining();
  c.superseded = f.superseded();
  const pb::FrameStats& s = f.stats();
  c.stats = ClientFrameStats{s.render_ms(), s.encode_ms(), s.worker_ms(), s.tiles(),      s.tiles_reissued(),
                             s.workers(),   s.rays(),      s.samples(),   s.brick_hits(), s.brick_misses(),
                             s.peer_bytes(), s.store_bytes(), {}, {}, {}};
  c.stats.levelSamples.assign(s.level_samples().begin(), s.level_samples().end());
  c.stats.levelHits.assign(s.level_hits().begin(), s.level_hits().end());
  c.stats.levelBricks.assign(s.level_bricks().begin(), s.level_bricks().end());
  c.stats.prefetchLoads = s.prefetch_loads();
  c.stats.prefetchUsed = s.prefetch_used();
  c.stats.completeness = s.completeness();
  c.stats.peerWaitMs = s.peer_wait_ms();
  c.stats.slowestTileMs = s.slowest_tile_ms();
  c.stats.slowestTile = s.slowest_tile();
  c.stats.slowestTileWorker = s.slowest_tile_worker();
  c.stats.quality = s.quality();
  return c;
}

Error sessionError(const pb::SessionError& e) {
  return Error{ErrorCode(e.code() == 0 ? int(ErrorCode::kUnknown) : e.code()), e.message()};
}

pb::Vec3 toProto(const Vec3d& v) {
  pb::Vec3 p;
  p.set_x(v.x);
  p.set_y(v.y);
  p.set_z(v.z);
  return p;
}

// The stream's replies are read by a thread of their own into queues, so that writes never
// wait on reads and the caller picks acks and frames apart.
class Session final : public MasterSession {
 public:
  Session(std::unique_ptr<pb::Master::Stub> stub, std::string address, const std::string& token)
      : stub_(std::move(stub)), address_(std::move(address)) {
    addCredentials(ctx_, token);
    stream_ = stub_->Connect(&ctx_);
    reader_ = std::thread([this] {
      pb::ServerMessage m;
      while (stream_->Read(&m)) {
        std::lock_guard<std::mutex> lock(mutex_);
        if (m.has_ack() || (m.has_error() && !m.error().frame()))
          acks_.push_back(m);
        else
          frames_.push_back(m);
        cv_.notify_all();
      }
      std::lock_guard<std::mutex> lock(mutex_);
      ended_ = true;
      cv_.notify_all();
    });
  }
  ~Session() override { close(); }

  Result<uint64_t> updateScene(const std::string& dataset, const std::string& patch) override {
    pb::ClientMessage m;
    m.mutable_scene()->set_dataset(dataset);
    m.mutable_scene()->set_patch(patch);
    return send(m, true);
  }
  Result<uint64_t> updateView(const ViewChange& view) override {
    pb::ClientMessage m;
    pb::ViewUpdate* v = m.mutable_view();
    if (view.eye) *v->mutable_eye() = toProto(*view.eye);
    if (view.lookAt) *v->mutable_look_at() = toProto(*view.lookAt);
    if (view.up) *v->mutable_up() = toProto(*view.up);
    if (view.fovy) v->set_fovy(*view.fovy);
    if (view.height) v->set_height(*view.height);
    if (view.timestep) v->set_timestep(*view.timestep);
    return send(m, true);
  }
  Status setQuality(FrameEncoding encoding, int jpegQuality) override {
    pb::ClientMessage m;
    m.mutable_quality()->set_encoding(pb::Encoding(int(encoding)));
    m.mutable_quality()->set_jpeg_quality(jpegQuality);
    auto r = send(m, true);
    if (!r) return r.error();
    return okStatus();
  }
  Status requestFrame(uint64_t requestId) override {
    pb::ClientMessage m;
    m.mutable_frame()->set_request_id(requestId);
    auto r = send(m, false);
    if (!r) return r.error();
    return okStatus();
  }
  Result<ClientFrame> nextFrame(std::chrono::milliseconds timeout) override {
    std::unique_lock<std::mutex> lock(mutex_);
    if (!cv_.wait_for(lock, timeout, [&] { return !frames_.empty() || ended_; }))
      return Error{ErrorCode::kDeadlineExceeded, "no frame from the master at " + address_ + " within " +
                                                     std::to_string(timeout.count()) + " ms"};
    if (frames_.empty()) return unavailable("the master at " + address_ + " ended the session");
    pb::ServerMessage m = std::move(frames_.front());
    frames_.pop_front();
    if (m.has_error()) return sessionError(m.error());
    return fromProto(m.frame());
  }
  void close() override {
    if (closed_) return;
    closed_ = true;
    stream_->WritesDone();
    ctx_.TryCancel();
    if (reader_.joinable()) reader_.join();
  }

 private:
  // Writes m; with `waitAck`, waits for the master's ack (the new scene version) or error.
  Result<uint64_t> send(const pb::ClientMessage& m, bool waitAck) {
    if (closed_) return unavailable("the session with the master at " + address_ + " has ended");
    if (!stream_->Write(m)) {
      // The master may have refused the session before reading it (a limit, authentication):
      // its reason is on the stream, which the reader drains before it ends.
      std::unique_lock<std::mutex> lock(mutex_);
      cv_.wait_for(lock, std::chrono::seconds(5), [&] { return ended_; });
      if (!acks_.empty() && acks_.front().has_error()) {
        pb::ServerMessage a = std::move(acks_.front());
        acks_.pop_front();
        return sessionError(a.error());
      }
      return unavailable("the session with the master at " + address_ + " has ended");
    }
    if (!waitAck) return uint64_t(0);
    std::unique_lock<std::mutex> lock(mutex_);
    if (!cv_.wait_for(lock, std::chrono::seconds(30), [&] { return !acks_.empty() || ended_; }))
      return Error{ErrorCode::kDeadlineExceeded, "no answer from the master at " + address_};
    if (acks_.empty()) return unavailable("the master at " + address_ + " ended the session");
    pb::ServerMessage a = std::move(acks_.front());
    acks_.pop_front();
    if (a.has_error()) return sessionError(a.error());
    return a.ack().scene_version();
  }

  std::unique_ptr<pb::Master::Stub> stub_;
  std::string address_;
  grpc::ClientContext ctx_;
  std::unique_ptr<grpc::ClientReaderWriter<pb::ClientMessage, pb::ServerMessage>> stream_;
  std::thread reader_;
  std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<pb::ServerMessage> acks_, frames_;
  bool ended_ = false;
  bool closed_ = false;
};

}  // namespace

struct MasterClient::Rpc {
  std::shared_ptr<grpc::Channel> channel;
  std::unique_ptr<pb::Master::Stub> stub;
};

MasterClient::MasterClient() : rpc_(std::make_unique<Rpc>()) {}
MasterClient::~MasterClient() = default;

Result<std::unique_ptr<MasterClient>> MasterClient::connect(const std::string& address, std::chrono::milliseconds wait) {
  std::unique_ptr<MasterClient> c(new MasterClient());
  c->address_ = address;
  c->rpc_->channel = makeChannel(address);
  if (!c->rpc_->channel->WaitForConnected(std::chrono::system_clock::now() + wait))
    return unavailable("cannot reach the master at " + address + " within " + std::to_string(wait.count()) + " ms" +
                       (tlsCalling() ? " (is it running, with a certificate signed by --tls-ca's CA?)"
                                     : " (is it running? a master that uses TLS needs --tls-ca)"));
  c->rpc_->stub = pb::Master::NewStub(c->rpc_->channel);
  return c;
}

Result<std::vector<DatasetInfo>> MasterClient::listDatasets() {
  grpc::ClientContext ctx;
  addCredentials(ctx, token_);
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  pb::ListDatasetsReply reply;
  const grpc::Status st = rpc_->stub->ListDatasets(&ctx, pb::ListDatasetsRequest(), &reply);
  if (!st.ok()) return fromGrpc(st, "master at " + address_);
  std::vector<DatasetInfo> out;
  for (const pb::Dataset& d : reply.datasets()) {
    DatasetInfo i;
    i.name = d.name();
    i.store = d.store();
    if (d.dims_size() == 3) i.dims = Vec3l{d.dims(0), d.dims(1), d.dims(2)};
    i.timesteps = d.timesteps();
    i.type = d.type();
    out.push_back(i);
  }
  return out;
}

Result<ClusterStatus> MasterClient::status() {
  grpc::ClientContext ctx;
  addCredentials(ctx, token_);
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  pb::ClusterStatus reply;
  const grpc::Status st = rpc_->stub->GetStatus(&ctx, pb::StatusRequest(), &reply);
  if (!st.ok()) return fromGrpc(st, "master at " + address_);
  ClusterStatus out;
  for (const pb::WorkerState& w : reply.workers())
    out.workers.push_back(WorkerStatus{w.name(), w.node(), w.capacity(), w.tiles_done()});
  out.sessions = reply.sessions();
  out.framesRendered = reply.frames_rendered();
  for (const pb::SessionInfo& i : reply.session_info()) {
    SessionStatus s;
    s.id = i.id();
    s.requests = i.requests();
    s.framesRendered = i.frames_rendered();
    s.framesWritten = i.frames_written();
    s.dropped = i.dropped();
    s.rendering = i.rendering();
    s.pending = i.pending();
    s.unwritten = i.unwritten();
    out.sessionInfo.push_back(s);
  }
  return out;
}

Result<ClientFrame> MasterClient::renderFrame(const std::string& dataset, const std::string& sceneJson,
                                              FrameEncoding encoding, int jpegQuality) {
  grpc::ClientContext ctx;
  addCredentials(ctx, token_);
  pb::RenderFrameRequest req;
  req.set_dataset(dataset);
  req.set_scene(sceneJson);
  req.mutable_quality()->set_encoding(pb::Encoding(int(encoding)));
  req.mutable_quality()->set_jpeg_quality(jpegQuality);
  pb::Frame reply;
  const grpc::Status st = rpc_->stub->RenderFrame(&ctx, req, &reply);
  if (!st.ok()) return fromGrpc(st, "master at " + address_);
  return fromProto(reply);
}

Result<std::unique_ptr<MasterSession>> MasterClient::openSession() {
  return std::unique_ptr<MasterSession>(new Session(pb::Master::NewStub(rpc_->channel), address_, token_));
}

}  // namespace brickray::master

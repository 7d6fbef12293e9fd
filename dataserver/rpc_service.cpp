#include "dataserver/rpc_service.h"

// gRPC and protobuf before anything that may pull in OpenImageIO (TOOLCHAIN.md).
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>

#include "dataserver.grpc.pb.h"

#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <algorithm>
#include <filesystem>
#include <map>
#include <mutex>
#include <thread>
#include <unordered_set>

#include "proto/grpc_util.h"

namespace brickray::dataserver {

namespace {

namespace pb = brickray::v1;

class PeerChannels {
 public:
  PeerChannels(std::vector<std::string> peers, std::string secret)
      : peers_(std::move(peers)), secret_(std::move(secret)), stubs_(peers_.size()) {}

  // An owner that is away (restarting after a crash) is waited for, up to kPeerPatience: a
  // call waits for the channel to be ready, and the keys not delivered yet are asked again
  // when the stream breaks. The caller's tile then completes late instead of failing.
  Status fetch(int node, const std::vector<int64_t>& keys, int fromNode,
               const std::function<void(int64_t, Result<std::vector<uint8_t>>)>& deliver) {
    if (node < 0 || size_t(node) >= peers_.size())
      return failedPrecondition("no --peers address for node " + std::to_string(node));
    constexpr auto kPeerPatience = std::chrono::seconds(20);
    const auto giveUp = std::chrono::system_clock::now() + kPeerPatience;
    pb::DataServer::Stub* stub = this->stub(node);
    std::vector<int64_t> left = keys;
    for (int attempt = 0;; ++attempt) {
      grpc::ClientContext ctx;
      Active active(*this, ctx);
      if (active.stopping) return unavailable("node " + std::to_string(node) + ": this DataServer is stopping");
      ctx.set_deadline(std::min(giveUp + std::chrono::seconds(40), std::chrono::system_clock::now() + std::chrono::seconds(60)));
      ctx.set_wait_for_ready(true);
      addCredentials(ctx, secret_);
      pb::FetchRequest req;
      for (int64_t k : left) req.add_keys(k);
      req.set_from_node(fromNode);
      auto reader = stub->FetchChunks(&ctx, req);
      pb::ChunkData chunk;
      std::unordered_set<int64_t> delivered;
      while (reader->Read(&chunk)) {
        delivered.insert(chunk.key());
        if (!chunk.error().empty())
          deliver(chunk.key(), Error{ErrorCode(chunk.error_code()), chunk.error()});
        else
          deliver(chunk.key(), std::vector<uint8_t>(chunk.data().begin(), chunk.data().end()));
      }
      const grpc::Status st = reader->Finish();
      if (st.ok()) return okStatus();
      const bool away = st.error_code() == grpc::StatusCode::UNAVAILABLE && !stopping();
      if (!away || std::chrono::system_clock::now() >= giveUp)
        return fromGrpc(st, "node " + std::to_string(node) + " at " + peers_[size_t(node)]);
      left.erase(std::remove_if(left.begin(), left.end(), [&](int64_t k) { return delivered.count(k) > 0; }),
                 left.end());
      if (left.empty()) return okStatus();
      std::this_thread::sleep_for(std::chrono::milliseconds(std::min(50 << std::min(attempt, 4), 500)));
    }
  }

  // Cancels every fetch under way and refuses new ones (the server is stopping: nothing may
  // wait for a peer that is away).
  void stop() {
    std::lock_guard<std::mutex> lock(mutex_);
    stopping_ = true;
    for (grpc::ClientContext* c : active_) c->TryCancel();
  }

 private:
  bool stopping() {
    std::lock_guard<std::mutex> lock(mutex_);
    return stopping_;
  }
  // A fetch's context, registered while it is under way.
  struct Active {
    Active(PeerChannels& p, grpc::ClientContext& c) : peers(p), ctx(&c) {
      std::lock_guard<std::mutex> lock(peers.mutex_);
      stopping = peers.stopping_;
      peers.active_.insert(ctx);
    }
    ~Active() {
      std::lock_guard<std::mutex> lock(peers.mutex_);
      peers.active_.erase(ctx);
    }
    PeerChannels& peers;
    grpc::ClientContext* ctx;
    bool stopping = false;
  };
  pb::DataServer::Stub* stub(int node) {
    std::lock_guard<std::mutex> lock(mutex_);
    auto& s = stubs_[size_t(node)];
    if (!s) s = pb::DataServer::NewStub(makeChannel(peers_[size_t(node)]));
    return s.get();
  }
  std::vector<std::string> peers_;
  std::string secret_;
  std::mutex mutex_;
  bool stopping_ = false;
  std::unordered_set<grpc::ClientContext*> active_;
  std::vector<std::unique_ptr<pb::DataServer::Stub>> stubs_;
};

void toProto(const DataServerStats& s, pb::Stats* p) {
  p->set_hits(s.hits);
  p->set_misses(s.misses);
  p->set_loads(s.loads);
  p->set_store_reads(s.storeReads);
  p->set_peer_fetches(s.peerFetches);
  p->set_peer_served(s.peerServed);
  p->set_evictions(s.evictions);
  p->set_bytes_in(s.bytesIn);
  p->set_bytes_out(s.bytesOut);
  p->set_store_bytes(s.storeBytes);
  p->set_reclaimed_pins(s.reclaimedPins);
  p->set_failed_loads(s.failedLoads);
  p->set_clients(s.clients);
  p->set_slots(s.slots);
  p->set_slots_used(s.slotsUsed);
  p->set_waiting_for_slot(s.waitingForSlot);
  p->set_prefetch_loads(s.prefetchLoads);
  p->set_prefetch_used(s.prefetchUsed);
  p->set_prefetch_skipped(s.prefetchSkipped);
  p->set_peer_wait_micros(s.peerWaitMicros);
  p->set_cache_bytes(s.cacheBytes);
  p->set_node(s.node);
  p->set_nodes(s.nodes);
}

DataServerStats fromProto(const pb::Stats& p) {
  DataServerStats s;
  s.hits = p.hits();
  s.misses = p.misses();
  s.loads = p.loads();
  s.storeReads = p.store_reads();
  s.peerFetches = p.peer_fetches();
  s.peerServed = p.peer_served();
  s.evictions = p.evictions();
  s.bytesIn = p.bytes_in();
  s.bytesOut = p.bytes_out();
  s.storeBytes = p.store_bytes();
  s.reclaimedPins = p.reclaimed_pins();
  s.failedLoads = p.failed_loads();
  s.clients = p.clients();
  s.slots = p.slots();
  s.slotsUsed = p.slots_used();
  s.waitingForSlot = p.waiting_for_slot();
  s.prefetchLoads = p.prefetch_loads();
  s.prefetchUsed = p.prefetch_used();
  s.prefetchSkipped = p.prefetch_skipped();
  s.peerWaitMicros = p.peer_wait_micros();
  s.cacheBytes = p.cache_bytes();
  s.node = p.node();
  s.nodes = p.nodes();
  return s;
}

// Who may call what: the node's workers, over the Unix socket (which only this server's user can
// open), call everything; over TCP, only peers and the master with the cluster secret, and only
// FetchChunks and GetStats.
grpc::Status localOnly(const grpc::ServerContext& ctx, const char* method) {
  if (ctx.peer().rfind("unix:", 0) == 0) return grpc::Status::OK;
  return grpc::Status(grpc::StatusCode::PERMISSION_DENIED,
                      std::string(method) + " is served only to the node's own workers, over its Unix socket");
}

class Service final : public pb::DataServer::Service {
 public:
  Service(DataServerCore& core, std::string secret) : core_(core), secret_(std::move(secret)) {}

  grpc::Status authenticated(const grpc::ServerContext& ctx) const {
    if (ctx.peer().rfind("unix:", 0) == 0 || hasCredentials(ctx, secret_)) return grpc::Status::OK;
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                        "a peer must present the cluster secret (brickray-dataserver / brickray-master --secret-file)");
  }

  grpc::Status Attach(grpc::ServerContext* ctx, grpc::ServerReaderWriter<pb::AttachReply, pb::AttachRequest>* stream) override {
    if (auto st = localOnly(*ctx, "Attach"); !st.ok()) return st;
    pb::AttachRequest req;
    if (!stream->Read(&req)) return grpc::Status(grpc::StatusCode::CANCELLED, "the client closed before attaching");
    auto c = core_.slots().attach(req.pid());
    if (!c) return toGrpc(c.error());
    pb::AttachReply reply;
    reply.set_client(int32_t(*c));
    reply.set_segment(core_.segment().name());
    reply.set_segment_bytes(core_.segment().header().segmentBytes);
    reply.set_store_path(core_.options().store);  // the node's own workers read it (--fetch store)
    reply.set_store_meta_json(core_.metaJson());
    reply.set_node(core_.options().node);
    reply.set_nodes(core_.options().nodes);
    reply.set_group(core_.group());
    reply.set_group_attributes_json(core_.groupAttributesJson());
    for (int k = 0; k < core_.levelCount(); ++k) {
      pb::StoreLevel* l = reply.add_levels();
      l->set_name(core_.level(k).name);
      l->set_meta_json(core_.level(k).metaJson);
      l->set_key_base(core_.level(k).keyBase);
    }
    if (stream->Write(reply)) {
      // The client sends nothing more: Read returns when it closes the stream, its process
      // dies (the socket closes) or the server shuts down.
      while (stream->Read(&req)) {
      }
    }
    core_.slots().detach(*c);
    return grpc::Status::OK;
  }

  grpc::Status Acquire(grpc::ServerContext* ctx, const pb::AcquireRequest* req, pb::AcquireReply* reply) override {
    if (auto st = localOnly(*ctx, "Acquire"); !st.ok()) return st;
    auto s = core_.slots().acquire(req->key(), uint32_t(req->client()));
    if (!s) return toGrpc(s.error());
    reply->set_slot(*s);
    return grpc::Status::OK;
  }

  grpc::Status GetGrid(grpc::ServerContext* ctx, const pb::GridRequest* req, pb::GridReply* reply) override {
    if (auto st = localOnly(*ctx, "GetGrid"); !st.ok()) return st;
    bool computed = false;
    auto g = core_.grid(req->timestep(), computed, req->level());
    if (!g) return toGrpc(g.error());
    reply->set_grid(g->data(), g->size());
    reply->set_computed(computed);
    return grpc::Status::OK;
  }

  grpc::Status FetchChunks(grpc::ServerContext* ctx, const pb::FetchRequest* req,
                           grpc::ServerWriter<pb::ChunkData>* writer) override {
    if (auto st = authenticated(*ctx); !st.ok()) return st;
    for (int64_t key : req->keys()) {
      if (ctx->IsCancelled()) return grpc::Status(grpc::StatusCode::CANCELLED, "fetch cancelled");
      pb::ChunkData out;
      out.set_key(key);
      if (key < 0 || key >= core_.keys()) {
        out.set_error("chunk key " + std::to_string(key) + " is outside the dataset");
        out.set_error_code(int(ErrorCode::kOutOfRange));
      } else {
        auto r = core_.chunks().serve(key, req->from_node());
        if (!r) {
          out.set_error(r.error().message);
          out.set_error_code(int(r.error().code));
        } else {
          out.set_data((*r)->data(), (*r)->size());
          out.set_missing((*r)->empty());
        }
      }
      if (!writer->Write(out)) return grpc::Status(grpc::StatusCode::CANCELLED, "the peer went away");
    }
    return grpc::Status::OK;
  }

  grpc::Status Prefetch(grpc::ServerContext* ctx, const pb::PrefetchRequest* req, pb::PrefetchReply* reply) override {
    if (auto st = localOnly(*ctx, "Prefetch"); !st.ok()) return st;
    std::vector<int64_t> keys(req->keys().begin(), req->keys().end());
    for (int64_t k : keys)
      if (k < 0 || k >= core_.keys())
        return toGrpc(outOfRange("brick key " + std::to_string(k) + " is outside the dataset (0 … " +
                                 std::to_string(core_.keys() - 1) + ")"));
    reply->set_queued(uint32_t(keys.size()));
    if (req->demand())
      core_.loadNow(std::move(keys));
    else
      core_.loadAhead(std::move(keys));
    return grpc::Status::OK;
  }

  grpc::Status GetStats(grpc::ServerContext* ctx, const pb::StatsRequest*, pb::Stats* reply) override {
    if (auto st = authenticated(*ctx); !st.ok()) return st;
    toProto(core_.stats(), reply);
    return grpc::Status::OK;
  }

 private:
  DataServerCore& core_;
  std::string secret_;
};


class Server final : public RpcServer {
 public:
  int tcpPort() const override { return port_; }
  DataServerCore& core() override { return *core_; }
  void shutdown() override {
    if (!server_) return;
    peers_->stop();  // a load waiting for a peer that is away must not hold the handlers
    server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(1));
    server_->Wait();
    server_.reset();
    std::error_code ec;
    std::filesystem::remove(socket_, ec);
  }
  ~Server() override { shutdown(); }

  std::unique_ptr<PeerChannels> peers_;
  std::unique_ptr<DataServerCore> core_;
  std::unique_ptr<Service> service_;
  std::unique_ptr<grpc::Server> server_;
  std::string socket_;
  int port_ = 0;
};

}  // namespace

Result<std::unique_ptr<RpcServer>> startDataServer(const DataServerOptions& options, const ServeOptions& serve) {
  if (serve.socket.empty()) return invalidArgument("--socket: a Unix-domain socket path is required");
  if (options.nodes > 1 && options.fetch == FetchMode::kPeer && serve.peers.size() != size_t(options.nodes))
    return invalidArgument("--peers: " + std::to_string(options.nodes) + " nodes need " + std::to_string(options.nodes) +
                           " addresses (one per node, in node order), got " + std::to_string(serve.peers.size()));
  if (!serve.listen.empty()) {
    if (Status st = requireTlsBeyondLoopback(serve.listen, "--listen"); !st) return st.error();
    if (serve.secret.empty() && !isLoopback(serve.listen))
      return invalidArgument("--listen " + serve.listen +
                             " is not a loopback address: peers there must authenticate, give --secret-file");
  }
  auto server = std::make_unique<Server>();
  server->peers_ = std::make_unique<PeerChannels>(serve.peers, serve.secret);
  PeerChannels* peers = server->peers_.get();
  const int self = options.node;
  auto core = DataServerCore::open(options, [peers, self](int node, const std::vector<int64_t>& keys, const auto& deliver) {
    return peers->fetch(node, keys, self, deliver);
  });
  if (!core) return core.error();
  server->core_ = std::move(core).value();
  server->service_ = std::make_unique<Service>(*server->core_, serve.secret);

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  std::error_code ec;
  if (std::filesystem::exists(serve.socket, ec)) std::filesystem::remove(serve.socket, ec);  // stale socket
  builder.AddListeningPort("unix:" + serve.socket, grpc::InsecureServerCredentials());
  if (!serve.listen.empty()) builder.AddListeningPort(serve.listen, listenCredentials(), &server->port_);
  configureServer(builder);
  builder.RegisterService(server->service_.get());
  server->server_ = builder.BuildAndStart();
  if (!server->server_ || (!serve.listen.empty() && server->port_ == 0))
    return unavailable(serve.listen.empty() ? "cannot listen on unix:" + serve.socket
                                            : listenFailure(serve.listen) + " (or on unix:" + serve.socket + ")");
  server->socket_ = serve.socket;
  // Only this user may connect to the node-local calls (the segment is 0600 too).
  if (chmod(serve.socket.c_str(), 0600) != 0)
    return unavailable("cannot restrict the socket " + serve.socket + " to its owner: " + std::strerror(errno));
  server->server_->GetHealthCheckService()->SetServingStatus(true);
  return std::unique_ptr<RpcServer>(std::move(server));
}

Result<DataServerStats> fetchStats(const std::string& address, const std::string& secret) {
  // One channel per address for the process: callers poll every frame.
  static std::mutex mutex;
  static std::map<std::string, std::shared_ptr<grpc::Channel>> channels;
  std::shared_ptr<grpc::Channel> channel;
  {
    std::lock_guard<std::mutex> lock(mutex);
    auto& c = channels[address];
    if (!c) c = makeChannel(address);
    channel = c;
  }
  auto stub = pb::DataServer::NewStub(channel);
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  addCredentials(ctx, secret);
  pb::Stats reply;
  const grpc::Status st = stub->GetStats(&ctx, pb::StatsRequest(), &reply);
  if (!st.ok()) return fromGrpc(st, "DataServer at " + address);
  return fromProto(reply);
}

}  // namespace brickray::dataserver

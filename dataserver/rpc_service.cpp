#include "dataserver/rpc_service.h"

// gRPC and protobuf before anything that may pull in OpenImageIO (TOOLCHAIN.md).
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>

#include "dataserver.grpc.pb.h"

#include <unistd.h>

#include <filesystem>
#include <map>
#include <mutex>

#include "proto/grpc_util.h"

namespace brickray::dataserver {

namespace {

namespace pb = brickray::v1;

class PeerChannels {
 public:
  explicit PeerChannels(std::vector<std::string> peers) : peers_(std::move(peers)), stubs_(peers_.size()) {}

  Status fetch(int node, const std::vector<int64_t>& keys, int fromNode,
               const std::function<void(int64_t, Result<std::vector<uint8_t>>)>& deliver) {
    if (node < 0 || size_t(node) >= peers_.size())
      return failedPrecondition("no --peers address for node " + std::to_string(node));
    pb::DataServer::Stub* stub = this->stub(node);
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
    pb::FetchRequest req;
    for (int64_t k : keys) req.add_keys(k);
    req.set_from_node(fromNode);
    auto reader = stub->FetchChunks(&ctx, req);
    pb::ChunkData chunk;
    while (reader->Read(&chunk)) {
      if (!chunk.error().empty())
        deliver(chunk.key(), Error{ErrorCode(chunk.error_code()), chunk.error()});
      else
        deliver(chunk.key(), std::vector<uint8_t>(chunk.data().begin(), chunk.data().end()));
    }
    const grpc::Status st = reader->Finish();
    if (!st.ok()) return fromGrpc(st, "node " + std::to_string(node) + " at " + peers_[size_t(node)]);
    return okStatus();
  }

 private:
  pb::DataServer::Stub* stub(int node) {
    std::lock_guard<std::mutex> lock(mutex_);
    auto& s = stubs_[size_t(node)];
    if (!s) s = pb::DataServer::NewStub(makeChannel(peers_[size_t(node)]));
    return s.get();
  }
  std::vector<std::string> peers_;
  std::mutex mutex_;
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
  s.cacheBytes = p.cache_bytes();
  s.node = p.node();
  s.nodes = p.nodes();
  return s;
}

class Service final : public pb::DataServer::Service {
 public:
  explicit Service(DataServerCore& core) : core_(core) {}

  grpc::Status Attach(grpc::ServerContext*, grpc::ServerReaderWriter<pb::AttachReply, pb::AttachRequest>* stream) override {
    pb::AttachRequest req;
    if (!stream->Read(&req)) return grpc::Status(grpc::StatusCode::CANCELLED, "the client closed before attaching");
    auto c = core_.slots().attach(req.pid());
    if (!c) return toGrpc(c.error());
    pb::AttachReply reply;
    reply.set_client(int32_t(*c));
    reply.set_segment(core_.segment().name());
    reply.set_segment_bytes(core_.segment().header().segmentBytes);
    reply.set_store_path(core_.options().store);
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

  grpc::Status Acquire(grpc::ServerContext*, const pb::AcquireRequest* req, pb::AcquireReply* reply) override {
    auto s = core_.slots().acquire(req->key(), uint32_t(req->client()));
    if (!s) return toGrpc(s.error());
    reply->set_slot(*s);
    return grpc::Status::OK;
  }

  grpc::Status GetGrid(grpc::ServerContext*, const pb::GridRequest* req, pb::GridReply* reply) override {
    bool computed = false;
    auto g = core_.grid(req->timestep(), computed, req->level());
    if (!g) return toGrpc(g.error());
    reply->set_grid(g->data(), g->size());
    reply->set_computed(computed);
    return grpc::Status::OK;
  }

  grpc::Status FetchChunks(grpc::ServerContext* ctx, const pb::FetchRequest* req,
                           grpc::ServerWriter<pb::ChunkData>* writer) override {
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

  grpc::Status Prefetch(grpc::ServerContext*, const pb::PrefetchRequest* req, pb::PrefetchReply* reply) override {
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

  grpc::Status GetStats(grpc::ServerContext*, const pb::StatsRequest*, pb::Stats* reply) override {
    toProto(core_.stats(), reply);
    return grpc::Status::OK;
  }

 private:
  DataServerCore& core_;
};

class Server final : public RpcServer {
 public:
  int tcpPort() const override { return port_; }
  DataServerCore& core() override { return *core_; }
  void shutdown() override {
    if (!server_) return;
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
  auto server = std::make_unique<Server>();
  server->peers_ = std::make_unique<PeerChannels>(serve.peers);
  PeerChannels* peers = server->peers_.get();
  const int self = options.node;
  auto core = DataServerCore::open(options, [peers, self](int node, const std::vector<int64_t>& keys, const auto& deliver) {
    return peers->fetch(node, keys, self, deliver);
  });
  if (!core) return core.error();
  server->core_ = std::move(core).value();
  server->service_ = std::make_unique<Service>(*server->core_);

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  std::error_code ec;
  if (std::filesystem::exists(serve.socket, ec)) std::filesystem::remove(serve.socket, ec);  // stale socket
  builder.AddListeningPort("unix:" + serve.socket, grpc::InsecureServerCredentials());
  if (!serve.listen.empty()) builder.AddListeningPort(serve.listen, grpc::InsecureServerCredentials(), &server->port_);
  configureServer(builder);
  builder.RegisterService(server->service_.get());
  server->server_ = builder.BuildAndStart();
  if (!server->server_ || (!serve.listen.empty() && server->port_ == 0))
    return unavailable(serve.listen.empty() ? "cannot listen on unix:" + serve.socket
                                            : listenFailure(serve.listen) + " (or on unix:" + serve.socket + ")");
  server->socket_ = serve.socket;
  server->server_->GetHealthCheckService()->SetServingStatus(true);
  return std::unique_ptr<RpcServer>(std::move(server));
}

Result<DataServerStats> fetchStats(const std::string& address) {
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
  pb::Stats reply;
  const grpc::Status st = stub->GetStats(&ctx, pb::StatsRequest(), &reply);
  if (!st.ok()) return fromGrpc(st, "DataServer at " + address);
  return fromProto(reply);
}

}  // namespace brickray::dataserver

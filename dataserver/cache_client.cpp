#include "dataserver/cache_client.h"

#include <grpcpp/grpcpp.h>

#include "dataserver.grpc.pb.h"

#include <unistd.h>

#include <condition_variable>
#include <mutex>
#include <thread>

#include "dataserver/rpc_service.h"
#include "proto/grpc_util.h"

namespace brickray::dataserver {

namespace pb = brickray::v1;

struct CacheClient::Rpc {
  std::string address;
  std::unique_ptr<pb::DataServer::Stub> stub;
  grpc::ClientContext attachContext;
  std::unique_ptr<grpc::ClientReaderWriter<pb::AttachRequest, pb::AttachReply>> attach;
  // Reads the Attach stream after the reply: its end means the DataServer is gone.
  std::thread watcher;
  mutable std::mutex mutex;
  mutable std::condition_variable cv;
  bool lost = false;
};

CacheClient::CacheClient() : rpc_(std::make_unique<Rpc>()) {}

CacheClient::~CacheClient() {
  if (rpc_ && rpc_->attach) {
    // Closing our side ends the server's handler, which ends the stream the watcher reads.
    rpc_->attach->WritesDone();
    if (rpc_->watcher.joinable()) rpc_->watcher.join();
    rpc_->attach->Finish();
  }
}

bool CacheClient::lost() const {
  std::lock_guard<std::mutex> lock(rpc_->mutex);
  return rpc_->lost;
}

bool CacheClient::waitLost(std::chrono::milliseconds timeout) const {
  std::unique_lock<std::mutex> lock(rpc_->mutex);
  return rpc_->cv.wait_for(lock, timeout, [&] { return rpc_->lost; });
}

bool CacheClient::alive(std::chrono::milliseconds timeout) {
  if (lost()) return false;
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + timeout);
  pb::Stats reply;
  if (!rpc_->stub->GetStats(&ctx, pb::StatsRequest(), &reply).ok()) return false;
  return !lost();
}

Result<std::unique_ptr<CacheClient>> CacheClient::connect(const std::string& socket, std::chrono::milliseconds wait) {
  std::unique_ptr<CacheClient> c(new CacheClient());
  c->rpc_->address = "unix:" + socket;
  auto channel = makeChannel(c->rpc_->address);
  if (!channel->WaitForConnected(std::chrono::system_clock::now() + wait))
    return unavailable("DataServer at " + c->rpc_->address + ": not reachable within " +
                       std::to_string(wait.count()) + " ms (is brickray-dataserver running with --socket " + socket +
                       "?)");
  c->rpc_->stub = pb::DataServer::NewStub(channel);
  c->rpc_->attach = c->rpc_->stub->Attach(&c->rpc_->attachContext);
  pb::AttachRequest req;
  req.set_pid(int32_t(getpid()));
  pb::AttachReply reply;
  if (!c->rpc_->attach->Write(req) || !c->rpc_->attach->Read(&reply)) {
    const grpc::Status st = c->rpc_->attach->Finish();
    c->rpc_->attach.reset();
    return fromGrpc(st, "DataServer at " + c->rpc_->address + ": attach");
  }
  auto seg = Segment::attach(reply.segment());
  if (!seg) return seg.error();
  c->segment_ = std::move(seg).value();
  c->client_ = uint32_t(reply.client());
  c->storePath_ = reply.store_path();
  c->metaJson_ = reply.store_meta_json();
  c->node_ = reply.node();
  c->nodes_ = reply.nodes();
  c->group_ = reply.group();
  c->groupAttributesJson_ = reply.group_attributes_json();
  for (const auto& l : reply.levels()) c->levels_.push_back({l.name(), l.meta_json(), l.key_base()});
  if (c->levels_.empty()) c->levels_.push_back({"", c->metaJson_, 0});
  Rpc* rpc = c->rpc_.get();
  rpc->watcher = std::thread([rpc] {
    pb::AttachReply ignored;
    while (rpc->attach->Read(&ignored)) {
    }
    std::lock_guard<std::mutex> lock(rpc->mutex);
    rpc->lost = true;
    rpc->cv.notify_all();
  });
  return c;
}

int32_t CacheClient::tryAcquire(int64_t key) {
  if (key < 0 || key >= segment_.keys()) return -1;
  const int32_t s = segment_.pinIfReady(key, client_);
  if (s >= 0) {
    ClientEntry& e = segment_.client(client_);
    e.hits.fetch_add(1, std::memory_order_relaxed);
    // The level whose keys hold `key` (levels_ are in key order, finest first).
    size_t level = 0;
    while (level + 1 < levels_.size() && levels_[level + 1].keyBase <= key) ++level;
    e.levelHits[std::min<size_t>(level, kStatLevels - 1)].fetch_add(1, std::memory_order_relaxed);
  }
  return s;
}

Result<int32_t> CacheClient::acquire(int64_t key) {
  if (const int32_t s = tryAcquire(key); s >= 0) return s;
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(120));
  pb::AcquireRequest req;
  req.set_client(int32_t(client_));
  req.set_key(key);
  pb::AcquireReply reply;
  const grpc::Status st = rpc_->stub->Acquire(&ctx, req, &reply);
  if (!st.ok()) return fromGrpc(st, "DataServer at " + rpc_->address);
  return reply.slot();
}

Result<std::vector<uint8_t>> CacheClient::grid(int64_t t, bool& computed, int level) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(600));
  pb::GridRequest req;
  req.set_timestep(t);
  req.set_level(level);
  pb::GridReply reply;
  const grpc::Status st = rpc_->stub->GetGrid(&ctx, req, &reply);
  if (!st.ok()) return fromGrpc(st, "DataServer at " + rpc_->address + ": grid of time step " + std::to_string(t) +
                                    (level > 0 ? " of level " + std::to_string(level) : ""));
  computed = reply.computed();
  return std::vector<uint8_t>(reply.grid().begin(), reply.grid().end());
}

Status CacheClient::prefetch(const std::vector<int64_t>& keys, bool demand) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  pb::PrefetchRequest req;
  for (int64_t k : keys) req.add_keys(k);
  req.set_demand(demand);
  pb::PrefetchReply reply;
  const grpc::Status st = rpc_->stub->Prefetch(&ctx, req, &reply);
  if (!st.ok()) return fromGrpc(st, "DataServer at " + rpc_->address + ": prefetch");
  return okStatus();
}

Result<DataServerStats> CacheClient::stats() { return fetchStats(rpc_->address); }

}  // namespace brickray::dataserver

// brickray_dataserver_bench: brick access latency through the DataServer (Google Benchmark).
//   SharedMemoryHit    a ready brick pinned and released by a worker process (no RPC)
//                      (the 16-slot node below)
//   StoreReadDecode    a 64³ chunk read from the store (page cache) and decoded, in process
//   LocalMiss          an Acquire that loads the brick from the local store (its neighbours'
//                      faces included), through the DataServer on its Unix socket
//   PeerFetch          the stored bytes of one 64³ chunk from its owner's DataServer over
//                      loopback TCP (FetchChunks), and PeerFetchDecode the same plus zstd decode
// Data: embryo 256³ uint8 from ../shared/data (procedural Marschner–Lobb 256³ when absent) and
// an incompressible random 256³ uint8 volume, both ingested with 64³ chunks into a temp folder.
// scripts/bench_dataserver.sh builds and runs it.
#include <benchmark/benchmark.h>

#include <grpcpp/grpcpp.h>

#include "dataserver.grpc.pb.h"

#include <signal.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <memory>
#include <random>

#include "common/brick.h"
#include "common/importer.h"
#include "dataserver/cache_client.h"
#include "dataserver/chunk_source.h"
#include "dataserver/ingest.h"
#include "proto/grpc_util.h"
#include "tests/support/process.h"

namespace {

using namespace brickray;
using namespace std::chrono_literals;
namespace fs = std::filesystem;
namespace pb = brickray::v1;

struct Dataset {
  std::string name, store;
  std::unique_ptr<test::PortReservation> port;  // held while the server runs
  std::string socket;
  std::unique_ptr<test::Process> server;  // node 0 of 2: owns about half the chunks
  std::vector<int64_t> owned;             // keys node 0 owns
};

std::string gTemp;
std::vector<std::unique_ptr<Dataset>> gData;
std::unique_ptr<test::Process> gMissServer;
std::string gMissSocket;
int64_t gMissKeys = 0;

class RandomSlabs final : public ingest::SlabSource {
 public:
  explicit RandomSlabs(int64_t n) {
    info_.dims = {n, n, n};
    info_.sourceType = VoxelType::kUInt8;
  }
  const VolumeInfo& info() const override { return info_; }
  std::string name() const override { return "random"; }
  Status readSlices(int64_t, int64_t z0, int64_t n, void* out) override {
    std::mt19937 rng(uint32_t(z0) + 1u);
    auto* p = static_cast<uint8_t*>(out);
    for (int64_t i = 0; i < n * info_.dims.x * info_.dims.y; ++i) p[i] = uint8_t(rng());
    return okStatus();
  }

 private:
  VolumeInfo info_;
};

bool setUp() {
  gTemp = (fs::temp_directory_path() / ("brickray-dsbench-" + std::to_string(getpid()))).string();
  fs::create_directories(gTemp);
  ingest::Options o;
  o.brick = 64;
  std::unique_ptr<ingest::SlabSource> first;
  const std::string embryo = std::string(BRICKRAY_DATA_DIR) + "/embryo/embryo_256x256x256_uint8.nhdr";
  std::string firstName = "embryo";
  if (fs::exists(embryo)) {
    auto v = loadVolume(embryo, {});
    if (!v) return false;
    first = ingest::volumeSource(std::make_shared<const Volume>(std::move(v).value()));
  } else {
    std::fprintf(stderr, "note: %s not found: procedural Marschner-Lobb 256^3 instead\n", embryo.c_str());
    first = std::move(ingest::proceduralSource("marschner-lobb", 256, VoxelType::kUInt8)).value();
    firstName = "marschner-lobb";
  }
  RandomSlabs random(256);
  for (auto [name, src] : {std::pair<std::string, ingest::SlabSource*>{firstName, first.get()}, {"random", &random}}) {
    auto d = std::make_unique<Dataset>();
    d->name = name;
    d->store = gTemp + "/" + name + ".zarr";
    if (!ingest::ingest({src}, d->store, o)) return false;
    d->port = std::make_unique<test::PortReservation>();
    d->socket = gTemp + "/" + name + ".sock";
    const std::string self = d->port->address();
    d->port->release();
    d->server = std::make_unique<test::Process>(
        test::binaryPath("brickray-dataserver"),
        std::vector<std::string>{"--store", d->store, "--socket", d->socket, "--cache-bytes", "64M", "--node", "0",
                                 "--nodes", "2", "--listen", self, "--peers", self + ",127.0.0.1:1"},
        gTemp + "/" + name + ".log");
    if (!d->server->waitForOutput(" ready: ", 20s)) return false;
    for (int64_t k = 0; k < 64; ++k)
      if (dataserver::ownerOf(k, 2) == 0) d->owned.push_back(k);
    gData.push_back(std::move(d));
  }
  // One node with a 16-slot cache over the first dataset: acquiring the 64 bricks in turn misses.
  gMissSocket = gTemp + "/miss.sock";
  gMissServer = std::make_unique<test::Process>(
      test::binaryPath("brickray-dataserver"),
      std::vector<std::string>{"--store", gData[0]->store, "--socket", gMissSocket, "--cache-bytes", "4456448"},
      gTemp + "/miss.log");
  gMissKeys = 64;
  return gMissServer->waitForOutput(" ready: ", 20s);
}

void SharedMemoryHit(benchmark::State& state) {
  auto c = dataserver::CacheClient::connect(gMissSocket);
  if (!c) {
    state.SkipWithError(c.error().message.c_str());
    return;
  }
  const int64_t key = 21;
  auto s = (*c)->acquire(key);  // the first acquire loads it
  if (!s) {
    state.SkipWithError(s.error().message.c_str());
    return;
  }
  (*c)->release(*s);
  for (auto _ : state) {
    auto r = (*c)->acquire(key);
    benchmark::DoNotOptimize((*c)->data(*r));
    (*c)->release(*r);
  }
  state.SetLabel(gData[0]->name);
}

void StoreReadDecode(benchmark::State& state) {
  Dataset& d = *gData[size_t(state.range(0))];
  auto reader = zarr::ArrayReader::open(d.store);
  size_t bytes = 0;
  int64_t i = 0;
  for (auto _ : state) {
    const int64_t k = i++ % 64;
    const std::vector<int64_t> idx{0, k / 16, (k / 4) % 4, k % 4};
    auto enc = reader->readEncoded(idx);
    auto dec = reader->decode(*enc, "bench");
    bytes += enc->size();
    benchmark::DoNotOptimize(dec->data());
  }
  state.counters["stored_bytes_per_chunk"] = double(bytes) / double(state.iterations());
  state.SetLabel(d.name);
}

void LocalMiss(benchmark::State& state) {
  auto c = dataserver::CacheClient::connect(gMissSocket);
  if (!c) {
    state.SkipWithError(c.error().message.c_str());
    return;
  }
  const auto before = (*c)->stats();
  int64_t i = 0;
  for (auto _ : state) {
    auto r = (*c)->acquire(i++ % gMissKeys);
    if (!r) {
      state.SkipWithError(r.error().message.c_str());
      return;
    }
    (*c)->release(*r);
  }
  const auto after = (*c)->stats();
  const double misses = double(after->misses - before->misses);
  state.counters["miss_share"] = misses / double(state.iterations());
  state.counters["loads_per_miss"] = misses > 0 ? double(after->loads - before->loads) / misses : 0.0;
  state.SetLabel(gData[0]->name + ", 16 slots");
}

void peerFetch(benchmark::State& state, bool decode) {
  Dataset& d = *gData[size_t(state.range(0))];
  auto stub = pb::DataServer::NewStub(makeChannel(d.port->address()));
  auto reader = zarr::ArrayReader::open(d.store);
  size_t bytes = 0;
  int64_t i = 0;
  for (auto _ : state) {
    const int64_t key = d.owned[size_t(i++) % d.owned.size()];
    grpc::ClientContext ctx;
    pb::FetchRequest req;
    req.add_keys(key);
    req.set_from_node(1);
    auto r = stub->FetchChunks(&ctx, req);
    pb::ChunkData chunk;
    while (r->Read(&chunk)) {
      bytes += chunk.data().size();
      if (decode) {
        auto dec = reader->decode(std::vector<uint8_t>(chunk.data().begin(), chunk.data().end()), "bench");
        benchmark::DoNotOptimize(dec->data());
      }
    }
    if (!r->Finish().ok()) {
      state.SkipWithError("FetchChunks failed");
      return;
    }
  }
  state.counters["stored_bytes_per_chunk"] = double(bytes) / double(state.iterations());
  state.SetLabel(d.name);
}

void PeerFetch(benchmark::State& state) { peerFetch(state, false); }
void PeerFetchDecode(benchmark::State& state) { peerFetch(state, true); }

}  // namespace

BENCHMARK(SharedMemoryHit)->UseRealTime();
BENCHMARK(StoreReadDecode)->Arg(0)->Arg(1)->UseRealTime()->Unit(benchmark::kMicrosecond);
BENCHMARK(LocalMiss)->UseRealTime()->Unit(benchmark::kMicrosecond);
BENCHMARK(PeerFetch)->Arg(0)->Arg(1)->UseRealTime()->Unit(benchmark::kMicrosecond);
BENCHMARK(PeerFetchDecode)->Arg(0)->Arg(1)->UseRealTime()->Unit(benchmark::kMicrosecond);

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (!setUp()) {
    std::fprintf(stderr, "error: could not set up the stores and DataServers under %s\n", gTemp.c_str());
    return 1;
  }
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  gMissServer.reset();
  gData.clear();
  std::error_code ec;
  fs::remove_all(gTemp, ec);
  return 0;
}

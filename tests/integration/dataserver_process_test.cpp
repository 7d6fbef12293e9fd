// The DataServer as processes: real brickray-dataserver processes, real worker-like client
// processes (brickray_cache_probe) attached over Unix sockets, real shared memory, real gRPC
// between DataServers on loopback, stores written by the real ingest.
#include <gtest/gtest.h>

#include <signal.h>
#include <sys/stat.h>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <regex>
#include <thread>

#include <grpcpp/grpcpp.h>

#include "dataserver.grpc.pb.h"

#include "common/brick.h"
#include "dataserver/chunk_source.h"
#include "dataserver/ingest.h"
#include "dataserver/rpc_service.h"
#include "proto/grpc_util.h"
#include "tests/support/process.h"
#include "tests/support/test_support.h"
#include "worker/render/store_brick_source.h"

namespace {

using namespace brickray;
using namespace std::chrono_literals;
namespace fs = std::filesystem;

// A uint8 volume with a value pattern that differs in every voxel of a brick and per step.
std::shared_ptr<const Volume> patternVolume(const Vec3l& dims, int64_t timesteps) {
  VolumeInfo info;
  info.dims = dims;
  info.timesteps = timesteps;
  info.sourceType = VoxelType::kUInt8;
  std::vector<std::vector<float>> steps;
  for (int64_t t = 0; t < timesteps; ++t) {
    std::vector<float> v(size_t(dims.x * dims.y * dims.z));
    for (int64_t z = 0; z < dims.z; ++z)
      for (int64_t y = 0; y < dims.y; ++y)
        for (int64_t x = 0; x < dims.x; ++x)
          v[size_t(x + dims.x * (y + dims.y * z))] = float((x * 7 + y * 13 + z * 29 + t * 101) % 251);
    steps.push_back(std::move(v));
  }
  return std::make_shared<const Volume>(info, std::move(steps));
}

std::string ingestStore(const std::shared_ptr<const Volume>& vol, int64_t brick, const std::string& name) {
  auto src = ingest::volumeSource(vol);
  ingest::Options o;
  o.brick = brick;
  const std::string store = test::tempDir() + "/" + name + ".zarr";
  auto r = ingest::ingest({src.get()}, store, o);
  EXPECT_TRUE(r.ok()) << (r.ok() ? "" : r.error().toString());
  return store;
}

// What the probe's checksum must be: the same bricks assembled in process by the store source.
std::string expectedChecksum(const std::string& store, int64_t first, int64_t count) {
  auto src = render::StoreBrickSource::open(store);
  EXPECT_TRUE(src.ok());
  auto reader = zarr::ArrayReader::open(store);
  auto vol = describeStore(reader->meta(), store);
  const BrickAssembler a(reader->meta(), *vol);
  uint64_t h = 1469598103934665603ull;
  for (int64_t k = first; k < first + count; ++k) {
    int64_t t;
    Vec3l c;
    a.decompose(k, t, c);
    const render::BrickView v = (*src)->brick(t, c);
    const auto* p = static_cast<const uint8_t*>(v.voxels);
    for (size_t i = 0; i < a.brickBytes(); ++i) h = (h ^ p[i]) * 1099511628211ull;
  }
  char buf[32];
  std::snprintf(buf, sizeof buf, "%016llx", (unsigned long long)h);
  return buf;
}

struct ProbeResult {
  std::string checksum;
  long long keys = -1, failed = -1;
  long rssBefore = 0, rssAfter = 0;
};

ProbeResult parseProbe(const std::string& out) {
  ProbeResult r;
  std::smatch m;
  const std::regex re("checksum ([0-9a-f]+) keys ([0-9]+) failed ([0-9]+) rss_anon_kb (-?[0-9]+) (-?[0-9]+)");
  if (std::regex_search(out, m, re)) {
    r.checksum = m[1];
    r.keys = std::stoll(m[2]);
    r.failed = std::stoll(m[3]);
    r.rssBefore = std::stol(m[4]);
    r.rssAfter = std::stol(m[5]);
  }
  return r;
}

class DataServerProc {
 public:
  DataServerProc(const std::string& store, const std::string& name, std::vector<std::string> extra)
      : socket_(test::tempDir() + "/" + name + ".sock") {
    std::vector<std::string> args{"--store", store, "--socket", socket_};
    args.insert(args.end(), extra.begin(), extra.end());
    proc_ = std::make_unique<test::Process>(test::binaryPath("brickray-dataserver"), args,
                                            test::tempDir() + "/" + name + ".log");
    ready_ = proc_->waitForOutput(" ready: ", 20s);
  }
  bool ready() const { return ready_; }
  const std::string& socket() const { return socket_; }
  test::Process& process() { return *proc_; }
  std::string shmName() const {
    std::smatch m;
    const std::string out = proc_->output();
    return std::regex_search(out, m, std::regex("shm (/[^)]+)\\)")) ? std::string(m[1]) : std::string();
  }
  dataserver::DataServerStats stats() const {
    auto s = dataserver::fetchStats("unix:" + socket_);
    EXPECT_TRUE(s.ok()) << (s.ok() ? "" : s.error().toString());
    return s.ok() ? *s : dataserver::DataServerStats{};
  }

 private:
  std::string socket_;
  std::unique_ptr<test::Process> proc_;
  bool ready_ = false;
};

std::unique_ptr<test::Process> probe(const std::string& mode, const std::string& socket, int64_t first, int64_t count,
                                     const std::string& name) {
  return std::make_unique<test::Process>(test::binaryPath("brickray_cache_probe"),
                                         std::vector<std::string>{mode, socket, std::to_string(first), std::to_string(count)},
                                         test::tempDir() + "/" + name + ".log");
}

TEST(DataServerProcess, TwoClientsShareOneCopyAndEachChunkIsDecodedOnce) {
  // 256³ uint8 in 32³ chunks: 512 bricks of 33³ voxels, 18.9 MB of bricks in a 32 MiB cache.
  const std::string store = ingestStore(patternVolume({256, 256, 256}, 1), 32, "two_clients");
  DataServerProc ds(store, "two_clients", {"--cache-bytes", "32M"});
  ASSERT_TRUE(ds.ready()) << ds.process().output();
  auto a = probe("read", ds.socket(), 0, 512, "two_clients_a");
  auto b = probe("read", ds.socket(), 0, 512, "two_clients_b");
  ASSERT_EQ(a->wait(120s), 0) << a->output();
  ASSERT_EQ(b->wait(120s), 0) << b->output();
  const ProbeResult ra = parseProbe(a->output()), rb = parseProbe(b->output());
  const std::string want = expectedChecksum(store, 0, 512);
  EXPECT_EQ(ra.checksum, want) << a->output();
  EXPECT_EQ(rb.checksum, want) << b->output();
  EXPECT_EQ(ra.failed, 0);
  EXPECT_EQ(rb.failed, 0);

  const auto st = ds.stats();
  EXPECT_EQ(st.loads, 512u) << "one decompression per unique brick, however many clients read it";
  EXPECT_EQ(st.storeReads, 512u);
  EXPECT_EQ(st.evictions, 0u);
  EXPECT_EQ(st.hits + st.misses, 1024u) << "every acquire is a shared-memory hit or one Acquire call";

  // Each client read 18.9 MB of bricks through its mapping without copying them: its private
  // (anonymous) memory grew by far less than that. The node holds the bricks once, in the segment.
  const long bricksKb = long(512 * 33 * 33 * 33 / 1024);
  EXPECT_LT(ra.rssAfter - ra.rssBefore, bricksKb / 8) << a->output();
  EXPECT_LT(rb.rssAfter - rb.rssBefore, bricksKb / 8) << b->output();
  struct stat sb {};
  ASSERT_EQ(stat(("/dev/shm" + ds.shmName()).c_str(), &sb), 0) << ds.shmName();
  EXPECT_LE(uint64_t(sb.st_blocks) * 512, (uint64_t(32) << 20) + (uint64_t(1) << 20))
      << "the segment holds the cache size (plus its tables), not a copy per client";
  EXPECT_GE(uint64_t(sb.st_blocks) * 512, uint64_t(512) * 36864) << "every brick is in the segment";

  ds.process().signal(SIGTERM);
  EXPECT_EQ(ds.process().wait(10s), 0);
  EXPECT_NE(ds.process().output().find("loads 512"), std::string::npos) << "stats on exit";
  EXPECT_FALSE(fs::exists("/dev/shm" + ds.shmName())) << "the segment is removed on exit";
}

TEST(DataServerProcess, ASigkilledClientsPinsAreReclaimed) {
  // 2 time steps of 16 bricks in a row (256×16×16, 16³ chunks): a brick needs itself and its
  // +x neighbour. 16 slots; the holder pins 15 of them.
  const std::string store = ingestStore(patternVolume({256, 16, 16}, 2), 16, "sigkill");
  DataServerProc ds(store, "sigkill", {"--cache-bytes", "131072"});
  ASSERT_TRUE(ds.ready()) << ds.process().output();
  ASSERT_EQ(ds.stats().slots, 16u);
  auto holder = probe("hold", ds.socket(), 0, 15, "sigkill_holder");
  ASSERT_TRUE(holder->waitForOutput("holding 15", 30s)) << holder->output();

  // Time step 1 needs two free slots at a time: with 15 pinned, the reader waits.
  auto reader = probe("read", ds.socket(), 16, 16, "sigkill_reader");
  ASSERT_TRUE(test::waitUntil([&] { return ds.stats().waitingForSlot == 1; }, 30s))
      << "the reader's Acquire never waited for a slot: " << reader->output();
  ASSERT_TRUE(reader->running()) << "the pins held the slots: " << reader->output();

  holder->signal(SIGKILL);
  ASSERT_EQ(reader->wait(20s), 0) << "no deadlock after the holder died: " << reader->output();
  const ProbeResult r = parseProbe(reader->output());
  EXPECT_EQ(r.failed, 0);
  EXPECT_EQ(r.checksum, expectedChecksum(store, 16, 16));
  const auto st = ds.stats();
  EXPECT_EQ(st.reclaimedPins, 15u);
  EXPECT_EQ(st.clients, 0u);
  EXPECT_TRUE(ds.process().running());
}

TEST(DataServerProcess, ACorruptChunkFailsItsBricksNamingTheKeyAndTheRestIsServed) {
  // 64³ in 16³ chunks (4³ bricks); chunk (z, y, x) = (1, 1, 1) is truncated. Bricks whose
  // voxels come from it: (1, 1, 1) itself and the 7 below it, (0|1, 0|1, 0|1).
  const std::string store = ingestStore(patternVolume({64, 64, 64}, 1), 16, "corrupt");
  {
    const std::string chunk = store + "/c/0/1/1/1";
    const auto size = fs::file_size(chunk);
    fs::resize_file(chunk, size / 2);
  }
  DataServerProc ds(store, "corrupt", {"--cache-bytes", "8M"});
  ASSERT_TRUE(ds.ready()) << ds.process().output();
  for (int round = 0; round < 2; ++round) {
    auto p = probe("read", ds.socket(), 0, 64, "corrupt_" + std::to_string(round));
    ASSERT_EQ(p->wait(60s), 0) << p->output();
    const std::string out = p->output();
    EXPECT_EQ(parseProbe(out).failed, 8) << out;
    for (int64_t key : {0, 1, 4, 5, 16, 17, 20, 21})
      EXPECT_NE(out.find("error " + std::to_string(key) + " "), std::string::npos) << "brick " << key << "\n" << out;
    std::smatch m;
    ASSERT_TRUE(std::regex_search(out, m, std::regex("error 21 ([^\n]*)")));
    EXPECT_NE(std::string(m[1]).find("c/0/1/1/1"), std::string::npos) << m[1];
  }
  EXPECT_TRUE(ds.process().running()) << "the DataServer keeps serving";
  EXPECT_GT(ds.stats().failedLoads, 0u);
}

// Three nodes on loopback. In peer mode each chunk is read from the store once in the whole
// cluster, by its owner; every other copy arrives from the owner. In store mode every node
// reads the store itself.
// A cluster secret in a file of mode 0600.
std::string secretFile(const std::string& name, const std::string& secret) {
  const std::string path = test::tempDir() + "/" + name;
  std::ofstream(path) << secret << "\n";
  fs::permissions(path, fs::perms::owner_read | fs::perms::owner_write);
  return path;
}

void runThreeNodes(bool peerMode) {
  const std::string name = peerMode ? "three_peer" : "three_store";
  const std::string store = ingestStore(patternVolume({128, 128, 128}, 1), 16, name);
  // Peers present the cluster secret to each other.
  const std::string secret = secretFile(name + ".secret", "three-node-secret");
  const int64_t keys = 512;
  test::PortReservation ports[3];  // held until the nodes start
  std::string peers;
  for (int i = 0; i < 3; ++i) peers += (i ? "," : "") + ports[i].address();
  for (auto& p : ports) p.release();
  std::vector<std::unique_ptr<DataServerProc>> nodes;
  for (int i = 0; i < 3; ++i)
    nodes.push_back(std::make_unique<DataServerProc>(
        store, name + std::to_string(i),
        std::vector<std::string>{"--cache-bytes", "8M", "--chunk-cache-bytes", "64M", "--node", std::to_string(i),
                                 "--nodes", "3", "--listen", ports[i].address(), "--peers", peers,
                                 "--fetch", peerMode ? "peer" : "store", "--secret-file", secret}));
  for (auto& n : nodes) ASSERT_TRUE(n->ready()) << n->process().output();
  std::vector<std::unique_ptr<test::Process>> probes;
  for (int i = 0; i < 3; ++i) probes.push_back(probe("read", nodes[size_t(i)]->socket(), 0, keys, name + "_probe" + std::to_string(i)));
  const std::string want = expectedChecksum(store, 0, keys);
  for (auto& p : probes) {
    ASSERT_EQ(p->wait(120s), 0) << p->output();
    EXPECT_EQ(parseProbe(p->output()).checksum, want) << p->output();
  }
  uint64_t reads = 0, fetched = 0, served = 0, in = 0, out = 0;
  for (int i = 0; i < 3; ++i) {
    const auto st = nodes[size_t(i)]->stats();
    uint64_t owned = 0;
    for (int64_t k = 0; k < keys; ++k) owned += dataserver::ownerOf(k, 3) == i;
    if (peerMode) {
      EXPECT_EQ(st.storeReads, owned) << "node " << i << " reads exactly the chunks it owns";
      EXPECT_EQ(st.peerFetches, uint64_t(keys) - owned) << "node " << i << " fetches every other chunk once";
    } else {
      EXPECT_EQ(st.storeReads, uint64_t(keys)) << "node " << i;
      EXPECT_EQ(st.peerFetches, 0u);
    }
    EXPECT_EQ(st.loads, uint64_t(keys)) << "node " << i << " decodes each chunk once";
    reads += st.storeReads;
    fetched += st.peerFetches;
    served += st.peerServed;
    in += st.bytesIn;
    out += st.bytesOut;
  }
  if (peerMode) {
    EXPECT_EQ(reads, uint64_t(keys)) << "each brick read from the store exactly once cluster-wide";
    EXPECT_EQ(fetched, uint64_t(2 * keys));
    EXPECT_EQ(served, fetched);
    EXPECT_EQ(in, out);
    EXPECT_GT(in, 0u);
  }
}

TEST(DataServerProcess, ThreeNodesReadEachChunkFromTheStoreOnceAndFetchTheRestFromOwners) { runThreeNodes(true); }
TEST(DataServerProcess, ThreeNodesInStoreModeEachReadTheStore) { runThreeNodes(false); }

// Over TCP a DataServer serves only peers with the cluster secret, and only FetchChunks and
// GetStats; the node-local calls (Attach and the rest) are refused there, so no stranger can
// read chunks or take the segment's client slots. The Unix socket is its owner's only.
TEST(DataServerProcess, TcpCallersNeedTheClusterSecretAndNodeLocalCallsStayOnTheSocket) {
  const std::string store = ingestStore(patternVolume({32, 32, 32}, 1), 16, "auth_ds");
  test::PortReservation port;
  const std::string address = port.address();
  port.release();
  DataServerProc ds(store, "auth_ds",
                    {"--listen", address, "--secret-file", secretFile("auth_ds.secret", "the-cluster-secret")});
  ASSERT_TRUE(ds.ready()) << ds.process().output();
  EXPECT_EQ(fs::status(ds.socket()).permissions() & fs::perms::all, fs::perms::owner_read | fs::perms::owner_write);
  namespace pb = ::brickray::v1;
  auto stub = pb::DataServer::NewStub(makeChannel(address));
  auto fetch = [&](const std::string& secret, int& chunks) {
    grpc::ClientContext ctx;
    addCredentials(ctx, secret);
    pb::FetchRequest req;
    for (int64_t k = 0; k < 8; ++k) req.add_keys(k);
    auto reader = stub->FetchChunks(&ctx, req);
    pb::ChunkData chunk;
    chunks = 0;
    while (reader->Read(&chunk)) chunks += chunk.error().empty() && !chunk.data().empty();
    return reader->Finish();
  };
  int chunks = 0;
  grpc::Status st = fetch("", chunks);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::UNAUTHENTICATED) << st.error_message();
  EXPECT_NE(st.error_message().find("cluster secret"), std::string::npos) << st.error_message();
  EXPECT_EQ(chunks, 0);
  st = fetch("a-guess", chunks);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_EQ(chunks, 0);
  st = fetch("the-cluster-secret", chunks);
  EXPECT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(chunks, 8);
  auto anonymousStats = dataserver::fetchStats(address);
  ASSERT_FALSE(anonymousStats.ok());
  EXPECT_EQ(anonymousStats.error().code, ErrorCode::kUnauthenticated);
  EXPECT_TRUE(dataserver::fetchStats(address, "the-cluster-secret").ok());
  // Attach over TCP, even with the secret: refused, and no client slot is taken.
  for (int i = 0; i < 70; ++i) {
    grpc::ClientContext ctx;
    addCredentials(ctx, "the-cluster-secret");
    auto attach = stub->Attach(&ctx);
    pb::AttachRequest req;
    req.set_pid(1);
    attach->Write(req);
    pb::AttachReply reply;
    EXPECT_FALSE(attach->Read(&reply));
    const grpc::Status a = attach->Finish();
    ASSERT_EQ(a.error_code(), grpc::StatusCode::PERMISSION_DENIED) << a.error_message();
  }
  grpc::ClientContext actx;
  pb::AcquireRequest areq;
  areq.set_key(0);
  pb::AcquireReply arep;
  EXPECT_EQ(stub->Acquire(&actx, areq, &arep).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(ds.stats().clients, 0u);
  // The node's own workers still attach over the socket and read every brick.
  auto p = probe("read", ds.socket(), 0, 8, "auth_ds_probe");
  ASSERT_EQ(p->wait(60s), 0) << p->output();
  EXPECT_EQ(parseProbe(p->output()).checksum, expectedChecksum(store, 0, 8));
}

TEST(DataServerProcess, BadOptionsAreNamed) {
  const std::string store = ingestStore(patternVolume({32, 32, 32}, 1), 16, "bad_options");
  struct Case {
    std::vector<std::string> args;
    std::string expect;
  } cases[] = {
      {{"--store", store, "--socket", test::tempDir() + "/x.sock", "--cache-bytes", "12K"}, "--cache-bytes 12288 holds 1 bricks"},
      {{"--store", store, "--socket", test::tempDir() + "/x.sock", "--cache-bytes", "lots"}, "--cache-bytes 'lots' is not a size"},
      {{"--store", test::tempDir() + "/none.zarr", "--socket", test::tempDir() + "/x.sock"}, "none.zarr"},
      {{"--store", store, "--socket", test::tempDir() + "/x.sock", "--nodes", "2", "--node", "0"}, "--peers: 2 nodes need 2 addresses"},
      {{"--store", store, "--socket", test::tempDir() + "/x.sock", "--nodes", "2", "--node", "2", "--fetch", "store"}, "--node 2 is not an index"},
  };
  for (const auto& c : cases) {
    test::Process p(test::binaryPath("brickray-dataserver"), c.args, test::tempDir() + "/bad.log");
    EXPECT_GT(p.wait(20s), 0);
    EXPECT_NE(p.output().find(c.expect), std::string::npos) << p.output();
  }
}

}  // namespace

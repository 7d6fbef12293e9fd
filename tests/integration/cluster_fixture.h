// The cluster fixture of the integration tests: M DataServers, one master and N workers as
// real processes on loopback (Cluster), the embryo stores they serve, single-process
// references and frame decoding. Shared by cluster_test.cpp and lod_cluster_test.cpp.
#pragma once

#include <gtest/gtest.h>

// gRPC before anything that may include OpenImageIO (TOOLCHAIN.md).
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>

#include "master.grpc.pb.h"

#include <nlohmann/json.hpp>
#include <signal.h>
#include <sys/mman.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <future>
#include <memory>
#include <sstream>
#include <thread>

#include "common/image_io.h"
#include "common/scene.h"
#include "common/volume.h"
#include "common/tile_planes.h"
#include "dataserver/ingest.h"
#include "dataserver/rpc_service.h"
#include "master/master_client.h"
#include "proto/grpc_util.h"
#include "tests/support/process.h"
#include "tests/support/test_support.h"
#include "worker/render/renderer.h"
#include "worker/render/store_brick_source.h"

namespace brickray::test::cluster {

using namespace std::chrono_literals;
using json = nlohmann::json;

// The embryo (256³ uint8) ingested to `out` in 32³ chunks with `levels` (ingest::Options).
inline std::string ingestEmbryo(const std::string& out, int levels) {
  auto src = ingest::nrrdSource(test::dataPath("embryo/embryo_256x256x256_uint8.nhdr"), nullptr);
  if (!src) {
    ADD_FAILURE() << src.error().toString();
    return out;
  }
  ingest::Options o;
  o.brick = 32;
  o.levels = levels;
  auto sum = ingest::ingest({src->get()}, out, o);
  if (!sum) ADD_FAILURE() << sum.error().toString();
  return out;
}

// A procedural sphere (uint8, world [-1, 1]³) ingested to `out` in 16³ chunks; no real data
// needed. Returns false (with a failure recorded) when it could not be written.
inline bool ingestSphere(const std::string& out, int64_t size) {
  auto src = ingest::proceduralSource("sphere", size, VoxelType::kUInt8);
  EXPECT_TRUE(src.ok()) << src.error().toString();
  if (!src) return false;
  ingest::Options o;
  o.brick = 16;
  auto r = ingest::ingest({src->get()}, out, o);
  EXPECT_TRUE(r.ok()) << r.error().toString();
  return r.ok();
}

// A scene of such a sphere: the whole ball in view, `size`² pixels, `render` as given.
inline json sphereScene(const std::string& volumePath, int size, const json& render) {
  return {{"volume", {{"path", volumePath}}},
          {"camera", {{"eye", {3, 2.5, 2}}, {"lookAt", {0, 0, 0}}, {"up", {0, 0, 1}}}},
          {"image", {{"width", size}, {"height", size}}},
          {"render", render}};
}

// The embryo as a single-level store, ingested once per test process.
inline const std::string& embryoStore() {
  static const std::string store = ingestEmbryo(test::tempDir() + "/embryo.zarr", 1);
  return store;
}

// scripts/scenes/embryo_MODE.json at width x height on the test store.
inline std::string sceneJson(const std::string& mode, int width, int height, const json& extra = json::object()) {
  std::ifstream in(test::sourceDir() + "/scripts/scenes/embryo_" + mode + ".json");
  std::stringstream text;
  text << in.rdbuf();
  json j = json::parse(text.str());
  j["volume"]["path"] = embryoStore();
  j["image"] = {{"width", width}, {"height", height}};
  j.merge_patch(extra);
  return j.dump();
}

// The single-process render of a scene (the store read in process). It must show something:
// two blank frames would compare equal. An empty image (which no frame equals) on failure.
inline Image reference(const Scene& scene) {
  auto source = render::StoreBrickSource::open(embryoStore());
  if (!source) {
    ADD_FAILURE() << source.error().toString();
    return {};
  }
  auto frame = render::renderFrame(scene, **source, {});
  if (!frame) {
    ADD_FAILURE() << frame.error().toString();
    return {};
  }
  test::expectNonTrivial(frame->image, std::string("the single-process reference (") + renderModeName(scene.mode) + ")");
  return frame->image;
}

inline Image reference(const std::string& sceneText) {
  auto scene = parseScene(sceneText, "");
  if (!scene) {
    ADD_FAILURE() << scene.error().toString();
    return {};
  }
  return reference(*scene);
}

// The single-process render of frame i of an n-frame orbit of the scene.
inline Image orbitReference(const Scene& scene, int i, int n) {
  Scene view = scene;
  view.camera = orbitCamera(scene.camera, i, n);
  return reference(view);
}

inline Image decode(const master::ClientFrame& f) {
  Image image(f.width, f.height);
  EXPECT_EQ(f.encoding, master::FrameEncoding::kRawZstd);
  EXPECT_TRUE(decodePlanes(f.image.data(), f.image.size(), PixelRect{0, 0, f.width, f.height}, f.hasValue, image).ok());
  return image;
}

inline void expectSame(const Image& frame, const Image& reference, const std::string& what) {
  test::expectSameImage(frame, reference, what);
}

// M DataServers (peer fetch), one master and N workers with one thread each. Every port is
// reserved (test::PortReservation) until the server that binds it starts (servers bind without
// SO_REUSEPORT); a restarted master binds its port again.
class Cluster {
 public:
  Cluster(int nodes, int workers, std::vector<std::string> masterArgs = {}, int tile = 32,
          const std::string& store = embryoStore(), const std::string& cacheBytes = "64M")
      : nodes_(nodes) {
    static int serial = 0;
    prefix_ = test::tempDir() + "/c" + std::to_string(++serial);
    std::string peers;
    for (int i = 0; i < nodes; ++i) {
      ports_.emplace_back();
      peers += (i ? "," : "") + ports_.back().address();
      dataserverAddresses_.push_back(ports_.back().address());
    }
    for (auto& p : ports_) p.release();
    for (int i = 0; i < nodes; ++i) {
      sockets_.push_back(prefix_ + "-node" + std::to_string(i) + ".sock");
      dataserverArgs_.push_back({"--store", store, "--socket", sockets_.back(), "--cache-bytes", cacheBytes, "--node",
                                 std::to_string(i), "--nodes", std::to_string(nodes), "--listen",
                                 dataserverAddresses_[size_t(i)], "--peers", peers, "--shm-name",
                                 "/brickray-test-" + std::to_string(getpid()) + "-" + std::to_string(serial) + "-" +
                                     std::to_string(i)});
      dataservers_.push_back(std::make_unique<test::Process>(test::binaryPath("brickray-dataserver"),
                                                             dataserverArgs_.back(),
                                                             prefix_ + "-ds" + std::to_string(i) + ".log"));
    }
    for (auto& d : dataservers_) EXPECT_TRUE(d->waitForOutput(" ready: ", 20s)) << d->output();
    ports_.emplace_back();
    address_ = ports_.back().address();
    ports_.emplace_back();
    workerAddress_ = ports_.back().address();
    std::vector<std::string> args{"--data",        store, "--listen", address_, "--worker-listen", workerAddress_,
                                  "--tile",        std::to_string(tile), "--dataservers", peers};
    args.insert(args.end(), masterArgs.begin(), masterArgs.end());
    masterArgs_ = args;
    ports_[ports_.size() - 2].release();
    ports_.back().release();
    master_ = std::make_unique<test::Process>(test::binaryPath("brickray-master"), args, prefix_ + "-master.log");
    EXPECT_TRUE(master_->waitForOutput("master ready: ", 20s)) << master_->output();
    for (int j = 0; j < workers; ++j) addWorker();
    auto c = master::MasterClient::connect(address_);
    EXPECT_TRUE(c.ok()) << c.error().toString();
    if (c) client_ = std::move(c).value();
    waitForWorkers(workers);
  }

  // Starts worker j (named wJ) on node j mod M and waits until it is connected.
  test::Process& addWorker() {
    const int j = int(workers_.size());
    workers_.push_back(std::make_unique<test::Process>(
        test::binaryPath("brickray-worker"),
        std::vector<std::string>{"--master", workerAddress_, "--dataserver", sockets_[size_t(j % nodes_)], "--threads", "1",
                                 "--name", "w" + std::to_string(j)},
        prefix_ + "-w" + std::to_string(j) + ".log"));
    EXPECT_TRUE(workers_.back()->waitForOutput(" ready: ", 20s)) << workers_.back()->output();
    return *workers_.back();
  }

  // Starts a worker that takes up to `capacity` tiles and never answers
  // (tests/tools/stall_worker.cpp); its log says "took N tile(s)".
  test::Process& addStallWorker(const std::string& name, int capacity) {
    stallers_.push_back(std::make_unique<test::Process>(
        test::binaryPath("brickray_stall_worker"), std::vector<std::string>{workerAddress_, std::to_string(capacity), name},
        prefix_ + "-" + name + ".log"));
    EXPECT_TRUE(stallers_.back()->waitForOutput("welcome", 20s)) << stallers_.back()->output();
    return *stallers_.back();
  }

  void waitForWorkers(size_t n) {
    const bool seen = test::waitUntil(
        [&] {
          auto st = client_->status();
          return st && st->workers.size() == n;
        },
        20s);
    if (!seen) ADD_FAILURE() << "the master never saw " << n << " worker(s)";
  }

  uint64_t tilesDoneBy(const std::string& name) {
    auto st = client_->status();
    if (!st) return 0;
    for (const auto& w : st->workers)
      if (w.name == name) return w.tilesDone;
    return 0;
  }

  // The state of the master's only session (as GetStatus reports it).
  master::SessionStatus session() {
    auto st = client_->status();
    EXPECT_TRUE(st.ok());
    EXPECT_TRUE(st && st->sessionInfo.size() == 1) << "expected one session";
    return st && st->sessionInfo.size() == 1 ? st->sessionInfo[0] : master::SessionStatus{};
  }

  // Waits until the only session has received `requests` frame requests and has nothing left
  // to render; returns its state.
  master::SessionStatus waitForSettledSession(uint64_t requests, std::chrono::milliseconds timeout) {
    master::SessionStatus s;
    const bool settled = test::waitUntil(
        [&] {
          auto st = client_->status();
          if (!st || st->sessionInfo.size() != 1) return false;
          s = st->sessionInfo[0];
          return s.requests == requests && s.settled();
        },
        timeout);
    EXPECT_TRUE(settled) << "the session never settled: " << s.requests << " requests, " << s.rendering
                         << " rendering, pending " << s.pending;
    return s;
  }

  // SIGKILLs the master and starts a new one on the same port (the workers reconnect).
  void restartMaster() {
    master_->signal(SIGKILL);
    master_->wait(5s);
    master_ = std::make_unique<test::Process>(test::binaryPath("brickray-master"), masterArgs_, prefix_ + "-master2.log");
    EXPECT_TRUE(master_->waitForOutput("master ready: ", 20s)) << master_->output();
  }

  // SIGKILLs node i's DataServer (its segment stays behind, as after a crash, until
  // startDataServer(i) or the test removes it: removeSegment(i)).
  void killDataServer(int i) {
    dataservers_[size_t(i)]->signal(SIGKILL);
    dataservers_[size_t(i)]->wait(5s);
  }
  void removeSegment(int i) { shm_unlink(dataserverArgs_[size_t(i)].back().c_str()); }
  // Starts node i's DataServer again with the same socket, port and segment name.
  void startDataServer(int i) {
    dataservers_[size_t(i)] = std::make_unique<test::Process>(
        test::binaryPath("brickray-dataserver"), dataserverArgs_[size_t(i)],
        prefix_ + "-ds" + std::to_string(i) + "-again.log");
    EXPECT_TRUE(dataservers_[size_t(i)]->waitForOutput(" ready: ", 20s)) << dataservers_[size_t(i)]->output();
  }

  master::MasterClient& client() { return *client_; }
  const std::string& address() const { return address_; }              // clients' port
  const std::string& workerAddress() const { return workerAddress_; }  // workers' port
  test::Process& worker(int j) { return *workers_[size_t(j)]; }
  test::Process& masterProcess() { return *master_; }
  test::Process& dataserverProcess(int i) { return *dataservers_[size_t(i)]; }
  const std::string& socket(int node) const { return sockets_[size_t(node)]; }
  const std::string& dataserverAddress(int node) const { return dataserverAddresses_[size_t(node)]; }

 private:
  int nodes_;
  std::string prefix_, address_, workerAddress_;
  std::vector<test::PortReservation> ports_;
  std::vector<std::string> sockets_, masterArgs_, dataserverAddresses_;
  std::vector<std::vector<std::string>> dataserverArgs_;
  std::vector<std::unique_ptr<test::Process>> dataservers_, workers_, stallers_;
  std::unique_ptr<test::Process> master_;
  std::unique_ptr<master::MasterClient> client_;
};

// A session on `text` that asks for raw float frames (the master's error when it refused).
inline Result<std::unique_ptr<master::MasterSession>> rawSession(Cluster& c, const std::string& text,
                                                          const std::string& dataset = "embryo") {
  auto s = c.client().openSession();
  if (!s) return s.error();
  if (auto v = (*s)->updateScene(dataset, text); !v) return v.error();
  if (auto q = (*s)->setQuality(master::FrameEncoding::kRawZstd, 0); !q) return q.error();
  return s;
}

inline master::ClientFrame renderVia(Cluster& c, const std::string& scene) {
  auto f = c.client().renderFrame("embryo", scene, master::FrameEncoding::kRawZstd);
  EXPECT_TRUE(f.ok()) << f.error().toString();
  return f ? *f : master::ClientFrame{};
}

}  // namespace brickray::test::cluster

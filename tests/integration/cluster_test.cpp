// The cluster as real processes on loopback: DataServers, one master and workers, driven by
// clients through the Master service. Every frame equals the single-process render of the
// same scene, bit for bit, whatever the number of workers and nodes, also when a worker dies
// in the middle of a frame; sessions are isolated; bad messages are named and survived.
#include <gtest/gtest.h>

// gRPC before anything that may include OpenImageIO (TOOLCHAIN.md).
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>

#include "master.grpc.pb.h"

#include <nlohmann/json.hpp>
#include <signal.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <future>
#include <memory>
#include <regex>
#include <sstream>
#include <thread>

#include "common/image_io.h"
#include "common/scene.h"
#include "common/tile_planes.h"
#include "dataserver/ingest.h"
#include "master/master_client.h"
#include "proto/grpc_util.h"
#include "tests/support/process.h"
#include "tests/support/test_support.h"
#include "worker/render/renderer.h"
#include "worker/render/store_brick_source.h"

namespace {

using namespace brickray;
using namespace std::chrono_literals;
using json = nlohmann::json;

// The embryo (256³ uint8) as a store of 32³ chunks, ingested once per test process.
const std::string& embryoStore() {
  static const std::string store = [] {
    const std::string out = test::tempDir() + "/embryo.zarr";
    auto src = ingest::nrrdSource(test::dataPath("embryo/embryo_256x256x256_uint8.nhdr"), nullptr);
    EXPECT_TRUE(src.ok()) << src.error().toString();
    ingest::Options o;
    o.brick = 32;
    auto sum = ingest::ingest({src->get()}, out, o);
    EXPECT_TRUE(sum.ok()) << sum.error().toString();
    return out;
  }();
  return store;
}

// scripts/scenes/embryo_MODE.json at width x height on the test store.
std::string sceneJson(const std::string& mode, int width, int height, const json& extra = json::object()) {
  std::ifstream in(test::sourceDir() + "/scripts/scenes/embryo_" + mode + ".json");
  std::stringstream text;
  text << in.rdbuf();
  json j = json::parse(text.str());
  j["volume"]["path"] = embryoStore();
  j["image"] = {{"width", width}, {"height", height}};
  j.merge_patch(extra);
  return j.dump();
}

// The single-process render of a scene (the store read in process).
Image reference(const Scene& scene) {
  auto source = render::StoreBrickSource::open(embryoStore());
  EXPECT_TRUE(source.ok());
  auto frame = render::renderFrame(scene, **source, {});
  EXPECT_TRUE(frame.ok());
  return frame->image;
}

Image reference(const std::string& sceneText) {
  auto scene = parseScene(sceneText, "");
  EXPECT_TRUE(scene.ok()) << scene.error().toString();
  return reference(*scene);
}

// The single-process render of frame i of an n-frame orbit of the scene.
Image orbitReference(const Scene& scene, int i, int n) {
  Scene view = scene;
  view.camera = orbitCamera(scene.camera, i, n);
  return reference(view);
}

Image decode(const master::ClientFrame& f) {
  Image image(f.width, f.height);
  EXPECT_EQ(f.encoding, master::FrameEncoding::kRawZstd);
  EXPECT_TRUE(decodePlanes(f.image.data(), f.image.size(), PixelRect{0, 0, f.width, f.height}, f.hasValue, image).ok());
  return image;
}

void expectSame(const Image& a, const Image& b, const std::string& what) {
  ASSERT_EQ(a.width, b.width) << what;
  ASSERT_EQ(a.height, b.height) << what;
  EXPECT_EQ(0, std::memcmp(a.rgba.data(), b.rgba.data(), a.rgba.size() * 4)) << what << ": colour differs";
  EXPECT_EQ(0, std::memcmp(a.depth.data(), b.depth.data(), a.depth.size() * 4)) << what << ": depth differs";
  ASSERT_EQ(a.value.size(), b.value.size()) << what;
  EXPECT_EQ(0, std::memcmp(a.value.data(), b.value.data(), a.value.size() * 4)) << what << ": value differs";
}

// M DataServers (peer fetch), one master and N workers with one thread each.
class Cluster {
 public:
  Cluster(int nodes, int workers, std::vector<std::string> masterArgs = {}, int tile = 32,
          const std::string& store = embryoStore())
      : nodes_(nodes) {
    static int serial = 0;
    prefix_ = test::tempDir() + "/c" + std::to_string(++serial);
    std::vector<int> ports;
    std::string peers;
    for (int i = 0; i < nodes; ++i) {
      ports.push_back(test::freePort());
      peers += (i ? "," : "") + std::string("127.0.0.1:") + std::to_string(ports.back());
    }
    std::string dataservers = peers;
    for (int p : ports) dataserverAddresses_.push_back("127.0.0.1:" + std::to_string(p));
    for (int i = 0; i < nodes; ++i) {
      sockets_.push_back(prefix_ + "-node" + std::to_string(i) + ".sock");
      dataservers_.push_back(std::make_unique<test::Process>(
          test::binaryPath("brickray-dataserver"),
          std::vector<std::string>{"--store", store, "--socket", sockets_.back(), "--cache-bytes", "64M",
                                   "--node", std::to_string(i), "--nodes", std::to_string(nodes), "--listen",
                                   "127.0.0.1:" + std::to_string(ports[size_t(i)]), "--peers", peers},
          prefix_ + "-ds" + std::to_string(i) + ".log"));
    }
    for (auto& d : dataservers_) EXPECT_TRUE(d->waitForOutput(" ready: ", 20s)) << d->output();
    std::vector<std::string> args{"--data", store, "--listen", "127.0.0.1:0", "--tile", std::to_string(tile),
                                  "--dataservers", dataservers};
    args.insert(args.end(), masterArgs.begin(), masterArgs.end());
    masterArgs_ = args;
    master_ = std::make_unique<test::Process>(test::binaryPath("brickray-master"), args, prefix_ + "-master.log");
    EXPECT_TRUE(master_->waitForOutput("master ready: ", 20s)) << master_->output();
    std::smatch m;
    const std::string out = master_->output();
    if (std::regex_search(out, m, std::regex("listening on (127\\.0\\.0\\.1:[0-9]+)"))) address_ = m[1];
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
        std::vector<std::string>{"--master", address_, "--dataserver", sockets_[size_t(j % nodes_)], "--threads", "1",
                                 "--name", "w" + std::to_string(j)},
        prefix_ + "-w" + std::to_string(j) + ".log"));
    EXPECT_TRUE(workers_.back()->waitForOutput(" ready: ", 20s)) << workers_.back()->output();
    return *workers_.back();
  }

  void waitForWorkers(size_t n) {
    for (int i = 0; i < 200; ++i) {
      auto st = client_->status();
      if (st && st->workers.size() == n) return;
      std::this_thread::sleep_for(50ms);
    }
    ADD_FAILURE() << "the master never saw " << n << " worker(s)";
  }

  uint64_t tilesDoneBy(const std::string& name) {
    auto st = client_->status();
    if (!st) return 0;
    for (const auto& w : st->workers)
      if (w.name == name) return w.tilesDone;
    return 0;
  }

  // SIGKILLs the master and starts a new one on the same port (the workers reconnect).
  void restartMaster() {
    master_->signal(SIGKILL);
    master_->wait(5s);
    const std::string port = address_.substr(address_.rfind(':') + 1);
    std::vector<std::string> args = masterArgs_;
    for (size_t i = 0; i + 1 < args.size(); ++i)
      if (args[i] == "--listen") args[i + 1] = "127.0.0.1:" + port;
    master_ = std::make_unique<test::Process>(test::binaryPath("brickray-master"), args, prefix_ + "-master2.log");
    EXPECT_TRUE(master_->waitForOutput("master ready: ", 20s)) << master_->output();
  }

  master::MasterClient& client() { return *client_; }
  const std::string& address() const { return address_; }
  test::Process& worker(int j) { return *workers_[size_t(j)]; }
  test::Process& masterProcess() { return *master_; }
  const std::string& socket(int node) const { return sockets_[size_t(node)]; }
  const std::string& dataserverAddress(int node) const { return dataserverAddresses_[size_t(node)]; }

 private:
  int nodes_;
  std::string prefix_, address_;
  std::vector<std::string> sockets_, masterArgs_, dataserverAddresses_;
  std::vector<std::unique_ptr<test::Process>> dataservers_, workers_;
  std::unique_ptr<test::Process> master_;
  std::unique_ptr<master::MasterClient> client_;
};

// A session on `text` that asks for raw float frames (the master's error when it refused).
Result<std::unique_ptr<master::MasterSession>> rawSession(Cluster& c, const std::string& text,
                                                          const std::string& dataset = "embryo") {
  auto s = c.client().openSession();
  if (!s) return s.error();
  if (auto v = (*s)->updateScene(dataset, text); !v) return v.error();
  if (auto q = (*s)->setQuality(master::FrameEncoding::kRawZstd, 0); !q) return q.error();
  return s;
}

master::ClientFrame renderVia(Cluster& c, const std::string& scene) {
  auto f = c.client().renderFrame("embryo", scene, master::FrameEncoding::kRawZstd);
  EXPECT_TRUE(f.ok()) << f.error().toString();
  return f ? *f : master::ClientFrame{};
}

// grpc.health.v1.Health/Check with an empty service name: the serialized reply, or "" on error.
std::string healthCheck(const std::string& address) {
  grpc::GenericStub stub(makeChannel(address));
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + 10s);
  grpc::Slice empty(std::string{});  // HealthCheckRequest{} serializes to no bytes
  grpc::ByteBuffer request(&empty, 1), reply;
  std::promise<grpc::Status> done;
  stub.UnaryCall(&ctx, "/grpc.health.v1.Health/Check", grpc::StubOptions(), &request, &reply,
                 [&](grpc::Status st) { done.set_value(st); });
  if (!done.get_future().get().ok()) return "";
  std::vector<grpc::Slice> slices;
  reply.Dump(&slices);
  std::string out;
  for (const auto& sl : slices) out.append(reinterpret_cast<const char*>(sl.begin()), sl.size());
  return out;
}

// The service names server reflection lists (ServerReflectionRequest{list_services: ""}),
// as the raw reply (the names appear in it verbatim).
std::string reflectionListing(const std::string& address) {
  grpc::GenericStub stub(makeChannel(address));
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + 10s);
  grpc::CompletionQueue cq;
  auto call = stub.PrepareCall(&ctx, "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo", &cq);
  void* tag = nullptr;
  bool ok = false;
  call->StartCall(reinterpret_cast<void*>(1));
  cq.Next(&tag, &ok);
  if (!ok) return "";
  const char request[] = {0x3a, 0x00};  // field 7 (list_services), empty string
  grpc::Slice slice(request, sizeof request);
  grpc::ByteBuffer out(&slice, 1), in;
  call->Write(out, reinterpret_cast<void*>(2));
  cq.Next(&tag, &ok);
  call->Read(&in, reinterpret_cast<void*>(3));
  cq.Next(&tag, &ok);
  std::string text;
  if (ok) {
    std::vector<grpc::Slice> slices;
    in.Dump(&slices);
    for (const auto& sl : slices) text.append(reinterpret_cast<const char*>(sl.begin()), sl.size());
  }
  ctx.TryCancel();
  grpc::Status st;
  call->Finish(&st, reinterpret_cast<void*>(4));
  cq.Next(&tag, &ok);
  cq.Shutdown();
  while (cq.Next(&tag, &ok)) {
  }
  return text;
}

TEST(Cluster, EveryServerAnswersHealthChecksAndReflection) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(2, 1);
  const std::string serving = std::string("\x08\x01", 2);  // HealthCheckResponse{status: SERVING}
  EXPECT_EQ(healthCheck(c.address()), serving) << "master";
  EXPECT_EQ(healthCheck("unix:" + c.socket(0)), serving) << "DataServer socket";
  EXPECT_EQ(healthCheck(c.dataserverAddress(1)), serving) << "DataServer TCP";
  const std::string m = reflectionListing(c.address());
  EXPECT_NE(m.find("brickray.v1.Master"), std::string::npos) << m;
  EXPECT_NE(m.find("brickray.v1.Tiles"), std::string::npos) << m;
  EXPECT_NE(m.find("grpc.health.v1.Health"), std::string::npos) << m;
  const std::string d = reflectionListing(c.dataserverAddress(0));
  EXPECT_NE(d.find("brickray.v1.DataServer"), std::string::npos) << d;
}

TEST(Cluster, FramesEqualTheSingleProcessRenderForAnyWorkersAndNodes) {
  BRICKRAY_REQUIRE_DATA();
  const std::vector<std::string> modes{"iso", "dvr", "mip"};
  std::vector<std::string> scenes;
  std::vector<Image> refs;
  for (const auto& m : modes) {
    scenes.push_back(sceneJson(m, 160, 120));
    refs.push_back(reference(scenes.back()));
  }
  for (auto [workers, nodes] : std::vector<std::pair<int, int>>{{1, 1}, {2, 1}, {2, 2}, {3, 2}}) {
    Cluster c(nodes, workers);
    const std::string what = std::to_string(workers) + " worker(s) on " + std::to_string(nodes) + " node(s)";
    for (size_t i = 0; i < modes.size(); ++i) {
      const master::ClientFrame f = renderVia(c, scenes[i]);
      expectSame(decode(f), refs[i], what + ", " + modes[i]);
      EXPECT_EQ(f.stats.tiles, 20u);  // 160x120 in 32-pixel tiles
    }
    // Every worker took part (tiles are pulled; 60 tiles over at most 3 workers).
    for (int j = 0; j < workers; ++j) EXPECT_GT(c.tilesDoneBy("w" + std::to_string(j)), 0u) << what << ", w" << j;
  }
}

TEST(Cluster, FramesComeEncodedAsTheClientAsks) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(1, 1);
  const std::string text = sceneJson("dvr", 128, 96);
  const Image ref = reference(text);
  // PNG: the very bytes the single-process renderer writes.
  auto png = c.client().renderFrame("embryo", text, master::FrameEncoding::kPng);
  ASSERT_TRUE(png.ok()) << png.error().toString();
  auto refPng = encodePng(ref);
  ASSERT_TRUE(refPng.ok());
  EXPECT_EQ(png->image, std::string(refPng->begin(), refPng->end()));
  // JPEG: a baseline or progressive JPEG of the frame's size, much smaller than the PNG.
  auto jpeg = c.client().renderFrame("embryo", text, master::FrameEncoding::kJpeg, 90);
  ASSERT_TRUE(jpeg.ok()) << jpeg.error().toString();
  const std::string& j = jpeg->image;
  ASSERT_GT(j.size(), 4u);
  EXPECT_EQ(uint8_t(j[0]), 0xFF);
  EXPECT_EQ(uint8_t(j[1]), 0xD8);  // SOI
  int width = 0, height = 0;
  for (size_t i = 2; i + 9 < j.size();) {  // walk the markers to the start of frame
    if (uint8_t(j[i]) != 0xFF) break;
    const uint8_t marker = uint8_t(j[i + 1]);
    const size_t len = size_t(uint8_t(j[i + 2])) << 8 | uint8_t(j[i + 3]);
    if (marker == 0xC0 || marker == 0xC2) {
      height = int(uint8_t(j[i + 5])) << 8 | uint8_t(j[i + 6]);
      width = int(uint8_t(j[i + 7])) << 8 | uint8_t(j[i + 8]);
      break;
    }
    i += 2 + len;
  }
  EXPECT_EQ(width, 128);
  EXPECT_EQ(height, 96);
  EXPECT_LT(j.size(), png->image.size());
  // A bad quality is named.
  auto bad = c.client().renderFrame("embryo", text, master::FrameEncoding::kJpeg, 101);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.error().message.find("quality.jpeg_quality"), std::string::npos) << bad.error().message;
}

TEST(Cluster, AnOrbitStreamedThroughASessionEqualsTheSingleProcessOrbit) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(2, 2);
  const std::string text = sceneJson("dvr", 128, 96);
  auto scene = parseScene(text, "");
  ASSERT_TRUE(scene.ok());
  auto s = rawSession(c, text);
  ASSERT_TRUE(s.ok()) << s.error().toString();
  uint64_t lastSeq = 0;
  for (int i = 0; i < 4; ++i) {
    master::ViewChange v;
    v.eye = orbitCamera(scene->camera, i, 4).eye;
    auto version = (*s)->updateView(v);
    ASSERT_TRUE(version.ok()) << version.error().toString();
    ASSERT_TRUE((*s)->requestFrame(uint64_t(i)).ok());
    auto f = (*s)->nextFrame(60s);
    ASSERT_TRUE(f.ok()) << f.error().toString();
    EXPECT_EQ(f->requestId, uint64_t(i));
    EXPECT_EQ(f->sceneVersion, *version);
    EXPECT_GT(f->sequence, lastSeq);
    lastSeq = f->sequence;
    expectSame(decode(*f), orbitReference(*scene, i, 4), "orbit frame " + std::to_string(i));
  }
}

TEST(Cluster, PipelinedRequestsArriveInOrderEachShowingItsView) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(2, 2);
  const std::string text = sceneJson("mip", 96, 96);
  auto scene = parseScene(text, "");
  ASSERT_TRUE(scene.ok());
  auto s = rawSession(c, text);
  ASSERT_TRUE(s.ok()) << s.error().toString();
  // Three requests out at once (two in the core, one waiting): every one is answered.
  constexpr int kFrames = 3;
  std::vector<uint64_t> versions;
  for (int i = 0; i < kFrames; ++i) {
    master::ViewChange v;
    v.eye = orbitCamera(scene->camera, i, 8).eye;
    auto version = (*s)->updateView(v);
    ASSERT_TRUE(version.ok());
    versions.push_back(*version);
    ASSERT_TRUE((*s)->requestFrame(uint64_t(100 + i)).ok());
  }
  for (int i = 0; i < kFrames; ++i) {
    auto f = (*s)->nextFrame(60s);
    ASSERT_TRUE(f.ok()) << f.error().toString();
    EXPECT_EQ(f->requestId, uint64_t(100 + i)) << "frames are written in request order";
    EXPECT_EQ(f->sceneVersion, versions[size_t(i)]);
    EXPECT_EQ(f->droppedBefore, 0u);
    expectSame(decode(*f), orbitReference(*scene, i, 8), "pipelined frame " + std::to_string(i));
  }
}

TEST(Cluster, AFloodOfRequestsDropsFramesOfOutdatedScenesAndShowsTheLatest) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(1, 1);
  // Slow frames (no early termination, small steps), so the flood arrives while A renders.
  const std::string text = sceneJson("dvr", 192, 192, {{"render", {{"dvr", {{"step", 0.25}, {"ertThreshold", 1.0}}}}}});
  auto scene = parseScene(text, "");
  ASSERT_TRUE(scene.ok());
  auto s = rawSession(c, text);
  ASSERT_TRUE(s.ok()) << s.error().toString();
  ASSERT_TRUE((*s)->requestFrame(1).ok());  // A, version v1
  uint64_t latest = 0;
  for (int i = 1; i <= 3; ++i) {            // B, C, D, each after a camera move
    master::ViewChange v;
    v.eye = orbitCamera(scene->camera, i, 12).eye;
    auto version = (*s)->updateView(v);
    ASSERT_TRUE(version.ok());
    latest = *version;
    ASSERT_TRUE((*s)->requestFrame(uint64_t(1 + i)).ok());
  }
  // A and B go to the scheduler, C waits; D replaces C, and B (an outdated view) gives way to D.
  auto a = (*s)->nextFrame(120s);
  ASSERT_TRUE(a.ok()) << a.error().toString();
  EXPECT_EQ(a->requestId, 1u);
  auto d = (*s)->nextFrame(120s);
  ASSERT_TRUE(d.ok()) << d.error().toString();
  EXPECT_EQ(d->requestId, 4u) << "the latest request is answered, the outdated ones are dropped";
  EXPECT_EQ(d->sceneVersion, latest);
  EXPECT_EQ(d->droppedBefore, 2u);
  EXPECT_FALSE((*s)->nextFrame(2s).ok()) << "no frame for the dropped requests";
  expectSame(decode(*d), orbitReference(*scene, 3, 12), "the latest frame");
}

TEST(Cluster, AWorkerKilledInTheMiddleOfAFrameDoesNotChangeIt) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(1, 2, {}, 16);
  // A slow frame: no early termination, small steps, 16-pixel tiles (256 tiles).
  const std::string text = sceneJson("dvr", 256, 256, {{"render", {{"dvr", {{"step", 0.25}, {"ertThreshold", 1.0}}}}}});
  const Image ref = reference(text);
  auto s = rawSession(c, text);
  ASSERT_TRUE(s.ok()) << s.error().toString();
  ASSERT_TRUE((*s)->requestFrame(7).ok());
  // Kill w1 once it has returned a few tiles (it holds more in flight).
  bool killed = false;
  for (int i = 0; i < 400 && !killed; ++i) {
    if (c.tilesDoneBy("w1") >= 3) {
      c.worker(1).signal(SIGKILL);
      killed = true;
    }
    std::this_thread::sleep_for(5ms);
  }
  ASSERT_TRUE(killed) << "w1 never returned tiles";
  auto f = (*s)->nextFrame(120s);
  ASSERT_TRUE(f.ok()) << f.error().toString();
  EXPECT_EQ(f->requestId, 7u);
  expectSame(decode(*f), ref, "frame with w1 killed");
  EXPECT_EQ(c.worker(1).wait(5s), 128 + SIGKILL);
  c.waitForWorkers(1);
  std::printf("tiles re-issued after the kill: %u, workers that returned tiles: %u\n", f->stats.tilesReissued,
              f->stats.workers);
}

TEST(Cluster, AWorkerJoiningMidSessionReceivesTiles) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(1, 1);
  const std::string text = sceneJson("mip", 128, 128);
  const Image ref = reference(text);
  auto s = rawSession(c, text, "");  // the master's only dataset
  ASSERT_TRUE(s.ok()) << s.error().toString();
  ASSERT_TRUE((*s)->requestFrame(0).ok());
  ASSERT_TRUE((*s)->nextFrame(60s).ok());
  c.addWorker();
  c.waitForWorkers(2);
  uint64_t request = 1;
  for (; request < 30 && c.tilesDoneBy("w1") == 0; ++request) {
    ASSERT_TRUE((*s)->requestFrame(request).ok());
    auto f = (*s)->nextFrame(60s);
    ASSERT_TRUE(f.ok()) << f.error().toString();
    expectSame(decode(*f), ref, "frame " + std::to_string(request));
  }
  EXPECT_GT(c.tilesDoneBy("w1"), 0u) << "the joining worker never got a tile in " << request << " frames";
}

TEST(Cluster, WorkersReconnectWhenTheMasterComesBack) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(1, 2);
  const std::string text = sceneJson("iso", 96, 64);
  const Image ref = reference(text);
  expectSame(decode(renderVia(c, text)), ref, "before the restart");
  c.restartMaster();
  EXPECT_TRUE(c.worker(0).waitForOutput("w0 reconnected", 30s)) << c.worker(0).output();
  EXPECT_TRUE(c.worker(1).waitForOutput("w1 reconnected", 30s)) << c.worker(1).output();
  c.waitForWorkers(2);  // the client's channel reconnects too
  expectSame(decode(renderVia(c, text)), ref, "after the restart");
}

TEST(Cluster, ACorruptChunkFailsTheFrameNamingItAndTheClusterGoesOn) {
  // A small store of 16³ chunks; chunk (1, 1, 1) truncated. No real data needed.
  const std::string store = test::tempDir() + "/sphere.zarr";
  auto src = ingest::proceduralSource("sphere", 64, VoxelType::kUInt8);
  ASSERT_TRUE(src.ok());
  ingest::Options o;
  o.brick = 16;
  ASSERT_TRUE(ingest::ingest({src->get()}, store, o).ok());
  const std::string chunk = store + "/c/0/1/1/1";
  std::filesystem::resize_file(chunk, std::filesystem::file_size(chunk) / 2);
  Cluster c(1, 1, {}, 32, store);
  json scene = {{"volume", {{"path", store}}},
                {"camera", {{"eye", {3, 2.5, 2}}, {"lookAt", {0, 0, 0}}, {"up", {0, 0, 1}}}},  // world [-1, 1]³
                {"image", {{"width", 64}, {"height", 64}}},
                {"render", {{"mode", "xray"}, {"xray", {{"muScale", 0.01}}}}}};  // samples every brick on the ray
  auto f = c.client().renderFrame("sphere", scene.dump(), master::FrameEncoding::kRawZstd);
  ASSERT_FALSE(f.ok()) << "a frame through a truncated chunk must fail";
  EXPECT_NE(f.error().message.find("c/0/1/1/1"), std::string::npos) << f.error().message;
  // A view that needs no brick built from the bad chunk (bricks (0|1, 0|1, 0|1) are) still
  // renders: the worker and its DataServer go on.
  scene["camera"] = {{"eye", {0.8, 0.8, -3}}, {"lookAt", {0.8, 0.8, 0}}, {"up", {0, 1, 0}}, {"fovy", 5}};
  auto ok = c.client().renderFrame("sphere", scene.dump(), master::FrameEncoding::kRawZstd);
  EXPECT_TRUE(ok.ok()) << ok.error().toString();
}

TEST(Cluster, AClientThatDisconnectsFreesItsSession) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(1, 1);
  auto s = c.client().openSession();
  ASSERT_TRUE(s.ok());
  ASSERT_TRUE((*s)->updateScene("embryo", sceneJson("iso", 64, 64)).ok());
  EXPECT_EQ(c.client().status()->sessions, 1);
  (*s)->close();
  int sessions = -1;
  for (int i = 0; i < 100 && sessions != 0; ++i) {
    std::this_thread::sleep_for(20ms);
    sessions = c.client().status()->sessions;
  }
  EXPECT_EQ(sessions, 0);
}

TEST(Cluster, TwoConcurrentClientsEachGetTheirOwnScene) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(2, 2);
  const std::string isoText = sceneJson("iso", 96, 96), mipText = sceneJson("mip", 128, 80);
  const Image isoRef = reference(isoText), mipRef = reference(mipText);
  auto run = [&](const std::string& text, const Image& ref, const std::string& what) {
    auto s = rawSession(c, text);
    ASSERT_TRUE(s.ok()) << s.error().toString();
    for (uint64_t i = 0; i < 4; ++i) {
      ASSERT_TRUE((*s)->requestFrame(i).ok());
      auto f = (*s)->nextFrame(60s);
      ASSERT_TRUE(f.ok()) << f.error().toString();
      expectSame(decode(*f), ref, what + " frame " + std::to_string(i));
    }
  };
  std::thread a([&] { run(isoText, isoRef, "iso client"); });
  std::thread b([&] { run(mipText, mipRef, "mip client"); });
  a.join();
  b.join();
}

int64_t rssKiB(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::stoll(line.substr(6));
  return -1;
}

TEST(Cluster, AClientThatNeverReadsDoesNotGrowMasterMemory) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(1, 2);
  namespace pb = ::brickray::v1;
  // A raw stream that sends a scene and many frame requests and never reads a reply.
  auto stub = pb::Master::NewStub(makeChannel(c.address()));
  grpc::ClientContext ctx;
  auto stream = stub->Connect(&ctx);
  pb::ClientMessage m;
  m.mutable_scene()->set_dataset("embryo");
  m.mutable_scene()->set_patch(sceneJson("mip", 512, 512));  // 5 MB of raw pixels per frame
  ASSERT_TRUE(stream->Write(m));
  m.Clear();
  m.mutable_quality()->set_encoding(pb::RAW_ZSTD);
  ASSERT_TRUE(stream->Write(m));
  std::this_thread::sleep_for(500ms);
  const int64_t before = rssKiB(c.masterProcess().pid());
  // 400 requests: unbounded queueing would hold hundreds of frames (GBs).
  for (uint64_t i = 0; i < 400; ++i) {
    m.Clear();
    m.mutable_frame()->set_request_id(i);
    ASSERT_TRUE(stream->Write(m));
  }
  std::this_thread::sleep_for(8s);  // the master renders what it keeps and blocks on the unread stream
  const int64_t after = rssKiB(c.masterProcess().pid());
  std::printf("master RSS before %lld KiB, after 400 unread frame requests %lld KiB\n", (long long)before,
              (long long)after);
  ASSERT_GT(before, 0);
  // At most a frame rendering, one finished and one in the transport: a few frames of 5 MB.
  EXPECT_LT(after - before, 64 * 1024) << "master memory grew with unread frames";
  // And the master stopped rendering for the stalled session instead of queueing frames.
  const uint64_t rendered = c.client().status()->framesRendered;
  std::printf("frames rendered for the stalled session in 8 s: %llu\n", (unsigned long long)rendered);
  EXPECT_LE(rendered, 6u) << "the master kept rendering frames nobody reads";
  // The master still serves others.
  const std::string text = sceneJson("iso", 64, 64);
  expectSame(decode(renderVia(c, text)), reference(text), "another client meanwhile");
  ctx.TryCancel();
}

TEST(Cluster, MalformedClientMessagesAreNamedAndTheSessionSurvives) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(1, 1, {"--max-pixels", "100000"});
  auto s = c.client().openSession();
  ASSERT_TRUE(s.ok());
  auto expectInvalid = [&](Result<uint64_t> r, const std::string& field) {
    ASSERT_FALSE(r.ok()) << field;
    EXPECT_EQ(r.error().code, ErrorCode::kInvalidArgument) << r.error().toString();
    EXPECT_NE(r.error().message.find(field), std::string::npos) << r.error().message;
  };
  // A frame request (id 0) before any scene: its error comes as the answer to that frame, and
  // is not mistaken for the answer to the next scene change.
  ASSERT_TRUE((*s)->requestFrame(0).ok());
  auto early = (*s)->nextFrame(10s);
  ASSERT_FALSE(early.ok());
  EXPECT_EQ(early.error().code, ErrorCode::kInvalidArgument) << early.error().toString();
  EXPECT_NE(early.error().message.find("frame: no scene yet"), std::string::npos) << early.error().message;
  expectInvalid((*s)->updateScene("no-such-dataset", sceneJson("iso", 64, 64)), "dataset");
  expectInvalid((*s)->updateScene("embryo", "{not json"), "patch");
  const std::string good = sceneJson("iso", 64, 64);
  auto v1 = (*s)->updateScene("embryo", good);
  ASSERT_TRUE(v1.ok()) << v1.error().toString();
  master::ViewChange nan;
  nan.eye = Vec3d{std::nan(""), 0, 0};
  expectInvalid((*s)->updateView(nan), "view.eye");
  master::ViewChange inf;
  inf.lookAt = Vec3d{0, INFINITY, 0};
  expectInvalid((*s)->updateView(inf), "view.lookAt");
  expectInvalid((*s)->updateScene("", R"({"image": {"width": 0}})"), "image.width");
  expectInvalid((*s)->updateScene("", R"({"image": {"width": 1000, "height": 1000}})"), "image.width x image.height");
  expectInvalid((*s)->updateScene("", R"({"render": {"mode": "dvr", "iso": null, "dvr": {"step": -1}}})"),
                "render.dvr.step");
  expectInvalid((*s)->updateScene("", R"({"render": {"mode": "mip", "iso": null, "mip": {"step": 0}}})"),
                "render.mip.step");
  expectInvalid((*s)->updateScene("", R"({"volume": {"timestep": 5}})"), "volume.timestep");
  master::ViewChange fov;
  fov.fovy = 180.0;
  expectInvalid((*s)->updateView(fov), "view.fovy");
  auto q = (*s)->setQuality(master::FrameEncoding::kJpeg, 101);
  ASSERT_FALSE(q.ok());
  EXPECT_NE(q.error().message.find("quality.jpeg_quality"), std::string::npos) << q.error().message;
  // The session goes on with the last good scene (version unchanged by the bad messages).
  ASSERT_TRUE((*s)->setQuality(master::FrameEncoding::kRawZstd, 0).ok());
  ASSERT_TRUE((*s)->requestFrame(1).ok());
  auto f = (*s)->nextFrame(60s);
  ASSERT_TRUE(f.ok()) << f.error().toString();
  EXPECT_EQ(f->sceneVersion, *v1);
  expectSame(decode(*f), reference(good), "frame after the bad messages");
  // The unary call names the field too.
  auto bad = c.client().renderFrame("embryo", sceneJson("iso", 64, 64, {{"camera", {{"fovy", -3}}}}),
                                    master::FrameEncoding::kPng);
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.error().code, ErrorCode::kInvalidArgument);
  EXPECT_NE(bad.error().message.find("camera.fovy"), std::string::npos) << bad.error().message;
}

}  // namespace

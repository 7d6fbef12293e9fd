// The cluster as real processes on loopback: DataServers, one master and workers, driven by
// clients through the Master service. Every frame equals the single-process render of the
// same scene, bit for bit, whatever the number of workers and nodes, also when a worker dies
// in the middle of a frame; sessions are isolated; bad messages are named and survived. Doors and
// limits: cluster_limits_test.cpp.
#include "tests/integration/cluster_fixture.h"

namespace {

using namespace brickray;
using namespace brickray::test::cluster;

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
  EXPECT_EQ(healthCheck(c.workerAddress()), serving) << "master's worker port";
  EXPECT_EQ(healthCheck("unix:" + c.socket(0)), serving) << "DataServer socket";
  EXPECT_EQ(healthCheck(c.dataserverAddress(1)), serving) << "DataServer TCP";
  // Clients and workers have separate ports: Master only on one, Tiles only on the other.
  const std::string m = reflectionListing(c.address());
  EXPECT_NE(m.find("brickray.v1.Master"), std::string::npos) << m;
  EXPECT_EQ(m.find("brickray.v1.Tiles"), std::string::npos) << m;
  EXPECT_NE(m.find("grpc.health.v1.Health"), std::string::npos) << m;
  const std::string w = reflectionListing(c.workerAddress());
  EXPECT_NE(w.find("brickray.v1.Tiles"), std::string::npos) << w;
  EXPECT_EQ(w.find("brickray.v1.Master"), std::string::npos) << w;
  const std::string d = reflectionListing(c.dataserverAddress(0));
  EXPECT_NE(d.find("brickray.v1.DataServer"), std::string::npos) << d;
}

// --health-listen: a plain port for probes that cannot speak TLS, with the health service and
// nothing else (no Master, no Tiles, not even reflection).
TEST(Cluster, AHealthPortServesOnlyTheHealthService) {
  const std::string store = test::tempDir() + "/health.zarr";
  ASSERT_TRUE(ingestSphere(store, 32));
  test::PortReservation port;
  const std::string address = port.address();
  port.release();
  test::Process master(test::binaryPath("brickray-master"), {"--data", store, "--health-listen", address},
                       test::tempDir() + "/health_master.log");
  ASSERT_TRUE(master.waitForOutput("master ready: ", 20s)) << master.output();
  EXPECT_EQ(healthCheck(address), std::string("\x08\x01", 2));
  const std::string listing = reflectionListing(address);
  EXPECT_EQ(listing.find("brickray.v1"), std::string::npos) << listing;
  auto client = master::MasterClient::connect(address);
  ASSERT_TRUE(client.ok());
  auto st = (*client)->status();
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().code, ErrorCode::kUnimplemented) << st.error().toString();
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
  // No worker until the whole flood has arrived: nothing renders meanwhile, so what the
  // master keeps and drops depends only on the order of the requests.
  Cluster c(1, 0);
  const std::string text = sceneJson("dvr", 96, 96);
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
  ASSERT_TRUE(test::waitUntil([&] { return c.session().requests == 4; }, 20s));
  const master::SessionStatus before = c.session();
  EXPECT_EQ(before.rendering, 2u);
  EXPECT_FALSE(before.pending);
  EXPECT_EQ(before.dropped, 2u);
  EXPECT_EQ(before.framesRendered, 0u);
  c.addWorker();
  auto a = (*s)->nextFrame(120s);
  ASSERT_TRUE(a.ok()) << a.error().toString();
  EXPECT_EQ(a->requestId, 1u);
  expectSame(decode(*a), reference(text), "the first frame");
  auto d = (*s)->nextFrame(120s);
  ASSERT_TRUE(d.ok()) << d.error().toString();
  EXPECT_EQ(d->requestId, 4u) << "the latest request is answered, the outdated ones are dropped";
  EXPECT_EQ(d->sceneVersion, latest);
  EXPECT_EQ(d->droppedBefore, 2u);
  expectSame(decode(*d), orbitReference(*scene, 3, 12), "the latest frame");
  // Nothing is left to come for the dropped requests.
  const master::SessionStatus after = c.waitForSettledSession(4, 20s);
  EXPECT_EQ(after.framesRendered, 2u);
  EXPECT_EQ(after.framesWritten, 2u);
  EXPECT_EQ(after.unwritten, 0u);
}

// Deterministic worker death: a worker that takes tiles and never answers holds part of a
// frame before any other worker exists; it is SIGKILLed, a real worker joins, and exactly the
// held tiles are re-issued (the deadline is far away). The frame is the single-process render.
TEST(Cluster, AWorkerKilledHoldingTilesHasThemReissuedAndTheFrameIsUnchanged) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(1, 0, {"--tile-deadline-ms", "600000"}, 16);
  constexpr int kHeld = 5;
  test::Process& staller = c.addStallWorker("stall", kHeld);
  c.waitForWorkers(1);
  const std::string text = sceneJson("dvr", 128, 128);  // 64 tiles of 16²
  const Image ref = reference(text);
  auto s = rawSession(c, text);
  ASSERT_TRUE(s.ok()) << s.error().toString();
  ASSERT_TRUE((*s)->requestFrame(7).ok());
  ASSERT_TRUE(staller.waitForOutput("took " + std::to_string(kHeld) + " tile(s)", 30s)) << staller.output();
  staller.signal(SIGKILL);
  EXPECT_EQ(staller.wait(10s), 128 + SIGKILL);
  c.waitForWorkers(0);
  c.addWorker();
  auto f = (*s)->nextFrame(120s);
  ASSERT_TRUE(f.ok()) << f.error().toString();
  EXPECT_EQ(f->requestId, 7u);
  expectSame(decode(*f), ref, "the frame with a worker killed holding tiles");
  EXPECT_EQ(f->stats.tilesReissued, uint32_t(kHeld)) << "the dead worker's tiles, and only those, went again";
  EXPECT_EQ(f->stats.workers, 1u) << "only the live worker returned tiles";
  EXPECT_EQ(c.tilesDoneBy("w0"), 64u);
}

// The same without a death: a worker that holds tiles and stays connected loses them at the
// tile deadline to a worker that joins after it took them.
TEST(Cluster, TilesHeldPastTheirDeadlineAreReissuedAndTheFrameIsUnchanged) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(1, 0, {"--tile-deadline-ms", "300"}, 16);
  constexpr int kHeld = 3;
  test::Process& staller = c.addStallWorker("stall", kHeld);
  c.waitForWorkers(1);
  const std::string text = sceneJson("mip", 96, 64);  // 24 tiles
  const Image ref = reference(text);
  auto s = rawSession(c, text);
  ASSERT_TRUE(s.ok()) << s.error().toString();
  ASSERT_TRUE((*s)->requestFrame(3).ok());
  ASSERT_TRUE(staller.waitForOutput("took " + std::to_string(kHeld) + " tile(s)", 30s)) << staller.output();
  c.addWorker();
  auto f = (*s)->nextFrame(120s);
  ASSERT_TRUE(f.ok()) << f.error().toString();
  expectSame(decode(*f), ref, "the frame with tiles held past their deadline");
  EXPECT_TRUE(staller.running()) << "the staller stays connected: its tiles were re-issued at their deadline";
  EXPECT_EQ(staller.output().find("took " + std::to_string(kHeld + 1)), std::string::npos)
      << "a late worker keeps its slots and takes no more";
  // Its tiles, and more only if the live worker itself took longer than 300 ms for one.
  EXPECT_GE(f->stats.tilesReissued, uint32_t(kHeld));
  EXPECT_EQ(f->stats.workers, 1u) << "only the live worker returned tiles";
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

// A DataServer SIGKILLed and started again by hand (same socket, port and segment name): its
// node's worker leaves the master at once (its tiles go to the other node's worker), attaches
// to the new DataServer and comes back; a frame in flight through the outage completes (the
// other node waits for the owner of its chunks) and equals the single-process render.
TEST(Cluster, WorkersLeaveWhileTheirDataServerIsDownAndReattachWhenItIsBack) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(2, 2);
  const std::string text = sceneJson("dvr", 128, 96);
  const Image ref = reference(text);
  expectSame(decode(renderVia(c, text)), ref, "before the failure");
  c.killDataServer(1);
  EXPECT_TRUE(c.worker(1).waitForOutput("went away; left the master", 10s)) << c.worker(1).output();
  // The master no longer counts w1: the frame below is w0's alone until w1 is back.
  c.waitForWorkers(1);
  auto during = std::async(std::launch::async, [&] { return renderVia(c, text); });
  std::this_thread::sleep_for(1500ms);
  c.startDataServer(1);
  const master::ClientFrame f = during.get();
  expectSame(decode(f), ref, "through the outage");
  EXPECT_TRUE(c.worker(1).waitForOutput("attached to the DataServer at " + c.socket(1) + " again", 20s))
      << c.worker(1).output();
  c.waitForWorkers(2);
  const uint64_t before = c.tilesDoneBy("w1");
  for (int i = 0; i < 3; ++i) expectSame(decode(renderVia(c, text)), ref, "after the DataServer is back");
  EXPECT_GT(c.tilesDoneBy("w1"), before) << "w1 renders again";
  EXPECT_EQ(c.masterProcess().output().find("failed 3 times"), std::string::npos) << c.masterProcess().output();
}

// Every service exits promptly on SIGTERM, also in the state where it used to hang: a frame in
// flight whose bricks node 0's DataServer is waiting to fetch from node 1, which is dead. The
// DataServer, its worker and the master each exit within 3 s (the worker gives its tiles 2 s).
TEST(Cluster, ServicesStopPromptlyOnSigtermWhileWaitingForADeadPeer) {
  BRICKRAY_REQUIRE_DATA();
  Cluster c(2, 1);
  const std::string text = sceneJson("dvr", 128, 96);
  c.killDataServer(1);
  auto waiting = std::async(std::launch::async, [&] {
    return c.client().renderFrame("embryo", text, master::FrameEncoding::kRawZstd);
  });
  ASSERT_EQ(waiting.wait_for(1500ms), std::future_status::timeout) << "the frame should wait for node 1";
  for (test::Process* p : {&c.dataserverProcess(0), &c.worker(0), &c.masterProcess()}) {
    const auto t0 = std::chrono::steady_clock::now();
    p->signal(SIGTERM);
    const int rc = p->wait(3s);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    EXPECT_EQ(rc, 0) << p->output();
    std::printf("SIGTERM: exited with %d after %.2f s\n", rc, s);
    EXPECT_LT(s, 3.0);
  }
  EXPECT_FALSE(waiting.get().ok()) << "the master stopped: the frame cannot complete";
  c.removeSegment(1);  // what a restart of node 1 would have replaced
}

// A master with a cluster secret and a client token: a worker without the secret never
// registers (so it never receives a scene or delivers a tile), a client without the token is
// refused UNAUTHENTICATED; with them, the worker registers and the frame renders.

TEST(Cluster, ACorruptChunkFailsTheFrameNamingItAndTheClusterGoesOn) {
  // A small store of 16³ chunks; chunk (1, 1, 1) truncated. No real data needed.
  const std::string store = test::tempDir() + "/sphere.zarr";
  ASSERT_TRUE(ingestSphere(store, 64));
  const std::string chunk = store + "/c/0/1/1/1";
  std::filesystem::resize_file(chunk, std::filesystem::file_size(chunk) / 2);
  Cluster c(1, 1, {}, 32, store);
  // X-ray samples every brick on the ray.
  json scene = sphereScene(store, 64, {{"mode", "xray"}, {"xray", {{"muScale", 0.01}}}});
  auto f = c.client().renderFrame("sphere", scene.dump(), master::FrameEncoding::kRawZstd);
  ASSERT_FALSE(f.ok()) << "a frame through a truncated chunk must fail";
  EXPECT_NE(f.error().message.find("c/0/1/1/1"), std::string::npos) << f.error().message;
  // … naming it within the dataset, not where the master's store lives.
  EXPECT_EQ(f.error().message.find(store), std::string::npos) << f.error().message;
  EXPECT_NE(f.error().message.find("dataset 'sphere'"), std::string::npos) << f.error().message;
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
  EXPECT_TRUE(test::waitUntil([&] { return c.client().status()->sessions == 0; }, 20s))
      << "the session outlived its stream";
  EXPECT_TRUE(c.client().status()->sessionInfo.empty());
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

// Doors and limits of the cluster as real processes on loopback: who must present secrets,
// what beyond-loopback servers refuse, taken ports, session and frame-memory limits, files a
// client names, and the master's memory under clients that never read (split from
// cluster_test.cpp, which keeps frames, healing and sessions).
#include "tests/integration/cluster_fixture.h"

#include <fstream>

namespace {

using namespace brickray;
using namespace brickray::test::cluster;

TEST(Cluster, AMasterWithSecretsServesOnlyWhoPresentsThem) {
  const std::string dir = test::tempDir() + "/auth";
  std::filesystem::create_directories(dir);
  const std::string store = dir + "/auth.zarr";
  ASSERT_TRUE(ingestSphere(store, 32));
  for (const char* f : {"/secret", "/token"}) {
    std::ofstream(dir + f) << (std::string(f) == "/secret" ? "s3cret-of-the-cluster\n" : "t0ken-of-the-client\n");
    std::filesystem::permissions(dir + f, std::filesystem::perms::owner_read | std::filesystem::perms::owner_write);
  }
  test::Process ds(test::binaryPath("brickray-dataserver"),
                   {"--store", store, "--socket", dir + "/node0.sock", "--cache-bytes", "16M"}, dir + "/ds.log");
  ASSERT_TRUE(ds.waitForOutput(" ready: ", 20s)) << ds.output();
  test::PortReservation port, workerPort;
  const std::string address = port.address(), workerAddress = workerPort.address();
  port.release();
  workerPort.release();
  test::Process master(test::binaryPath("brickray-master"),
                       {"--data", store, "--listen", address, "--worker-listen", workerAddress, "--secret-file",
                        dir + "/secret", "--token-file", dir + "/token"},
                       dir + "/master.log");
  ASSERT_TRUE(master.waitForOutput("master ready: ", 20s)) << master.output();
  auto anonymous = master::MasterClient::connect(address);
  ASSERT_TRUE(anonymous.ok());
  auto refused = (*anonymous)->status();
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().code, ErrorCode::kUnauthenticated) << refused.error().toString();
  EXPECT_NE(refused.error().message.find("client token"), std::string::npos) << refused.error().message;
  auto client = master::MasterClient::connect(address);
  ASSERT_TRUE(client.ok());
  (*client)->setToken("t0ken-of-the-client");
  test::Process intruder(test::binaryPath("brickray-worker"),
                         {"--master", workerAddress, "--dataserver", dir + "/node0.sock", "--name", "intruder"},
                         dir + "/intruder.log");
  std::this_thread::sleep_for(1500ms);
  auto st = (*client)->status();
  ASSERT_TRUE(st.ok()) << st.error().toString();
  EXPECT_TRUE(st->workers.empty()) << "a worker without the secret registered";
  EXPECT_TRUE(intruder.waitForOutput("refused this worker: a worker must present the cluster secret", 20s))
      << intruder.output();
  test::Process worker(test::binaryPath("brickray-worker"),
                       {"--master", workerAddress, "--dataserver", dir + "/node0.sock", "--name", "w0", "--secret-file",
                        dir + "/secret"},
                       dir + "/worker.log");
  ASSERT_TRUE(worker.waitForOutput(" ready: ", 20s)) << worker.output();
  ASSERT_TRUE(test::waitUntil([&] { auto s = (*client)->status(); return s.ok() && s->workers.size() == 1; }, 20s));
  EXPECT_EQ((*client)->status()->workers[0].name, "w0");
  const json scene = sphereScene("auth.zarr", 32, {{"mode", "xray"}, {"xray", {{"muScale", 0.01}}}});
  auto f = (*client)->renderFrame("auth", scene.dump(), master::FrameEncoding::kRawZstd);
  ASSERT_TRUE(f.ok()) << f.error().toString();
  EXPECT_EQ(f->stats.workers, 1u);
  auto noToken = (*anonymous)->renderFrame("auth", scene.dump(), master::FrameEncoding::kRawZstd);
  EXPECT_FALSE(noToken.ok());
}

// Beyond loopback a server needs TLS, and then authentication too: a master or DataServer on
// 0.0.0.0 without a certificate, or with one and without the token / secret, exits at once
// saying what is missing.
TEST(Cluster, ServersBeyondLoopbackNeedTlsAndSecrets) {
  const std::string dir = test::tempDir() + "/beyond";
  std::filesystem::create_directories(dir);
  const std::string store = dir + "/beyond.zarr";
  ASSERT_TRUE(ingestSphere(store, 32));
  // A self-signed certificate (openssl, as cluster up --tls makes them).
  test::Process cert("/usr/bin/openssl",
                     {"req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout",
                      dir + "/key.pem", "-out", dir + "/cert.pem", "-days", "1", "-subj", "/CN=localhost"},
                     dir + "/openssl.log");
  ASSERT_EQ(cert.wait(60s), 0) << cert.output();
  std::ofstream(dir + "/token") << "t0ken\n";
  std::filesystem::permissions(dir + "/token", std::filesystem::perms::owner_read | std::filesystem::perms::owner_write);
  const std::vector<std::string> tls{"--tls-cert", dir + "/cert.pem", "--tls-key", dir + "/key.pem"};
  struct Case {
    std::string exe;
    std::vector<std::string> args;
    std::string says;
  };
  const std::vector<Case> cases{
      {"brickray-master", {"--data", store, "--listen", "0.0.0.0:0"},
       "--listen 0.0.0.0:0 is not a loopback address: serving beyond this machine needs TLS"},
      {"brickray-master", {"--data", store, "--worker-listen", "0.0.0.0:0"},
       "--worker-listen 0.0.0.0:0 is not a loopback address: serving beyond this machine needs TLS"},
      {"brickray-master", {"--data", store, "--listen", "0.0.0.0:0", tls[0], tls[1], tls[2], tls[3]},
       "clients there must authenticate, give --token-file"},
      {"brickray-master",
       {"--data", store, "--worker-listen", "0.0.0.0:0", "--token-file", dir + "/token", tls[0], tls[1], tls[2], tls[3]},
       "workers there must authenticate, give --secret-file"},
      {"brickray-dataserver", {"--store", store, "--socket", dir + "/n.sock", "--listen", "0.0.0.0:0"},
       "--listen 0.0.0.0:0 is not a loopback address: serving beyond this machine needs TLS"},
      {"brickray-dataserver",
       {"--store", store, "--socket", dir + "/n.sock", "--listen", "0.0.0.0:0", tls[0], tls[1], tls[2], tls[3]},
       "peers there must authenticate, give --secret-file"},
      {"brickray-master", {"--data", store, "--tls-cert", dir + "/cert.pem"}, "--tls-cert needs --tls-key"},
      {"brickray-master", {"--data", store, "--tls-cert", dir + "/token", "--tls-key", dir + "/key.pem"},
       "--tls-cert: '" + dir + "/token' is not a PEM file"},
  };
  int i = 0;
  for (const auto& c : cases) {
    test::Process p(test::binaryPath(c.exe), c.args, dir + "/case" + std::to_string(i++) + ".log");
    EXPECT_EQ(p.wait(30s), 1) << c.says << ": " << p.output();
    EXPECT_NE(p.output().find(c.says), std::string::npos) << p.output();
  }
}

// Servers do not share ports (no SO_REUSEPORT): a second master or DataServer on a port in use
// exits at once saying the port is taken, and the running cluster is untouched.
TEST(Cluster, ASecondServerOnATakenPortFailsClearly) {
  const std::string store = test::tempDir() + "/ports.zarr";
  ASSERT_TRUE(ingestSphere(store, 32));
  Cluster c(1, 1, {}, 32, store);
  test::Process master(test::binaryPath("brickray-master"), {"--data", store, "--listen", c.address()},
                       test::tempDir() + "/second_master.log");
  EXPECT_EQ(master.wait(30s), 1) << master.output();
  EXPECT_NE(master.output().find("cannot listen on " + c.address() + ": the port is taken"), std::string::npos)
      << master.output();
  test::Process ds(test::binaryPath("brickray-dataserver"),
                   {"--store", store, "--socket", test::tempDir() + "/second.sock", "--listen",
                    c.dataserverAddress(0), "--peers", c.dataserverAddress(0)},
                   test::tempDir() + "/second_ds.log");
  EXPECT_NE(ds.wait(30s), 0) << ds.output();
  EXPECT_NE(ds.output().find("the port is taken"), std::string::npos) << ds.output();
  auto st = c.client().status();
  ASSERT_TRUE(st.ok()) << st.error().toString();
  EXPECT_EQ(st->workers.size(), 1u);
}

// Limits: sessions beyond --max-sessions are refused, saying so; a frame that the master's
// frame memory (--frame-memory-mb) cannot hold is refused RESOURCE_EXHAUSTED and the session
// goes on; frames that fit render.
TEST(Cluster, SessionsAndFrameMemoryAreBoundedWithClearErrors) {
  const std::string store = test::tempDir() + "/limits.zarr";
  ASSERT_TRUE(ingestSphere(store, 32));
  Cluster c(1, 1, {"--max-sessions", "2", "--frame-memory-mb", "4"}, 32, store);
  auto scene = [](int size) {
    return sphereScene("limits.zarr", size, {{"mode", "xray"}, {"xray", {{"muScale", 0.01}}}}).dump();
  };
  auto a = c.client().openSession();
  auto b = c.client().openSession();
  ASSERT_TRUE(a.ok() && b.ok());
  ASSERT_TRUE((*a)->updateScene("limits", scene(256)).ok());  // 1.3 MB per frame
  ASSERT_TRUE((*b)->updateScene("limits", scene(256)).ok());
  auto third = c.client().openSession();
  ASSERT_TRUE(third.ok());
  auto refused = (*third)->updateScene("limits", scene(64));
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().code, ErrorCode::kResourceExhausted) << refused.error().toString();
  EXPECT_NE(refused.error().message.find("--max-sessions"), std::string::npos) << refused.error().message;
  (*third)->close();
  // 512² needs 5.2 MB, over the 4 MB: refused, naming the limit; 256² renders.
  ASSERT_TRUE((*a)->updateScene("", json{{"image", {{"width", 512}, {"height", 512}}}}.dump()).ok());
  ASSERT_TRUE((*a)->requestFrame(1).ok());
  auto big = (*a)->nextFrame(30s);
  ASSERT_FALSE(big.ok());
  EXPECT_EQ(big.error().code, ErrorCode::kResourceExhausted) << big.error().toString();
  EXPECT_NE(big.error().message.find("--frame-memory-mb"), std::string::npos) << big.error().message;
  ASSERT_TRUE((*a)->updateScene("", json{{"image", {{"width", 256}, {"height", 256}}}}.dump()).ok());
  ASSERT_TRUE((*a)->requestFrame(2).ok());
  auto ok = (*a)->nextFrame(30s);
  ASSERT_TRUE(ok.ok()) << ok.error().toString();
  EXPECT_EQ(ok->requestId, 2u);
  // Memory comes back as frames are written: many frames of both sessions in turn fit in 4 MB
  // (at most the two last written, being released, and the new one: 3 × 1.3 MB).
  for (int round = 0; round < 4; ++round)
    for (auto* s : {&*a, &*b}) {
      ASSERT_TRUE((*s)->requestFrame(10 + round).ok());
      auto f = (*s)->nextFrame(30s);
      ASSERT_TRUE(f.ok()) << "round " << round << ": " << f.error().toString();
    }
}

// Per-client and per-session limits: a client host past --max-sessions-per-client is refused;
// a session past --max-pixels-per-second or --session-memory-mb has that frame refused
// RESOURCE_EXHAUSTED, naming the option, and goes on rendering within them.
TEST(Cluster, ClientsAndSessionsAreBoundedByTheirOwnLimits) {
  const std::string store = test::tempDir() + "/per_client.zarr";
  ASSERT_TRUE(ingestSphere(store, 32));
  Cluster c(1, 1,
            {"--max-sessions-per-client", "2", "--max-pixels-per-second", "70000", "--session-memory-mb", "3"}, 32,
            store);
  auto scene = [](int size) {
    return sphereScene("per_client.zarr", size, {{"mode", "xray"}, {"xray", {{"muScale", 0.01}}}}).dump();
  };
  auto a = c.client().openSession();
  auto b = c.client().openSession();
  ASSERT_TRUE(a.ok() && b.ok());
  ASSERT_TRUE((*a)->updateScene("per_client", scene(256)).ok());  // 65 536 pixels, 1.3 MB a frame
  ASSERT_TRUE((*b)->updateScene("per_client", scene(256)).ok());
  auto third = c.client().openSession();
  ASSERT_TRUE(third.ok());
  auto refused = (*third)->updateScene("per_client", scene(64));
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().code, ErrorCode::kResourceExhausted) << refused.error().toString();
  EXPECT_NE(refused.error().message.find("--max-sessions-per-client"), std::string::npos) << refused.error().message;
  (*third)->close();
  // 70 000 pixels a second: of two 256² frames asked for at once (both start at once: two
  // frames in flight) one renders and the other is refused, the second's pixels coming back
  // only after 0.87 s. Session b has its own rate; a second later a has room again.
  ASSERT_TRUE((*a)->requestFrame(1).ok());
  ASSERT_TRUE((*a)->requestFrame(2).ok());
  int refusedFrames = 0, rendered = 0;
  for (int i = 0; i < 2; ++i) {
    auto f = (*a)->nextFrame(30s);
    if (f.ok()) {
      ++rendered;
      continue;
    }
    ++refusedFrames;
    EXPECT_EQ(f.error().code, ErrorCode::kResourceExhausted) << f.error().toString();
    EXPECT_NE(f.error().message.find("--max-pixels-per-second"), std::string::npos) << f.error().message;
  }
  EXPECT_EQ(refusedFrames, 1);
  EXPECT_EQ(rendered, 1);
  ASSERT_TRUE((*b)->requestFrame(1).ok());
  EXPECT_TRUE((*b)->nextFrame(30s).ok()) << "b's rate is its own";
  std::this_thread::sleep_for(1100ms);
  ASSERT_TRUE((*a)->requestFrame(5).ok());
  EXPECT_TRUE((*a)->nextFrame(30s).ok()) << "a's pixels came back";
  // 3 MB a session: a 400² frame (3.2 MB) is refused naming --session-memory-mb.
  ASSERT_TRUE((*b)->updateScene("", json{{"image", {{"width", 400}, {"height", 400}}}}.dump()).ok());
  ASSERT_TRUE((*b)->requestFrame(2).ok());
  auto big = (*b)->nextFrame(30s);
  ASSERT_FALSE(big.ok());
  EXPECT_EQ(big.error().code, ErrorCode::kResourceExhausted) << big.error().toString();
  EXPECT_NE(big.error().message.find("--session-memory-mb"), std::string::npos) << big.error().message;
}

// The master reads only its datasets and reveals no path: ListDatasets gives names; a preset
// named by path (/etc/passwd, /dev/zero, a real preset file) is refused without being opened;
// the same preset as content renders.
TEST(Cluster, TheMasterReadsNoFileAClientNamesAndRevealsNoPath) {
  const std::string store = test::tempDir() + "/ball.zarr";
  ASSERT_TRUE(ingestSphere(store, 32));
  Cluster c(1, 1, {}, 32, store);
  auto ds = c.client().listDatasets();
  ASSERT_TRUE(ds.ok()) << ds.error().toString();
  ASSERT_EQ(ds->size(), 1u);
  EXPECT_EQ((*ds)[0].name, "ball");
  EXPECT_TRUE((*ds)[0].store.empty()) << (*ds)[0].store;
  const std::string presetFile = test::tempDir() + "/ramp.json";
  const json preset = json::parse(R"([{"Name": "Ramp", "RGBPoints": [0, 0, 0, 0, 255, 1, 1, 1], "Points": [20, 0, 0.5, 0, 255, 0.8, 0.5, 0]}])");
  std::ofstream(presetFile) << preset.dump();
  json scene = sphereScene("ball.zarr", 32, {{"mode", "dvr"}});
  for (const std::string& path : {std::string("/etc/passwd"), std::string("/dev/zero"), presetFile}) {
    scene["transferFunction"] = {{"preset", path}};
    auto f = c.client().renderFrame("ball", scene.dump(), master::FrameEncoding::kRawZstd);
    ASSERT_FALSE(f.ok()) << path;
    EXPECT_EQ(f.error().code, ErrorCode::kPermissionDenied) << f.error().toString();
    EXPECT_NE(f.error().message.find("transferFunction.preset"), std::string::npos) << f.error().message;
    EXPECT_EQ(f.error().message.find(path), std::string::npos) << f.error().message;
  }
  scene["transferFunction"] = {{"preset", preset}};
  auto f = c.client().renderFrame("ball", scene.dump(), master::FrameEncoding::kRawZstd);
  ASSERT_TRUE(f.ok()) << f.error().toString();
  test::expectNonTrivial(decode(*f), "the ball with an inline preset", 0.02);
}


int64_t rssKiB(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::stoll(line.substr(6));
  return -1;
}

// The process's peak resident memory so far (VmHWM), in KiB.
int64_t peakRssKiB(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("VmHWM:", 0) == 0) return std::stoll(line.substr(6));
  return -1;
}

// The hostile client of the issue, eight times over: 8 sessions (the most one host may open)
// each ask for 2048² raw frames, 30 requests each, and never read a reply. The master's peak
// memory stays within its frame memory (--frame-memory-mb 500) plus what the sessions' streams
// hold; frames beyond the budget are refused, and another client is still served.
TEST(Cluster, HostileSessionsKeepTheMasterWithinItsFrameMemory) {
  const std::string store = test::tempDir() + "/hostile.zarr";
  ASSERT_TRUE(ingestSphere(store, 32));
  Cluster c(1, 2, {"--frame-memory-mb", "500"}, 64, store);
  namespace pb = ::brickray::v1;
  const int64_t before = rssKiB(c.masterProcess().pid());
  struct Hostile {
    grpc::ClientContext ctx;
    std::unique_ptr<grpc::ClientReaderWriter<pb::ClientMessage, pb::ServerMessage>> stream;
  };
  auto stub = pb::Master::NewStub(makeChannel(c.address()));
  std::vector<std::unique_ptr<Hostile>> hostile;
  for (int i = 0; i < 8; ++i) {
    hostile.push_back(std::make_unique<Hostile>());
    Hostile& h = *hostile.back();
    h.stream = stub->Connect(&h.ctx);
    pb::ClientMessage m;
    m.mutable_scene()->set_dataset("hostile");
    m.mutable_scene()->set_patch(sphereScene("hostile.zarr", 2048, {{"mode", "xray"}, {"xray", {{"muScale", 0.01}}}}).dump());
    ASSERT_TRUE(h.stream->Write(m));
    m.Clear();
    m.mutable_quality()->set_encoding(pb::RAW_ZSTD);  // 84 MB of float planes a frame
    ASSERT_TRUE(h.stream->Write(m));
    for (uint64_t r = 0; r < 30; ++r) {
      m.Clear();
      m.mutable_frame()->set_request_id(r);
      ASSERT_TRUE(h.stream->Write(m));
    }
  }
  // Let them render what the budget admits, then look at the peak.
  std::this_thread::sleep_for(20s);
  auto st = c.client().status();
  ASSERT_TRUE(st.ok());
  uint64_t rendered = 0;
  for (const auto& s : st->sessionInfo) rendered += s.framesRendered;
  const int64_t peak = peakRssKiB(c.masterProcess().pid());
  std::printf("master RSS %lld MB at the start, peak %lld MB under 8 hostile sessions of 2048² raw frames "
              "(%llu frames rendered, --frame-memory-mb 500)\n",
              (long long)before / 1024, (long long)peak / 1024, (unsigned long long)rendered);
  EXPECT_EQ(st->sessions, 8);
  // The budget (500 MB) plus at most one encoded frame in each session's stream (a 2048² raw
  // frame of this sphere compresses below 40 MB) and the process's own.
  EXPECT_LT(peak - before, (500 + 8 * 40 + 100) * 1024) << "the master's memory is not bounded";
  const json scene = sphereScene("hostile.zarr", 64, {{"mode", "xray"}, {"xray", {{"muScale", 0.01}}}});
  auto f = c.client().renderFrame("hostile", scene.dump(), master::FrameEncoding::kRawZstd);
  EXPECT_TRUE(f.ok()) << f.error().toString();
  for (auto& h : hostile) h->ctx.TryCancel();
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
  ASSERT_TRUE(test::waitUntil([&] { return c.client().status()->sessions == 1; }, 20s));
  const int64_t before = rssKiB(c.masterProcess().pid());
  // 400 requests: unbounded queueing would hold hundreds of frames (GBs).
  constexpr uint64_t kRequests = 400;
  for (uint64_t i = 0; i < kRequests; ++i) {
    m.Clear();
    m.mutable_frame()->set_request_id(i);
    ASSERT_TRUE(stream->Write(m));
  }
  // The master has every request and nothing left to render: it rendered what it keeps and
  // stopped, blocked on the unread stream.
  const master::SessionStatus st = c.waitForSettledSession(kRequests, 120s);
  const int64_t after = rssKiB(c.masterProcess().pid());
  std::printf("master RSS before %lld KiB, after %llu unread frame requests %lld KiB; frames rendered %llu, "
              "written %llu, unwritten %u, dropped %llu\n",
              (long long)before, (unsigned long long)kRequests, (long long)after,
              (unsigned long long)st.framesRendered, (unsigned long long)st.framesWritten, st.unwritten,
              (unsigned long long)st.dropped);
  ASSERT_GT(before, 0);
  // At most a frame rendering, one finished and one in the transport: a few frames of 5 MB.
  EXPECT_LT(after - before, 64 * 1024) << "master memory grew with unread frames";
  // Requests 0 and 1 go to the scheduler at once and the last request waits for them: at least
  // those 3 frames are rendered. A client that reads nothing stops the rendering after a few.
  EXPECT_GE(st.framesRendered, 3u) << "the master must render the first two requests and the latest";
  EXPECT_LE(st.framesRendered, 6u) << "the master kept rendering frames nobody reads";
  EXPECT_GE(st.dropped, kRequests - st.framesRendered) << "every request it did not render was dropped";
  EXPECT_LE(st.unwritten, 3u) << "two finished frames wait, one is in the transport";
  // The master still serves others.
  const std::string text = sceneJson("iso", 64, 64);
  expectSame(decode(renderVia(c, text)), reference(text), "another client meanwhile");
  ctx.TryCancel();
}

}  // namespace

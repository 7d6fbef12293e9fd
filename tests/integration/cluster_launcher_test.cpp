// `brickray cluster up|down` as a user runs it: real DataServers, master and workers on
// loopback, started and stopped by the launcher. What must hold afterwards is checked on the
// system itself: every recorded pid is gone (kill(pid, 0) fails with ESRCH) and no
// /dev/shm/brickray-<clusterid>-* segment is left.
#include <gtest/gtest.h>

#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include <cerrno>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <regex>
#include <string>
#include <thread>
#include <vector>

#include "common/image_io.h"
#include "tests/integration/launcher_fixture.h"
#include "tests/support/process.h"
#include "tests/support/test_support.h"

namespace {

using namespace brickray;
using namespace brickray::test::launcher;
using namespace std::chrono_literals;
namespace fs = std::filesystem;

TEST(ClusterLauncher, BackgroundUpThenDownLeavesNothing) {
  Subreaper subreaper;
  const std::string dir = test::tempDir();
  const std::string run = dir + "/run";
  DownOnExit cleanup(run);
  std::vector<std::string> args = upArgs(run, 2, 2);
  args.push_back("--background");
  test::Process up(test::binaryPath("brickray"), args, dir + "/up.log");
  ASSERT_EQ(up.wait(120s), 0) << up.output();
  std::smatch m;
  const std::string out = up.output();
  const std::regex upLine("cluster up: master (127\\.0\\.0\\.1:[0-9]+), 2 node\\(s\\), 2 worker\\(s\\), run dir " +
                          run);
  ASSERT_TRUE(std::regex_search(out, m, upLine)) << out;

  Record r;
  ASSERT_TRUE(readRecord(run, r)) << "no readable " << run << "/cluster.json";
  EXPECT_EQ(r.master, std::string(m[1]));
  ASSERT_EQ(r.names, (std::vector<std::string>{"dataserver0", "dataserver1", "master", "worker0", "worker1"}));
  std::vector<pid_t> all = r.pids;
  all.push_back(r.supervisor);
  EXPECT_TRUE(stillThere(all) == all) << "every recorded process runs while the cluster is up";
  EXPECT_EQ(segments(r.clusterId).size(), 2u) << "one segment per node: " << joined(segments(r.clusterId));
  for (const char* log : {"dataserver0.log", "dataserver1.log", "master.log", "worker0.log", "worker1.log"})
    EXPECT_TRUE(fs::exists(run + "/" + log)) << log;

  // A second cluster in the same run dir is refused, naming it; the first one is untouched.
  test::Process again(test::binaryPath("brickray"), upArgs(run, 1, 1), dir + "/again.log");
  EXPECT_EQ(again.wait(30s), 1) << again.output();
  EXPECT_NE(again.output().find("already running in --run-dir " + run), std::string::npos) << again.output();
  EXPECT_TRUE(stillThere(all) == all);

  // `brickray client` streams a frame of a scene whose preset is a file next to it: the client
  // sends its content (the master reads no file a client names).
  {
    std::ofstream(dir + "/ramp.json")
        << R"([{"Name": "Ramp", "RGBPoints": [0, 0, 0, 0, 255, 1, 1, 1], "Points": [20, 0, 0.5, 0, 255, 0.8, 0.5, 0]}])";
    std::ofstream(dir + "/preset_scene.json")
        << R"({"volume": {"path": ")" + store() + R"("}, "camera": {"eye": [3, 2.5, 2], "lookAt": [0, 0, 0], "up": [0, 0, 1]},
              "image": {"width": 32, "height": 32}, "render": {"mode": "dvr"}, "transferFunction": {"preset": "ramp.json"}})";
    // Without the token the master refuses the client, saying what it needs.
    test::Process anonymous(test::binaryPath("brickray"),
                            {"client", "--master", std::string(m[1]), dir + "/preset_scene.json", "-o",
                             dir + "/anonymous", "--frames", "1"},
                            dir + "/anonymous.log");
    EXPECT_EQ(anonymous.wait(60s), 1) << anonymous.output();
    EXPECT_NE(anonymous.output().find("needs a client token"), std::string::npos) << anonymous.output();
    ASSERT_TRUE(fs::exists(run + "/token"));
    EXPECT_EQ(fs::status(run + "/token").permissions() & (fs::perms::group_all | fs::perms::others_all),
              fs::perms::none);
    test::Process client(test::binaryPath("brickray"),
                         {"client", "--master", std::string(m[1]), "--token-file", run + "/token",
                          dir + "/preset_scene.json", "-o", dir + "/frames", "--frames", "1"},
                         dir + "/client.log");
    EXPECT_EQ(client.wait(60s), 0) << client.output();
    EXPECT_TRUE(fs::exists(dir + "/frames/frame_000.png")) << client.output();
  }

  test::Process down(test::binaryPath("brickray"), {"cluster", "down", "--run-dir", run}, dir + "/down.log");
  ASSERT_EQ(down.wait(60s), 0) << down.output();
  EXPECT_NE(down.output().find("cluster down: stopped 6 process(es)"), std::string::npos) << down.output();
  EXPECT_EQ(down.output().find("did not stop"), std::string::npos)
      << "the supervisor stops on its own: " << down.output();
  reapOrphan(r.supervisor, 10s);
  EXPECT_EQ(stillThere(all), std::vector<pid_t>{}) << "left running: " << pidList(stillThere(all));
  EXPECT_EQ(segments(r.clusterId), std::vector<std::string>{});
  EXPECT_FALSE(fs::exists(run + "/cluster.json"));
  EXPECT_FALSE(fs::exists(run + "/node0.sock"));

  // Nothing recorded any more.
  test::Process downAgain(test::binaryPath("brickray"), {"cluster", "down", "--run-dir", run}, dir + "/down2.log");
  EXPECT_EQ(downAgain.wait(30s), 1);
  EXPECT_NE(downAgain.output().find("no cluster recorded in " + run), std::string::npos) << downAgain.output();
}

// The supervisor heals: a SIGKILLed DataServer is restarted with its node's workers (which
// would not re-attach to the new segment), a SIGKILLed worker is restarted, each after a
// back-off and logged, and the cluster's frames are the same before and after. A child that
// keeps dying spends its restart budget (6 ends within 60 s) and then the cluster stops with
// status 1, leaving no process and no segment.
TEST(ClusterLauncher, KilledProcessesAreRestartedUntilTheirBudgetIsSpent) {
  const std::string dir = test::tempDir();
  const std::string run = dir + "/run";
  test::Process up(test::binaryPath("brickray"), upArgs(run, 2, 2), dir + "/up.log");
  ASSERT_TRUE(up.waitForOutput("cluster up:", 120s)) << up.output();
  Record r;
  ASSERT_TRUE(readRecord(run, r));
  ASSERT_EQ(segments(r.clusterId).size(), 2u);
  std::ofstream(dir + "/scene.json")
      << R"({"volume": {"path": ")" + store() + R"("}, "camera": {"eye": [3, 2.5, 2], "lookAt": [0, 0, 0], "up": [0, 0, 1]},
            "image": {"width": 48, "height": 48}, "render": {"mode": "xray", "xray": {"muScale": 0.01}}})";
  int serial = 0;
  auto frame = [&]() -> std::string {
    const std::string out = dir + "/frames" + std::to_string(serial++);
    test::Process client(test::binaryPath("brickray"),
                         {"client", "--master", r.master, "--token-file", run + "/token", dir + "/scene.json", "-o", out,
                          "--frames", "1"},
                         out + ".log");
    EXPECT_EQ(client.wait(60s), 0) << client.output();
    std::ifstream f(out + "/frame_000.png", std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
  };
  const std::string before = frame();
  ASSERT_FALSE(before.empty());

  const pid_t ds = r.pidOf("dataserver1");
  ASSERT_GT(ds, 0);
  ASSERT_EQ(kill(ds, SIGKILL), 0);
  ASSERT_TRUE(up.waitForOutput("dataserver1 restarted", 60s)) << up.output();
  EXPECT_NE(up.output().find("dataserver1 (pid " + std::to_string(ds) + ") was killed by signal 9 (SIGKILL); restarting it"),
            std::string::npos)
      << up.output();
  EXPECT_NE(up.output().find("with its node's workers"), std::string::npos) << up.output();
  EXPECT_EQ(segments(r.clusterId).size(), 2u) << joined(segments(r.clusterId));
  EXPECT_EQ(frame(), before) << "the frame after the DataServer's restart";

  Record r2;
  ASSERT_TRUE(readRecord(run, r2));
  EXPECT_NE(r2.pidOf("dataserver1"), ds) << "cluster.json records the new process";
  const pid_t w = r2.pidOf("worker0");
  ASSERT_GT(w, 0);
  ASSERT_EQ(kill(w, SIGKILL), 0);
  ASSERT_TRUE(up.waitForOutput("worker0 restarted", 60s)) << up.output();
  EXPECT_EQ(frame(), before) << "the frame after the worker's restart";

  // worker1 killed again and again: five restarts, then the budget is spent.
  for (int k = 0; k < 6; ++k) {
    Record now;
    ASSERT_TRUE(readRecord(run, now));
    const pid_t victim = now.pidOf("worker1");
    ASSERT_GT(victim, 0);
    ASSERT_EQ(kill(victim, SIGKILL), 0);
    if (k < 5) {
      const std::string restarted = "worker1 restarted";
      const auto deadline = std::chrono::steady_clock::now() + 60s;
      size_t count = 0;
      while (std::chrono::steady_clock::now() < deadline) {
        const std::string out = up.output();
        count = 0;
        for (size_t p = out.find(restarted); p != std::string::npos; p = out.find(restarted, p + 1)) ++count;
        if (count >= size_t(k + 1)) break;
        std::this_thread::sleep_for(50ms);
      }
      ASSERT_EQ(count, size_t(k + 1)) << up.output();
      // cluster.json may still name the old pid for a moment after the restart line.
      for (int i = 0; i < 100; ++i) {
        Record again;
        if (readRecord(run, again) && again.pidOf("worker1") != victim) break;
        std::this_thread::sleep_for(20ms);
      }
    }
  }
  EXPECT_EQ(up.wait(60s), 1) << up.output();
  EXPECT_NE(up.output().find("worker1 ended 6 times within 60 s: its restart budget is spent"), std::string::npos)
      << up.output();
  EXPECT_EQ(stillThere(r.pids), std::vector<pid_t>{}) << "left running: " << pidList(stillThere(r.pids));
  // The restarted processes too: none whose command line names this run dir.
  for (const auto& e : fs::directory_iterator("/proc")) {
    std::ifstream f(e.path() / "cmdline", std::ios::binary);
    const std::string cmd((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    EXPECT_EQ(cmd.find(run + "/node"), std::string::npos) << "left running: " << e.path().filename().string();
  }
  EXPECT_EQ(segments(r.clusterId), std::vector<std::string>{});
  EXPECT_FALSE(fs::exists(run + "/cluster.json"));
}

TEST(ClusterLauncher, SigtermStopsTheClusterWithStatusZero) {
  const std::string dir = test::tempDir();
  const std::string run = dir + "/run";
  test::Process up(test::binaryPath("brickray"), upArgs(run, 2, 3), dir + "/up.log");
  ASSERT_TRUE(up.waitForOutput("cluster up:", 120s)) << up.output();
  EXPECT_TRUE(std::regex_search(up.output(), std::regex("cluster up: master 127\\.0\\.0\\.1:[0-9]+, 2 node\\(s\\), 3 "
                                                        "worker\\(s\\), run dir " + run + ", client token in " + run + "/token")))
      << up.output();
  Record r;
  ASSERT_TRUE(readRecord(run, r));
  ASSERT_EQ(r.pids.size(), 6u);
  EXPECT_EQ(stillThere(r.pids), r.pids);

  up.signal(SIGTERM);
  EXPECT_EQ(up.wait(30s), 0) << up.output();
  EXPECT_EQ(stillThere(r.pids), std::vector<pid_t>{}) << "left running: " << pidList(stillThere(r.pids));
  EXPECT_EQ(segments(r.clusterId), std::vector<std::string>{});
  EXPECT_FALSE(fs::exists(run + "/cluster.json"));
  EXPECT_FALSE(fs::exists(run + "/node1.sock"));
}

// PR_SET_PDEATHSIG: a launcher that cannot clean up (SIGKILL) still leaves no process; its
// record stays until `down` (or the next `up`) clears it.
TEST(ClusterLauncher, ASigkilledLauncherLeavesNoOrphans) {
  Subreaper subreaper;
  const std::string dir = test::tempDir();
  const std::string run = dir + "/run";
  test::Process up(test::binaryPath("brickray"), upArgs(run, 2, 2), dir + "/up.log");
  ASSERT_TRUE(up.waitForOutput("cluster up:", 120s)) << up.output();
  Record r;
  ASSERT_TRUE(readRecord(run, r));
  up.signal(SIGKILL);
  EXPECT_EQ(up.wait(10s), 128 + SIGKILL);
  const auto end = std::chrono::steady_clock::now() + 20s;
  while (!stillThere(r.pids).empty() && std::chrono::steady_clock::now() < end) {
    for (pid_t p : r.pids) waitpid(p, nullptr, WNOHANG);  // the orphans are this process's now
    std::this_thread::sleep_for(20ms);
  }
  EXPECT_EQ(stillThere(r.pids), std::vector<pid_t>{}) << "orphans: " << pidList(stillThere(r.pids));
  EXPECT_EQ(segments(r.clusterId), std::vector<std::string>{}) << "SIGTERMed DataServers remove their segments";

  ASSERT_TRUE(fs::exists(run + "/cluster.json"));
  test::Process down(test::binaryPath("brickray"), {"cluster", "down", "--run-dir", run}, dir + "/down.log");
  EXPECT_EQ(down.wait(60s), 0) << down.output();
  EXPECT_NE(down.output().find("cluster down: stopped 0 process(es)"), std::string::npos) << down.output();
  EXPECT_FALSE(fs::exists(run + "/cluster.json"));
}

// cluster up --tls: every TCP port speaks TLS with certificates made for the run (the key
// mode 0600, the CA's own key deleted). A client with --tls-ca streams a frame equal to the
// plain cluster's; one without it cannot connect and is told why it may be.
TEST(ClusterLauncher, WithTlsEveryTcpPortNeedsTheRunsCa) {
  const std::string dir = test::tempDir();
  const std::string run = dir + "/run";
  DownOnExit cleanup(run);
  std::vector<std::string> args = upArgs(run, 2, 2);
  args.push_back("--tls");
  test::Process up(test::binaryPath("brickray"), args, dir + "/up.log");
  ASSERT_TRUE(up.waitForOutput("cluster up:", 120s)) << up.output();
  EXPECT_NE(up.output().find("TLS CA in " + run + "/tls/ca.pem"), std::string::npos) << up.output();
  EXPECT_EQ(fs::status(run + "/tls/key.pem").permissions() & fs::perms::all,
            fs::perms::owner_read | fs::perms::owner_write);
  EXPECT_FALSE(fs::exists(run + "/tls/ca.key")) << "the CA's key is not kept";
  Record r;
  ASSERT_TRUE(readRecord(run, r));
  std::ofstream(dir + "/scene.json")
      << R"({"volume": {"path": ")" + store() + R"("}, "camera": {"eye": [3, 2.5, 2], "lookAt": [0, 0, 0], "up": [0, 0, 1]},
            "image": {"width": 48, "height": 48}, "render": {"mode": "xray", "xray": {"muScale": 0.01}}})";
  test::Process withCa(test::binaryPath("brickray"),
                       {"client", "--master", r.master, "--token-file", run + "/token", "--tls-ca", run + "/tls/ca.pem",
                        dir + "/scene.json", "-o", dir + "/tls_frames"},
                       dir + "/with_ca.log");
  ASSERT_EQ(withCa.wait(60s), 0) << withCa.output() << up.output();
  test::Process plainRender(test::binaryPath("brickray"),
                            {"render", dir + "/scene.json", "-o", dir + "/plain.png"}, dir + "/plain.log");
  ASSERT_EQ(plainRender.wait(60s), 0) << plainRender.output();
  auto a = readImage(dir + "/tls_frames/frame_000.png");
  auto b = readImage(dir + "/plain.png");
  ASSERT_TRUE(a.ok() && b.ok());
  test::expectSameImage(*a, *b, "the frame over TLS");
  test::Process withoutCa(test::binaryPath("brickray"),
                          {"client", "--master", r.master, "--token-file", run + "/token", dir + "/scene.json", "-o",
                           dir + "/plain_frames", "--connect-timeout-ms", "2000"},
                          dir + "/without_ca.log");
  EXPECT_EQ(withoutCa.wait(60s), 1) << withoutCa.output();
  EXPECT_NE(withoutCa.output().find("a master that uses TLS needs --tls-ca"), std::string::npos) << withoutCa.output();
}

TEST(ClusterLauncher, BadOptionsAreNamed) {
  const std::string dir = test::tempDir();
  const std::string run = dir + "/run";
  const std::string notAStore = dir + "/plain_folder";
  fs::create_directories(notAStore);
  struct Case {
    std::vector<std::string> args;
    std::string named;
  };
  const std::vector<Case> cases = {
      {{"cluster", "up", "--run-dir", run}, "--data"},
      {{"cluster", "up", "--data", notAStore, "--run-dir", run}, notAStore},
      {{"cluster", "up", "--data", dir + "/no_such.zarr", "--run-dir", run}, dir + "/no_such.zarr"},
      {{"cluster", "up", "--data", store(), "--nodes", "0", "--run-dir", run}, "--nodes"},
      {{"cluster", "up", "--data", store(), "--workers", "257", "--run-dir", run}, "--workers"},
      {{"cluster", "up", "--data", store(), "--fetch", "nfs", "--run-dir", run}, "--fetch"},
  };
  int i = 0;
  for (const auto& c : cases) {
    test::Process p(test::binaryPath("brickray"), c.args, dir + "/bad" + std::to_string(i++) + ".log");
    const int rc = p.wait(30s);
    EXPECT_NE(rc, 0) << c.named << ": " << p.output();
    EXPECT_NE(rc, -1) << c.named << ": still running";
    EXPECT_NE(p.output().find(c.named), std::string::npos) << "the message names " << c.named << ": " << p.output();
  }
  EXPECT_FALSE(fs::exists(run + "/cluster.json")) << "nothing was started";
}

}  // namespace

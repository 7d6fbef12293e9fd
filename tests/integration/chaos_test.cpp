// The chaos test of a supervised cluster (`brickray cluster up`, 2 nodes, 3 workers): a
// 100-frame orbit streams while a killer SIGKILLs a random worker every ~1.5 s and each
// DataServer once. Every frame must arrive and equal the single-process render of its view;
// afterwards the cluster is healthy (every worker registered, a frame renders) and, once it is
// down, no process and nothing in /dev/shm is left. Bounded: the orbit, the kills and the
// checks take about a minute.
#include <gtest/gtest.h>

#include <signal.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <random>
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

std::string readAll(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
}

TEST(Chaos, AnOrbitSurvivesKilledWorkersAndDataServersFrameForFrame) {
  Subreaper subreaper;
  const std::string dir = test::tempDir() + "/chaos";
  fs::create_directories(dir);
  const std::string run = dir + "/run";
  DownOnExit cleanup(run);
  constexpr int kFrames = 100;
  // DVR of the 64³ sphere at 200², one render thread per worker: frames of some tens of ms,
  // so the orbit lasts long enough for the kills below to land while frames are in flight.
  std::ofstream(dir + "/scene.json")
      << R"({"volume": {"path": ")" + store() + R"("}, "camera": {"eye": [3, 2.5, 2], "lookAt": [0, 0, 0], "up": [0, 0, 1]},
            "image": {"width": 200, "height": 200},
            "render": {"mode": "dvr", "dvr": {"step": 0.25}},
            "transferFunction": {"colormap": "viridis", "range": [0, 1], "opacity": [[0.0, 0.0], [1.0, 0.3]]}})";
  test::Process ref(test::binaryPath("brickray"),
                    {"render", dir + "/scene.json", "--orbit", std::to_string(kFrames), "-o", dir + "/ref.png"},
                    dir + "/ref.log");
  ASSERT_EQ(ref.wait(300s), 0) << ref.output();
  {
    auto first = readImage(dir + "/ref_000.png");
    ASSERT_TRUE(first.ok());
    test::expectNonTrivial(*first, "the single-process reference");  // blank frames would compare equal
  }

  std::vector<std::string> args = upArgs(run, 2, 3);
  args.insert(args.end(), {"--tile", "32"});
  test::Process up(test::binaryPath("brickray"), args, dir + "/up.log");
  ASSERT_TRUE(up.waitForOutput("cluster up:", 120s)) << up.output();
  Record r;
  ASSERT_TRUE(readRecord(run, r));
  const std::vector<pid_t> firstPids = r.pids;

  test::Process client(test::binaryPath("brickray"),
                       {"client", "--master", r.master, "--token-file", run + "/token", dir + "/scene.json", "--orbit",
                        std::to_string(kFrames), "-o", dir + "/frames", "--pipeline", "1"},
                       dir + "/client.log");
  // The killer: a random worker every ~0.5 s (the least killed of them, at most 4 times each,
  // within every worker's restart budget of 5 a minute), dataserver0 at the 3rd kill,
  // dataserver1 at the 7th, until the orbit is done.
  std::atomic<bool> orbitDone{false};
  std::vector<std::string> killed;
  std::thread killer([&] {
    std::mt19937 rng(12345);
    int kills[3] = {0, 0, 0};
    for (int round = 0; !orbitDone; ++round) {
      for (int i = 0; i < 5 && !orbitDone; ++i) std::this_thread::sleep_for(100ms);
      if (orbitDone) break;
      std::string victim;
      if (round == 2 || round == 6) {
        victim = round == 2 ? "dataserver0" : "dataserver1";
      } else {
        const int least = *std::min_element(kills, kills + 3);
        if (least >= 4) continue;
        std::vector<int> pick;
        for (int w = 0; w < 3; ++w)
          if (kills[w] == least) pick.push_back(w);
        const int w = pick[std::uniform_int_distribution<size_t>(0, pick.size() - 1)(rng)];
        ++kills[w];
        victim = "worker" + std::to_string(w);
      }
      Record now;
      if (!readRecord(run, now)) continue;
      const pid_t pid = now.pidOf(victim);
      if (pid > 0 && kill(pid, SIGKILL) == 0) killed.push_back(victim + " (pid " + std::to_string(pid) + ")");
    }
  });
  const int rc = client.wait(600s);
  orbitDone = true;
  killer.join();
  ASSERT_EQ(rc, 0) << client.output() << "\nlauncher:\n" << up.output();
  const std::string said = client.output();
  std::printf("chaos: the client said: %s\n", said.substr(said.size() > 600 ? said.size() - 600 : 0).c_str());
  std::string list;
  for (const auto& k : killed) list += k + " ";
  std::printf("chaos: %zu processes SIGKILLed during the orbit: %s\n", killed.size(), list.c_str());
  EXPECT_GE(killed.size(), 6u) << "the orbit ended before both DataServers were killed: " << list;
  EXPECT_NE(list.find("dataserver0"), std::string::npos) << list;
  EXPECT_NE(list.find("dataserver1"), std::string::npos) << list;

  // Every frame arrived and equals the single-process render of its view, pixel for pixel.
  int same = 0;
  for (int i = 0; i < kFrames; ++i) {
    const int failuresBefore = ::testing::UnitTest::GetInstance()->current_test_info()->result()->total_part_count();
    char name[32];
    std::snprintf(name, sizeof name, "%03d.png", i);
    const std::string got = dir + "/frames/orbit_" + name, want = dir + "/ref_" + name;
    ASSERT_TRUE(fs::exists(got)) << "frame " << i << " never arrived";
    auto a = readImage(got);
    auto b = readImage(want);
    ASSERT_TRUE(a.ok() && b.ok()) << got << " / " << want;
    test::expectSameImage(*a, *b, "orbit frame " + std::to_string(i));
    same += ::testing::UnitTest::GetInstance()->current_test_info()->result()->total_part_count() == failuresBefore;
  }
  EXPECT_EQ(same, kFrames);

  // Healthy afterwards: every child restarted as needed and running, the three workers
  // registered again, and a frame renders.
  ASSERT_TRUE(test::waitUntil(
      [&] {
        Record now;
        return readRecord(run, now) && now.pids.size() == 6 && stillThere(now.pids) == now.pids;
      },
      60s))
      << up.output();
  EXPECT_TRUE(up.running()) << up.output();
  test::Process after(test::binaryPath("brickray"),
                      {"client", "--master", r.master, "--token-file", run + "/token", dir + "/scene.json", "-o",
                       dir + "/after", "--frames", "1"},
                      dir + "/after.log");
  EXPECT_EQ(after.wait(60s), 0) << after.output();
  EXPECT_EQ(readAll(dir + "/after/frame_000.png").empty(), false);

  up.signal(SIGTERM);
  EXPECT_EQ(up.wait(60s), 0) << up.output();
  Record last;
  EXPECT_FALSE(readRecord(run, last)) << "cluster.json is removed";
  EXPECT_EQ(stillThere(firstPids), std::vector<pid_t>{});
  EXPECT_EQ(segments(r.clusterId), std::vector<std::string>{}) << "left in /dev/shm";
}

}  // namespace

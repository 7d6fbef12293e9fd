// Helpers of the tests that run `brickray cluster up` as a user does (cluster_launcher_test,
// chaos_test): the cluster's record, its processes and its shared-memory segments, checked on
// the system itself.
#pragma once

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
#include <string>
#include <thread>
#include <vector>

#include "tests/support/process.h"
#include "tests/support/test_support.h"

namespace brickray::test::launcher {

using namespace std::chrono_literals;
namespace fs = std::filesystem;

// 64³ sphere in 32³ bricks: 8 chunks, enough for two nodes to own some each.
inline const std::string& store() {
  static const std::string path = [] {
    const std::string dir = test::tempDir();
    const std::string out = dir + "/s.zarr";
    test::Process ingest(test::binaryPath("brickray"), {"ingest", "procedural:sphere:64", "-o", out, "--brick", "32"},
                         dir + "/ingest.log");
    EXPECT_EQ(ingest.wait(120s), 0) << ingest.output();
    return out;
  }();
  return path;
}

struct Record {
  std::string clusterId;
  std::string master;
  pid_t supervisor = -1;
  std::vector<std::string> names;
  std::vector<pid_t> pids;  // the children, in start order
  std::vector<std::string> shm;

  pid_t pidOf(const std::string& name) const {
    for (size_t i = 0; i < names.size(); ++i)
      if (names[i] == name) return pids[i];
    return -1;
  }
};

inline bool readRecord(const std::string& runDir, Record& r) {
  std::ifstream f(runDir + "/cluster.json");
  if (!f) return false;
  const nlohmann::json j = nlohmann::json::parse(f, nullptr, false);
  if (j.is_discarded()) return false;
  r.clusterId = j.value("clusterId", "");
  r.master = j.value("master", "");
  r.supervisor = j.at("supervisor").at("pid").get<pid_t>();
  r.names.clear();
  r.pids.clear();
  for (const auto& c : j.at("children")) {
    r.names.push_back(c.at("name").get<std::string>());
    r.pids.push_back(c.at("pid").get<pid_t>());
  }
  r.shm = j.value("shm", std::vector<std::string>{});
  return true;
}

// Gone: no such process at all (a zombie still answers kill(pid, 0)).
inline bool gone(pid_t pid) { return kill(pid, 0) != 0 && errno == ESRCH; }

inline std::vector<pid_t> stillThere(const std::vector<pid_t>& pids) {
  std::vector<pid_t> out;
  for (pid_t p : pids)
    if (!gone(p)) out.push_back(p);
  return out;
}

inline std::string pidList(const std::vector<pid_t>& pids) {
  std::string s;
  for (pid_t p : pids) s += (s.empty() ? "" : " ") + std::to_string(p);
  return s;
}

// /dev/shm/brickray-<clusterid>-* (the cluster's segments, whoever should have removed them).
inline std::vector<std::string> segments(const std::string& clusterId) {
  std::vector<std::string> out;
  const std::string prefix = "brickray-" + clusterId + "-";
  for (const auto& e : fs::directory_iterator("/dev/shm"))
    if (e.path().filename().string().rfind(prefix, 0) == 0) out.push_back(e.path().string());
  return out;
}

inline std::string joined(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += x + " ";
  return s;
}

inline std::vector<std::string> upArgs(const std::string& runDir, int nodes, int workers) {
  return {"cluster", "up", "--nodes", std::to_string(nodes), "--workers", std::to_string(workers), "--data", store(),
          "--run-dir", runDir, "--threads", "1", "--cache-bytes", "16M", "--ready-timeout", "60"};
}

// Reaps orphans reparented to this process (it is a subreaper in the tests that need it).
inline void reapOrphan(pid_t pid, std::chrono::milliseconds timeout) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    int st = 0;
    const pid_t r = waitpid(pid, &st, WNOHANG);
    if (r == pid || (r < 0 && errno == ECHILD)) return;
    std::this_thread::sleep_for(20ms);
  }
}

// While alive, orphans (the --background supervisor, the children of a SIGKILLed launcher)
// become children of this process, so that they can be reaped and then really are gone,
// whatever init does with zombies.
class Subreaper {
 public:
  Subreaper() { prctl(PR_SET_CHILD_SUBREAPER, 1); }
  ~Subreaper() { prctl(PR_SET_CHILD_SUBREAPER, 0); }
};

// A test that fails half-way leaves no cluster behind.
class DownOnExit {
 public:
  explicit DownOnExit(std::string runDir) : runDir_(std::move(runDir)) {}
  ~DownOnExit() {
    if (!fs::exists(runDir_ + "/cluster.json")) return;
    test::Process down(test::binaryPath("brickray"), {"cluster", "down", "--run-dir", runDir_},
                       runDir_ + "/down-cleanup.log");
    down.wait(60s);
  }

 private:
  std::string runDir_;
};

}  // namespace brickray::test::launcher

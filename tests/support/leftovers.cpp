#include "tests/support/leftovers.h"

#include <gtest/gtest.h>
#include <signal.h>
#include <sys/mman.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "tests/support/process.h"

namespace brickray::test {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;

// How long a process or segment may take to go after the test's last statement: a SIGTERMed
// DataServer unmaps and unlinks within milliseconds, a launcher's supervisor within its stop
// sequence.
constexpr auto kGrace = 5s;

// A /proc file of a process that may exit while it is read (the read then fails with ESRCH,
// which libstdc++ throws from the stream buffer): what was read, or "".
std::string readFile(const fs::path& p) {
  try {
    std::ifstream in(p, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  } catch (const std::exception&) {
    return "";
  }
}

std::vector<pid_t> pids() {
  std::vector<pid_t> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator("/proc", ec)) {
    const std::string n = e.path().filename().string();
    if (!n.empty() && n.find_first_not_of("0123456789") == std::string::npos) out.push_back(pid_t(std::stol(n)));
  }
  return out;
}

// Live processes carrying this binary's owner marker (zombies have an empty environment).
std::vector<pid_t> ownedProcesses() {
  const std::string marker = std::string(kOwnerVariable) + "=" + ownerMarker();
  std::vector<pid_t> out;
  for (pid_t p : pids()) {
    if (p == ::getpid()) continue;
    const std::string env = readFile("/proc/" + std::to_string(p) + "/environ");
    for (size_t i = 0; i < env.size();) {
      const size_t end = env.find('\0', i);
      if (env.compare(i, (end == std::string::npos ? env.size() : end) - i, marker) == 0) {
        out.push_back(p);
        break;
      }
      if (end == std::string::npos) break;
      i = end + 1;
    }
  }
  return out;
}

std::string commandLine(pid_t p) {
  std::string c = readFile("/proc/" + std::to_string(p) + "/cmdline");
  for (char& ch : c)
    if (ch == '\0') ch = ' ';
  return c;
}

std::set<std::string> segments() {
  std::set<std::string> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator("/dev/shm", ec)) {
    const std::string n = e.path().filename().string();
    if (n.rfind("brickray-", 0) == 0) out.insert(n);
  }
  return out;
}

// Segment names some live process maps.
std::set<std::string> mappedSegments() {
  std::set<std::string> out;
  for (pid_t p : pids()) {
    std::istringstream maps(readFile("/proc/" + std::to_string(p) + "/maps"));
    std::string line;
    while (std::getline(maps, line)) {
      const size_t at = line.find("/dev/shm/brickray-");
      if (at == std::string::npos) continue;
      std::string name = line.substr(at + 9);
      if (const size_t del = name.find(" (deleted)"); del != std::string::npos) name.resize(del);
      out.insert(name);
    }
  }
  return out;
}

class LeftoverCheck : public ::testing::EmptyTestEventListener {
 public:
  void OnTestStart(const ::testing::TestInfo&) override { before_ = segments(); }

  void OnTestEnd(const ::testing::TestInfo&) override {
    const auto end = std::chrono::steady_clock::now() + kGrace;
    std::vector<pid_t> procs;
    std::vector<std::string> orphans;
    for (;;) {
      procs = ownedProcesses();
      orphans.clear();
      const std::set<std::string> mapped = mappedSegments();
      for (const std::string& s : segments())
        if (!before_.count(s) && !mapped.count(s)) orphans.push_back(s);
      if ((procs.empty() && orphans.empty()) || std::chrono::steady_clock::now() >= end) break;
      std::this_thread::sleep_for(50ms);
    }
    for (pid_t p : procs) {
      ADD_FAILURE() << "the test left process " << p << " running: " << commandLine(p);
      ::kill(p, SIGKILL);
    }
    for (const std::string& s : orphans)
      ADD_FAILURE() << "the test left shared-memory segment /dev/shm/" << s << " that no process maps";
    if (procs.empty() && orphans.empty()) return;
    // Clean up for the tests that follow: the killed processes' segments too.
    const auto killed = std::chrono::steady_clock::now() + kGrace;
    while (!ownedProcesses().empty() && std::chrono::steady_clock::now() < killed) std::this_thread::sleep_for(50ms);
    const std::set<std::string> mapped = mappedSegments();
    for (const std::string& s : segments())
      if (!before_.count(s) && !mapped.count(s)) ::shm_unlink(("/" + s).c_str());
  }

 private:
  std::set<std::string> before_;
};

}  // namespace

void installLeftoverCheck() {
  static bool installed = false;
  if (installed) return;
  installed = true;
  ::testing::UnitTest::GetInstance()->listeners().Append(new LeftoverCheck);
}

}  // namespace brickray::test

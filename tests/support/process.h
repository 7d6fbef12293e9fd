// Real child processes for integration tests: spawn an executable with arguments, its stdout
// and stderr into a log file, wait for a line in it, signal it, reap it.
//
// Nothing a test starts outlives it:
// - every child gets PR_SET_PDEATHSIG(SIGTERM), so when the test binary dies (a crash, a
//   ctest timeout's SIGKILL) its DataServers, masters and workers are told to stop and clean
//   up; the signal follows the *thread* that forked, so create a Process on the test's main
//   thread (or on a thread that outlives it);
// - every child (and everything it starts, through the inherited environment) carries
//   BRICKRAY_TEST_OWNER=<pid of the test binary>, which leftovers.h uses to find what a test
//   left running;
// - the destructor stops a child still running with SIGTERM, then SIGKILL after 5 s; after a
//   SIGKILL it removes the DataServer segments named after the child (/dev/shm/brickray-ds-PID-*),
//   which only a clean exit would have removed.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <string>
#include <vector>

namespace brickray::test {

class Process {
 public:
  // Starts `exe` with `args`; output goes to `log` (truncated).
  Process(const std::string& exe, const std::vector<std::string>& args, const std::string& log);
  ~Process();  // stops a child still running (SIGTERM, SIGKILL after 5 s) and reaps it
  Process(const Process&) = delete;
  Process& operator=(const Process&) = delete;

  pid_t pid() const { return pid_; }
  // Waits until the log contains `text` (true) or the process exits or time runs out (false).
  bool waitForOutput(const std::string& text, std::chrono::milliseconds timeout);
  // Sends a signal (SIGTERM, SIGKILL, ...).
  void signal(int sig);
  // Waits for exit; returns the exit status (128 + signal when killed), or -1 on timeout.
  int wait(std::chrono::milliseconds timeout);
  bool running();
  std::string output() const;
  // The child's peak resident memory in KiB (its ru_maxrss once reaped; 0 before).
  long peakResidentKiB() const { return peakKiB_; }

 private:
  pid_t pid_ = -1;
  int status_ = -1;
  long peakKiB_ = 0;
  std::string log_;
};

// The path of an executable of this build (build/bin/NAME).
std::string binaryPath(const std::string& name);

// The environment variable every child of a test binary carries (its value: the test
// binary's pid), and that value for this process.
constexpr const char* kOwnerVariable = "BRICKRAY_TEST_OWNER";
std::string ownerMarker();

// A TCP port on 127.0.0.1 held for as long as this object lives, so that no other process can
// be handed it by the kernel in the meantime (ctest -j runs several test binaries at once).
// The socket is bound with SO_REUSEPORT and never listens: a gRPC server (which also sets
// SO_REUSEPORT, its default on Linux) binds the same port and receives every connection,
// while any other bind of the port, and the kernel's choice of an ephemeral port, skips it.
class PortReservation {
 public:
  PortReservation();
  ~PortReservation();
  PortReservation(PortReservation&& o) noexcept;
  PortReservation& operator=(PortReservation&&) = delete;
  PortReservation(const PortReservation&) = delete;
  int port() const { return port_; }
  std::string address() const { return "127.0.0.1:" + std::to_string(port_); }
  // Lets the port go, just before the server that is to bind it starts (servers do not share
  // ports: no SO_REUSEPORT); the number stays.
  void release();

 private:
  int fd_ = -1;
  int port_ = 0;
};

}  // namespace brickray::test

// Real child processes for integration tests: spawn an executable with arguments, its stdout
// and stderr into a log file, wait for a line in it, signal it, reap it.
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

 private:
  pid_t pid_ = -1;
  int status_ = -1;
  std::string log_;
};

// The path of an executable of this build (build/bin/NAME).
std::string binaryPath(const std::string& name);
// A TCP port on 127.0.0.1 that was free a moment ago.
int freePort();

}  // namespace brickray::test

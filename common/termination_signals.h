// SIGINT/SIGTERM for the long-running services (DataServer, master, worker): constructing one
// at start-up, before any thread exists, blocks them in every thread (threads inherit the
// mask); one thread then takes them synchronously with wait() and stops the service.
#pragma once

#include <signal.h>

namespace brickray {

class TerminationSignals {
 public:
  TerminationSignals() {
    sigemptyset(&set_);
    sigaddset(&set_, SIGINT);
    sigaddset(&set_, SIGTERM);
    pthread_sigmask(SIG_BLOCK, &set_, nullptr);
  }
  // Waits for SIGINT or SIGTERM and returns it.
  int wait() const {
    int sig = 0;
    sigwait(&set_, &sig);
    return sig;
  }
  static const char* name(int sig) { return sig == SIGINT ? "SIGINT" : "SIGTERM"; }

 private:
  sigset_t set_;
};

}  // namespace brickray

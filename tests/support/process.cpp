#include "tests/support/process.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <sstream>
#include <stdexcept>
#include <thread>

namespace brickray::test {

std::string ownerMarker() { return std::to_string(::getpid()); }

namespace {

// Sets BRICKRAY_TEST_OWNER once, before the first fork (children inherit `environ`).
void markEnvironment() {
  static std::once_flag once;
  std::call_once(once, [] { ::setenv(kOwnerVariable, ownerMarker().c_str(), 1); });
}

// The segments a DataServer with this pid creates by default (dataserver/shm_segment.h:
// /brickray-ds-PID-NODE) and removes only on a clean exit.
void removeSegmentsOf(pid_t pid) {
  namespace fs = std::filesystem;
  const std::string prefix = "brickray-ds-" + std::to_string(pid) + "-";
  std::error_code ec;
  for (const auto& e : fs::directory_iterator("/dev/shm", ec))
    if (e.path().filename().string().rfind(prefix, 0) == 0) fs::remove(e.path(), ec);
}

}  // namespace

Process::Process(const std::string& exe, const std::vector<std::string>& args, const std::string& log) : log_(log) {
  markEnvironment();
  std::vector<std::string> all{exe};
  all.insert(all.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : all) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  const pid_t parent = ::getpid();
  // A close-on-exec pipe: it reads EOF once exec has succeeded, so the constructor returns with
  // the program running (its environment, which leftovers.h reads, is the exec'd one).
  int ready[2];
  if (::pipe2(ready, O_CLOEXEC) != 0) ready[0] = ready[1] = -1;
  pid_ = fork();
  if (pid_ == 0) {
    // Only async-signal-safe calls until exec.
    ::prctl(PR_SET_PDEATHSIG, SIGTERM);
    if (::getppid() != parent) _exit(127);  // the test binary died before prctl took effect
    const int fd = open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd >= 0) {
      dup2(fd, 1);
      dup2(fd, 2);
    }
    execv(exe.c_str(), argv.data());
    const int err = errno;
    if (ready[1] >= 0) (void)!::write(ready[1], &err, sizeof err);
    _exit(127);
  }
  if (ready[1] >= 0) ::close(ready[1]);
  if (ready[0] >= 0) {
    int err = 0;
    while (::read(ready[0], &err, sizeof err) < 0 && errno == EINTR) {
    }
    ::close(ready[0]);
  }
}

Process::~Process() {
  // SIGTERM first: a DataServer then removes its shared-memory segment and socket.
  if (running()) {
    kill(pid_, SIGTERM);
    if (wait(std::chrono::seconds(5)) == -1) {
      kill(pid_, SIGKILL);
      wait(std::chrono::seconds(10));
    }
  }
  // Killed (by the test or above): what a clean exit would have removed is removed here.
  if (status_ == 128 + SIGKILL) removeSegmentsOf(pid_);
}

std::string Process::output() const {
  std::ifstream f(log_);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

bool Process::running() {
  if (pid_ <= 0 || status_ >= 0) return false;
  int st = 0;
  struct rusage ru {};
  const pid_t r = wait4(pid_, &st, WNOHANG, &ru);
  if (r == pid_) {
    status_ = WIFEXITED(st) ? WEXITSTATUS(st) : 128 + WTERMSIG(st);
    peakKiB_ = ru.ru_maxrss;
    return false;
  }
  return r == 0;
}

bool Process::waitForOutput(const std::string& text, std::chrono::milliseconds timeout) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    if (output().find(text) != std::string::npos) return true;
    if (!running()) return output().find(text) != std::string::npos;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return false;
}

void Process::signal(int sig) {
  if (pid_ > 0 && status_ < 0) kill(pid_, sig);
}

int Process::wait(std::chrono::milliseconds timeout) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (running()) {
    if (std::chrono::steady_clock::now() >= end) return -1;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return status_;
}

std::string binaryPath(const std::string& name) { return std::string(BRICKRAY_BINARY_DIR) + "/bin/" + name; }

PortReservation::PortReservation() {
  fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  const int one = 1;
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof a;
  if (fd_ < 0 || ::setsockopt(fd_, SOL_SOCKET, SO_REUSEPORT, &one, sizeof one) != 0 ||
      ::bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
      ::getsockname(fd_, reinterpret_cast<sockaddr*>(&a), &len) != 0)
    throw std::runtime_error(std::string("cannot reserve a port on 127.0.0.1: ") + std::strerror(errno));
  port_ = ntohs(a.sin_port);
}

PortReservation::PortReservation(PortReservation&& o) noexcept : fd_(o.fd_), port_(o.port_) { o.fd_ = -1; }

PortReservation::~PortReservation() { release(); }

void PortReservation::release() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

}  // namespace brickray::test

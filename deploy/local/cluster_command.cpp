// brickray cluster up|down: the local multi-process launcher (see cluster_command.h).
//
// The supervisor (the foreground launcher, or the process `up --background` starts) owns every
// child: it forks them from its main thread, so PR_SET_PDEATHSIG fires when it dies, and it
// alone reaps them. It waits for signals and child exits with sigtimedwait on a blocked mask
// (no handlers, so nothing runs asynchronously); children get the mask and dispositions reset.
#include "deploy/local/cluster_command.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/file.h>
#include <sys/mman.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <climits>
#include <cstdio>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <random>
#include <regex>
#include <sstream>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "common/error.h"
#include "master/master_client.h"
#include "proto/grpc_util.h"

namespace brickray::cli {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

constexpr auto kStopGrace = 5s;  // SIGTERM → SIGKILL, per group (workers, master, DataServers)
// A child that ends is restarted, at most kMaxRestarts times within kRestartWindow.
constexpr int kMaxRestarts = 5;
constexpr std::chrono::seconds kRestartWindow{60};
constexpr size_t kLogTailLines = 20;

const char* const kDataServerExe = "brickray-dataserver";
const char* const kMasterExe = "brickray-master";
const char* const kWorkerExe = "brickray-worker";

struct UpOptions {
  int nodes = 1;
  int workers = 1;
  int threads = 0;  // per worker; 0: max(1, hardware_concurrency / workers)
  std::string data;
  std::string cacheBytes = "1G";
  int port = 0;
  int tile = 64;
  int64_t maxPixels = 4096LL * 4096LL;  // passed to the master
  int tileDeadlineMs = 10000;           // passed to the master
  std::string fetch = "peer";
  std::string prefetchShare = "0.5";  // passed to the DataServers
  std::string runDir;
  bool background = false;
  // Hidden: "LOCKFD,REPORTFD" in the supervisor that `--background` execs (inherited fds).
  std::string supervise;
  double readyTimeout = 60;  // seconds, per start phase
  bool tls = false;          // a CA and a certificate for 127.0.0.1 in RUN/tls; every TCP port uses TLS
  int http = -1;             // the master's viewer port on 127.0.0.1 (0: ephemeral); -1: none
  bool metrics = false;      // each DataServer serves /metrics on an ephemeral 127.0.0.1 port
};

struct DownOptions {
  std::string runDir;
  double timeout = 30;  // seconds
};

Clock::duration seconds(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

std::string defaultRunDir() { return "/tmp/brickray-cluster-" + std::to_string(getuid()); }

void printError(const std::string& message) {
  std::fprintf(stderr, "brickray: error: %s\n", message.c_str());
  std::fflush(stderr);
}

std::string signalName(int sig) {
  const char* abbrev = sigabbrev_np(sig);
  return abbrev ? std::string("SIG") + abbrev : "signal " + std::to_string(sig);
}

std::string describeExit(int waitStatus) {
  if (WIFEXITED(waitStatus)) return "exited with status " + std::to_string(WEXITSTATUS(waitStatus));
  if (WIFSIGNALED(waitStatus)) {
    const int sig = WTERMSIG(waitStatus);
    return "was killed by signal " + std::to_string(sig) + " (" + signalName(sig) + ")";
  }
  return "ended (wait status " + std::to_string(waitStatus) + ")";
}

// The last lines of a log, indented, for an error message.
std::string logTail(const std::string& path, size_t lines = kLogTailLines) {
  std::ifstream f(path);
  if (!f) return "  (no log at " + path + ")\n";
  std::deque<std::string> last;
  std::string line;
  while (std::getline(f, line)) {
    last.push_back(line);
    if (last.size() > lines) last.pop_front();
  }
  if (last.empty()) return "  (" + path + " is empty)\n";
  std::string out;
  for (const auto& l : last) out += "  | " + l + "\n";
  return out;
}

std::vector<std::string> concat(std::vector<std::string> a, const std::vector<std::string>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

std::string joinList(const std::vector<std::string>& items) {
  std::string out;
  for (const auto& s : items) out += (out.empty() ? "" : ",") + s;
  return out;
}

// ---------------------------------------------------------------------------------------
// Processes by pid (children of another process too, e.g. for `down`)
// ---------------------------------------------------------------------------------------

// /proc/PID/stat: the state (field 3) and the start time in clock ticks since boot (field 22),
// which together with the pid identify a process across pid reuse.
bool readProcStat(pid_t pid, char& state, uint64_t& startTime) {
  std::ifstream f("/proc/" + std::to_string(pid) + "/stat");
  std::string line;
  if (!std::getline(f, line)) return false;
  const size_t close = line.rfind(')');
  if (close == std::string::npos || close + 2 > line.size()) return false;
  std::istringstream in(line.substr(close + 2));
  std::vector<std::string> fields;
  for (std::string field; in >> field;) fields.push_back(field);
  if (fields.size() < 20 || fields[0].empty()) return false;
  state = fields[0][0];
  try {
    startTime = std::stoull(fields[19]);
  } catch (...) {
    return false;
  }
  return true;
}

uint64_t startTimeOf(pid_t pid) {
  char state = 0;
  uint64_t t = 0;
  return readProcStat(pid, state, t) ? t : 0;
}

// Whether the process recorded as (pid, startTime) still runs: it exists, is no zombie and is
// not a later process that reused the pid (startTime 0: not checked).
bool isRunning(pid_t pid, uint64_t startTime) {
  if (pid <= 0) return false;
  if (kill(pid, 0) != 0 && errno == ESRCH) return false;
  char state = 0;
  uint64_t t = 0;
  if (!readProcStat(pid, state, t)) return false;
  if (state == 'Z' || state == 'X') return false;
  return startTime == 0 || t == startTime;
}

// Starts exe with args between fork and exec: SIGTERM when this (forking) thread's process dies,
// checked against a parent that died before prctl; its own process group, so a terminal's
// Ctrl-C reaches only the supervisor, which stops the children in order; signal mask and
// dispositions reset (a launcher started with `&` ignores SIGINT); stdin from /dev/null;
// stdout and stderr to `log` (truncated, or appended to for a restart). Only async-signal-safe
// calls after fork.
Result<pid_t> spawnChild(const std::string& exe, const std::vector<std::string>& args, const std::string& log,
                         bool append = false) {
  const int logFd = open(log.c_str(), O_WRONLY | O_CREAT | (append ? O_APPEND : O_TRUNC) | O_CLOEXEC, 0644);
  if (logFd < 0) return internalError("cannot create log " + log + ": " + std::strerror(errno));
  const int nullFd = open("/dev/null", O_RDONLY | O_CLOEXEC);
  if (nullFd < 0) {
    close(logFd);
    return internalError(std::string("cannot open /dev/null: ") + std::strerror(errno));
  }
  std::vector<std::string> all{exe};
  all.insert(all.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : all) argv.push_back(a.data());
  argv.push_back(nullptr);
  const std::string execFailed = "brickray cluster: cannot execute " + exe + "\n";
  const pid_t parent = getpid();

  const pid_t pid = fork();
  if (pid == 0) {
    if (prctl(PR_SET_PDEATHSIG, SIGTERM) != 0 || getppid() != parent) _exit(126);
    setpgid(0, 0);
    sigset_t none;
    sigemptyset(&none);
    sigprocmask(SIG_SETMASK, &none, nullptr);
    struct sigaction dfl {};
    dfl.sa_handler = SIG_DFL;
    for (int sig : {SIGINT, SIGTERM, SIGHUP, SIGQUIT, SIGPIPE, SIGCHLD}) sigaction(sig, &dfl, nullptr);
    dup2(nullFd, 0);
    dup2(logFd, 1);
    dup2(logFd, 2);
    execv(exe.c_str(), argv.data());
    const ssize_t ignored = write(2, execFailed.data(), execFailed.size());
    (void)ignored;
    _exit(127);
  }
  const int forkErrno = errno;
  close(logFd);
  close(nullFd);
  if (pid < 0) return internalError("cannot start " + exe + ": fork: " + std::strerror(forkErrno));
  return pid;
}

// n distinct TCP ports on 127.0.0.1, held: every DataServer needs all its peers' addresses
// before any of them starts, so the ports are bound here (never listening) and the sockets
// stay open in `held` until just before the DataServers start (servers bind without
// SO_REUSEPORT, so a port cannot be shared). The caller closes `held`.
Result<std::vector<int>> pickFreePorts(int n, std::vector<int>& held) {
  std::vector<int> ports;
  for (int i = 0; i < n; ++i) {
    const int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0) return internalError(std::string("cannot pick a free port: socket: ") + std::strerror(errno));
    held.push_back(fd);
    const int one = 1;
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = 0;
    socklen_t len = sizeof a;
    if (setsockopt(fd, SOL_SOCKET, SO_REUSEPORT, &one, sizeof one) != 0 ||
        bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
        getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) != 0)
      return internalError(std::string("cannot pick a free port on 127.0.0.1: ") + std::strerror(errno));
    ports.push_back(ntohs(a.sin_port));
  }
  return ports;
}

Result<std::string> executableDir() {
  char buf[PATH_MAX];
  const ssize_t n = readlink("/proc/self/exe", buf, sizeof buf - 1);
  if (n <= 0) return internalError(std::string("cannot read /proc/self/exe: ") + std::strerror(errno));
  return fs::path(std::string(buf, size_t(n))).parent_path().string();
}

// ---------------------------------------------------------------------------------------
// RUN/cluster.json
// ---------------------------------------------------------------------------------------

struct RecordedProcess {
  std::string name;
  std::string role;  // "supervisor", "dataserver", "master", "worker"
  pid_t pid = -1;
  uint64_t startTime = 0;
};

struct ClusterRecord {
  std::string clusterId;
  std::string state;  // "starting", "up"
  RecordedProcess supervisor;
  std::string master;  // host:port, empty before the master is ready
  std::string data;
  std::vector<std::string> sockets;
  std::vector<std::string> shm;  // POSIX shared-memory names ("/brickray-ID-nodeI")
  std::vector<RecordedProcess> children;
};

std::string recordPath(const std::string& runDir) { return runDir + "/cluster.json"; }

Status writeRecord(const std::string& runDir, const ClusterRecord& r, const nlohmann::json& extra) {
  nlohmann::json j = extra;
  j["clusterId"] = r.clusterId;
  j["state"] = r.state;
  j["supervisor"] = {{"pid", r.supervisor.pid}, {"startTime", r.supervisor.startTime}};
  j["master"] = r.master;
  j["data"] = r.data;
  j["runDir"] = runDir;
  j["sockets"] = r.sockets;
  j["shm"] = r.shm;
  nlohmann::json children = nlohmann::json::array();
  for (const auto& c : r.children)
    children.push_back({{"name", c.name}, {"role", c.role}, {"pid", c.pid}, {"startTime", c.startTime}});
  j["children"] = children;
  // Written whole to a temporary file and renamed, so a reader sees the old or the new record.
  const std::string path = recordPath(runDir);
  const std::string tmp = path + ".tmp." + std::to_string(getpid());
  {
    std::ofstream f(tmp, std::ios::trunc);
    f << j.dump(2) << "\n";
    f.flush();
    if (!f) return internalError("cannot write " + tmp);
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    const int e = errno;
    std::remove(tmp.c_str());
    return internalError("cannot rename " + tmp + " to " + path + ": " + std::strerror(e));
  }
  return okStatus();
}

// The record of RUN, or nullopt when there is none.
Result<std::optional<ClusterRecord>> readRecord(const std::string& runDir) {
  const std::string path = recordPath(runDir);
  std::error_code ec;
  if (!fs::exists(path, ec)) return std::optional<ClusterRecord>();
  std::ifstream f(path);
  if (!f) return internalError("cannot read " + path);
  try {
    const nlohmann::json j = nlohmann::json::parse(f);
    ClusterRecord r;
    r.clusterId = j.at("clusterId").get<std::string>();
    r.state = j.value("state", "");
    r.supervisor.name = "supervisor";
    r.supervisor.role = "supervisor";
    r.supervisor.pid = j.at("supervisor").at("pid").get<pid_t>();
    r.supervisor.startTime = j.at("supervisor").value("startTime", uint64_t(0));
    r.master = j.value("master", "");
    r.data = j.value("data", "");
    r.sockets = j.value("sockets", std::vector<std::string>{});
    r.shm = j.value("shm", std::vector<std::string>{});
    for (const auto& c : j.at("children")) {
      RecordedProcess p;
      p.name = c.at("name").get<std::string>();
      p.role = c.at("role").get<std::string>();
      p.pid = c.at("pid").get<pid_t>();
      p.startTime = c.value("startTime", uint64_t(0));
      r.children.push_back(p);
    }
    return std::optional<ClusterRecord>(std::move(r));
  } catch (const std::exception& e) {
    return dataLoss(path + ": not a cluster record: " + e.what());
  }
}

// Stops the recorded children that still run, not children of this process: SIGTERM by group
// (workers, master, DataServers), SIGKILL after the grace. Returns how many were running.
int stopRecordedChildren(const ClusterRecord& r) {
  int stopped = 0;
  for (const char* role : {"worker", "master", "dataserver"}) {
    std::vector<const RecordedProcess*> group;
    for (const auto& c : r.children)
      if (c.role == role && isRunning(c.pid, c.startTime)) {
        kill(c.pid, SIGTERM);
        group.push_back(&c);
      }
    stopped += int(group.size());
    const auto end = Clock::now() + kStopGrace;
    auto anyRunning = [&] {
      return std::any_of(group.begin(), group.end(),
                         [](const RecordedProcess* c) { return isRunning(c->pid, c->startTime); });
    };
    while (anyRunning() && Clock::now() < end) std::this_thread::sleep_for(20ms);
    for (const auto* c : group)
      if (isRunning(c->pid, c->startTime)) kill(c->pid, SIGKILL);
    const auto killEnd = Clock::now() + 2s;
    while (anyRunning() && Clock::now() < killEnd) std::this_thread::sleep_for(20ms);
  }
  return stopped;
}

// Unlinks the cluster's shared-memory segments (a SIGKILLed DataServer leaves its own), its node
// sockets and its record. Returns the segments that were still there.
std::vector<std::string> removeLeftovers(const std::string& runDir, const ClusterRecord& r) {
  std::vector<std::string> removed;
  for (const auto& name : r.shm)
    if (shm_unlink(name.c_str()) == 0) removed.push_back(name);
  for (const auto& s : r.sockets) unlink(s.c_str());
  unlink(recordPath(runDir).c_str());
  unlink((runDir + "/token").c_str());
  unlink((runDir + "/secret").c_str());
  return removed;
}

// A fresh random secret (32 bytes from /dev/urandom, hex) in `path`, mode 0600; returns it.
Result<std::string> writeSecret(const std::string& path) {
  uint8_t bytes[32];
  std::ifstream r("/dev/urandom", std::ios::binary);
  if (!r.read(reinterpret_cast<char*>(bytes), sizeof bytes)) return internalError("cannot read /dev/urandom");
  char hex[65];
  for (int i = 0; i < 32; ++i) std::snprintf(hex + 2 * i, 3, "%02x", bytes[i]);
  unlink(path.c_str());
  const int fd = open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0600);
  if (fd < 0) return internalError("cannot create " + path + ": " + std::strerror(errno));
  const std::string secret(hex, 64), line = secret + "\n";
  const bool ok = write(fd, line.data(), line.size()) == ssize_t(line.size());
  close(fd);
  if (!ok) return internalError("cannot write " + path);
  return secret;
}

// A CA and a server certificate it signs, for 127.0.0.1 and localhost, in `dir` (ca.pem,
// cert.pem, key.pem mode 0600; the CA's key is deleted once it has signed), made with the
// openssl command (Debian's openssl package). Valid 30 days: for a local cluster's run.
Status makeLocalCertificates(const std::string& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return internalError("cannot create " + dir + ": " + ec.message());
  fs::permissions(dir, fs::perms::owner_all, ec);
  {
    std::ofstream ext(dir + "/san.ext");
    ext << "subjectAltName=IP:127.0.0.1,DNS:localhost\n";
  }
  const std::vector<std::vector<std::string>> steps{
      {"req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout",
       dir + "/ca.key", "-out", dir + "/ca.pem", "-days", "30", "-subj", "/CN=brickray local cluster CA"},
      {"req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", dir + "/key.pem",
       "-out", dir + "/cert.csr", "-subj", "/CN=localhost"},
      {"x509", "-req", "-in", dir + "/cert.csr", "-CA", dir + "/ca.pem", "-CAkey", dir + "/ca.key",
       "-CAcreateserial", "-out", dir + "/cert.pem", "-days", "30", "-extfile", dir + "/san.ext"}};
  std::string openssl;
  for (const char* candidate : {"/usr/bin/openssl", "/usr/local/bin/openssl"})
    if (access(candidate, X_OK) == 0) openssl = candidate;
  if (openssl.empty()) return failedPrecondition("--tls needs the openssl command (apt-get install openssl)");
  for (const auto& args : steps) {
    auto pid = spawnChild(openssl, args, dir + "/openssl.log", true);
    if (!pid) return pid.error();
    int status = 0;
    waitpid(*pid, &status, 0);
    if (!WIFEXITED(status) || WEXITSTATUS(status) != 0)
      return internalError("openssl " + args[0] + " failed making the cluster's certificates; see " + dir +
                           "/openssl.log");
  }
  for (const char* f : {"/ca.key", "/cert.csr", "/ca.srl", "/san.ext"}) fs::remove(dir + f, ec);
  fs::permissions(dir + "/key.pem", fs::perms::owner_read | fs::perms::owner_write, ec);
  return okStatus();
}

std::string alreadyRunning(const std::string& runDir, pid_t supervisor) {
  return "a cluster is already running in --run-dir " + runDir +
         (supervisor > 0 ? " (supervisor pid " + std::to_string(supervisor) + ")" : std::string()) +
         "; stop it with 'brickray cluster down --run-dir " + runDir + "' or choose another --run-dir";
}

// Takes RUN/supervisor.lock (held by the supervisor for its lifetime; close-on-exec, so no
// child holds it) and clears the record of a cluster whose supervisor died. Returns the lock's
// file descriptor, or why RUN cannot be used.
Result<int> claimRunDir(const std::string& runDir) {
  const std::string lockPath = runDir + "/supervisor.lock";
  const int fd = open(lockPath.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0) return internalError("--run-dir: cannot create " + lockPath + ": " + std::strerror(errno));
  auto record = readRecord(runDir);
  if (flock(fd, LOCK_EX | LOCK_NB) != 0) {
    close(fd);
    const pid_t supervisor = record.ok() && record->has_value() ? (*record)->supervisor.pid : 0;
    return failedPrecondition(alreadyRunning(runDir, supervisor));
  }
  if (!record) {
    close(fd);
    return Error{record.error().code, record.error().message + " (remove it if no cluster runs from --run-dir " +
                                          runDir + ")"};
  }
  if (record->has_value()) {
    const ClusterRecord& r = **record;
    if (isRunning(r.supervisor.pid, r.supervisor.startTime)) {
      close(fd);
      return failedPrecondition(alreadyRunning(runDir, r.supervisor.pid));
    }
    const int stopped = stopRecordedChildren(r);
    const auto removed = removeLeftovers(runDir, r);
    std::fprintf(stderr,
                 "brickray cluster: note: removed the record of cluster %s, whose supervisor (pid %d) is gone "
                 "(stopped %d leftover process(es), unlinked %zu segment(s))\n",
                 r.clusterId.c_str(), int(r.supervisor.pid), stopped, removed.size());
  }
  return fd;
}

// ---------------------------------------------------------------------------------------
// The supervisor
// ---------------------------------------------------------------------------------------

enum class Role { kDataServer, kMaster, kWorker };

const char* roleName(Role r) {
  switch (r) {
    case Role::kDataServer:
      return "dataserver";
    case Role::kMaster:
      return "master";
    case Role::kWorker:
      return "worker";
  }
  return "?";
}

struct Child {
  std::string name;  // dataserver0, master, worker3: also the log's name
  Role role = Role::kWorker;
  std::string log;
  std::string readyText;  // what its log shows once it serves
  std::vector<std::string> args;
  std::string exe;
  std::vector<std::chrono::steady_clock::time_point> restarts;  // within the restart window
  pid_t pid = -1;
  uint64_t startTime = 0;
  bool running = false;
  int waitStatus = 0;
  bool ready = false;
  std::string output;  // its log as read so far (while starting)
  std::streamoff scanned = 0;
};

class Supervisor {
 public:
  // Takes ownership of lockFd (RUN/supervisor.lock, locked) and reportFd (-1, or the pipe to
  // the process that waits for `up` in --background: 'U' + the up line, or 'F' + the error).
  Supervisor(UpOptions options, std::string binDir, int lockFd, int reportFd)
      : o_(std::move(options)), binDir_(std::move(binDir)), lockFd_(lockFd), reportFd_(reportFd) {
    std::random_device rd;
    char id[32];
    std::snprintf(id, sizeof id, "%d-%06x", int(getpid()), unsigned(rd() & 0xffffff));
    clusterId_ = id;
  }
  ~Supervisor() {
    if (lockFd_ >= 0) close(lockFd_);
    if (reportFd_ >= 0) close(reportFd_);
  }

  // Starts the cluster and supervises it until a signal (0) or a child's exit (1); a failed
  // start returns 1. Everything is stopped and cleaned when it returns.
  int run();

 private:
  enum class Event { kNone, kSignal, kExited };

  Status start();
  Status startDataServers();
  Status startMaster();
  Status startWorkers();
  Status waitRegistered();
  Status spawn(Role role, const std::string& name, const std::string& exe, std::vector<std::string> args,
               const std::vector<std::string>& more, std::string readyText);
  // With --tls: the certificate and key (servers) and the CA (everyone) in RUN/tls.
  std::vector<std::string> tlsArgs(bool server) const {
    if (!o_.tls) return {};
    std::vector<std::string> a{"--tls-ca", o_.runDir + "/tls/ca.pem"};
    if (server) a.insert(a.end(), {"--tls-cert", o_.runDir + "/tls/cert.pem", "--tls-key", o_.runDir + "/tls/key.pem"});
    return a;
  }
  Status waitReady(size_t first, size_t count);
  Status eventError(Event e, const std::string& while_);
  Event poll(std::chrono::milliseconds wait);
  int supervise();
  // A child that exited is started again after a back-off (a DataServer with its node's workers,
  // which would not re-attach to the new segment); an error when its restart budget is spent or
  // it does not come up.
  Status restart(size_t i);
  Status respawn(Child& c);
  void stopChild(Child& c);
  void readNewOutput(Child& c);
  void stopAll();
  Status record(const std::string& state);
  void report(char kind, const std::string& text);
  std::string exe(const char* name) const { return binDir_ + "/" + name; }
  std::string upLine() const;
  std::string metricsLine() const;
  std::string timeoutText() const;

  UpOptions o_;
  std::string binDir_;
  int lockFd_ = -1;
  int reportFd_ = -1;
  std::string clusterId_;
  std::vector<Child> children_;  // in start order: DataServers, master, workers
  std::vector<std::string> peers_, sockets_, shmNames_;
  std::string masterAddress_, workerAddress_;  // the master's client and worker ports
  std::string httpAddress_;                    // the master's viewer (--http), if any
  std::vector<std::string> metricsAddresses_;  // the DataServers' /metrics (--metrics), by node
  std::string token_;  // the clients' (RUN/token)
  int signal_ = 0;      // the SIGINT/SIGTERM that poll() took
  size_t exited_ = 0;   // the child whose exit poll() reaped
  // While restarting (healing_), children that end are queued here, to be restarted in turn,
  // instead of failing the restart under way.
  bool healing_ = false;
  std::vector<size_t> pending_;
  Clock::time_point deadline_;
  sigset_t watched_{};
};

int Supervisor::run() {
  sigemptyset(&watched_);
  sigaddset(&watched_, SIGINT);
  sigaddset(&watched_, SIGTERM);
  sigaddset(&watched_, SIGCHLD);
  sigset_t oldMask;
  sigprocmask(SIG_BLOCK, &watched_, &oldMask);

  int rc = 1;
  if (Status up = start(); !up) {
    std::string message = signal_ ? "cluster up: " + signalName(signal_) + " before the cluster was up; stopped all"
                                  : "cluster up failed: " + up.error().message;
    while (!message.empty() && message.back() == '\n') message.pop_back();
    std::fprintf(stderr, "%s\n", message.c_str());
    std::fflush(stderr);
    stopAll();
    report('F', message);  // after stopping: the waiting process returns once nothing is left
  } else {
    const std::string line = upLine();
    std::printf("%s\n", line.c_str());
    std::fflush(stdout);
    report('U', line);
    rc = supervise();
  }

  // Signals that arrived while stopping are consumed before the old mask comes back.
  const timespec zero{0, 0};
  while (sigtimedwait(&watched_, nullptr, &zero) > 0) {
  }
  sigprocmask(SIG_SETMASK, &oldMask, nullptr);
  return rc;
}

Status Supervisor::start() {
  std::vector<int> held;  // the DataServers' ports, until they have bound them
  struct CloseAll {
    std::vector<int>& fds;
    ~CloseAll() {
      for (int fd : fds) close(fd);
    }
  } closeHeld{held};
  if (auto ports = pickFreePorts(o_.nodes, held); !ports)
    return ports.error();
  else
    for (int p : *ports) peers_.push_back("127.0.0.1:" + std::to_string(p));
  for (int i = 0; i < o_.nodes; ++i) {
    sockets_.push_back(o_.runDir + "/node" + std::to_string(i) + ".sock");
    shmNames_.push_back("/brickray-" + clusterId_ + "-node" + std::to_string(i));
    unlink(sockets_.back().c_str());  // a stale socket of an earlier run would make the bind fail
  }
  if (Status s = record("starting"); !s) return s;
  // The master takes clients with the token and workers with the secret (files, mode 0600).
  auto token = writeSecret(o_.runDir + "/token");
  if (!token) return token.error();
  token_ = *token;
  if (auto secret = writeSecret(o_.runDir + "/secret"); !secret) return secret.error();
  if (o_.tls) {
    if (Status s = makeLocalCertificates(o_.runDir + "/tls"); !s) return s;
    // This process too calls the master over TLS (waiting for the workers to register).
    if (Status s = useTlsCa(o_.runDir + "/tls/ca.pem"); !s) return s;
  }
  for (int fd : held) close(fd);
  held.clear();
  if (Status s = startDataServers(); !s) return s;
  if (Status s = startMaster(); !s) return s;
  if (Status s = startWorkers(); !s) return s;
  if (Status s = waitRegistered(); !s) return s;
  return record("up");
}

Status Supervisor::startDataServers() {
  const std::string peers = joinList(peers_);
  for (int i = 0; i < o_.nodes; ++i) {
    const std::string port = peers_[size_t(i)].substr(peers_[size_t(i)].rfind(':') + 1);
    if (Status s = spawn(Role::kDataServer, "dataserver" + std::to_string(i), exe(kDataServerExe),
                         {"--store", o_.data, "--socket", sockets_[size_t(i)], "--cache-bytes", o_.cacheBytes,
                          "--node", std::to_string(i), "--nodes", std::to_string(o_.nodes), "--listen",
                          "127.0.0.1:" + port, "--peers", peers, "--fetch", o_.fetch, "--prefetch-share",
                          o_.prefetchShare, "--shm-name", shmNames_[size_t(i)], "--secret-file",
                          o_.runDir + "/secret"},
                         concat(tlsArgs(true), o_.metrics ? std::vector<std::string>{"--metrics-listen", "127.0.0.1:0"}
                                                          : std::vector<std::string>{}),
                         " ready: ");
        !s)
      return s;
  }
  deadline_ = Clock::now() + seconds(o_.readyTimeout);
  if (Status s = waitReady(0, size_t(o_.nodes)); !s) return s;
  if (o_.metrics) {
    // Each node keeps the port it bound first (a restarted DataServer binds it again).
    for (int i = 0; i < o_.nodes; ++i) {
      Child& c = children_[size_t(i)];
      std::smatch match;
      if (!std::regex_search(c.output, match, std::regex("metrics on ([^\\s:,]+):([0-9]+)")))
        return internalError("DataServer " + std::to_string(i) + "'s ready line names no metrics port; last lines of " +
                             c.log + ":\n" + logTail(c.log));
      metricsAddresses_.push_back(std::string(match[1]) + ":" + std::string(match[2]));
      auto it = std::find(c.args.begin(), c.args.end(), "--metrics-listen");
      if (it != c.args.end() && it + 1 != c.args.end()) *(it + 1) = metricsAddresses_.back();
    }
  }
  return okStatus();
}

Status Supervisor::startMaster() {
  if (Status s = spawn(Role::kMaster, "master", exe(kMasterExe),
                       {"--listen", "127.0.0.1:" + std::to_string(o_.port), "--worker-listen", "127.0.0.1:0",
                        "--data", o_.data, "--dataservers",
                        joinList(peers_), "--tile", std::to_string(o_.tile), "--max-pixels",
                        std::to_string(o_.maxPixels), "--tile-deadline-ms", std::to_string(o_.tileDeadlineMs),
                        "--token-file", o_.runDir + "/token", "--secret-file", o_.runDir + "/secret"},
                       concat(tlsArgs(true), o_.http >= 0 ? std::vector<std::string>{"--http", "127.0.0.1:" +
                                                                                        std::to_string(o_.http)}
                                                          : std::vector<std::string>{}),
                       "master ready: listening on ");
      !s)
    return s;
  const size_t index = children_.size() - 1;
  deadline_ = Clock::now() + seconds(o_.readyTimeout);
  if (Status s = waitReady(index, 1); !s) return s;
  // The line names the ports it bound (--port 0 asks for an ephemeral one; workers get one).
  const Child& m = children_[index];
  std::smatch match;
  if (!std::regex_search(m.output, match,
                         std::regex("master ready: listening on ([^\\s:]+):([0-9]+), workers on ([^\\s:]+):([0-9]+)")))
    return internalError("the master's ready line names no host:port; last lines of " + m.log + ":\n" +
                         logTail(m.log));
  masterAddress_ = std::string(match[1]) + ":" + std::string(match[2]);
  workerAddress_ = std::string(match[3]) + ":" + std::string(match[4]);
  if (o_.http >= 0) {
    if (!std::regex_search(m.output, match, std::regex("viewer on http://([^\\s:/]+):([0-9]+)/")))
      return internalError("the master's ready line names no viewer port; last lines of " + m.log + ":\n" +
                           logTail(m.log));
    httpAddress_ = std::string(match[1]) + ":" + std::string(match[2]);
  }
  return record("starting");
}

Status Supervisor::startWorkers() {
  const size_t first = children_.size();
  for (int j = 0; j < o_.workers; ++j) {
    const int node = j % o_.nodes;
    const std::string name = "worker" + std::to_string(j);
    if (Status s = spawn(Role::kWorker, name, exe(kWorkerExe),
                         {"--master", workerAddress_, "--dataserver", sockets_[size_t(node)], "--node",
                          std::to_string(node), "--threads", std::to_string(o_.threads), "--name", name,
                          "--secret-file", o_.runDir + "/secret"},
                         tlsArgs(false), "worker " + name + " ready");
        !s)
      return s;
  }
  deadline_ = Clock::now() + seconds(o_.readyTimeout);
  return waitReady(first, size_t(o_.workers));
}

// All workers printed their ready line; the cluster is up once the master counts them all.
Status Supervisor::waitRegistered() {
  deadline_ = Clock::now() + seconds(o_.readyTimeout);
  std::unique_ptr<master::MasterClient> client;
  std::string last = "no answer yet";
  for (;;) {
    if (!client) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline_ - Clock::now());
      auto c = master::MasterClient::connect(masterAddress_, std::clamp(left, std::chrono::milliseconds(100),
                                                                        std::chrono::milliseconds(2000)));
      if (c) {
        client = std::move(c).value();
        client->setToken(token_);
      }
      else
        last = c.error().message;
    }
    if (client) {
      auto st = client->status();
      if (st) {
        if (st->workers.size() == size_t(o_.workers)) return okStatus();
        last = std::to_string(st->workers.size()) + " registered";
      } else {
        last = st.error().message;
      }
    }
    if (Clock::now() >= deadline_)
      return Error{ErrorCode::kDeadlineExceeded, "timed out after " + timeoutText() + " waiting for the master at " +
                                                     masterAddress_ + " to count " + std::to_string(o_.workers) +
                                                     " worker(s): " + last + "; last lines of " +
                                                     children_[size_t(o_.nodes)].log + ":\n" +
                                                     logTail(children_[size_t(o_.nodes)].log)};
    if (Event e = poll(100ms); e != Event::kNone) return eventError(e, "while the workers registered");
  }
}

Status Supervisor::spawn(Role role, const std::string& name, const std::string& exe, std::vector<std::string> args,
                         const std::vector<std::string>& more, std::string readyText) {
  args.insert(args.end(), more.begin(), more.end());
  Child c;
  c.name = name;
  c.role = role;
  c.log = o_.runDir + "/" + name + ".log";
  c.readyText = std::move(readyText);
  c.args = std::move(args);
  c.exe = exe;
  auto pid = spawnChild(exe, c.args, c.log);
  if (!pid) return pid.error();
  c.pid = *pid;
  c.startTime = startTimeOf(c.pid);
  c.running = true;
  children_.push_back(std::move(c));
  // Recorded at once, so that `down` or the next `up` finds it even if this process is killed now.
  return record("starting");
}

Status Supervisor::waitReady(size_t first, size_t count) {
  for (;;) {
    std::vector<size_t> pending;
    for (size_t i = first; i < first + count; ++i) {
      Child& c = children_[i];
      if (c.ready || (healing_ && !c.running)) continue;  // ready, or ended and queued for a restart
      readNewOutput(c);
      if (c.output.find(c.readyText) != std::string::npos)
        c.ready = true;
      else
        pending.push_back(i);
    }
    if (pending.empty()) return okStatus();
    if (Clock::now() >= deadline_) {
      std::string names;
      for (size_t i : pending) names += (names.empty() ? "" : ", ") + children_[i].name;
      const Child& c = children_[pending.front()];
      return Error{ErrorCode::kDeadlineExceeded,
                   "timed out after " + timeoutText() + " (--ready-timeout) waiting for " + names + " to print '" +
                       c.readyText + "'; last lines of " + c.log + ":\n" + logTail(c.log)};
    }
    if (Event e = poll(50ms); e != Event::kNone) {
      if (e == Event::kExited && healing_) {
        pending_.push_back(exited_);
        continue;
      }
      return eventError(e, "before it was ready");
    }
  }
}

Status Supervisor::eventError(Event e, const std::string& while_) {
  if (e == Event::kSignal) return Error{ErrorCode::kCancelled, signalName(signal_) + " received"};
  const Child& c = children_[exited_];
  return Error{ErrorCode::kUnavailable, c.name + " (pid " + std::to_string(c.pid) + ") " + describeExit(c.waitStatus) +
                                            " " + (c.ready ? "while the cluster was starting" : while_) +
                                            "; last lines of " + c.log + ":\n" + logTail(c.log)};
}

Supervisor::Event Supervisor::poll(std::chrono::milliseconds wait) {
  const timespec ts{time_t(wait.count() / 1000), long(wait.count() % 1000) * 1000000L};
  const int sig = sigtimedwait(&watched_, nullptr, &ts);
  if (sig == SIGINT || sig == SIGTERM) {
    signal_ = sig;
    return Event::kSignal;
  }
  // SIGCHLD, the timeout or EINTR: whoever exited is reaped here.
  for (size_t i = 0; i < children_.size(); ++i) {
    Child& c = children_[i];
    if (!c.running) continue;
    int status = 0;
    if (waitpid(c.pid, &status, WNOHANG) == c.pid) {
      c.running = false;
      c.waitStatus = status;
      exited_ = i;
      return Event::kExited;
    }
  }
  return Event::kNone;
}

int Supervisor::supervise() {
  // SIGINT/SIGTERM, while supervising or while restarting: the usual stop.
  auto stopOnSignal = [&] {
    std::printf("cluster: %s received, stopping\n", signalName(signal_).c_str());
    std::fflush(stdout);
    stopAll();
    std::printf("cluster stopped\n");
    std::fflush(stdout);
    return 0;
  };
  for (;;) {
    const Event e = poll(1000ms);
    if (e == Event::kSignal) return stopOnSignal();
    if (e != Event::kExited) continue;
    pending_.push_back(exited_);
    // Restarts in turn whatever ends meanwhile too (each child within its own budget).
    while (!pending_.empty()) {
      const size_t i = pending_.front();
      pending_.erase(pending_.begin());
      if (children_[i].running) continue;  // restarted already (a worker with its DataServer)
      {
        const Child& c = children_[i];
        std::fprintf(stderr, "cluster: %s (pid %d) %s; restarting it\nlast lines of %s:\n%s", c.name.c_str(),
                     int(c.pid), describeExit(c.waitStatus).c_str(), c.log.c_str(), logTail(c.log).c_str());
        std::fflush(stderr);
      }
      healing_ = true;
      const Status st = restart(i);
      healing_ = false;
      if (!st) {
        if (signal_) return stopOnSignal();
        std::fprintf(stderr, "cluster: %s; stopping the cluster\n", st.error().message.c_str());
        std::fflush(stderr);
        stopAll();
        std::fprintf(stderr, "cluster stopped after %s ended\n", children_[i].name.c_str());
        std::fflush(stderr);
        return 1;
      }
    }
  }
}

Status Supervisor::restart(size_t i) {
  const auto now = Clock::now();
  {
    Child& c = children_[i];
    c.restarts.erase(std::remove_if(c.restarts.begin(), c.restarts.end(),
                                    [&](Clock::time_point t) { return now - t > kRestartWindow; }),
                     c.restarts.end());
    if (int(c.restarts.size()) >= kMaxRestarts)
      return Error{ErrorCode::kUnavailable, c.name + " ended " + std::to_string(kMaxRestarts + 1) + " times within " +
                                                std::to_string(kRestartWindow.count()) + " s: its restart budget is spent"};
    // Back-off: 0.25 s, doubling with each recent restart, at most 4 s; signals still count.
    const auto wait = std::chrono::milliseconds(std::min<int64_t>(int64_t(250) << c.restarts.size(), 4000));
    c.restarts.push_back(now);
    const auto until = Clock::now() + wait;
    while (Clock::now() < until) {
      const Event e = poll(std::chrono::duration_cast<std::chrono::milliseconds>(until - Clock::now()) + 1ms);
      if (e == Event::kSignal) return Error{ErrorCode::kCancelled, signalName(signal_) + " received"};
      if (e == Event::kExited) pending_.push_back(exited_);  // restarted after this one
    }
  }
  Child& c = children_[i];
  std::vector<size_t> workers;  // a DataServer's node's workers: stopped, restarted after it
  if (c.role == Role::kDataServer) {
    const auto it = std::find(c.args.begin(), c.args.end(), "--socket");
    const std::string socket = it != c.args.end() && it + 1 != c.args.end() ? *(it + 1) : "";
    for (size_t w = 0; w < children_.size(); ++w)
      if (children_[w].role == Role::kWorker &&
          std::find(children_[w].args.begin(), children_[w].args.end(), socket) != children_[w].args.end()) {
        workers.push_back(w);
        stopChild(children_[w]);
      }
  }
  if (c.role == Role::kMaster) {
    // The same addresses (ephemeral ports stay the ones the workers and clients know).
    for (auto [option, address] : {std::pair{"--listen", &masterAddress_}, std::pair{"--worker-listen", &workerAddress_},
                                   std::pair{"--http", &httpAddress_}}) {
      auto it = std::find(c.args.begin(), c.args.end(), option);
      if (it != c.args.end() && it + 1 != c.args.end()) *(it + 1) = *address;
    }
  }
  if (Status st = respawn(c); !st) return st;
  deadline_ = Clock::now() + seconds(o_.readyTimeout);
  if (Status st = waitReady(i, 1); !st) return st;
  for (size_t w : workers) {
    if (children_[w].running) continue;  // restarted meanwhile
    if (Status st = respawn(children_[w]); !st) return st;
    if (Status st = waitReady(w, 1); !st) return st;
  }
  std::fprintf(stderr, "cluster: %s restarted (pid %d)%s\n", c.name.c_str(), int(c.pid),
               workers.empty() ? "" : ", with its node's workers");
  std::fflush(stderr);
  return record("up");
}

Status Supervisor::respawn(Child& c) {
  // Its log goes on (appended): the ready line is looked for after what is there now.
  std::error_code ec;
  const auto size = fs::file_size(c.log, ec);
  auto pid = spawnChild(c.exe, c.args, c.log, true);
  if (!pid) return pid.error();
  c.pid = *pid;
  c.startTime = startTimeOf(c.pid);
  c.running = true;
  c.ready = false;
  c.output.clear();
  c.scanned = ec ? 0 : std::streamoff(size);
  return record("up");
}

void Supervisor::stopChild(Child& c) {
  if (!c.running) return;
  kill(c.pid, SIGTERM);
  const auto end = Clock::now() + kStopGrace;
  int status = 0;
  while (waitpid(c.pid, &status, WNOHANG) != c.pid) {
    if (Clock::now() >= end) {
      kill(c.pid, SIGKILL);
      waitpid(c.pid, &status, 0);
      break;
    }
    std::this_thread::sleep_for(20ms);
  }
  c.running = false;
  c.waitStatus = status;
}

void Supervisor::readNewOutput(Child& c) {
  std::ifstream f(c.log, std::ios::binary);
  if (!f) return;
  f.seekg(c.scanned);
  std::string more((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  c.scanned += std::streamoff(more.size());
  c.output += more;
}

// Workers first (they hold pins in the DataServers' segments and streams to the master), then
// the master, then the DataServers; each group SIGTERM, SIGKILL after kStopGrace; all reaped.
void Supervisor::stopAll() {
  for (Role role : {Role::kWorker, Role::kMaster, Role::kDataServer}) {
    std::vector<Child*> group;
    for (auto& c : children_)
      if (c.running && c.role == role) {
        kill(c.pid, SIGTERM);
        group.push_back(&c);
      }
    const auto end = Clock::now() + kStopGrace;
    for (;;) {
      bool any = false;
      for (Child* c : group) {
        if (!c->running) continue;
        int status = 0;
        if (waitpid(c->pid, &status, WNOHANG) == c->pid) {
          c->running = false;
          c->waitStatus = status;
        } else {
          any = true;
        }
      }
      if (!any || Clock::now() >= end) break;
      std::this_thread::sleep_for(20ms);
    }
    for (Child* c : group) {
      if (!c->running) continue;
      std::fprintf(stderr, "cluster: %s (pid %d) still running %lld s after SIGTERM: SIGKILL\n", c->name.c_str(),
                   int(c->pid), (long long)std::chrono::duration_cast<std::chrono::seconds>(kStopGrace).count());
      kill(c->pid, SIGKILL);
      int status = 0;
      while (waitpid(c->pid, &status, 0) < 0 && errno == EINTR) {
      }
      c->running = false;
      c->waitStatus = status;
    }
  }
  // What the processes could not clean: a SIGKILLed DataServer's segment and socket.
  ClusterRecord r;
  r.shm = shmNames_;
  r.sockets = sockets_;
  for (const auto& name : removeLeftovers(o_.runDir, r))
    std::fprintf(stderr, "cluster: unlinked the segment %s its DataServer left\n", name.c_str());
  std::fflush(stderr);
  if (lockFd_ >= 0) {
    close(lockFd_);
    lockFd_ = -1;
  }
}

Status Supervisor::record(const std::string& state) {
  ClusterRecord r;
  r.clusterId = clusterId_;
  r.state = state;
  r.supervisor = {"supervisor", "supervisor", getpid(), startTimeOf(getpid())};
  r.master = masterAddress_;
  r.data = o_.data;
  r.sockets = sockets_;
  r.shm = shmNames_;
  for (const auto& c : children_) r.children.push_back({c.name, roleName(c.role), c.pid, c.startTime});
  const nlohmann::json extra = {{"nodes", o_.nodes}, {"workers", o_.workers}, {"threads", o_.threads},
                                {"tile", o_.tile}, {"fetch", o_.fetch},
                                {"workerPort", workerAddress_}, {"http", httpAddress_},
                                {"metrics", metricsAddresses_}};
  return writeRecord(o_.runDir, r, extra);
}

void Supervisor::report(char kind, const std::string& text) {
  if (reportFd_ < 0) return;
  const std::string message = std::string(1, kind) + text;
  size_t done = 0;
  while (done < message.size()) {
    const ssize_t n = write(reportFd_, message.data() + done, message.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;  // the waiting process is gone: nothing to tell
    done += size_t(n);
  }
  close(reportFd_);
  reportFd_ = -1;
}

std::string Supervisor::metricsLine() const {
  std::string out;
  for (const std::string& a : metricsAddresses_) out += (out.empty() ? ", node metrics: " : " ") + ("http://" + a + "/metrics");
  return out;
}

std::string Supervisor::upLine() const {
  return "cluster up: master " + masterAddress_ + ", " + std::to_string(o_.nodes) + " node(s), " +
         std::to_string(o_.workers) + " worker(s), run dir " + o_.runDir + ", client token in " + o_.runDir +
         "/token (brickray client --token-file)" +
         (o_.tls ? ", TLS CA in " + o_.runDir + "/tls/ca.pem (brickray client --tls-ca)" : "") +
         (httpAddress_.empty() ? "" : ", viewer: http://" + httpAddress_ + "/?token=" + token_) +
         metricsLine();
}

std::string Supervisor::timeoutText() const {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g s", o_.readyTimeout);
  return buf;
}

// ---------------------------------------------------------------------------------------
// up --background: the supervisor is a daemon; this process waits for its report
// ---------------------------------------------------------------------------------------

// The daemon is this executable again (`cluster up ... --supervise LOCKFD,REPORTFD`), not just a
// fork: this process already has threads of its libraries (log4cplus, linked in by OpenVDB,
// starts one at load time), and a forked copy that goes on to run gRPC and exit normally
// deadlocks in their exit handlers. A fresh image has its own.
std::vector<std::string> supervisorArgs(const UpOptions& o, const std::string& self, int lockFd, int reportFd) {
  char timeout[32];
  std::snprintf(timeout, sizeof timeout, "%.17g", o.readyTimeout);
  return {self,
          "cluster",
          "up",
          "--nodes=" + std::to_string(o.nodes),
          "--workers=" + std::to_string(o.workers),
          "--data=" + o.data,
          "--threads=" + std::to_string(o.threads),
          "--cache-bytes=" + o.cacheBytes,
          "--port=" + std::to_string(o.port),
          "--tile=" + std::to_string(o.tile),
          "--max-pixels=" + std::to_string(o.maxPixels),
          "--tile-deadline-ms=" + std::to_string(o.tileDeadlineMs),
          "--fetch=" + o.fetch,
          "--prefetch-share=" + o.prefetchShare,
          "--run-dir=" + o.runDir,
          std::string("--ready-timeout=") + timeout,
          "--supervise=" + std::to_string(lockFd) + "," + std::to_string(reportFd)};
}

int runBackground(const UpOptions& o, int lockFd) {
  const std::string supervisorLog = o.runDir + "/supervisor.log";
  int pipeFds[2];
  if (pipe2(pipeFds, O_CLOEXEC) != 0) {
    printError(std::string("cannot create a pipe: ") + std::strerror(errno));
    close(lockFd);
    return 1;
  }
  const int logFd = open(supervisorLog.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  const int nullFd = open("/dev/null", O_RDONLY | O_CLOEXEC);
  if (logFd < 0 || nullFd < 0) {
    printError("cannot create " + supervisorLog + ": " + std::strerror(errno));
    for (int fd : {pipeFds[0], pipeFds[1], logFd, nullFd, lockFd})
      if (fd >= 0) close(fd);
    return 1;
  }
  auto self = [] {
    char buf[PATH_MAX];
    const ssize_t n = readlink("/proc/self/exe", buf, sizeof buf - 1);
    return n > 0 ? std::string(buf, size_t(n)) : std::string();
  }();
  std::vector<std::string> args = supervisorArgs(o, self, lockFd, pipeFds[1]);
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  const std::string execFailed = "brickray cluster: cannot execute " + self + " as the supervisor\n";
  std::fflush(stdout);
  std::fflush(stderr);
  const pid_t pid = fork();
  if (pid < 0) {
    printError(std::string("cannot start the supervisor: fork: ") + std::strerror(errno));
    for (int fd : {pipeFds[0], pipeFds[1], logFd, nullFd, lockFd}) close(fd);
    return 1;
  }
  if (pid == 0) {
    // The supervisor: its own session (no terminal signals), output to RUN/supervisor.log, the
    // lock and the report pipe kept across exec. Only async-signal-safe calls until exec.
    setsid();
    sigset_t none;
    sigemptyset(&none);
    sigprocmask(SIG_SETMASK, &none, nullptr);
    dup2(nullFd, 0);
    dup2(logFd, 1);
    dup2(logFd, 2);
    fcntl(lockFd, F_SETFD, 0);
    fcntl(pipeFds[1], F_SETFD, 0);
    execv(argv[0], argv.data());
    const ssize_t ignored = write(2, execFailed.data(), execFailed.size());
    (void)ignored;
    _exit(127);
  }
  close(pipeFds[1]);
  close(logFd);
  close(nullFd);
  close(lockFd);  // the supervisor's copy keeps the lock

  // Until the report: a SIGINT/SIGTERM here is passed on, so the supervisor stops what it started.
  sigset_t signals, oldMask;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  sigprocmask(SIG_BLOCK, &signals, &oldMask);
  std::string message;
  bool forwarded = false;
  for (;;) {
    pollfd p{pipeFds[0], POLLIN, 0};
    if (::poll(&p, 1, 100) > 0) {
      char buf[4096];
      const ssize_t n = read(pipeFds[0], buf, sizeof buf);
      if (n > 0) {
        message.append(buf, size_t(n));
        continue;
      }
      if (n == 0 || errno != EINTR) break;
    }
    const timespec zero{0, 0};
    if (sigtimedwait(&signals, nullptr, &zero) > 0 && !forwarded) {
      kill(pid, SIGTERM);
      forwarded = true;
    }
  }
  close(pipeFds[0]);
  const timespec zero{0, 0};
  while (sigtimedwait(&signals, nullptr, &zero) > 0) {
  }
  sigprocmask(SIG_SETMASK, &oldMask, nullptr);

  if (!message.empty() && message[0] == 'U') {
    std::printf("%s\n", message.c_str() + 1);
    std::fflush(stdout);
    return 0;
  }
  if (!message.empty() && message[0] == 'F') {
    std::fprintf(stderr, "%s\n(supervisor log: %s)\n", message.c_str() + 1, supervisorLog.c_str());
    std::fflush(stderr);
    return 1;
  }
  printError("the cluster supervisor (pid " + std::to_string(pid) +
             ") ended before the cluster was up; last lines of " + supervisorLog + ":\n" + logTail(supervisorLog));
  return 1;
}

// ---------------------------------------------------------------------------------------
// up and down
// ---------------------------------------------------------------------------------------

std::string absolutePath(const std::string& p) {
  std::error_code ec;
  std::string s = fs::absolute(p, ec).lexically_normal().string();
  if (ec) s = p;
  while (s.size() > 1 && s.back() == '/') s.pop_back();
  return s;
}

int runUp(UpOptions o) {
  std::error_code ec;
  if (!fs::exists(o.data, ec)) {
    printError("--data '" + o.data + "': no such file or folder");
    return 1;
  }
  if (!fs::is_directory(o.data, ec) || !fs::exists(fs::path(o.data) / "zarr.json", ec)) {
    printError("--data '" + o.data + "' is not a Zarr store: " + (fs::path(o.data) / "zarr.json").string() +
               " not found (make one with brickray ingest)");
    return 1;
  }
  o.data = absolutePath(o.data);

  auto binDir = executableDir();
  if (!binDir) {
    printError(binDir.error().message);
    return 1;
  }
  for (const char* name : {kDataServerExe, kMasterExe, kWorkerExe}) {
    const std::string path = *binDir + "/" + name;
    if (access(path.c_str(), X_OK) != 0) {
      printError(path + ": not found or not executable (brickray cluster runs the brickray-* executables next to "
                        "brickray)");
      return 1;
    }
  }

  o.runDir = absolutePath(o.runDir.empty() ? defaultRunDir() : o.runDir);
  fs::create_directories(o.runDir, ec);
  if (ec || !fs::is_directory(o.runDir)) {
    printError("--run-dir '" + o.runDir + "': cannot create the folder" + (ec ? ": " + ec.message() : std::string()));
    return 1;
  }
  const std::string longestSocket = o.runDir + "/node" + std::to_string(o.nodes - 1) + ".sock";
  if (longestSocket.size() >= sizeof(sockaddr_un::sun_path)) {
    printError("--run-dir '" + o.runDir + "' is too long for the node sockets (" + longestSocket + " must be under " +
               std::to_string(sizeof(sockaddr_un::sun_path)) + " bytes)");
    return 1;
  }
  if (o.threads == 0) o.threads = std::max(1, int(std::thread::hardware_concurrency()) / o.workers);

  if (!o.supervise.empty()) {
    // The exec'd --background supervisor: the run dir was claimed by the process that waits.
    int lockFd = -1, reportFd = -1;
    if (std::sscanf(o.supervise.c_str(), "%d,%d", &lockFd, &reportFd) != 2 || fcntl(lockFd, F_GETFD) < 0 ||
        fcntl(reportFd, F_GETFD) < 0) {
      printError("--supervise '" + o.supervise + "': expected LOCKFD,REPORTFD of open files (used by --background)");
      return 2;
    }
    fcntl(lockFd, F_SETFD, FD_CLOEXEC);
    fcntl(reportFd, F_SETFD, FD_CLOEXEC);
    Supervisor supervisor(o, *binDir, lockFd, reportFd);
    return supervisor.run();
  }
  auto lock = claimRunDir(o.runDir);
  if (!lock) {
    printError(lock.error().message);
    return 1;
  }
  if (o.background) return runBackground(o, *lock);
  Supervisor supervisor(o, *binDir, *lock, -1);
  return supervisor.run();
}

int runDown(const DownOptions& o) {
  const std::string runDir = absolutePath(o.runDir.empty() ? defaultRunDir() : o.runDir);
  auto record = readRecord(runDir);
  if (!record) {
    printError(record.error().message);
    return 1;
  }
  if (!record->has_value()) {
    printError("no cluster recorded in " + runDir + " (no " + recordPath(runDir) + ")");
    return 1;
  }
  const ClusterRecord& r = **record;
  const bool supervisorRunning = isRunning(r.supervisor.pid, r.supervisor.startTime);
  int stopped = supervisorRunning ? 1 : 0;
  for (const auto& c : r.children) stopped += isRunning(c.pid, c.startTime) ? 1 : 0;

  if (supervisorRunning) {
    // The supervisor stops its children in order, reaps them and unlinks the segments.
    kill(r.supervisor.pid, SIGTERM);
    const auto end = Clock::now() + seconds(o.timeout);
    while (isRunning(r.supervisor.pid, r.supervisor.startTime) && Clock::now() < end)
      std::this_thread::sleep_for(20ms);
    if (isRunning(r.supervisor.pid, r.supervisor.startTime)) {
      std::fprintf(stderr, "brickray cluster down: the supervisor (pid %d) did not stop within %g s (--timeout); "
                   "killing it and its processes\n", int(r.supervisor.pid), o.timeout);
      kill(r.supervisor.pid, SIGKILL);
      const auto killEnd = Clock::now() + 5s;
      while (isRunning(r.supervisor.pid, r.supervisor.startTime) && Clock::now() < killEnd)
        std::this_thread::sleep_for(20ms);
    }
  } else {
    std::fprintf(stderr, "brickray cluster down: the supervisor (pid %d) is gone; stopping what it left\n",
                 int(r.supervisor.pid));
  }
  // Whatever the supervisor did not stop (none after a clean stop), then its leftovers.
  stopRecordedChildren(r);
  const auto removed = removeLeftovers(runDir, r);
  for (const auto& name : removed)
    std::fprintf(stderr, "brickray cluster down: unlinked the segment %s\n", name.c_str());
  std::printf("cluster down: stopped %d process(es)\n", stopped);
  std::fflush(stdout);
  return 0;
}

}  // namespace

Command addClusterCommand(CLI::App& app) {
  auto up = std::make_shared<UpOptions>();
  auto down = std::make_shared<DownOptions>();
  up->runDir = defaultRunDir();
  down->runDir = defaultRunDir();

  CLI::App* cluster = app.add_subcommand(
      "cluster",
      "Start (up) or stop (down) a cluster on this machine: DataServers, a master and workers on loopback");
  cluster->require_subcommand(1);

  CLI::App* upCmd = cluster->add_subcommand(
      "up",
      "Start M DataServers, one master and N workers (brickray-dataserver, brickray-master, brickray-worker next to "
      "this executable) and supervise them until SIGINT/SIGTERM (exit 0): one that ends is restarted (after 0.25 s, "
      "doubling up to 4 s; a DataServer with its node's workers), and when one ends a 6th time within 60 s the "
      "others are stopped (exit 1). Every process's stdout and stderr go to RUN/<name>.log (dataserver0.log, master.log, "
      "worker0.log, ...; the supervisor's to RUN/supervisor.log with --background); RUN/cluster.json records the "
      "processes. Prints 'cluster up: master HOST:PORT, ...' once every worker is registered with the master.");
  upCmd->add_option("--nodes", up->nodes, "DataServers (nodes), each with its own shared-memory brick cache")
      ->check(CLI::Range(1, 64))
      ->capture_default_str();
  upCmd->add_option("--workers", up->workers, "Worker processes (worker j uses node j % nodes)")
      ->check(CLI::Range(1, 256))
      ->capture_default_str();
  upCmd->add_option("--data", up->data, "Zarr v3 store folder (brickray ingest output)")->required();
  upCmd->add_option("--threads", up->threads, "Render threads per worker (default: max(1, cores / workers))")
      ->check(CLI::Range(1, 1024));
  upCmd->add_option("--cache-bytes", up->cacheBytes, "Each DataServer's shared-memory cache (bytes, or with K/M/G)")
      ->capture_default_str();
  upCmd->add_option("--port", up->port, "The master's TCP port on 127.0.0.1 (0: ephemeral, printed)")
      ->check(CLI::Range(0, 65535))
      ->capture_default_str();
  upCmd->add_option("--tile", up->tile, "Tile edge in pixels")->check(CLI::Range(1, 4096))->capture_default_str();
  upCmd->add_option("--max-pixels", up->maxPixels, "Largest frame a client may ask for (width x height; the master's)")
      ->check(CLI::Range(int64_t(1), int64_t(1) << 32))
      ->capture_default_str();
  upCmd->add_option("--tile-deadline-ms", up->tileDeadlineMs,
                    "Re-issue a tile to another worker when not back within this (the master's)")
      ->check(CLI::Range(1, 3600000))
      ->capture_default_str();
  upCmd->add_option("--http", up->http,
                    "Serve the browser viewer and the master's /metrics on this port of 127.0.0.1 (0: ephemeral); "
                    "the up line prints the viewer's URL with the token")
      ->check(CLI::Range(0, 65535));
  upCmd->add_flag("--metrics", up->metrics,
                  "Each DataServer serves /metrics (Prometheus) on an ephemeral 127.0.0.1 port (bearer: RUN/secret); "
                  "the up line and cluster.json list them");
  upCmd->add_flag("--tls", up->tls,
                  "Every TCP port uses TLS: makes a CA and a certificate for 127.0.0.1 in RUN/tls (openssl; "
                  "valid 30 days); clients verify with --tls-ca RUN/tls/ca.pem");
  upCmd->add_option("--fetch", up->fetch, "Where a DataServer gets chunks it does not own: peer (the owner) or store")
      ->check(CLI::IsMember({"peer", "store"}))
      ->capture_default_str();
  upCmd->add_option("--prefetch-share", up->prefetchShare,
                    "Share of each DataServer's cache that bricks loaded ahead (the next time step's working set) "
                    "may hold before a worker uses them; 0 turns loading ahead off")
      ->check(CLI::Range(0.0, 0.9))
      ->capture_default_str();
  upCmd->add_option("--run-dir", up->runDir, "Folder for the logs, node sockets and cluster.json (created)")
      ->capture_default_str();
  upCmd->add_option("--supervise", up->supervise, "internal: run as the --background supervisor")->group("");
  upCmd->add_flag("--background", up->background,
                  "Return once the cluster is up, leaving a supervisor process; stop it with 'brickray cluster down'");
  upCmd->add_option("--ready-timeout", up->readyTimeout,
                    "Seconds each start phase may take (DataServers ready, master ready, workers ready and "
                    "registered)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();

  CLI::App* downCmd = cluster->add_subcommand(
      "down", "Stop the cluster recorded in RUN/cluster.json (started with 'cluster up --background'): its supervisor "
              "stops the processes and removes their shared memory; if it is gone, the recorded processes are stopped "
              "and the segments unlinked here");
  downCmd->add_option("--run-dir", down->runDir, "The cluster's folder")->capture_default_str();
  downCmd->add_option("--timeout", down->timeout, "Seconds to wait for the supervisor before killing everything")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();

  Command command;
  command.command = cluster;
  command.run = [upCmd, downCmd, up, down]() -> int {
    if (upCmd->parsed()) return runUp(*up);
    if (downCmd->parsed()) return runDown(*down);
    return 2;
  };
  return command;
}

}  // namespace brickray::cli

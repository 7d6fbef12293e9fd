// brickray-worker: pulls tiles from the master and renders them on all its threads through
// the node's DataServer (shared-memory bricks), reconnecting when the master goes away.
#include "common/secret_file.h"
#include "common/last_resort.h"
#include <CLI/CLI.hpp>

#include <unistd.h>

#include <atomic>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <mutex>
#include <string>
#include <thread>

#include "common/termination_signals.h"
#include "worker/node/dataserver_brick_source.h"
#include "worker/tile_worker.h"
#include "proto/tls_options.h"

static int run(int argc, char** argv) {
  using namespace brickray;
  CLI::App app{
      "brickray-worker: connects to brickray-master (brickray.v1.Tiles), renders the tiles it is given on its threads "
      "with bricks from the node's DataServer, and reconnects with back-off when the master goes away. Stops on "
      "SIGINT/SIGTERM."};
  worker::TileWorkerOptions o;
  std::string socket;
  if (const char* m = std::getenv("BRICKRAY_MASTER")) o.master = m;
  if (const char* d = std::getenv("BRICKRAY_DATASERVER")) socket = d;
  o.threads = int(std::max(1u, std::thread::hardware_concurrency()));
  o.name = "worker-" + std::to_string(getpid());
  int capacity = 0, node = -1;
  app.add_option("--master", o.master, "Master host:port (default: $BRICKRAY_MASTER)");
  app.add_option("--dataserver", socket, "Unix socket of the node's DataServer (default: $BRICKRAY_DATASERVER)");
  app.add_option("--threads", o.threads, "Render threads")->check(CLI::Range(1, 1024))->capture_default_str();
  app.add_option("--capacity", capacity, "Tiles in flight (default: 2 per thread)")->check(CLI::Range(1, 1024));
  app.add_option("--tile-zstd-level", o.tileZstdLevel, "zstd level of the tile pixels sent to the master (negative: faster)")
      ->check(CLI::Range(-131072, 22))
      ->capture_default_str();
  bool noPrefetch = false;
  app.add_flag("--no-prefetch", noPrefetch,
               "Do not load the next time step's working set ahead (by default, after each tile of step t, the "
               "DataServer is asked for step t+1's bricks at the places and levels the tile read)");
  app.add_option("--name", o.name, "Name in the master's logs and status (default worker-PID)");
  std::string secretFile;
  app.add_option("--secret-file", secretFile, "File (mode 0600) whose first line is the cluster secret the master requires");
  app.add_option("--node", node, "Node index reported to the master (default: the DataServer's)");
  TlsFiles tlsFiles;
  addTlsOptions(app, tlsFiles, false);
  CLI11_PARSE(app, argc, argv);
  if (Status st = applyTls(tlsFiles); !st) {
    std::fprintf(stderr, "error: %s\n", st.error().message.c_str());
    return 1;
  }
  if (!secretFile.empty()) {
    auto secret = readSecretFile(secretFile, "--secret-file");
    if (!secret) {
      std::fprintf(stderr, "error: %s\n", secret.error().message.c_str());
      return 1;
    }
    o.secret = *secret;
  }
  if (o.master.empty()) {
    std::fprintf(stderr, "error: --master: no master address (give --master HOST:PORT or set BRICKRAY_MASTER)\n");
    return 2;
  }
  if (socket.empty()) {
    std::fprintf(stderr, "error: --dataserver: no DataServer socket (give --dataserver PATH or set BRICKRAY_DATASERVER)\n");
    return 2;
  }
  o.capacity = capacity > 0 ? capacity : 2 * o.threads;
  o.prefetch = !noPrefetch;

  const TerminationSignals signals;  // before the DataServer client's threads start

  // The DataServer may go away (killed, restarted): the worker then leaves the master, attaches
  // again (a restarted DataServer has a new segment) and comes back.
  std::mutex mutex;
  std::condition_variable changed;
  bool stopped = false;
  worker::TileWorker* current = nullptr;
  bool finished = false;  // the loop below is done
  std::thread waiter([&] {
    const int sig = signals.wait();
    std::printf("worker %s: %s, stopping\n", o.name.c_str(), TerminationSignals::name(sig));
    std::fflush(stdout);
    std::unique_lock<std::mutex> lock(mutex);
    stopped = true;
    if (current) current->stop();
    changed.notify_all();
    // A tile still waiting for a brick (its DataServer waiting for a peer that is away) must
    // not keep the worker: it holds nothing that outlives the process (the DataServer frees
    // its pins when the process's attachment closes).
    if (!changed.wait_for(lock, std::chrono::seconds(2), [&] { return finished; })) {
      std::printf("worker %s: tiles still rendering 2 s after %s; exiting without them\n", o.name.c_str(),
                  TerminationSignals::name(sig));
      std::fflush(stdout);
      _exit(0);
    }
  });
  auto isStopped = [&] {
    std::lock_guard<std::mutex> lock(mutex);
    return stopped;
  };
  uint64_t tiles = 0;
  bool first = true;
  int status = 0;
  for (int attachment = 0; !isStopped(); ++attachment) {
    auto source = worker::DataServerBrickSource::connect(socket);
    if (!source) {
      if (attachment == 0) {
        std::fprintf(stderr, "error: --dataserver: %s\n", source.error().message.c_str());
        status = 1;
        break;
      }
      std::unique_lock<std::mutex> lock(mutex);
      changed.wait_for(lock, std::chrono::milliseconds(500), [&] { return stopped; });
      continue;  // still away: try again until it is back or the worker is stopped
    }
    if (attachment > 0) {
      std::printf("worker %s: attached to the DataServer at %s again\n", o.name.c_str(), socket.c_str());
      std::fflush(stdout);
    }
    dataserver::CacheClient& client = (*source)->client();
    worker::TileWorkerOptions to = o;
    to.node = node >= 0 ? node : client.node();
    to.sourceAlive = [&client] { return client.alive(); };
    worker::TileWorker tw(to, **source);
    {
      std::lock_guard<std::mutex> lock(mutex);
      if (stopped) break;
      current = &tw;
    }
    // Leaves the master as soon as the attachment ends, even with no tile in flight.
    std::atomic<bool> done{false};
    std::thread monitor([&] {
      while (!done && !client.waitLost(std::chrono::milliseconds(200))) {
      }
      if (!done) tw.leave();
    });
    tw.run([&](const std::string& peer) {
      std::printf("worker %s %s: connected to master %s (%s), node %d, %d thread(s), %d tile(s) in flight\n",
                  o.name.c_str(), first ? "ready" : "reconnected", o.master.c_str(), peer.c_str(), to.node, o.threads,
                  o.capacity);
      std::fflush(stdout);
      first = false;
    });
    done = true;
    monitor.join();
    {
      std::lock_guard<std::mutex> lock(mutex);
      current = nullptr;
    }
    tiles += tw.tilesRendered();
    if (tw.left() && !isStopped()) {
      std::fprintf(stderr, "worker %s: the DataServer at %s went away; left the master, attaching again\n",
                   o.name.c_str(), socket.c_str());
      std::fflush(stderr);
    }
  }
  {
    std::lock_guard<std::mutex> lock(mutex);
    finished = true;
    changed.notify_all();
  }
  // The waiter returns after a signal only.
  if (status != 0) {
    std::lock_guard<std::mutex> lock(mutex);
    if (!stopped) {
      waiter.detach();
      return status;
    }
  }
  waiter.join();
  std::printf("worker %s: %llu tile(s) rendered\n", o.name.c_str(), (unsigned long long)tiles);
  return status;
}

int main(int argc, char** argv) {
  return brickray::guardedMain("brickray-worker", [&] { return run(argc, argv); });
}

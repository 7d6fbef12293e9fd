// brickray-worker: pulls tiles from the master and renders them on all its threads through
// the node's DataServer (shared-memory bricks), reconnecting when the master goes away.
#include "common/secret_file.h"
#include "common/last_resort.h"
#include <CLI/CLI.hpp>

#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <string>
#include <thread>

#include "common/termination_signals.h"
#include "worker/node/dataserver_brick_source.h"
#include "worker/tile_worker.h"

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
  CLI11_PARSE(app, argc, argv);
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

  auto source = worker::DataServerBrickSource::connect(socket);
  if (!source) {
    std::fprintf(stderr, "error: --dataserver: %s\n", source.error().message.c_str());
    return 1;
  }
  o.node = node >= 0 ? node : (*source)->client().node();
  worker::TileWorker tw(o, **source);
  std::thread waiter([&] {
    const int sig = signals.wait();
    std::printf("worker %s: %s, stopping\n", o.name.c_str(), TerminationSignals::name(sig));
    std::fflush(stdout);
    tw.stop();
  });
  bool first = true;
  tw.run([&](const std::string& peer) {
    std::printf("worker %s %s: connected to master %s (%s), node %d, %d thread(s), %d tile(s) in flight\n",
                o.name.c_str(), first ? "ready" : "reconnected", o.master.c_str(), peer.c_str(), o.node, o.threads,
                o.capacity);
    std::fflush(stdout);
    first = false;
  });
  // run() returns only after stop(), which the waiter calls after a signal.
  waiter.join();
  std::printf("worker %s: %llu tile(s) rendered\n", o.name.c_str(), (unsigned long long)tw.tilesRendered());
  return 0;
}

int main(int argc, char** argv) {
  return brickray::guardedMain("brickray-worker", [&] { return run(argc, argv); });
}

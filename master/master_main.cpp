// brickray-master: client sessions, the frame scheduler and compositor, and the tile stream
// the workers pull from (DESIGN.md "Distribution").
#include "common/last_resort.h"
#include <CLI/CLI.hpp>

#include <cstdio>
#include <string>
#include <tuple>
#include <vector>

#include "common/termination_signals.h"
#include "common/text.h"
#include "master/master_service.h"
#include "proto/grpc_util.h"
#include "proto/tls_options.h"

static int run(int argc, char** argv) {
  using namespace brickray;
  using namespace brickray::master;
  CLI::App app{
      "brickray-master: serves client sessions (gRPC service brickray.v1.Master: Connect, RenderFrame, ListDatasets, "
      "GetStatus) on the client port and hands frame tiles to workers (brickray.v1.Tiles) on a separate worker port, "
      "composes and encodes the frames. Both ports also serve grpc.health.v1 and server reflection."};
  MasterServeOptions o;
  std::vector<std::string> data;
  std::string dataservers;
  int deadlineMs = 10000;
  app.add_option("--listen", o.listen, "host:port clients connect to (port 0: ephemeral; the ready line prints it)")
      ->capture_default_str();
  app.add_option("--worker-listen", o.workerListen,
                 "host:port workers connect to (default: --listen's host, an ephemeral port; the ready line prints "
                 "it)");
  app.add_option("--data", data, "Dataset store(s) (Zarr v3 folders); a dataset's name is its folder name without .zarr. "
                                 "Every node's DataServer must serve the same store")
      ->required();
  app.add_option("--tile", o.core.tile, "Tile edge in pixels")->check(CLI::Range(1, 4096))->capture_default_str();
  app.add_option("--max-pixels", o.limits.maxPixels, "Largest frame a client may ask for (width x height)")
      ->check(CLI::Range(int64_t(1), int64_t(1) << 32))
      ->capture_default_str();
  app.add_option("--tile-deadline-ms", deadlineMs, "Re-issue a tile to another worker when not back within this")
      ->check(CLI::Range(1, 3600000))
      ->capture_default_str();
  app.add_option("--max-sessions", o.maxSessions, "Client sessions open at once; more are refused (RESOURCE_EXHAUSTED)")
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  app.add_option("--max-sessions-per-client", o.maxSessionsPerClient,
                 "Client sessions open at once from one client host; more are refused (RESOURCE_EXHAUSTED)")
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  app.add_option("--frames-in-flight", o.framesInFlight,
                 "A session's frames rendering at once (more requests wait; the newest replaces a waiting one)")
      ->check(CLI::Range(1, 8))
      ->capture_default_str();
  app.add_option("--max-pixels-per-second", o.maxPixelsPerSecond,
                 "A session's frame pixels per second (a second's worth, or one largest frame, may come at once); a "
                 "frame beyond it is refused (RESOURCE_EXHAUSTED). 0: unlimited")
      ->capture_default_str();
  uint64_t sessionMemoryMb = 0;
  app.add_option("--session-memory-mb", sessionMemoryMb,
                 "Memory one session's frames may hold, in MB (within --frame-memory-mb); a frame beyond it is "
                 "refused (RESOURCE_EXHAUSTED). 0: no share of its own")
      ->check(CLI::Range(uint64_t(0), uint64_t(1) << 30))
      ->capture_default_str();
  uint64_t frameMemoryMb = 0;
  app.add_option("--frame-memory-mb", frameMemoryMb,
                 "Memory frames may hold while rendering or waiting to be read, in MB; a frame beyond it is refused "
                 "(RESOURCE_EXHAUSTED). 0: 4096 or half the memory available, whichever is less")
      ->check(CLI::Range(uint64_t(0), uint64_t(1) << 30))
      ->capture_default_str();
  std::string tokenFile, secretFile;
  app.add_option("--token-file", tokenFile,
                 "File (mode 0600) whose first line is the token every client must present; none: clients are "
                 "not authenticated (loopback tests only)");
  app.add_option("--secret-file", secretFile,
                 "File (mode 0600) whose first line is the cluster secret every worker must present");
  int64_t noWorkerMs = 5000;
  app.add_option("--no-worker-timeout-ms", noWorkerMs,
                 "A frame waiting this long while no worker is connected fails, saying so (UNAVAILABLE)")
      ->check(CLI::Range(1, 3600000))
      ->capture_default_str();
  app.add_option("--frame-zstd-level", o.frameZstdLevel, "zstd level of raw frames sent to clients (negative: faster)")
      ->check(CLI::Range(-131072, 22))
      ->capture_default_str();
  app.add_option("--dataservers", dataservers,
                 "Comma-separated host:port of the nodes' DataServers: frames then report the brick traffic");
  std::string healthListen;
  app.add_option("--health-listen", healthListen,
                 "host:port of a plain-TCP port with only the gRPC health service (for probes that cannot speak "
                 "TLS, e.g. Kubernetes'); none by default");
  app.add_option("--http", o.httpListen,
                 "host:port of the browser viewer (GET / with ?token=…, a WebSocket per session) and /metrics "
                 "(Prometheus text; Authorization: Bearer TOKEN). Plain HTTP: loopback only unless --http-insecure "
                 "(reach it through an SSH tunnel or a TLS-terminating proxy); none by default");
  bool httpInsecure = false;
  app.add_flag("--http-insecure", httpInsecure,
               "Allow --http on a non-loopback address (plain HTTP: the token and frames cross the network "
               "unencrypted; a client token is still required)");
  TlsFiles tlsFiles;
  addTlsOptions(app, tlsFiles, true);
  CLI11_PARSE(app, argc, argv);
  if (!o.httpListen.empty() && !isLoopback(o.httpListen)) {
    if (!httpInsecure) {
      std::fprintf(stderr, "error: --http %s is not a loopback address and the viewer speaks plain HTTP: reach it "
                   "through an SSH tunnel or a TLS-terminating proxy, or pass --http-insecure\n", o.httpListen.c_str());
      return 1;
    }
    if (tokenFile.empty()) {
      std::fprintf(stderr, "error: --http %s is not a loopback address: browsers there must authenticate, give "
                   "--token-file\n", o.httpListen.c_str());
      return 1;
    }
  }
  if (Status st = applyTls(tlsFiles); !st) {
    std::fprintf(stderr, "error: %s\n", st.error().message.c_str());
    return 1;
  }
  o.core.tileDeadline = std::chrono::milliseconds(deadlineMs);
  o.core.noWorkerGrace = std::chrono::milliseconds(noWorkerMs);
  o.frameMemory = frameMemoryMb * 1000000;
  o.sessionMemory = sessionMemoryMb * 1000000;
  for (auto [file, out, option] : {std::tuple{&tokenFile, &o.clientToken, "--token-file"},
                                   std::tuple{&secretFile, &o.workerSecret, "--secret-file"}}) {
    if (file->empty()) continue;
    auto secret = readSecretFile(*file, option);
    if (!secret) {
      std::fprintf(stderr, "error: %s\n", secret.error().message.c_str());
      return 1;
    }
    *out = *secret;
  }
  o.dataservers = splitList(dataservers);
  for (const std::string& d : data) {
    auto desc = describeDataset(d);
    if (!desc) {
      std::fprintf(stderr, "error: --data: %s\n", desc.error().message.c_str());
      return 1;
    }
    o.datasets.push_back(*desc);
  }

  const TerminationSignals signals;  // before the server's threads start

  auto server = startMaster(o);
  if (!server) {
    std::fprintf(stderr, "error: %s\n", server.error().message.c_str());
    return 1;
  }
  int healthPort = 0;
  auto healthServer = startHealthServer(healthListen, healthPort);
  if (!healthServer) {
    std::fprintf(stderr, "error: %s\n", healthServer.error().message.c_str());
    return 1;
  }
  const std::unique_ptr<grpc::Server> health = std::move(healthServer).value();
  const std::string host = o.listen.substr(0, o.listen.rfind(':'));
  const std::string workerHost =
      o.workerListen.empty() ? host : o.workerListen.substr(0, o.workerListen.rfind(':'));
  std::printf("master ready: listening on %s:%d, workers on %s:%d, tile %d, dataset(s)", host.c_str(),
              (*server)->port(), workerHost.c_str(), (*server)->workerPort(), o.core.tile);
  for (const DatasetDesc& d : o.datasets)
    std::printf(" %s (%lldx%lldx%lld %s, %lld time step(s))", d.name.c_str(), (long long)d.dims.x, (long long)d.dims.y,
                (long long)d.dims.z, d.type.c_str(), (long long)d.timesteps);
  if ((*server)->httpPort() != 0)
    std::printf(", viewer on http://%s:%d/", o.httpListen.substr(0, o.httpListen.rfind(':')).c_str(),
                (*server)->httpPort());
  std::printf("\n");
  std::fflush(stdout);

  const int sig = signals.wait();
  std::printf("master: %s, stopping (%llu frame(s) rendered)\n", TerminationSignals::name(sig),
              (unsigned long long)(*server)->core().framesRendered());
  std::fflush(stdout);
  (*server)->shutdown();
  if (health) health->Shutdown(std::chrono::system_clock::now());
  return 0;
}

int main(int argc, char** argv) {
  return brickray::guardedMain("brickray-master", [&] { return run(argc, argv); });
}

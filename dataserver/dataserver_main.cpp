// brickray-dataserver: the per-node shared-memory brick cache and peer chunk service.
#include "common/last_resort.h"
#include <CLI/CLI.hpp>

#include <unistd.h>

#include <cctype>
#include <cstdio>
#include <string>
#include <vector>

#include "common/secret_file.h"
#include "proto/grpc_util.h"
#include "proto/http_server.h"
#include "common/termination_signals.h"
#include "common/text.h"
#include "dataserver/rpc_service.h"
#include "proto/tls_options.h"

namespace {

using namespace brickray;
using namespace brickray::dataserver;

// "268435456", "256M", "1.5G", "64KiB": bytes.
bool parseBytes(const std::string& text, uint64_t& out) {
  size_t pos = 0;
  double v = 0;
  try {
    v = std::stod(text, &pos);
  } catch (...) {
    return false;
  }
  std::string unit = text.substr(pos);
  for (auto& ch : unit) ch = char(std::toupper(static_cast<unsigned char>(ch)));
  double scale = 1;
  if (unit.empty() || unit == "B")
    scale = 1;
  else if (unit == "K" || unit == "KB" || unit == "KIB")
    scale = 1024.0;
  else if (unit == "M" || unit == "MB" || unit == "MIB")
    scale = 1024.0 * 1024;
  else if (unit == "G" || unit == "GB" || unit == "GIB")
    scale = 1024.0 * 1024 * 1024;
  else
    return false;
  if (!(v > 0)) return false;
  out = uint64_t(v * scale);
  return true;
}

}  // namespace

// The DataServer's /metrics: its counters under Prometheus names, labelled with the node.
static std::string metricsText(const brickray::dataserver::DataServerStats& s, int node) {
  using brickray::promMetric;
  using brickray::promSample;
  const std::string label = "node=\"" + std::to_string(node) + "\"";
  std::string out;
  auto one = [&](const char* name, const char* type, const char* help, double v) {
    out += promMetric(name, type, help, promSample(name, v, label));
  };
  one("brickray_dataserver_cache_hits_total", "counter", "Brick pins served from the shared-memory cache", double(s.hits));
  one("brickray_dataserver_cache_misses_total", "counter", "Brick requests that were not in the cache", double(s.misses));
  one("brickray_dataserver_cache_loads_total", "counter", "Bricks decoded into the cache", double(s.loads));
  one("brickray_dataserver_cache_failed_loads_total", "counter", "Brick loads that failed", double(s.failedLoads));
  one("brickray_dataserver_cache_evictions_total", "counter", "Bricks evicted from the cache", double(s.evictions));
  one("brickray_dataserver_cache_size_bytes", "gauge", "The shared-memory cache's size", double(s.cacheBytes));
  one("brickray_dataserver_cache_slots", "gauge", "Brick slots in the cache", double(s.slots));
  one("brickray_dataserver_cache_slots_used", "gauge", "Brick slots holding a brick", double(s.slotsUsed));
  one("brickray_dataserver_cache_waiting_for_slot", "gauge", "Requests waiting now for a free slot", double(s.waitingForSlot));
  one("brickray_dataserver_clients", "gauge", "Worker processes attached now", double(s.clients));
  one("brickray_dataserver_store_reads_total", "counter", "Chunks read from the store", double(s.storeReads));
  one("brickray_dataserver_store_read_bytes_total", "counter", "Bytes read from the store", double(s.storeBytes));
  one("brickray_dataserver_peer_fetches_total", "counter", "Chunks fetched from their owner nodes", double(s.peerFetches));
  one("brickray_dataserver_peer_received_bytes_total", "counter", "Bytes fetched from peers", double(s.bytesIn));
  one("brickray_dataserver_peer_served_total", "counter", "Chunks served to peers", double(s.peerServed));
  one("brickray_dataserver_peer_sent_bytes_total", "counter", "Bytes served to peers", double(s.bytesOut));
  one("brickray_dataserver_peer_wait_seconds_total", "counter", "Time loads waited for chunks from their owners",
      double(s.peerWaitMicros) / 1e6);
  one("brickray_dataserver_prefetch_loads_total", "counter", "Bricks loaded ahead of a request", double(s.prefetchLoads));
  one("brickray_dataserver_prefetch_hits_total", "counter", "Prefetched bricks a worker pinned later", double(s.prefetchUsed));
  one("brickray_dataserver_prefetch_skipped_total", "counter", "Prefetches left out (their cache share was full)",
      double(s.prefetchSkipped));
  one("brickray_dataserver_reclaimed_pins_total", "counter", "Pins of dead workers reclaimed", double(s.reclaimedPins));
  // The cache by level of detail (level="0" is full resolution).
  auto byLevel = [&](const char* name, const char* type, const char* help, auto field) {
    std::string samples;
    for (size_t l = 0; l < s.levels.size(); ++l)
      samples += promSample(name, double(field(s.levels[l])), label + ",level=\"" + std::to_string(l) + "\"");
    out += promMetric(name, type, help, samples);
  };
  using L = brickray::dataserver::DataServerStats::Level;
  byLevel("brickray_dataserver_level_cache_hits_total", "counter", "Cache hits by level of detail",
          [](const L& x) { return x.hits; });
  byLevel("brickray_dataserver_level_cache_misses_total", "counter", "Cache misses by level of detail",
          [](const L& x) { return x.misses; });
  byLevel("brickray_dataserver_level_cache_loads_total", "counter", "Bricks decoded by level of detail",
          [](const L& x) { return x.loads; });
  byLevel("brickray_dataserver_level_cache_evictions_total", "counter", "Bricks evicted by level of detail",
          [](const L& x) { return x.evictions; });
  byLevel("brickray_dataserver_level_cache_bytes", "gauge", "Cache bytes holding bricks of each level now",
          [](const L& x) { return x.bytes; });
  return out;
}

static int run(int argc, char** argv) {
  CLI::App app{
      "brickray-dataserver: the node's shared-memory brick cache. Worker processes of the node attach over the Unix "
      "socket and read bricks from shared memory; a missing brick is loaded once, from the store when this node owns "
      "it, else from its owner's DataServer (--fetch peer), or always from the store (--fetch store)."};
  std::string store, socket, listen, peers, fetch = "peer", shmName, cacheText = "1G", chunkCacheText;
  int node = 0, nodes = 1;
  app.add_option("--store", store, "Zarr v3 store folder (brickray ingest output, or any array brickray index accepts)")
      ->required();
  app.add_option("--socket", socket, "Unix-domain socket for the node's workers")->required();
  app.add_option("--cache-bytes", cacheText, "Shared-memory brick cache size (bytes, or with K/M/G)")
      ->capture_default_str();
  app.add_option("--chunk-cache-bytes", chunkCacheText,
                 "Cache of stored (compressed) chunk bytes in process memory (default: a quarter of --cache-bytes)");
  app.add_option("--listen", listen,
                 "host:port for peer DataServers and the master (port 0: ephemeral, printed); a non-loopback host "
                 "needs --secret-file");
  std::string secretFile;
  app.add_option("--secret-file", secretFile,
                 "File (mode 0600) whose first line is the cluster secret: required of every TCP caller, sent to "
                 "peers");
  app.add_option("--node", node, "This node's index")->capture_default_str();
  app.add_option("--nodes", nodes, "Number of DataServers (nodes) in the cluster")->capture_default_str();
  app.add_option("--peers", peers, "Comma-separated host:port of every node's DataServer, in node order");
  app.add_option("--fetch", fetch, "Where non-owned chunks come from: peer (their owner's DataServer) or store")
      ->check(CLI::IsMember({"peer", "store"}))
      ->capture_default_str();
  app.add_option("--shm-name", shmName, "POSIX shared-memory object name (default /brickray-ds-PID-NODE)");
  double prefetchShare = 0.5;
  app.add_option("--prefetch-share", prefetchShare,
                 "Share of the cache that bricks loaded ahead (the next time step's, for workers) may hold before "
                 "a client uses them; 0 turns loading ahead off")
      ->check(CLI::Range(0.0, 0.9))
      ->capture_default_str();
  std::string metricsListen;
  app.add_option("--metrics-listen", metricsListen,
                 "host:port of /metrics (Prometheus text format, plain HTTP; with --secret-file it needs "
                 "Authorization: Bearer SECRET); none by default");
  std::string healthListen;
  app.add_option("--health-listen", healthListen,
                 "host:port of a plain-TCP port with only the gRPC health service (for probes that cannot speak "
                 "TLS, e.g. Kubernetes'); none by default");
  TlsFiles tlsFiles;
  addTlsOptions(app, tlsFiles, true);
  CLI11_PARSE(app, argc, argv);
  if (Status st = applyTls(tlsFiles); !st) {
    std::fprintf(stderr, "error: %s\n", st.error().message.c_str());
    return 1;
  }

  DataServerOptions options;
  options.store = store;
  options.prefetchShare = prefetchShare;
  if (!parseBytes(cacheText, options.cacheBytes)) {
    std::fprintf(stderr, "error: --cache-bytes '%s' is not a size (e.g. 268435456, 256M, 2G)\n", cacheText.c_str());
    return 2;
  }
  if (!chunkCacheText.empty() && !parseBytes(chunkCacheText, options.chunkCacheBytes)) {
    std::fprintf(stderr, "error: --chunk-cache-bytes '%s' is not a size\n", chunkCacheText.c_str());
    return 2;
  }
  options.node = node;
  options.nodes = nodes;
  options.fetch = fetch == "store" ? FetchMode::kStore : FetchMode::kPeer;
  options.shmName = shmName;
  ServeOptions serve;
  serve.socket = socket;
  serve.listen = listen;
  serve.peers = splitList(peers);
  if (!secretFile.empty()) {
    auto secret = readSecretFile(secretFile, "--secret-file");
    if (!secret) {
      std::fprintf(stderr, "error: %s\n", secret.error().message.c_str());
      return 1;
    }
    serve.secret = *secret;
  }

  // Termination signals are taken by sigwait below, in this thread, after the server is up.
  const TerminationSignals signals;

  auto server = startDataServer(options, serve);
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
  DataServerCore& core = (*server)->core();
  const auto& h = core.segment().header();
  std::unique_ptr<HttpServer> metricsServer;
  if (!metricsListen.empty()) {
    if (!isLoopback(metricsListen) && serve.secret.empty()) {
      std::fprintf(stderr, "error: --metrics-listen %s is not a loopback address: scrapers there must "
                   "authenticate, give --secret-file\n", metricsListen.c_str());
      return 1;
    }
    const int nodeIndex = node;
    auto m = HttpServer::start(metricsListen,
                               metricsHandler([&core, nodeIndex] { return metricsText(core.stats(), nodeIndex); },
                                              serve.secret));
    if (!m) {
      std::fprintf(stderr, "error: --metrics-listen: %s\n", m.error().message.c_str());
      return 1;
    }
    metricsServer = std::move(*m);
  }
  std::printf("dataserver node %d/%d ready: store %s, %llu slots of %llu bytes (shm %s), socket %s", node, nodes,
              store.c_str(), (unsigned long long)h.slots, (unsigned long long)h.slotBytes, core.segment().name().c_str(),
              socket.c_str());
  if (!listen.empty()) std::printf(", tcp port %d", (*server)->tcpPort());
  std::printf(", fetch %s", fetch.c_str());
  if (metricsServer)
    std::printf(", metrics on %s:%d", metricsListen.substr(0, metricsListen.rfind(':')).c_str(), metricsServer->port());
  std::printf("\n");
  std::fflush(stdout);

  const int sig = signals.wait();
  std::printf("dataserver node %d: %s, stopping\n", node, TerminationSignals::name(sig));
  if (metricsServer) metricsServer->stop();
  (*server)->shutdown();
  if (health) health->Shutdown(std::chrono::system_clock::now());
  const DataServerStats stats = core.stats();
  std::printf("%s\n", formatStats(stats).c_str());
  std::fflush(stdout);
  return 0;
}

int main(int argc, char** argv) {
  return brickray::guardedMain("brickray-dataserver", [&] { return run(argc, argv); });
}

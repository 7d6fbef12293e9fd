// `brickray client`: streams frames of a scene from brickray-master (an orbit, a time series,
// or repeated frames), writes them and a summary, and prints per-frame latency, fps and the
// cluster's brick traffic.
#pragma once

#include <string>
#include <vector>

#include "common/cli_command.h"

namespace brickray::cli {

struct ClientArgs {
  std::string master;        // host:port
  std::string scene;         // scene JSON file
  std::string dataset;       // "" : the master's only one, or the one named like volume.path
  int orbit = 0;             // frames orbiting lookAt (like render --orbit)
  std::string timesteps;     // "A:B[:S]"
  int frames = 1;            // without --orbit / --timesteps: this many frames of the scene
  std::string outDir = "frames";
  std::string encoding = "png";  // png | jpeg | raw
  int jpegQuality = 90;
  bool exr = false;          // raw: also write EXR
  bool discard = false;      // receive frames without decoding or writing them (benchmarks)
  int pipeline = 2;          // requests kept out (1: one frame at a time)
  int connectTimeoutMs = 10000;
  int frameTimeoutMs = 120000;
  std::string tokenFile;     // the master's client token (else $BRICKRAY_TOKEN)
  std::string tlsCa;         // the master's CA certificate (TLS); empty: plain TCP
};

int runClient(const ClientArgs& args);

// brickray status: the master's workers and sessions as one JSON object; with `waitWorkers`,
// first waits (up to `timeoutMs`) until that many workers are registered (exit 1 if not).
struct StatusArgs {
  std::string master, tokenFile, tlsCa;
  int waitWorkers = 0;
  int timeoutMs = 60000;
};
int runStatus(const StatusArgs& args);

// `brickray client` and `brickray status`.
std::vector<Command> addClientCommands(CLI::App& app);

}  // namespace brickray::cli

// A client's handle on brickray-master (proto/master.proto, service Master): the session
// stream, one-shot frames, datasets and the cluster's status. No gRPC types in this header;
// the client side's one place that converts the Master's messages.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "master/frame_encoding.h"
#include "common/error.h"
#include "common/vec.h"
#include "master/session.h"  // ViewChange

namespace brickray::master {


struct DatasetInfo {
  std::string name;
  std::string store;  // empty: masters do not reveal their paths
  Vec3l dims{0, 0, 0};
  int64_t timesteps = 0;
  std::string type;
};

struct WorkerStatus {
  std::string name;
  int node = 0;
  int capacity = 0;
  uint64_t tilesDone = 0;
};

// proto/master.proto SessionInfo.
struct SessionStatus {
  uint64_t id = 0;
  uint64_t requests = 0, framesRendered = 0, framesWritten = 0, dropped = 0;
  uint32_t rendering = 0, unwritten = 0;
  bool pending = false;
  // Every request received so far is answered or dropped: nothing is left to render.
  bool settled() const { return rendering == 0 && !pending; }
};

struct ClusterStatus {
  std::vector<WorkerStatus> workers;
  int sessions = 0;
  uint64_t framesRendered = 0;
  std::vector<SessionStatus> sessionInfo;
};

struct ClientFrameStats {
  double renderMs = 0, encodeMs = 0, workerMs = 0;
  uint32_t tiles = 0, tilesReissued = 0, workers = 0;
  uint64_t rays = 0, samples = 0;
  uint64_t brickHits = 0, brickMisses = 0, peerBytes = 0, storeBytes = 0;
  // Per level of detail (empty for single-level stores): samples, iso hits, bricks read.
  std::vector<uint64_t> levelSamples, levelHits, levelBricks;
  uint64_t prefetchLoads = 0, prefetchUsed = 0;  // bricks loaded ahead, prefetched bricks used
  double completeness = 1.0;  // share of rays at their level of detail (progressive frames)
  double peerWaitMs = 0;      // DataServers' loads waiting for owners' chunks since the last frame
  double slowestTileMs = 0;   // the tile that took longest, issue to result …
  int slowestTile = -1;
  std::string slowestTileWorker;  // … and its worker
  std::string quality;            // render.quality.target: the settings chosen ("" without a target)
};

struct ClientFrame {
  uint64_t sequence = 0;
  uint64_t requestId = 0;
  uint64_t sceneVersion = 0;
  int width = 0, height = 0;
  FrameEncoding encoding = FrameEncoding::kPng;
  std::string image;  // encoded bytes (PNG/JPEG file contents, or the zstd planes)
  bool hasValue = false;
  ClientFrameStats stats;
  uint64_t droppedBefore = 0;
  // Progressive frames (render.lod.wait resident): more frames answer this request; the last
  // has refining false (the exact frame) or is superseded (no image: the view moved on, and the
  // last frame received for the request stands).
  bool refining = false, superseded = false;
};


// One session (a Connect stream). Calls from one thread at a time.
class MasterSession {
 public:
  virtual ~MasterSession() = default;
  // A JSON merge patch of the scene (the whole scene the first time); dataset "" keeps it.
  // Returns the new scene version, or the master's error (INVALID_ARGUMENT naming the field).
  virtual Result<uint64_t> updateScene(const std::string& dataset, const std::string& patch) = 0;
  virtual Result<uint64_t> updateView(const ViewChange& view) = 0;
  virtual Status setQuality(FrameEncoding encoding, int jpegQuality) = 0;
  // Asks for a frame of the current scene; frames arrive with nextFrame().
  virtual Status requestFrame(uint64_t requestId) = 0;
  // The next frame (or the master's error for a request), waiting up to `timeout`.
  virtual Result<ClientFrame> nextFrame(std::chrono::milliseconds timeout) = 0;
  // Ends the stream (the master frees the session).
  virtual void close() = 0;
};

class MasterClient {
 public:
  // "host:port" (or "unix:/path"); waits up to `wait` for the master to answer.
  static Result<std::unique_ptr<MasterClient>> connect(const std::string& address,
                                                       std::chrono::milliseconds wait = std::chrono::seconds(10));
  ~MasterClient();

  Result<std::vector<DatasetInfo>> listDatasets();
  Result<ClusterStatus> status();
  Result<ClientFrame> renderFrame(const std::string& dataset, const std::string& sceneJson, FrameEncoding encoding,
                                  int jpegQuality = 90);
  Result<std::unique_ptr<MasterSession>> openSession();
  const std::string& address() const { return address_; }
  // The token every later call presents (brickray-master --token-file); empty: none.
  void setToken(std::string token) { token_ = std::move(token); }

 private:
  struct Rpc;
  MasterClient();
  std::unique_ptr<Rpc> rpc_;
  std::string address_;
  std::string token_;
};

}  // namespace brickray::master

// One client session's state machine, without any transport (DESIGN.md: master "Session").
// The gRPC service (master_service.cpp) and the browser gateway (web_gateway.cpp) are thin
// adapters over it: they turn their messages into applyPatch / applyView / setQuality /
// request calls, and write out what next() hands them.
//
// Back-pressure: per session at most --frames-in-flight frames (default 2) are in the core,
// one request waits and two finished frames wait to be written. A request arriving while
// another already waits replaces it (the replaced one is dropped), and the newest frame in the
// core is cancelled for it when it shows an older scene version; a third finished frame
// replaces the oldest unwritten one. Frames leave in request order. So a client keeping up to
// three requests out gets every frame, a client that reads slowly gets the latest ones, and
// one that never reads holds a handful of frames of master memory, whatever it sends.
// Progressive frames (render.lod.wait resident) go out as they come, and a newer view gives up
// the exact pass of a frame that has been shown.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "master/frame_encoding.h"
#include "common/error.h"
#include "master/frame_budget.h"
#include "master/master_core.h"
#include "master/session.h"

namespace brickray::master {

struct FrameQuality {
  FrameEncoding encoding = FrameEncoding::kPng;
  int jpegQuality = 90;
};
// INVALID_ARGUMENT naming quality.encoding / quality.jpeg_quality; jpegQuality 0 means 90.
Result<FrameQuality> checkQuality(int encoding, int jpegQuality);

// A frame's image in its encoding (PNG/JPEG bytes, or tile_planes zstd of the float planes).
struct EncodedImage {
  std::vector<uint8_t> bytes;
  double encodeMs = 0;
  bool hasValue = false;  // the value plane is in the bytes (kRawZstd only)
};
Result<EncodedImage> encodeImage(const FrameOutput& out, const FrameQuality& q, int zstdLevel);

// What a client may read of an error: the stores' paths (as given and absolute) become the
// dataset's name, DataServer addresses "node N". Errors name fields and chunks, never where a
// dataset lives.
Error withoutPaths(Error e, const std::vector<DatasetDesc>& datasets, const std::vector<std::string>& dataservers);

struct SessionOptions {
  std::vector<DatasetDesc> datasets;
  std::vector<std::string> dataservers;  // only to keep their addresses out of errors
  SessionLimits limits;
  int framesInFlight = 2;           // frames in the core at once (clamped to 1 … 8)
  uint64_t maxPixelsPerSecond = 0;  // 0: unlimited
  uint64_t sessionMemory = 0;       // 0: only the master's budget
};

// What the adapter writes next: an acknowledgement, an error, or a frame.
struct SessionEvent {
  enum class Kind { kAck, kError, kFrame } kind = Kind::kAck;
  // kAck: the scene version now, and its dataset ("" before the first scene).
  uint64_t sceneVersion = 0;
  std::string dataset;
  // kError: already without server paths; frameRequest when it answers a frame request.
  Error error;
  std::optional<uint64_t> frameRequest;
  // kFrame
  uint64_t requestId = 0;
  uint64_t requestVersion = 0;  // the scene version the frame shows
  uint64_t sequence = 0;        // 1, 2, … over the session's frames
  uint64_t droppedBefore = 0;   // frames dropped for back-pressure so far
  bool refining = false;        // a progressive frame: more follow for the request
  bool superseded = false;      // its exact pass was given up for a newer request (no image)
  Result<FrameOutput> output = Error{};  // the frame, or why it failed (already without paths)
  FrameQuality quality;         // the session's encoding when it was taken
  std::string qualityChoice;    // render.quality.target: the settings chosen for this frame's scene
  FrameBudget::HoldPtr hold;    // its frame memory, until the event is dropped
};

// For status pages: a session's counters.
struct SessionCounters {
  int64_t id = 0;
  uint64_t requests = 0, framesRendered = 0, framesWritten = 0, dropped = 0;
  uint32_t rendering = 0, unwritten = 0;
  bool pending = false;
};

class SessionCore : public std::enable_shared_from_this<SessionCore> {
 public:
  // `affinity` keys the core's tile affinity (one per session); `shared` is the master's frame
  // memory, which outlives the session.
  static std::shared_ptr<SessionCore> create(MasterCore& core, const SessionOptions& options, FrameBudget& shared,
                                             int64_t affinity);
  ~SessionCore();

  // Each answers with an ack or an error event.
  void applyPatch(const std::string& dataset, const std::string& patch);
  void applyView(const ViewChange& view);
  void setQuality(const FrameQuality& q);
  // A frame of the scene as it is now; answered by a frame event, or an error naming it.
  void request(uint64_t id);
  void reportError(const Error& e);  // an adapter's own error (a message it cannot read)
  // Ends the session: frames in the core are cancelled, next() returns nullopt.
  void close();
  // close(), and the core forgets the session's tile affinity: the adapter's last call.
  void end();

  // Blocks until there is something to write (acks and errors first, then frames in request
  // order), or the session is closed (nullopt). The adapter calls written() after writing a
  // frame event.
  std::optional<SessionEvent> next();
  void written(bool ok);

  bool hasScene();
  Scene scene();  // a copy of the current scene
  SessionCounters counters();
  int64_t affinity() const { return affinity_; }

 private:
  struct Request {
    uint64_t id = 0;
    uint64_t version = 0;
    std::string quality;  // the scene's render.quality choice when the frame was started ("" none)
  };
  struct Finished {
    Request request;
    Result<FrameOutput> output = Error{};
    FrameId frame = 0;
    bool refining = false;
    bool superseded = false;
    FrameBudget::HoldPtr hold;
  };
  // A frame in the core; `output` is set when it finished before an older one.
  struct Rendering {
    Request request;
    FrameId id = 0;
    std::optional<Result<FrameOutput>> output;
    bool shown = false;  // a progressive frame of it went to `finished`
    FrameBudget::HoldPtr hold;
  };
  static constexpr size_t kMaxReplies = 64;
  static constexpr size_t kMaxFinished = 2;

  SessionCore(MasterCore& core, const SessionOptions& options, FrameBudget& shared, int64_t affinity);
  // Mutex held for all of these.
  void reply(SessionEvent e);
  void replyError(const Error& e, std::optional<uint64_t> frameRequest = std::nullopt);
  void ack(uint64_t version);
  void start(Request r);
  void fill();
  void dropProgress(FrameId f);
  void finish(Finished x);
  void flush();
  void supersedeFront();
  void closeLocked();
  void frameDone(FrameId id, Result<FrameOutput> out);
  void frameProgress(FrameId id, Result<FrameOutput> out);

  MasterCore& core_;
  const SessionOptions& options_;  // the adapter's, which outlives every session
  FrameBudget& budget_;
  FrameBudget sessionBudget_;
  PixelRate rate_;
  const size_t maxRendering_;
  const int64_t affinity_;
  std::mutex mutex_;
  std::condition_variable cv_;
  SessionScene scene_;
  FrameQuality quality_;
  std::deque<Rendering> rendering_;
  std::optional<Request> pending_;
  std::deque<Finished> finished_;
  std::deque<SessionEvent> replies_;
  bool closed_ = false;
  uint64_t dropped_ = 0, sequence_ = 0;
  uint64_t requests_ = 0, framesRendered_ = 0, framesWritten_ = 0;
  bool writing_ = false;
};

// Open sessions of one master, over every transport: the limits on sessions at once (in all
// and per client host), and their counters for status pages.
class SessionRegistry {
 public:
  SessionRegistry(int maxSessions, int maxPerClient) : max_(maxSessions), maxPerClient_(maxPerClient) {}
  // RESOURCE_EXHAUSTED naming the option when a limit is reached.
  Status admit(const std::string& clientHost);
  void leave(const std::string& clientHost);
  void add(const std::shared_ptr<SessionCore>& s);
  void remove(const std::shared_ptr<SessionCore>& s);
  int open() const;
  std::vector<SessionCounters> counters() const;
  // A new session's id, which is also its tile-affinity key in the core (1, 2, …).
  int64_t nextId() { return ++lastId_; }

 private:
  const int max_, maxPerClient_;
  mutable std::mutex mutex_;
  int open_ = 0;
  std::map<std::string, int> perClient_;
  std::map<SessionCore*, std::weak_ptr<SessionCore>> sessions_;
  std::atomic<int64_t> lastId_{0};
};

}  // namespace brickray::master

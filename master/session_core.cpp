#include "master/session_core.h"

#include <algorithm>
#include <chrono>
#include <filesystem>

#include "common/image_io.h"

namespace brickray::master {

using Clock = std::chrono::steady_clock;

Result<FrameQuality> checkQuality(int encoding, int jpegQuality) {
  if (encoding < 0 || encoding > 2)
    return invalidArgument("quality.encoding: unknown encoding " + std::to_string(encoding));
  if (jpegQuality != 0 && (jpegQuality < 1 || jpegQuality > 100))
    return invalidArgument("quality.jpeg_quality: " + std::to_string(jpegQuality) + " is outside [1, 100]");
  return FrameQuality{FrameEncoding(encoding), jpegQuality == 0 ? 90 : jpegQuality};
}

Result<EncodedImage> encodeImage(const FrameOutput& out, const FrameQuality& q, int zstdLevel) {
  const auto t0 = Clock::now();
  EncodedImage e;
  Result<std::vector<uint8_t>> bytes = Error{};
  if (q.encoding == FrameEncoding::kRawZstd) {
    bytes = encodePlanes(out.image, PixelRect{0, 0, out.image.width, out.image.height}, zstdLevel);
    e.hasValue = out.hasValue;
  } else {
    bytes = q.encoding == FrameEncoding::kJpeg ? encodeJpeg(out.image, q.jpegQuality) : encodePng(out.image);
  }
  if (!bytes) return bytes.error();
  e.bytes = std::move(*bytes);
  e.encodeMs = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  return e;
}

Error withoutPaths(Error e, const std::vector<DatasetDesc>& datasets, const std::vector<std::string>& dataservers) {
  auto replaceAll = [&](const std::string& from, const std::string& to) {
    if (from.size() < 2) return;
    for (size_t p = e.message.find(from); p != std::string::npos; p = e.message.find(from, p + to.size()))
      e.message.replace(p, from.size(), to);
  };
  for (const DatasetDesc& d : datasets) {
    std::vector<std::string> forms{d.store};
    std::error_code ec;
    const std::string abs = std::filesystem::absolute(d.store, ec).lexically_normal().string();
    if (!ec) forms.push_back(abs);
    for (std::string f : forms) {
      while (f.size() > 1 && f.back() == '/') f.pop_back();
      replaceAll(f, "dataset '" + d.name + "'");
    }
  }
  for (size_t n = 0; n < dataservers.size(); ++n) replaceAll(dataservers[n], "node " + std::to_string(n));
  return e;
}

// ----- SessionCore ------------------------------------------------------------------------------

std::shared_ptr<SessionCore> SessionCore::create(MasterCore& core, const SessionOptions& options, FrameBudget& shared,
                                                 int64_t affinity) {
  return std::shared_ptr<SessionCore>(new SessionCore(core, options, shared, affinity));
}

SessionCore::SessionCore(MasterCore& core, const SessionOptions& o, FrameBudget& shared, int64_t affinity)
    : core_(core),
      options_(o),
      budget_(shared),
      sessionBudget_(o.sessionMemory > 0 ? o.sessionMemory : UINT64_MAX,
                     "this session's frame memory (brickray-master --session-memory-mb)"),
      rate_(o.maxPixelsPerSecond),
      maxRendering_(size_t(std::clamp(o.framesInFlight, 1, 8))),
      affinity_(affinity),
      scene_(o.datasets, o.limits) {}

SessionCore::~SessionCore() = default;

void SessionCore::end() {
  close();
  core_.endAffinity(affinity_);
}

void SessionCore::reply(SessionEvent e) {
  if (replies_.size() >= kMaxReplies) replies_.pop_front();
  replies_.push_back(std::move(e));
  cv_.notify_all();
}

void SessionCore::replyError(const Error& e, std::optional<uint64_t> frameRequest) {
  SessionEvent m;
  m.kind = SessionEvent::Kind::kError;
  m.error = withoutPaths(e, options_.datasets, options_.dataservers);
  m.frameRequest = frameRequest;
  reply(std::move(m));
}

void SessionCore::ack(uint64_t version) {
  SessionEvent a;
  a.kind = SessionEvent::Kind::kAck;
  a.sceneVersion = version;
  if (scene_.hasScene()) a.dataset = scene_.dataset().name;
  reply(std::move(a));
}

void SessionCore::applyPatch(const std::string& dataset, const std::string& patch) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto v = scene_.applyPatch(dataset, patch);
  if (v)
    ack(*v);
  else
    replyError(v.error());
}

void SessionCore::applyView(const ViewChange& view) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto v = scene_.applyView(view);
  if (v)
    ack(*v);
  else
    replyError(v.error());
}

void SessionCore::setQuality(const FrameQuality& q) {
  std::lock_guard<std::mutex> lock(mutex_);
  quality_ = q;
  ack(scene_.version());
}

void SessionCore::reportError(const Error& e) {
  std::lock_guard<std::mutex> lock(mutex_);
  replyError(e);
}

// Submits r to the core (there is room), or answers it RESOURCE_EXHAUSTED when a budget or the
// session's pixel rate cannot take it.
void SessionCore::start(Request r) {
  const Scene& s = scene_.scene();
  r.quality = scene_.qualityChoice();
  if (!rate_.take(uint64_t(s.width) * uint64_t(s.height), PixelRate::Clock::now())) {
    replyError(resourceExhausted("frame request " + std::to_string(r.id) + ": this session asked for more than " +
                                 std::to_string(rate_.rate()) +
                                 " pixels per second (brickray-master --max-pixels-per-second); ask for fewer or "
                                 "smaller frames"),
               r.id);
    return;
  }
  auto sessionHold = sessionBudget_.reserve(s.width, s.height, s.lod.wait == LodWait::kResident);
  if (!sessionHold) {
    replyError(sessionHold.error(), r.id);
    return;
  }
  auto hold = budget_.reserve(s.width, s.height, s.lod.wait == LodWait::kResident);
  if (!hold) {
    replyError(hold.error(), r.id);
    return;
  }
  // One hold for both budgets: the frame's bytes go back to each when its last copy goes.
  auto both = std::make_shared<std::pair<FrameBudget::HoldPtr, FrameBudget::HoldPtr>>(*hold, *sessionHold);
  const FrameBudget::HoldPtr joint(both, both->first.get());
  std::weak_ptr<SessionCore> self = weak_from_this();
  MasterCore::FrameCallback progress;
  if (s.lod.wait == LodWait::kResident)
    progress = [self](FrameId id, Result<FrameOutput> out) {
      if (auto st = self.lock()) st->frameProgress(id, std::move(out));
    };
  const FrameId f = core_.submitFrame(
      affinity_, s.width, s.height, scene_.sceneJson(),
      [self](FrameId id, Result<FrameOutput> out) {
        if (auto st = self.lock()) st->frameDone(id, std::move(out));
      },
      r.version, std::move(progress));
  rendering_.push_back(Rendering{r, f, std::nullopt});
  rendering_.back().hold = joint;
}

void SessionCore::fill() {
  while (!closed_ && pending_ && rendering_.size() < maxRendering_) {
    const Request next = *pending_;
    pending_.reset();
    start(next);
  }
}

// Progressive frames not written yet of core frame f (a later frame of it replaces them).
void SessionCore::dropProgress(FrameId f) {
  finished_.erase(std::remove_if(finished_.begin(), finished_.end(),
                                 [&](const Finished& x) { return x.refining && x.frame == f; }),
                  finished_.end());
}

// The last frame for a request: an unwritten one gives way when two more are waiting. A
// superseded answer goes behind the progressive frame that stands for its request, and takes
// no room (it has no image).
void SessionCore::finish(Finished x) {
  if (!x.superseded) {
    dropProgress(x.frame);
    if (finished_.size() >= kMaxFinished) {
      const Finished& old = finished_.front();
      const FrameId f = old.frame;
      const bool shown = old.refining;
      finished_.pop_front();
      ++dropped_;
      // The superseded answer of a dropped progressive frame would answer with nothing.
      if (shown)
        finished_.erase(std::remove_if(finished_.begin(), finished_.end(),
                                       [&](const Finished& y) { return y.superseded && y.frame == f; }),
                        finished_.end());
    }
  }
  finished_.push_back(std::move(x));
}

// Frames leave in request order.
void SessionCore::flush() {
  while (!rendering_.empty() && rendering_.front().output) {
    Finished x{rendering_.front().request, std::move(*rendering_.front().output), rendering_.front().id};
    x.hold = rendering_.front().hold;
    finish(std::move(x));
    rendering_.pop_front();
  }
  fill();
  cv_.notify_all();
}

void SessionCore::frameDone(FrameId id, Result<FrameOutput> out) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = std::find_if(rendering_.begin(), rendering_.end(), [&](const Rendering& x) { return x.id == id; });
  if (it == rendering_.end()) return;
  it->output = std::move(out);
  ++framesRendered_;
  flush();
}

// A progressive frame (render.lod.wait resident): only the oldest frame in the core shows one
// (frames leave in request order), replacing its unwritten one, and only into room that no
// last frame needs.
void SessionCore::frameProgress(FrameId id, Result<FrameOutput> out) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (rendering_.empty() || rendering_.front().id != id || rendering_.front().output) return;
  dropProgress(id);
  if (finished_.size() >= kMaxFinished) return;
  finished_.push_back(Finished{rendering_.front().request, std::move(out), id, true});
  finished_.back().hold = rendering_.front().hold;
  rendering_.front().shown = true;
  // A newer view already waits (a client keeping requests out while the view moves, or a time
  // series playing): it goes first, this request keeps the frame just shown.
  const uint64_t v = rendering_.front().request.version;
  if ((rendering_.size() > 1 && rendering_[1].request.version > v) || (pending_ && pending_->version > v))
    supersedeFront();
  cv_.notify_all();
}

// Gives up the oldest frame's exact pass (it has been shown): its request is answered by a
// superseded frame, and the frames behind it may go on.
void SessionCore::supersedeFront() {
  core_.cancelFrame(rendering_.front().id);
  Finished x{rendering_.front().request, FrameOutput{}, rendering_.front().id};
  x.superseded = true;
  finish(std::move(x));
  rendering_.pop_front();
  flush();
}

void SessionCore::request(uint64_t id) {
  std::lock_guard<std::mutex> lock(mutex_);
  ++requests_;
  if (closed_) return;
  if (!scene_.hasScene()) {
    replyError(invalidArgument("frame: no scene yet (send a scene update first)"), id);
    return;
  }
  const Request r{id, scene_.version()};
  // A newer view gives up the exact pass of the oldest frame once it has been shown: the
  // client keeps that progressive frame for its request.
  if (!rendering_.empty() && rendering_.front().shown && !rendering_.front().output &&
      rendering_.front().request.version < r.version)
    supersedeFront();
  if (rendering_.size() < maxRendering_) {
    start(r);
    return;
  }
  if (!pending_) {
    pending_ = r;
    return;
  }
  // Over-subscribed: the newest request replaces the waiting one, and the newest frame in the
  // core gives way to it when it shows an outdated scene version.
  ++dropped_;
  pending_ = r;
  Rendering& newest = rendering_.back();
  if (!newest.output && newest.request.version < r.version) {
    core_.cancelFrame(newest.id);
    ++dropped_;
    rendering_.pop_back();
    pending_.reset();
    start(r);
  }
}

void SessionCore::closeLocked() {
  closed_ = true;
  for (const Rendering& x : rendering_) core_.cancelFrame(x.id);
  rendering_.clear();
  pending_.reset();
  cv_.notify_all();
}

void SessionCore::close() {
  std::lock_guard<std::mutex> lock(mutex_);
  closeLocked();
}

std::optional<SessionEvent> SessionCore::next() {
  std::unique_lock<std::mutex> lock(mutex_);
  cv_.wait(lock, [&] { return closed_ || !finished_.empty() || !replies_.empty(); });
  if (closed_) return std::nullopt;
  if (!replies_.empty()) {
    SessionEvent e = std::move(replies_.front());
    replies_.pop_front();
    return e;
  }
  Finished x = std::move(finished_.front());
  finished_.pop_front();
  SessionEvent e;
  e.kind = SessionEvent::Kind::kFrame;
  e.requestId = x.request.id;
  e.requestVersion = x.request.version;
  e.sequence = ++sequence_;
  e.droppedBefore = dropped_;
  e.refining = x.refining;
  e.superseded = x.superseded;
  e.output = x.output ? std::move(x.output) : Result<FrameOutput>(withoutPaths(x.output.error(), options_.datasets,
                                                                                options_.dataservers));
  e.quality = quality_;
  e.qualityChoice = x.request.quality;
  e.hold = std::move(x.hold);
  writing_ = true;
  return e;
}

void SessionCore::written(bool ok) {
  std::lock_guard<std::mutex> lock(mutex_);
  writing_ = false;
  if (ok) ++framesWritten_;
}

bool SessionCore::hasScene() {
  std::lock_guard<std::mutex> lock(mutex_);
  return scene_.hasScene();
}

Scene SessionCore::scene() {
  std::lock_guard<std::mutex> lock(mutex_);
  return scene_.scene();
}

SessionCounters SessionCore::counters() {
  std::lock_guard<std::mutex> lock(mutex_);
  SessionCounters c;
  c.id = affinity_;
  c.requests = requests_;
  c.framesRendered = framesRendered_;
  c.framesWritten = framesWritten_;
  c.dropped = dropped_;
  c.rendering = uint32_t(rendering_.size());
  c.pending = pending_.has_value();
  c.unwritten = uint32_t(finished_.size()) + (writing_ ? 1u : 0u);
  return c;
}

// ----- SessionRegistry --------------------------------------------------------------------------

Status SessionRegistry::admit(const std::string& clientHost) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (perClient_[clientHost] >= maxPerClient_) {
    if (perClient_[clientHost] == 0) perClient_.erase(clientHost);
    return resourceExhausted("this master serves at most " + std::to_string(maxPerClient_) +
                             " sessions at once to one client host (brickray-master --max-sessions-per-client), and "
                             "that many are open from this one");
  }
  if (open_ >= max_) {
    if (perClient_[clientHost] == 0) perClient_.erase(clientHost);
    return resourceExhausted("this master serves at most " + std::to_string(max_) +
                             " sessions at once (brickray-master --max-sessions), and that many are open");
  }
  ++perClient_[clientHost];
  ++open_;
  return okStatus();
}

void SessionRegistry::leave(const std::string& clientHost) {
  std::lock_guard<std::mutex> lock(mutex_);
  --open_;
  if (--perClient_[clientHost] <= 0) perClient_.erase(clientHost);
}

void SessionRegistry::add(const std::shared_ptr<SessionCore>& s) {
  std::lock_guard<std::mutex> lock(mutex_);
  sessions_[s.get()] = s;
}

void SessionRegistry::remove(const std::shared_ptr<SessionCore>& s) {
  std::lock_guard<std::mutex> lock(mutex_);
  sessions_.erase(s.get());
}

int SessionRegistry::open() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return open_;
}

std::vector<SessionCounters> SessionRegistry::counters() const {
  std::vector<std::shared_ptr<SessionCore>> live;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    for (const auto& [p, w] : sessions_)
      if (auto s = w.lock()) live.push_back(s);
  }
  std::vector<SessionCounters> out;
  for (const auto& s : live) out.push_back(s->counters());
  std::sort(out.begin(), out.end(), [](const SessionCounters& a, const SessionCounters& b) { return a.id < b.id; });
  return out;
}

}  // namespace brickray::master

// MasterCore without gRPC: in-test workers pull WorkItems, render a synthetic image and send
// each tile's pixels as tile_planes bytes; the composed frames must equal the synthetic image
// bit for bit, whatever the tile order, the number of workers, losses, failures and duplicates.
#include "master/master_core.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <functional>
#include <future>
#include <limits>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "common/zstd_codec.h"

namespace brickray::master {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

// No test waits longer than this for anything: a bug fails the test instead of hanging it.
constexpr auto kTimeout = 20s;

// ---------------------------------------------------------------------------------------------
// The synthetic frame: every pixel a function of (x, y, seed), with +inf depths and NaN values,
// so bit-exact comparison catches any misplaced, missing or converted pixel.

struct FrameParams {
  int width = 0, height = 0, seed = 0;
  bool value = false;
};

// What MasterCore passes to workers as the scene; it never looks inside.
std::string sceneFor(const FrameParams& p) {
  return "synthetic w=" + std::to_string(p.width) + " h=" + std::to_string(p.height) +
         " seed=" + std::to_string(p.seed) + " value=" + std::to_string(int(p.value));
}

std::optional<FrameParams> parseSynthetic(const std::string& scene) {
  FrameParams p;
  int value = 0;
  if (std::sscanf(scene.c_str(), "synthetic w=%d h=%d seed=%d value=%d", &p.width, &p.height, &p.seed, &value) != 4)
    return std::nullopt;
  p.value = value != 0;
  return p;
}

Image synthetic(const FrameParams& p) {
  Image img(p.width, p.height);
  const float s = float(p.seed);
  for (int y = 0; y < p.height; ++y)
    for (int x = 0; x < p.width; ++x) {
      float* c = img.pixel(x, y);
      c[0] = float(x) / 7.0f + s;
      c[1] = float(y) * 0.1f - s;
      c[2] = std::sin(float(x * 31 + y * 17) + s);
      c[3] = float((x + 2 * y + p.seed) % 5) / 4.0f;
      img.depthAt(x, y) = (x + y + p.seed) % 7 == 0 ? std::numeric_limits<float>::infinity()
                                                     : float(x * 1000 + y) / 3.0f + s;
    }
  if (p.value) {
    img.value.resize(img.pixelCount());
    for (size_t i = 0; i < img.value.size(); ++i)
      img.value[i] = (i + size_t(p.seed)) % 11 == 0 ? std::numeric_limits<float>::quiet_NaN()
                                                     : -float(i) * 0.37f + s;
  }
  return img;
}

// The first differing float of a plane, for a readable failure.
void expectSamePlane(const std::vector<float>& got, const std::vector<float>& want, int width, int perPixel,
                     const char* plane) {
  ASSERT_EQ(got.size(), want.size()) << plane;
  if (got.empty() || std::memcmp(got.data(), want.data(), got.size() * sizeof(float)) == 0) return;
  for (size_t i = 0; i < got.size(); ++i)
    if (std::memcmp(&got[i], &want[i], sizeof(float)) != 0) {
      const size_t px = i / size_t(perPixel);
      ADD_FAILURE() << plane << " differs first at pixel (" << px % size_t(width) << ", " << px / size_t(width)
                    << ") component " << i % size_t(perPixel) << ": got " << got[i] << ", want " << want[i];
      return;
    }
}

void expectSameImage(const Image& got, const Image& want) {
  ASSERT_EQ(got.width, want.width);
  ASSERT_EQ(got.height, want.height);
  expectSamePlane(got.rgba, want.rgba, want.width, 4, "rgba");
  expectSamePlane(got.depth, want.depth, want.width, 1, "depth");
  expectSamePlane(got.value, want.value, want.width, 1, "value");
}

int tilesOf(int width, int height, int tile) { return ((width + tile - 1) / tile) * ((height + tile - 1) / tile); }

std::string toString(const std::vector<uint8_t>& bytes) { return std::string(bytes.begin(), bytes.end()); }

// ---------------------------------------------------------------------------------------------
// Frame callbacks, from any thread.

class Frames {
 public:
  MasterCore::FrameCallback callback() {
    return [this](FrameId f, Result<FrameOutput> r) {
      std::lock_guard<std::mutex> lock(mutex_);
      results_[f].push_back(std::make_shared<Result<FrameOutput>>(std::move(r)));
      changed_.notify_all();
    };
  }
  bool has(FrameId f) const {
    std::lock_guard<std::mutex> lock(mutex_);
    return results_.count(f) > 0;
  }
  int calls(FrameId f) const {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = results_.find(f);
    return it == results_.end() ? 0 : int(it->second.size());
  }
  size_t framesCalledBack() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return results_.size();
  }
  // Waits until every frame in `fs` is called back; false on timeout.
  bool waitAll(const std::vector<FrameId>& fs, std::chrono::milliseconds timeout = kTimeout) {
    std::unique_lock<std::mutex> lock(mutex_);
    return changed_.wait_for(lock, timeout, [&] {
      for (FrameId f : fs)
        if (!results_.count(f)) return false;
      return true;
    });
  }
  // The first callback's result; the frame must have one.
  const Result<FrameOutput>& result(FrameId f) const {
    std::lock_guard<std::mutex> lock(mutex_);
    return *results_.at(f).front();
  }

 private:
  mutable std::mutex mutex_;
  std::condition_variable changed_;
  std::map<FrameId, std::vector<std::shared_ptr<Result<FrameOutput>>>> results_;
};

// Checks a successful frame against its synthetic image.
void expectFrame(const Frames& frames, FrameId f, const FrameParams& p, int tile) {
  ASSERT_TRUE(frames.has(f)) << "frame " << f << " not called back";
  EXPECT_EQ(frames.calls(f), 1) << "frame " << f;
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok()) << "frame " << f << ": " << r.error().toString();
  expectSameImage(r->image, synthetic(p));
  EXPECT_EQ(r->hasValue, p.value);
  EXPECT_EQ(r->stats.tiles, uint32_t(tilesOf(p.width, p.height, tile)));
  // Each accepted tile reports its pixel count as rays: duplicates are not counted.
  EXPECT_EQ(r->stats.rays, uint64_t(p.width) * uint64_t(p.height));
  EXPECT_EQ(r->stats.samples, 2 * uint64_t(p.width) * uint64_t(p.height));
  EXPECT_GE(r->stats.renderMs, 0.0);
}

// ---------------------------------------------------------------------------------------------
// An in-test worker: pulls items, keeps the specs it was sent, renders tiles of the synthetic
// image from the spec alone (its own tile rectangle arithmetic) and sends them. Checks the
// protocol on every item: a task's spec came first, specs come once, forget names known frames.

class FakeWorker {
 public:
  FakeWorker(MasterCore& core, std::string name, int capacity = 1)
      : core_(core), name_(std::move(name)), id_(core.addWorker(name_, 0, capacity)) {}

  WorkerId id() const { return id_; }
  const std::string& name() const { return name_; }
  bool closed() const { return closed_; }

  // One nextWork call; returns its task. Sets closed() when nextWork returns nullopt.
  std::optional<TileTask> take(std::chrono::milliseconds wait = 1ms) {
    std::optional<WorkItem> item = core_.nextWork(id_, wait);
    if (!item) {
      closed_ = true;
      return std::nullopt;
    }
    for (FrameId f : item->forget) {
      EXPECT_EQ(known_.count(f), 1u) << name_ << " told to forget frame " << f << " it was never sent";
      known_.erase(f);
      forgotten_.push_back(f);
    }
    if (item->spec) {
      const WorkItem::Spec& spec = *item->spec;
      EXPECT_EQ(known_.count(spec.frame), 0u) << name_ << " sent the spec of frame " << spec.frame << " again";
      EXPECT_TRUE(item->task && item->task->frame == spec.frame)
          << name_ << ": a spec comes with the first task of its frame";
      EXPECT_EQ(spec.tile, core_.options().tile);
      ++specs_[spec.frame];
      specJson_[spec.frame] = spec.sceneJson;
      std::optional<FrameParams> p = parseSynthetic(spec.sceneJson);
      EXPECT_TRUE(p) << "spec scene '" << spec.sceneJson << "'";
      if (p) known_[spec.frame] = Known{spec.tile, spec.sceneVersion, *p, synthetic(*p)};
    }
    if (!item->task) return std::nullopt;
    const TileTask& t = *item->task;
    EXPECT_EQ(known_.count(t.frame), 1u) << name_ << " got a task of frame " << t.frame << " without its spec";
    if (known_.count(t.frame)) {
      const PixelRect r = rect(t);
      EXPECT_TRUE(item->rect.x == r.x && item->rect.y == r.y && item->rect.width == r.width &&
                  item->rect.height == r.height)
          << name_ << ": tile " << t.tile << " of frame " << t.frame << " sent as " << item->rect.width << "x"
          << item->rect.height << "+" << item->rect.x << "+" << item->rect.y << ", expected " << r.width << "x"
          << r.height << "+" << r.x << "+" << r.y;
      EXPECT_EQ(item->sceneVersion, known_.at(t.frame).sceneVersion) << name_ << ": frame " << t.frame;
    }
    taskLog_.push_back({t, bool(item->spec)});
    lastExact_ = item->exact;
    return t;
  }

  // The tile's rectangle as a worker computes it from the spec.
  PixelRect rect(const TileTask& t) const {
    const Known& k = known_.at(t.frame);
    const int tilesX = (k.params.width + k.tile - 1) / k.tile;
    const int x = (t.tile % tilesX) * k.tile, y = (t.tile / tilesX) * k.tile;
    return PixelRect{x, y, std::min(k.tile, k.params.width - x), std::min(k.tile, k.params.height - y)};
  }

  // The tile's pixels, encoded; `from` overrides the image (a wrong or different render).
  std::string pixels(const TileTask& t, const Image* from = nullptr) const {
    const Known& k = known_.at(t.frame);
    auto bytes = encodePlanes(from ? *from : k.image, rect(t));
    EXPECT_TRUE(bytes.ok()) << bytes.error().toString();
    return bytes.ok() ? toString(*bytes) : std::string();
  }
  bool hasValue(const TileTask& t) const { return known_.at(t.frame).params.value; }

  // Renders and sends the tile; stats: 1 ray per pixel, 2 samples per pixel, 1.5 ms.
  void deliver(const TileTask& t) {
    if (!known_.count(t.frame)) {
      ADD_FAILURE() << name_ << " cannot render frame " << t.frame << " without its spec";
      return;
    }
    const PixelRect r = rect(t);
    const uint64_t n = uint64_t(r.width) * uint64_t(r.height);
    core_.tileDone(id_, t.frame, t.tile, pixels(t), hasValue(t), TileStats{1.5, n, 2 * n});
  }

  void deliverBytes(const TileTask& t, const std::string& bytes, bool hasValue) {
    core_.tileDone(id_, t.frame, t.tile, bytes, hasValue, TileStats{1.0, 0, 0});
  }

  int specs(FrameId f) const { return specs_.count(f) ? specs_.at(f) : 0; }
  const std::string& specJson(FrameId f) const { return specJson_.at(f); }
  bool knows(FrameId f) const { return known_.count(f) > 0; }
  const std::vector<FrameId>& forgotten() const { return forgotten_; }
  struct Taken {
    TileTask task;
    bool withSpec;
  };
  const std::vector<Taken>& taskLog() const { return taskLog_; }
  bool lastExact() const { return lastExact_; }  // the last task's WorkItem::exact

 private:
  struct Known {
    int tile;
    uint64_t sceneVersion;
    FrameParams params;
    Image image;
  };
  MasterCore& core_;
  std::string name_;
  WorkerId id_;
  bool closed_ = false;
  std::map<FrameId, Known> known_;
  std::map<FrameId, int> specs_;
  std::map<FrameId, std::string> specJson_;
  std::vector<FrameId> forgotten_;
  std::vector<Taken> taskLog_;
  bool lastExact_ = true;
};

// Waits until `n` calls of nextWork are blocked in the core (the state a wake-up test needs;
// a fixed sleep would let the test pass without the call ever having waited).
void waitUntilBlocked(const MasterCore& core, int n) {
  const auto deadline = Clock::now() + kTimeout;
  while (core.waitingWorkers() < n) {
    ASSERT_LT(Clock::now(), deadline) << "nextWork never blocked";
    std::this_thread::yield();
  }
}

// Returns once more than `deadline` has passed since the call: a tile issued before it is
// then past its deadline (a test with a 1 ms deadline waits ~1 ms, however loaded the machine).
void sleepPastDeadline(std::chrono::milliseconds deadline) {
  const auto end = Clock::now() + deadline;
  while (Clock::now() <= end) std::this_thread::sleep_for(deadline / 4 + std::chrono::microseconds(50));
}

// Round-robin on one thread: every worker takes a task, then every taker delivers, until frame
// f is called back. Returns false when the deadline passes first.
bool drive(const std::vector<FakeWorker*>& workers, const Frames& frames, FrameId f) {
  const auto deadline = Clock::now() + kTimeout;
  while (!frames.has(f)) {
    if (Clock::now() > deadline) return false;
    std::vector<std::pair<FakeWorker*, TileTask>> taken;
    for (FakeWorker* w : workers)
      if (std::optional<TileTask> t = w->take(1ms)) taken.emplace_back(w, *t);
    for (auto& [w, t] : taken) w->deliver(t);
  }
  return true;
}

// Worker threads that pull and deliver until the core stops; joined (after stop) on destruction,
// so a failed assertion cannot leave them running.
class WorkerThreads {
 public:
  explicit WorkerThreads(MasterCore& core) : core_(core) {}
  ~WorkerThreads() { join(); }

  // `delay` sleeps before each delivery (a slow worker).
  void start(FakeWorker& w, std::chrono::milliseconds delay = 0ms) {
    threads_.emplace_back([&w, delay] {
      const auto deadline = Clock::now() + kTimeout + 5s;
      while (!w.closed() && Clock::now() < deadline)
        if (std::optional<TileTask> t = w.take(10ms)) {
          if (delay.count() > 0) std::this_thread::sleep_for(delay);
          w.deliver(*t);
        }
    });
  }
  void join() {
    core_.stop();
    for (auto& t : threads_)
      if (t.joinable()) t.join();
  }

 private:
  MasterCore& core_;
  std::vector<std::thread> threads_;
};

CoreOptions withTile(int tile) {
  CoreOptions o;
  o.tile = tile;
  return o;
}

// ---------------------------------------------------------------------------------------------
// One worker, whole frames

TEST(MasterCore, OneWorkerComposesTheFrameExactly) {
  MasterCore core(withTile(32));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{100, 70, 3, false};  // 4 x 3 tiles, the last column and row partial
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  ASSERT_TRUE(drive({&a}, frames, f));
  expectFrame(frames, f, p, 32);
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->image.value.empty());
  EXPECT_EQ(r->stats.workers, 1u);
  EXPECT_EQ(r->stats.tilesReissued, 0u);
  EXPECT_DOUBLE_EQ(r->stats.workerMs, 12 * 1.5);
  EXPECT_EQ(core.framesRendered(), 1u);
  const std::vector<WorkerInfo> ws = core.workers();
  ASSERT_EQ(ws.size(), 1u);
  EXPECT_EQ(ws[0].name, "alpha");
  EXPECT_EQ(ws[0].tilesDone, 12u);
  EXPECT_EQ(a.taskLog().size(), 12u);
}

// Progressive frames: the first pass's tasks do not wait for bricks (exact false); when its last
// tile is in and some tiles had rays on coarser levels, `progress` gets that frame (its
// completeness the share of rays at their level), those tiles are issued again waiting
// (exact, not counted as re-issues; a result that is still coarse reopens its tile), and `done`
// gets the frame of exact tiles. Without `progress`, every task waits.
// A frame names the tile that kept it waiting longest (issue to result) and its worker: what a
// late frame waited for.
TEST(MasterCore, AFrameNamesItsSlowestTileAndItsWorker) {
  MasterCore core(withTile(32));
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta");
  const FrameParams p{64, 32, 3, false};  // 2 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> ta = a.take(), tb = b.take();
  ASSERT_TRUE(ta && tb);
  a.deliver(*ta);
  std::this_thread::sleep_for(120ms);
  b.deliver(*tb);
  ASSERT_TRUE(frames.waitAll({f}));
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->stats.slowestTile, tb->tile);
  EXPECT_EQ(r->stats.slowestTileWorker, "beta");
  EXPECT_GE(r->stats.slowestTileMs, 120.0);
  EXPECT_LT(r->stats.slowestTileMs, 60000.0);
}

TEST(MasterCore, ProgressiveFramesShowTheFirstPassThenRenderCoarseTilesAgainExactly) {
  MasterCore core(withTile(32));
  Frames frames, progress;
  FakeWorker a(core, "alpha");
  const FrameParams p{64, 64, 5, false}, coarse{64, 64, 6, false};  // 2 x 2 tiles
  const Image coarseImage = synthetic(coarse);
  const uint64_t n = 32 * 32;
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback(), 7, progress.callback());
  Image shown = synthetic(p);  // what the first pass composes: tiles 0 and 3 coarse
  for (int i = 0; i < 4; ++i) {
    std::optional<TileTask> t = a.take();
    ASSERT_TRUE(t);
    EXPECT_FALSE(a.lastExact()) << "tile " << t->tile << " of the first pass";
    const bool isCoarse = t->tile == 0 || t->tile == 3;
    if (isCoarse) {
      const PixelRect r = a.rect(*t);
      for (int y = r.y; y < r.y + r.height; ++y)
        for (int x = r.x; x < r.x + r.width; ++x) {
          std::memcpy(shown.pixel(x, y), coarseImage.pixel(x, y), 4 * sizeof(float));
          shown.depthAt(x, y) = coarseImage.depthAt(x, y);
        }
    }
    TileStats st{1.0, n, 2 * n};
    st.raysCoarsened = isCoarse ? n / 4 : 0;
    core.tileDone(a.id(), t->frame, t->tile, a.pixels(*t, isCoarse ? &coarseImage : nullptr), false, st);
  }
  ASSERT_EQ(progress.calls(f), 1);
  EXPECT_FALSE(frames.has(f)) << "the exact pass is still to come";
  {
    const Result<FrameOutput>& r = progress.result(f);
    ASSERT_TRUE(r.ok()) << r.error().toString();
    expectSameImage(r->image, shown);
    EXPECT_DOUBLE_EQ(r->stats.completeness, 1.0 - double(2 * n / 4) / double(4 * n));
  }
  // The exact pass: tiles 0 and 3 only, waiting; a coarse result (a late copy) reopens its tile.
  std::vector<int> again;
  for (int i = 0; i < 3; ++i) {
    std::optional<TileTask> t = a.take();
    ASSERT_TRUE(t) << "exact-pass task " << i;
    EXPECT_TRUE(a.lastExact());
    again.push_back(t->tile);
    TileStats st{1.0, n, 2 * n};
    st.raysCoarsened = i == 0 ? 1 : 0;
    core.tileDone(a.id(), t->frame, t->tile, a.pixels(*t, i == 0 ? &coarseImage : nullptr), false, st);
  }
  EXPECT_EQ(again[0], again[2]) << "the coarse result's tile came back";
  std::sort(again.begin(), again.end());
  EXPECT_EQ(again, (std::vector<int>{0, 0, 3}));
  ASSERT_TRUE(frames.has(f));
  EXPECT_EQ(frames.calls(f), 1);
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  expectSameImage(r->image, synthetic(p));
  EXPECT_EQ(r->stats.rays, 4 * n) << "each tile's rays once, from the result in the image";
  EXPECT_EQ(r->stats.samples, 7 * 2 * n) << "the samples of every pass: the work done";
  EXPECT_DOUBLE_EQ(r->stats.completeness, 1.0);
  EXPECT_EQ(r->stats.tilesReissued, 1u) << "only the coarse exact-pass result's re-issue counts";
  EXPECT_FALSE(a.take()) << "nothing left";

  // Without `progress` the same frame waits from the start, and one callback brings it.
  const FrameId g = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback(), 8);
  for (int i = 0; i < 4; ++i) {
    std::optional<TileTask> t = a.take();
    ASSERT_TRUE(t);
    EXPECT_TRUE(a.lastExact());
    a.deliver(*t);
  }
  expectFrame(frames, g, p, 32);
  EXPECT_EQ(progress.calls(g), 0);
}

// With no worker connected, a frame that has waited noWorkerGrace fails UNAVAILABLE saying
// so; younger frames wait, and while a worker is connected nothing fails.
TEST(MasterCore, FramesFailInPlainWordsWhenNoWorkerIsConnected) {
  CoreOptions o = withTile(32);
  o.noWorkerGrace = 1000ms;
  MasterCore core(o);
  Frames frames;
  const FrameParams p{64, 64, 1, false};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  const auto t0 = Clock::now();
  EXPECT_EQ(core.failFramesWithoutWorkers(t0), 0) << "not waited long enough";
  {
    FakeWorker a(core, "alpha");
    EXPECT_EQ(core.failFramesWithoutWorkers(t0 + 5s), 0) << "a worker is connected";
    core.removeWorker(a.id());
  }
  // The grace counts from the last worker's leaving, and from the frame's submission.
  EXPECT_EQ(core.failFramesWithoutWorkers(Clock::now() + 500ms), 0);
  const FrameId g = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  EXPECT_EQ(core.failFramesWithoutWorkers(Clock::now() + 1100ms), 2);
  ASSERT_TRUE(frames.has(f));
  ASSERT_TRUE(frames.has(g));
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().code, ErrorCode::kUnavailable);
  EXPECT_NE(r.error().message.find("no worker has been connected to the master for 1 s"), std::string::npos)
      << r.error().message;
  EXPECT_EQ(frames.calls(f), 1);
}

TEST(MasterCore, AFrameWithAValueChannelKeepsIt) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{40, 24, 9, true};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  ASSERT_TRUE(drive({&a}, frames, f));
  expectFrame(frames, f, p, 16);
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->hasValue);
  EXPECT_EQ(r->image.value.size(), size_t(40 * 24));
}

TEST(MasterCore, SeveralQueuedFramesAllComposeExactly) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha", 2);
  std::vector<std::pair<FrameId, FrameParams>> submitted;
  for (int i = 0; i < 4; ++i) {
    const FrameParams p{48, 32, 10 + i, i % 2 == 1};
    submitted.emplace_back(core.submitFrame(7, p.width, p.height, sceneFor(p), frames.callback()), p);
  }
  ASSERT_TRUE(drive({&a}, frames, submitted.back().first));
  ASSERT_TRUE(frames.waitAll({submitted[0].first, submitted[1].first, submitted[2].first}, 1s));
  for (const auto& [f, p] : submitted) expectFrame(frames, f, p, 16);
  EXPECT_EQ(core.framesRendered(), 4u);
}

// ---------------------------------------------------------------------------------------------
// Specs and forget

// The spec and every task of a frame carry the scene version it was submitted with (every
// task is also checked by FakeWorker::take to carry its spec's version and its rectangle).
TEST(MasterCore, TheSceneVersionTravelsWithTheSpecAndEveryTask) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p1{40, 20, 1, false}, p2{20, 40, 2, false};
  const FrameId f1 = core.submitFrame(1, p1.width, p1.height, sceneFor(p1), frames.callback(), 41);
  const FrameId f2 = core.submitFrame(1, p2.width, p2.height, sceneFor(p2), frames.callback(), 42);
  std::map<FrameId, std::set<uint64_t>> versions;
  const auto deadline = Clock::now() + kTimeout;
  while (!frames.has(f2) && Clock::now() < deadline) {
    std::optional<WorkItem> item = core.nextWork(a.id(), 1ms);
    ASSERT_TRUE(item);
    if (item->spec) {
      EXPECT_EQ(item->spec->sceneVersion, item->spec->frame == f1 ? 41u : 42u);
    }
    if (!item->task) continue;
    versions[item->task->frame].insert(item->sceneVersion);
    const FrameParams& p = item->task->frame == f1 ? p1 : p2;
    Image img = synthetic(p);
    auto bytes = encodePlanes(img, item->rect);
    ASSERT_TRUE(bytes.ok()) << bytes.error().toString();
    core.tileDone(a.id(), item->task->frame, item->task->tile, toString(*bytes), false,
                  TileStats{1.0, uint64_t(item->rect.width) * uint64_t(item->rect.height),
                            2 * uint64_t(item->rect.width) * uint64_t(item->rect.height)});
  }
  EXPECT_EQ(versions[f1], std::set<uint64_t>{41});
  EXPECT_EQ(versions[f2], std::set<uint64_t>{42});
  expectFrame(frames, f1, p1, 16);
  expectFrame(frames, f2, p2, 16);
}

TEST(MasterCore, OnlyTheFirstWorkItemOfAFrameCarriesTheSpec) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p1{64, 64, 1, false}, p2{20, 20, 2, true};
  const FrameId f1 = core.submitFrame(1, p1.width, p1.height, sceneFor(p1), frames.callback());
  ASSERT_TRUE(drive({&a}, frames, f1));
  const FrameId f2 = core.submitFrame(1, p2.width, p2.height, sceneFor(p2), frames.callback());
  ASSERT_TRUE(drive({&a}, frames, f2));

  EXPECT_EQ(a.specs(f1), 1);
  EXPECT_EQ(a.specs(f2), 1);
  EXPECT_EQ(a.specJson(f1), sceneFor(p1));
  EXPECT_EQ(a.specJson(f2), sceneFor(p2));
  std::map<FrameId, std::vector<bool>> withSpec;
  for (const auto& t : a.taskLog()) withSpec[t.task.frame].push_back(t.withSpec);
  ASSERT_EQ(withSpec[f1].size(), 16u);
  ASSERT_EQ(withSpec[f2].size(), 4u);
  for (FrameId f : {f1, f2}) {
    EXPECT_TRUE(withSpec[f].front()) << "frame " << f;
    for (size_t i = 1; i < withSpec[f].size(); ++i) EXPECT_FALSE(withSpec[f][i]) << "frame " << f << " task " << i;
  }
  expectFrame(frames, f1, p1, 16);
  expectFrame(frames, f2, p2, 16);
}

TEST(MasterCore, WorkersThatGotTheSpecAreToldToForgetAFinishedFrame) {
  MasterCore core(withTile(32));
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta"), idle(core, "idle");
  const FrameParams p{64, 32, 4, false};  // 2 tiles: one for a, one for b
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> ta = a.take(), tb = b.take();
  ASSERT_TRUE(ta && tb);
  a.deliver(*ta);
  EXPECT_FALSE(frames.has(f));
  b.deliver(*tb);
  ASSERT_TRUE(frames.has(f));
  expectFrame(frames, f, p, 32);

  EXPECT_FALSE(a.take());
  EXPECT_FALSE(b.take());
  EXPECT_FALSE(idle.take());
  EXPECT_EQ(a.forgotten(), std::vector<FrameId>{f});
  EXPECT_EQ(b.forgotten(), std::vector<FrameId>{f});
  EXPECT_TRUE(idle.forgotten().empty());
  EXPECT_FALSE(a.knows(f));
  // Once only.
  EXPECT_FALSE(a.take());
  EXPECT_EQ(a.forgotten().size(), 1u);
}

// ---------------------------------------------------------------------------------------------
// Several workers

TEST(MasterCore, TwoWorkersShareAFrame) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta");
  const FrameParams p{96, 64, 5, true};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  ASSERT_TRUE(drive({&a, &b}, frames, f));
  expectFrame(frames, f, p, 16);
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->stats.workers, 2u);
  EXPECT_EQ(r->stats.tilesReissued, 0u);
  const std::vector<WorkerInfo> ws = core.workers();
  ASSERT_EQ(ws.size(), 2u);
  EXPECT_GT(ws[0].tilesDone, 0u);
  EXPECT_GT(ws[1].tilesDone, 0u);
  EXPECT_EQ(ws[0].tilesDone + ws[1].tilesDone, 24u);
  EXPECT_EQ(a.specs(f), 1);
  EXPECT_EQ(b.specs(f), 1);
}

TEST(MasterCore, WorkerThreadsRenderManyFramesExactly) {
  MasterCore core(withTile(16));
  Frames frames;
  std::vector<std::unique_ptr<FakeWorker>> ws;
  for (int i = 0; i < 4; ++i) ws.push_back(std::make_unique<FakeWorker>(core, "w" + std::to_string(i), 1 + i % 2));
  WorkerThreads threads(core);
  for (auto& w : ws) threads.start(*w);

  std::vector<std::pair<FrameId, FrameParams>> submitted;
  std::vector<FrameId> ids;
  int totalTiles = 0;
  for (int i = 0; i < 8; ++i) {
    const FrameParams p{17 + 23 * i, 90 - 7 * i, 100 + i, i % 3 == 0};
    const FrameId f = core.submitFrame(i % 2, p.width, p.height, sceneFor(p), frames.callback());
    submitted.emplace_back(f, p);
    ids.push_back(f);
    totalTiles += tilesOf(p.width, p.height, 16);
  }
  ASSERT_TRUE(frames.waitAll(ids)) << frames.framesCalledBack() << " of " << ids.size() << " frames called back";
  threads.join();
  for (const auto& [f, p] : submitted) expectFrame(frames, f, p, 16);
  EXPECT_EQ(core.framesRendered(), 8u);
  uint64_t done = 0;
  for (const WorkerInfo& w : core.workers()) done += w.tilesDone;
  EXPECT_EQ(done, uint64_t(totalTiles));
}

// ---------------------------------------------------------------------------------------------
// Losing workers, failures, bad bytes

TEST(MasterCore, RemovingAWorkerMidFrameReissuesItsTiles) {
  CoreOptions o = withTile(16);
  o.tileDeadline = std::chrono::minutes(10);  // only the removal can re-issue within the test
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha", 3), b(core, "beta");
  const FrameParams p{64, 48, 6, false};  // 12 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::vector<TileTask> held;
  for (int i = 0; i < 3; ++i) {
    std::optional<TileTask> t = a.take();
    ASSERT_TRUE(t);
    held.push_back(*t);
  }
  for (int i = 0; i < 2; ++i) {
    std::optional<TileTask> t = b.take();
    ASSERT_TRUE(t);
    b.deliver(*t);
  }
  core.removeWorker(a.id());
  core.removeWorker(a.id());  // idempotent
  EXPECT_FALSE(a.take());
  EXPECT_TRUE(a.closed());
  ASSERT_TRUE(drive({&b}, frames, f));
  expectFrame(frames, f, p, 16);
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->stats.tilesReissued, 3u);
  EXPECT_EQ(r->stats.workers, 1u);
  std::set<int> reissued;
  for (const auto& t : b.taskLog())
    if (t.task.attempt > 0) reissued.insert(t.task.tile);
  EXPECT_EQ(reissued, (std::set<int>{held[0].tile, held[1].tile, held[2].tile}));
  // The removed worker's late results change nothing.
  for (const TileTask& t : held) a.deliver(t);
  EXPECT_EQ(frames.calls(f), 1);
  ASSERT_EQ(core.workers().size(), 1u);
  EXPECT_EQ(core.workers()[0].name, "beta");
}

TEST(MasterCore, AFailedTileIsReissued) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{32, 32, 7, false};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> t = a.take();
  ASSERT_TRUE(t);
  core.tileFailed(a.id(), f, t->tile, "out of memory");
  std::optional<TileTask> again = a.take();
  ASSERT_TRUE(again);
  EXPECT_EQ(again->tile, t->tile);
  EXPECT_EQ(again->attempt, 1);
  a.deliver(*again);
  ASSERT_TRUE(drive({&a}, frames, f));
  expectFrame(frames, f, p, 16);
  ASSERT_TRUE(frames.result(f).ok());
  EXPECT_EQ(frames.result(f)->stats.tilesReissued, 1u);
}

TEST(MasterCore, ATileFailingMaxTileFailuresTimesFailsTheFrame) {
  CoreOptions o = withTile(16);
  o.maxTileFailures = 3;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "w-bad");
  const FrameParams p{48, 32, 8, false};  // 6 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  int failures = 0;
  const auto deadline = Clock::now() + kTimeout;
  while (!frames.has(f) && Clock::now() < deadline) {
    std::optional<TileTask> t = a.take();
    if (!t) continue;
    if (t->tile != 4) {
      a.deliver(*t);
      continue;
    }
    EXPECT_EQ(t->attempt, failures);
    EXPECT_FALSE(frames.has(f)) << "failed after " << failures << " failures";
    ++failures;
    core.tileFailed(a.id(), f, 4, "disk on fire");
  }
  ASSERT_TRUE(frames.has(f));
  EXPECT_EQ(failures, 3);
  EXPECT_EQ(frames.calls(f), 1);
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().code, ErrorCode::kInternal);
  for (const char* part : {"tile 4", "3 times", "w-bad", "disk on fire"})
    EXPECT_NE(r.error().message.find(part), std::string::npos) << r.error().message << " lacks " << part;
  EXPECT_EQ(core.framesRendered(), 0u);
  // The failed frame is gone: forgotten by the worker, later results and failures ignored.
  EXPECT_FALSE(a.take());
  EXPECT_EQ(a.forgotten(), std::vector<FrameId>{f});
  core.tileDone(a.id(), f, 0, "whatever", false, {});
  core.tileFailed(a.id(), f, 4, "again");
  EXPECT_EQ(frames.calls(f), 1);
}

TEST(MasterCore, OneFailureFailsTheFrameWhenMaxTileFailuresIsOne) {
  CoreOptions o = withTile(32);
  o.maxTileFailures = 1;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{64, 64, 1, false};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> t = a.take();
  ASSERT_TRUE(t);
  core.tileFailed(a.id(), f, t->tile, "boom");
  ASSERT_TRUE(frames.has(f));
  ASSERT_FALSE(frames.result(f).ok());
  EXPECT_NE(frames.result(f).error().message.find("tile " + std::to_string(t->tile)), std::string::npos);
}

TEST(MasterCore, BadPixelBytesCountAsAFailureAndDoNotCorruptTheImage) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{40, 40, 12, true};  // 9 tiles, partial ones at the right and bottom
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());

  // Each kind of bad bytes for the first tiles handed out; each must come back as a re-issue.
  std::vector<std::pair<const char*, std::function<std::string(const TileTask&)>>> bad = {
      {"not zstd", [](const TileTask&) { return std::string("definitely not a zstd frame"); }},
      {"empty", [](const TileTask&) { return std::string(); }},
      {"truncated", [&](const TileTask& t) {
         std::string s = a.pixels(t);
         return s.substr(0, s.size() / 2);
       }},
      {"trailing bytes", [&](const TileTask& t) { return a.pixels(t) + "xyz"; }},
      {"too small a rectangle", [&](const TileTask& t) {
         const PixelRect r = a.rect(t);
         Image other = synthetic(p);
         auto bytes = encodePlanes(other, PixelRect{r.x, r.y, 1, 1});
         return bytes.ok() ? toString(*bytes) : std::string();
       }},
      {"valid zstd of garbage", [](const TileTask&) {
         std::vector<uint8_t> junk(1000, 0x5a);
         auto bytes = zstdCompress(junk.data(), junk.size(), 1);
         return bytes.ok() ? toString(*bytes) : std::string();
       }},
  };
  int reissues = 0;
  for (auto& [what, make] : bad) {
    std::optional<TileTask> t = a.take();
    ASSERT_TRUE(t) << what;
    a.deliverBytes(*t, make(*t), true);
    EXPECT_FALSE(frames.has(f)) << what;
    std::optional<TileTask> again = a.take();
    ASSERT_TRUE(again) << what;
    EXPECT_EQ(again->tile, t->tile) << what << ": the tile is re-issued first";
    EXPECT_EQ(again->attempt, 1) << what;
    ++reissues;
    a.deliver(*again);
  }
  // The value flag must match the bytes: bytes without the value plane sent as having one.
  {
    std::optional<TileTask> t = a.take();
    ASSERT_TRUE(t);
    Image noValue = synthetic(p);
    noValue.value.clear();
    a.deliverBytes(*t, a.pixels(*t, &noValue), true);
    std::optional<TileTask> again = a.take();
    ASSERT_TRUE(again);
    EXPECT_EQ(again->tile, t->tile);
    ++reissues;
    a.deliver(*again);
  }
  ASSERT_TRUE(drive({&a}, frames, f));
  expectFrame(frames, f, p, 16);
  ASSERT_TRUE(frames.result(f).ok());
  EXPECT_EQ(frames.result(f)->stats.tilesReissued, uint32_t(reissues));
}

TEST(MasterCore, GarbageForAnAlreadyCompletedTileLeavesItsPixels) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{32, 16, 13, false};  // 2 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> first = a.take();
  ASSERT_TRUE(first);
  a.deliver(*first);
  a.deliverBytes(*first, "garbage", false);
  const std::string half = a.pixels(*first).substr(0, 10);
  a.deliverBytes(*first, half, false);
  ASSERT_TRUE(drive({&a}, frames, f));
  expectFrame(frames, f, p, 16);
}

TEST(MasterCore, RepeatedBadBytesFailTheFrameNamingTheTile) {
  CoreOptions o = withTile(16);
  o.maxTileFailures = 2;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha");
  const FrameParams p{32, 32, 2, false};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> t = a.take();
  ASSERT_TRUE(t);
  a.deliverBytes(*t, "garbage", false);
  std::optional<TileTask> again = a.take();
  ASSERT_TRUE(again);
  EXPECT_EQ(again->tile, t->tile);
  EXPECT_FALSE(frames.has(f));
  a.deliverBytes(*again, "garbage", false);
  ASSERT_TRUE(frames.has(f));
  const Result<FrameOutput>& r = frames.result(f);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error().message.find("tile " + std::to_string(t->tile) + " failed 2 times"), std::string::npos)
      << r.error().message;
  EXPECT_NE(r.error().message.find("tile pixels"), std::string::npos) << r.error().message;
}

// ---------------------------------------------------------------------------------------------
// Cancelling, duplicates, stopping

TEST(MasterCore, ACancelledFrameGetsNoCallbackAndLateResultsAreIgnored) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha", 2);
  const FrameParams p{32, 32, 3, false};  // 4 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> t1 = a.take(), t2 = a.take();
  ASSERT_TRUE(t1 && t2);
  core.cancelFrame(f);
  a.deliver(*t1);
  core.tileFailed(a.id(), f, t2->tile, "too late anyway");
  core.cancelFrame(f);  // again: nothing happens
  EXPECT_FALSE(a.take());
  EXPECT_EQ(a.forgotten(), std::vector<FrameId>{f});
  for (int i = 0; i < 5; ++i) EXPECT_FALSE(a.take()) << "a task of a cancelled frame";

  // A frame cancelled before anyone took a tile is never sent.
  const FrameId unseen = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  core.cancelFrame(unseen);
  // The worker's slots are free again: the next frame renders normally.
  const FrameParams p2{50, 20, 4, true};
  const FrameId f2 = core.submitFrame(1, p2.width, p2.height, sceneFor(p2), frames.callback());
  ASSERT_TRUE(drive({&a}, frames, f2));
  expectFrame(frames, f2, p2, 16);
  // Callbacks run on the thread that delivers the last tile or fails the frame (this one), so
  // a callback of the cancelled frames would have come already.
  EXPECT_FALSE(frames.has(f));
  EXPECT_FALSE(frames.has(unseen));
  EXPECT_EQ(frames.framesCalledBack(), 1u);
  EXPECT_EQ(a.specs(unseen), 0);
  EXPECT_EQ(core.framesRendered(), 1u);
}

TEST(MasterCore, DuplicateResultsOfAnExpiredTileAreHarmless) {
  CoreOptions o = withTile(32);
  o.tileDeadline = 1ms;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta");
  const FrameParams p{64, 32, 5, true};  // 2 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> ta = a.take();
  ASSERT_TRUE(ta);
  sleepPastDeadline(o.tileDeadline);
  std::optional<TileTask> tb = b.take();  // the expired tile comes first
  ASSERT_TRUE(tb);
  EXPECT_EQ(tb->tile, ta->tile);
  EXPECT_EQ(tb->attempt, 1);
  a.deliver(*ta);
  b.deliver(*tb);  // the duplicate
  a.deliver(*ta);  // and once more
  EXPECT_FALSE(frames.has(f));
  ASSERT_TRUE(drive({&a, &b}, frames, f));
  expectFrame(frames, f, p, 32);
  ASSERT_TRUE(frames.result(f).ok());
  EXPECT_GE(frames.result(f)->stats.tilesReissued, 1u);
  // After the frame, duplicates are dropped without a second callback.
  b.deliver(*tb);
  a.deliver(*ta);
  EXPECT_EQ(frames.calls(f), 1);
}

TEST(MasterCore, SlowWorkersWithATinyDeadlineStillComposeExactFrames) {
  CoreOptions o = withTile(8);
  o.tileDeadline = 1ms;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha", 2), b(core, "beta"), c(core, "gamma", 3);
  WorkerThreads threads(core);
  threads.start(a, 2ms);
  threads.start(b, 3ms);
  threads.start(c, 1ms);
  std::vector<std::pair<FrameId, FrameParams>> submitted;
  std::vector<FrameId> ids;
  for (int i = 0; i < 3; ++i) {
    const FrameParams p{30 + 11 * i, 21 - 4 * i, 40 + i, i == 1};
    const FrameId f = core.submitFrame(3, p.width, p.height, sceneFor(p), frames.callback());
    submitted.emplace_back(f, p);
    ids.push_back(f);
  }
  ASSERT_TRUE(frames.waitAll(ids));
  threads.join();
  for (const auto& [f, p] : submitted) expectFrame(frames, f, p, 8);
}

TEST(MasterCore, StopEndsNextWorkForEveryWorker) {
  MasterCore core(withTile(16));
  FakeWorker a(core, "alpha"), b(core, "beta");
  auto waiting = std::async(std::launch::async, [&] { return core.nextWork(a.id(), 30s); });
  waitUntilBlocked(core, 1);
  core.stop();
  ASSERT_EQ(waiting.wait_for(10s), std::future_status::ready) << "a waiting nextWork was not woken by stop()";
  EXPECT_FALSE(waiting.get());
  EXPECT_FALSE(core.nextWork(b.id(), 0ms));
  EXPECT_FALSE(core.nextWork(b.id(), 10s));
  // Even with work queued.
  Frames frames;
  core.submitFrame(1, 16, 16, sceneFor({16, 16, 0, false}), frames.callback());
  EXPECT_FALSE(core.nextWork(a.id(), 0ms));
}

TEST(MasterCore, RemovingAWorkerEndsItsNextWork) {
  MasterCore core(withTile(16));
  FakeWorker a(core, "alpha"), b(core, "beta");
  auto waiting = std::async(std::launch::async, [&] { return core.nextWork(a.id(), 30s); });
  waitUntilBlocked(core, 1);
  core.removeWorker(a.id());
  ASSERT_EQ(waiting.wait_for(10s), std::future_status::ready) << "a waiting nextWork was not woken by removeWorker()";
  EXPECT_FALSE(waiting.get());
  // The other worker is unaffected: an empty item on timeout.
  std::optional<WorkItem> item = core.nextWork(b.id(), 1ms);
  ASSERT_TRUE(item);
  EXPECT_TRUE(item->empty());
}

TEST(MasterCore, AWaitingWorkerIsWokenByANewFrame) {
  MasterCore core(withTile(16));
  Frames frames;
  FakeWorker a(core, "alpha");
  auto waiting = std::async(std::launch::async, [&] { return core.nextWork(a.id(), 30s); });
  waitUntilBlocked(core, 1);
  const FrameParams p{16, 16, 1, false};
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  ASSERT_EQ(waiting.wait_for(10s), std::future_status::ready) << "submitFrame did not wake a waiting nextWork";
  std::optional<WorkItem> item = waiting.get();
  ASSERT_TRUE(item);
  ASSERT_TRUE(item->task);
  EXPECT_EQ(item->task->frame, f);
  ASSERT_TRUE(item->spec);
  EXPECT_EQ(item->spec->sceneJson, sceneFor(p));
}

// ---------------------------------------------------------------------------------------------
// Frame sizes that do not divide into tiles

struct OddSize {
  int width, height, tile;
};

class MasterCoreOddSize : public ::testing::TestWithParam<OddSize> {};

TEST_P(MasterCoreOddSize, PartialEdgeTilesComposeExactly) {
  const OddSize s = GetParam();
  MasterCore core(withTile(s.tile));
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta", 2);
  for (bool value : {false, true}) {
    const FrameParams p{s.width, s.height, 20 + int(value), value};
    const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
    ASSERT_TRUE(drive({&a, &b}, frames, f));
    expectFrame(frames, f, p, s.tile);
  }
}

INSTANTIATE_TEST_SUITE_P(Sizes, MasterCoreOddSize,
                         ::testing::Values(OddSize{70, 33, 32}, OddSize{1, 1, 32}, OddSize{33, 1, 32},
                                           OddSize{1, 65, 32}, OddSize{10, 10, 32}, OddSize{65, 64, 64},
                                           OddSize{7, 5, 1}, OddSize{129, 31, 16}),
                         [](const ::testing::TestParamInfo<OddSize>& info) {
                           return std::to_string(info.param.width) + "x" + std::to_string(info.param.height) +
                                  "_tile" + std::to_string(info.param.tile);
                         });

// ---------------------------------------------------------------------------------------------
// DESIGN.md "Distribution": the first result wins, duplicates are dropped.

// A late copy that differs from the accepted result (another render of the same tile) must not
// replace it in the frame.
TEST(MasterCore, ALaterDuplicateDoesNotOverwriteTheFirstResult) {
  CoreOptions o = withTile(32);
  o.tileDeadline = 1ms;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta");
  const FrameParams p{64, 32, 5, false};  // 2 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::optional<TileTask> ta = a.take();
  ASSERT_TRUE(ta);
  sleepPastDeadline(o.tileDeadline);
  std::optional<TileTask> tb = b.take();
  ASSERT_TRUE(tb);
  ASSERT_EQ(tb->tile, ta->tile);
  b.deliver(*tb);  // the first result: accepted
  Image different = synthetic(FrameParams{p.width, p.height, p.seed + 1, false});
  a.deliverBytes(*ta, a.pixels(*ta, &different), false);  // a late, different copy: dropped
  ASSERT_TRUE(drive({&b}, frames, f));
  expectFrame(frames, f, p, 32);
}

// A failure reported by a late copy of a tile whose result is already in is not a failure of
// the tile: the frame has every pixel of it.
TEST(MasterCore, FailuresOfLateCopiesOfACompletedTileDoNotFailTheFrame) {
  CoreOptions o = withTile(32);
  o.tileDeadline = 1ms;
  o.maxTileFailures = 3;
  MasterCore core(o);
  Frames frames;
  FakeWorker a(core, "alpha"), b(core, "beta"), c(core, "gamma"), d(core, "delta");
  const FrameParams p{64, 32, 6, false};  // 2 tiles
  const FrameId f = core.submitFrame(1, p.width, p.height, sceneFor(p), frames.callback());
  std::vector<std::pair<FakeWorker*, TileTask>> copies;
  for (FakeWorker* w : {&a, &b, &c, &d}) {
    std::optional<TileTask> t = w->take();
    ASSERT_TRUE(t) << w->name();
    if (!copies.empty()) {
      ASSERT_EQ(t->tile, copies.front().second.tile) << w->name() << " got another tile";
    }
    EXPECT_EQ(t->attempt, int(copies.size()));
    copies.emplace_back(w, *t);
    sleepPastDeadline(o.tileDeadline);
  }
  const int tile = copies.front().second.tile;
  d.deliver(copies.back().second);  // the tile is complete
  for (FakeWorker* w : {&a, &b, &c}) core.tileFailed(w->id(), f, tile, "deadline exceeded");
  ASSERT_TRUE(drive({&d}, frames, f));
  expectFrame(frames, f, p, 32);
}

}  // namespace
}  // namespace brickray::master

namespace brickray::master {
namespace {

TEST(MasterCore, EndingASessionCancelsItsFramesAndFreesItsAffinity) {
  MasterCore core(CoreOptions{});
  int callbacks = 0;
  auto count = [&](FrameId, Result<FrameOutput>) { ++callbacks; };
  core.submitFrame(9, 64, 64, "{}", count);
  core.submitFrame(10, 64, 64, "{}", count);
  EXPECT_EQ(core.affinityCount(), 2u);
  core.endAffinity(9);
  EXPECT_EQ(core.affinityCount(), 1u);
  // A worker now only sees session 10's frame.
  const WorkerId w = core.addWorker("w", 0, 8);
  auto item = core.nextWork(w, std::chrono::milliseconds(100));
  ASSERT_TRUE(item && item->spec);
  EXPECT_EQ(item->spec->frame, 2);
  core.endAffinity(10);
  EXPECT_EQ(core.affinityCount(), 0u);
  EXPECT_EQ(callbacks, 0) << "cancelled frames get no callback";
}

}  // namespace
}  // namespace brickray::master

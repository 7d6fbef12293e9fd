// Helpers of the MasterCore tests (master_core_test.cpp, master_core_failure_test.cpp): the
// synthetic frame every pixel of which is known, frame callbacks, in-test workers that pull
// WorkItems and send tile_planes bytes, and the drivers that run them.
#pragma once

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


namespace brickray::master::coretest {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

// No test waits longer than this for anything: a bug fails the test instead of hanging it.
inline constexpr auto kTimeout = 20s;

// ---------------------------------------------------------------------------------------------
// The synthetic frame: every pixel a function of (x, y, seed), with +inf depths and NaN values,
// so bit-exact comparison catches any misplaced, missing or converted pixel.

struct FrameParams {
  int width = 0, height = 0, seed = 0;
  bool value = false;
};

// What MasterCore passes to workers as the scene; it never looks inside.
inline std::string sceneFor(const FrameParams& p) {
  return "synthetic w=" + std::to_string(p.width) + " h=" + std::to_string(p.height) +
         " seed=" + std::to_string(p.seed) + " value=" + std::to_string(int(p.value));
}

inline std::optional<FrameParams> parseSynthetic(const std::string& scene) {
  FrameParams p;
  int value = 0;
  if (std::sscanf(scene.c_str(), "synthetic w=%d h=%d seed=%d value=%d", &p.width, &p.height, &p.seed, &value) != 4)
    return std::nullopt;
  p.value = value != 0;
  return p;
}

inline Image synthetic(const FrameParams& p) {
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
inline void expectSamePlane(const std::vector<float>& got, const std::vector<float>& want, int width, int perPixel,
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

inline void expectSameImage(const Image& got, const Image& want) {
  ASSERT_EQ(got.width, want.width);
  ASSERT_EQ(got.height, want.height);
  expectSamePlane(got.rgba, want.rgba, want.width, 4, "rgba");
  expectSamePlane(got.depth, want.depth, want.width, 1, "depth");
  expectSamePlane(got.value, want.value, want.width, 1, "value");
}

inline int tilesOf(int width, int height, int tile) { return ((width + tile - 1) / tile) * ((height + tile - 1) / tile); }

inline std::string toString(const std::vector<uint8_t>& bytes) { return std::string(bytes.begin(), bytes.end()); }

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
inline void expectFrame(const Frames& frames, FrameId f, const FrameParams& p, int tile) {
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
inline void waitUntilBlocked(const MasterCore& core, int n) {
  const auto deadline = Clock::now() + kTimeout;
  while (core.waitingWorkers() < n) {
    ASSERT_LT(Clock::now(), deadline) << "nextWork never blocked";
    std::this_thread::yield();
  }
}

// Returns once more than `deadline` has passed since the call: a tile issued before it is
// then past its deadline (a test with a 1 ms deadline waits ~1 ms, however loaded the machine).
inline void sleepPastDeadline(std::chrono::milliseconds deadline) {
  const auto end = Clock::now() + deadline;
  while (Clock::now() <= end) std::this_thread::sleep_for(deadline / 4 + std::chrono::microseconds(50));
}

// Round-robin on one thread: every worker takes a task, then every taker delivers, until frame
// f is called back. Returns false when the deadline passes first.
inline bool drive(const std::vector<FakeWorker*>& workers, const Frames& frames, FrameId f) {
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

inline CoreOptions withTile(int tile) {
  CoreOptions o;
  o.tile = tile;
  return o;
}


}  // namespace brickray::master::coretest

// BrickSource: the only way the render core reads voxels (DESIGN.md).
//
// A volume's cells are grouped into bricks of B³ cells (B = brickCells(), a multiple of the
// min/max grid's leaf size 8, so a leaf macrocell never straddles two bricks). A brick view
// gives the (B+1)³ voxels its cells need (clamped at the volume's far faces), addressed with
// strides, so an in-memory volume serves views into its own array and a cache serves slots.
// Integer views may be read up to kBrickReadSlack bytes past their last voxel (common/brick.h).
//
// A view may hold a pin on a cache slot (the node's shared-memory cache): the slot cannot be
// evicted while the view lives, and the pin is released when the view is destroyed or
// replaced. Views therefore move but do not copy; the render core keeps one per ray at a time,
// so a frame needs only a few pinned slots per thread however many bricks it touches.
#pragma once

#include <atomic>
#include <chrono>
#include <algorithm>
#include <cstdint>
#include <limits>
#include <memory>
#include <mutex>
#include <vector>

#include "common/brick.h"
#include "common/minmax_grid.h"
#include "common/volume.h"
#include "worker/render/resident.h"

namespace brickray::render {

class BrickSource;

struct BrickView {
  const void* voxels = nullptr;   // voxel firstVoxel of the brick, of the source's brickType()
  int64_t strideY = 0;            // elements between voxels (i, j, k) and (i, j+1, k)
  int64_t strideZ = 0;            // elements between voxels (i, j, k) and (i, j, k+1)
  Vec3l firstVoxel{0, 0, 0};      // global index of voxels[0]
  BrickSource* pinOwner = nullptr;  // set when the view holds a pin: released through it
  int64_t pin = -1;

  BrickView() = default;
  BrickView(const BrickView&) = delete;
  BrickView& operator=(const BrickView&) = delete;
  BrickView(BrickView&& o) noexcept { take(o); }
  BrickView& operator=(BrickView&& o) noexcept {
    if (this != &o) {
      release();
      take(o);
    }
    return *this;
  }
  ~BrickView() { release(); }
  inline void release();

 private:
  void take(BrickView& o) {
    voxels = o.voxels;
    strideY = o.strideY;
    strideZ = o.strideZ;
    firstVoxel = o.firstVoxel;
    pinOwner = o.pinOwner;
    pin = o.pin;
    o.pinOwner = nullptr;
  }
};

// The distinct bricks of one source a frame read (for --stats: "bricks touched by level"): a
// bitmap over brick indices, set with one relaxed load when the bit is already there. The frame
// renderer resets it before a frame and reads it after.
class BrickTouches {
 public:
  // The first call sizes the bitmap; later calls (a source's dims never change) only clear
  // it, so a touch() racing with a reset (frames overlapping on a worker) is a miscount in the
  // statistics, never a bad access.
  void reset(const Vec3l& bricks) {
    std::lock_guard<std::mutex> lock(sentMutex_);
    if (words_ == 0) {
      bricks_ = bricks;
      words_ = size_t((bricks.x * bricks.y * bricks.z + 63) / 64);
      bits_ = std::make_unique<std::atomic<uint64_t>[]>(words_);
      sent_.assign(words_, 0);
    }
    for (size_t i = 0; i < words_; ++i) bits_[i].store(0, std::memory_order_relaxed);
    std::fill(sent_.begin(), sent_.end(), uint64_t(0));
    count_.store(0, std::memory_order_relaxed);
  }
  void touch(const Vec3l& b) {
    if (words_ == 0 || b.x < 0 || b.y < 0 || b.z < 0 || b.x >= bricks_.x || b.y >= bricks_.y || b.z >= bricks_.z)
      return;
    const int64_t i = (b.z * bricks_.y + b.y) * bricks_.x + b.x;
    std::atomic<uint64_t>& w = bits_[size_t(i >> 6)];
    const uint64_t m = uint64_t(1) << (i & 63);
    if (w.load(std::memory_order_relaxed) & m) return;
    if (!(w.fetch_or(m, std::memory_order_relaxed) & m)) count_.fetch_add(1, std::memory_order_relaxed);
  }
  int64_t count() const { return count_.load(std::memory_order_relaxed); }
  // Calls fn(brick) for every brick touched since the last call (or the reset), once: the
  // working set as the frame discovers it. Callers are serialised (touch() may run meanwhile: a
  // brick it sets during the call is reported by the next).
  template <class Fn>
  void forEachNew(Fn&& fn) {
    std::lock_guard<std::mutex> lock(sentMutex_);
    for (size_t w = 0; w < words_; ++w)
      for (uint64_t bits = bits_[w].load(std::memory_order_relaxed) & ~sent_[w]; bits; bits &= bits - 1) {
        const int bit = __builtin_ctzll(bits);
        sent_[w] |= uint64_t(1) << bit;
        const int64_t i = int64_t(w) * 64 + bit;
        fn(Vec3l{i % bricks_.x, (i / bricks_.x) % bricks_.y, i / (bricks_.x * bricks_.y)});
      }
  }

 private:
  Vec3l bricks_{0, 0, 0};
  std::unique_ptr<std::atomic<uint64_t>[]> bits_;
  size_t words_ = 0;
  std::atomic<int64_t> count_{0};
  std::mutex sentMutex_;
  std::vector<uint64_t> sent_;  // forEachNew's
};

class BrickSource {
 public:
  virtual ~BrickSource() = default;

  virtual const VolumeInfo& info() const = 0;
  virtual int64_t brickCells() const = 0;
  virtual BrickType brickType() const = 0;

  // The voxels of brick b of time step t. Thread-safe. The view stays valid while it lives
  // (a cache-backed source pins the slot until the view releases it) and at most for the
  // lifetime of the source.
  virtual BrickView brick(int64_t t, const Vec3l& b) = 0;
  // Releases a pin a view of this source holds (sources without pins never set one).
  virtual void unpin(int64_t /*pin*/) {}

  // The min/max grid of time step t, built (or loaded) on the first call. Thread-safe; later
  // calls are a cheap lookup.
  virtual const MinMaxGrid& grid(int64_t t) = 0;

  // The finite value range over all time steps (min > max when there is no finite value):
  // the default span of colour maps, the same for every time step.
  virtual void valueRange(double& lo, double& hi) const = 0;

  // The first error met while loading bricks or grids (ok when none). brick() cannot fail:
  // a brick that could not be loaded is served as NaN (float) or 0 (integer) voxels, so
  // callers check this after a frame (the CLI fails the render with it).
  virtual Status error() const { return okStatus(); }
  // How many loads have failed so far (error() keeps only the first). A long-lived caller (a
  // worker) compares it before and after a piece of work: a brick that failed is retried on
  // its next use, so one bad moment does not poison later frames.
  virtual uint64_t failureCount() const { return 0; }
  // The most recent failure (code kOk and no message when there was none).
  virtual Error lastError() const { return Error{ErrorCode::kOk, ""}; }

  // Seconds spent building grids so far, and how many were built (for --stats).
  virtual double gridBuildSeconds() const = 0;
  virtual int gridsBuilt() const = 0;

  // Levels of detail (multiresolution stores, common/multiscale.h): level 0 is this source,
  // level k ≥ 1 a coarser source of the same volume with its own placement (info()), bricks
  // and grids, living as long as this one. Sources without levels have one.
  virtual int levelCount() const { return 1; }
  BrickTouches touches;  // the render core marks each brick it reads
  // Loads ahead, in the background, time step t's bricks at the places (and levels) this
  // frame has touched since the last call (its working set, as the rays discover it), where
  // the source has a cache to fill; never blocks on them. Sources that keep every brick do
  // nothing.
  virtual void prefetchStep(int64_t /*t*/) {}
  // Asks for the bricks (of every level) that rendering with residentOnly missed since the last
  // call, to be loaded now in the background; never blocks on them.
  virtual void requestMissing() {}
  virtual BrickSource& level(int k) {
    (void)k;
    return *this;
  }
};

// Clears every level's BrickTouches (before a frame), and reads them into out[k] (after it).
inline void resetBrickTouches(BrickSource& s) {
  for (int k = 0; k < s.levelCount(); ++k) {
    BrickSource& l = s.level(k);
    const int64_t b = l.brickCells();
    const Vec3l d = l.info().dims;
    l.touches.reset({(d.x + b - 1) / b, (d.y + b - 1) / b, (d.z + b - 1) / b});
  }
}
inline void countBrickTouches(BrickSource& s, int64_t* out, int n) {
  for (int k = 0; k < s.levelCount() && k < n; ++k) out[k] = s.level(k).touches.count();
}

// The finite value range over every time step's grid (for stores without recorded ranges).
inline void valueRangeFromGrids(BrickSource& s, double& lo, double& hi) {
  lo = std::numeric_limits<double>::infinity();
  hi = -lo;
  for (int64_t t = 0; t < s.info().timesteps; ++t) {
    const MinMaxGrid& g = s.grid(t);
    if (g.valueMin() <= g.valueMax()) {
      lo = std::min(lo, double(g.valueMin()));
      hi = std::max(hi, double(g.valueMax()));
    }
  }
  if (!(lo <= hi)) {
    lo = 0.0;
    hi = -1.0;
  }
}

inline void BrickView::release() {
  if (pinOwner) {
    pinOwner->unpin(pin);
    pinOwner = nullptr;
  }
}

// Per-time-step grids made once on first use (thread-safe), timed and counted, for BrickSource
// implementations. make(t, grid) fills the grid and returns true when it built it (false when
// it loaded one, e.g. a store's sidecar).
class GridCache {
 public:
  explicit GridCache(int64_t timesteps) {
    for (int64_t t = 0; t < timesteps; ++t) slots_.push_back(std::make_unique<Slot>());
  }
  template <class Make>
  const MinMaxGrid& get(int64_t t, Make&& make) {
    Slot& slot = *slots_[size_t(t)];
    std::call_once(slot.once, [&] {
      const auto start = std::chrono::steady_clock::now();
      if (make(t, slot.grid)) ++built_;
      nanos_ += std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now() - start).count();
    });
    return slot.grid;
  }
  double seconds() const { return double(nanos_.load()) * 1e-9; }
  int built() const { return built_.load(); }

 private:
  struct Slot {
    std::once_flag once;
    MinMaxGrid grid;
  };
  std::vector<std::unique_ptr<Slot>> slots_;
  std::atomic<int> built_{0};
  std::atomic<int64_t> nanos_{0};
};

}  // namespace brickray::render

// The value selector (as Open VKL's VKLValueSelector): which parts of one time step's min/max
// grid can hold what a render mode looks for. One predicate over value ranges marks the
// active nodes of every level; per leaf it keeps the chessboard distance (in leaves, capped at
// 255) to the nearest active one, so a walk in a leaf at distance k ≥ 2 leaps out of the cube
// of 2k−1 leaves around it, all inactive, in one step (proximity clouds, Cohen & Sheffer
// 1994).
//
// Inside active leaves the same question is asked per cell, of its eight corners: a bit per
// cell, kept per aligned block of 8³ cells (a leaf is one block, but for the last along an
// axis, which holds 8–15 cells) together with the box of the block's set cells, computed from
// the brick the first time a walk enters the block. A rejected cell then costs a bit test
// instead of eight voxel loads, and a walk is clipped to the box.
//
// The predicates: iso-surfaces, "the range may contain an iso-value"; dvr, "the transfer
// function's opacity over the range is not zero"; xray, "μ > 0 somewhere in the range";
// mip/minip, "the range holds a finite value" (their dynamic test, "can beat the running
// extremum", is the mode's). A mode describes its predicate with a key; a SelectorCache keeps
// the selector of the last frames by (source, time step, key), so a camera move derives nothing.
//
// Thread safety: immutable after build() but for the block bits, which are computed by
// whichever thread first needs them (racing threads compute the same words; an acquire/release
// flag publishes them).
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "common/minmax_grid.h"
#include "common/scene.h"
#include "common/transfer_function.h"
#include "worker/render/brick_source.h"
#include "worker/render/iso_intersect.h"

namespace brickray::render {

class ValueSelector {
 public:
  // Node predicate: may node `n` of grid level `level` hold what the mode looks for?
  using NodePredicate = std::function<bool(const MinMaxGrid& grid, int level, const Vec3l& n)>;
  // Cell predicate: may a cell with these corners hold it? (Called once per cell of a block.)
  using CellPredicate = std::function<bool(const CellCorners& corners)>;

  // A selector over the grid of time step t of `source` (or over `grid`, which it keeps: a
  // dilated grid for the tricubic filters); block bits are read from its bricks.
  static std::shared_ptr<ValueSelector> build(BrickSource& source, int64_t t, const NodePredicate& node,
                                              CellPredicate cell, std::shared_ptr<const MinMaxGrid> grid = nullptr);

  const MinMaxGrid& grid() const { return *grid_; }
  int levelCount() const { return int(levels_.size()); }
  bool nodeActive(int level, const Vec3l& n) const {
    const Vec3l& d = grid_->levelDims(level);
    return levels_[size_t(level)][size_t(n.x + d.x * (n.y + d.y * n.z))] != 0;
  }
  // Level 0 (leaves), row-major over grid().levelDims(0).
  const std::vector<uint8_t>& leafFlags() const { return levels_[0]; }
  const uint8_t* leafDistance() const { return leafDistance_.data(); }
  // Leaves flagged active.
  int64_t activeLeaves() const { return activeLeaves_; }

  // Aligned 8³ cell blocks: block b holds cells [8b, min(8b + 8, cellDims)).
  const Vec3l& blockDims() const { return blockDims_; }
  // The block's cell bits (8 words, bit x + 8(y + 8z) of the cell's offset in the block) and
  // the box of its set cells (packed lo.xyz | hi.xyz << 12, see clipToCellBox; 0 when no bit
  // is set), computed on first use. Only for blocks of active leaves (slot >= 0).
  int32_t blockSlot(const Vec3l& b) const {
    return blockSlot_[size_t(b.x + blockDims_.x * (b.y + blockDims_.y * b.z))];
  }
  struct BlockCells {
    const std::atomic<uint64_t>* bits;
    uint32_t box;
  };
  template <class T>
  BlockCells blockCells(const Vec3l& block, int32_t slot) const {
    if (!ready_[size_t(slot)].load(std::memory_order_acquire)) computeBlock<T>(block, slot);
    return {&bits_[size_t(slot) * 8], box_[size_t(slot)].load(std::memory_order_relaxed)};
  }
  // The same for the brick type of the source (a switch; for code outside the typed walks).
  BlockCells blockCellsAny(const Vec3l& block, int32_t slot) const;
  static bool bitSet(const std::atomic<uint64_t>* bits, const Vec3l& cellInBlock) {
    const int bit = int(cellInBlock.x + 8 * (cellInBlock.y + 8 * cellInBlock.z));
    return (bits[bit >> 6].load(std::memory_order_relaxed) >> (bit & 63)) & 1;
  }

  // Bytes held (flags, distances, block bits), for --stats.
  size_t bytes() const;

 private:
  ValueSelector() = default;
  template <class T>
  void computeBlock(const Vec3l& block, int32_t slot) const;

  BrickSource* source_ = nullptr;
  int64_t timestep_ = 0;
  const MinMaxGrid* grid_ = nullptr;
  std::shared_ptr<const MinMaxGrid> ownGrid_;  // a grid of its own (build's `grid`), else null
  int brickShift_ = 5;
  CellPredicate cell_;
  std::vector<std::vector<uint8_t>> levels_;
  std::vector<uint8_t> leafDistance_;
  int64_t activeLeaves_ = 0;
  Vec3l blockDims_{0, 0, 0};
  std::vector<int32_t> blockSlot_;
  std::unique_ptr<std::atomic<uint8_t>[]> ready_;
  std::unique_ptr<std::atomic<uint64_t>[]> bits_;
  std::unique_ptr<std::atomic<uint32_t>[]> box_;
};

// What the render core derives from a scene and keeps between frames, one per BrickSource
// (one per worker process, one per CLI run): the resolved transfer function while its
// description and the value range stay the same, and the value selectors of the last few
// (source, time step, key) combinations, so a camera move rebuilds nothing and switching
// between two modes does not either. Thread-safe. Sources are recognised by address and
// dimensions: keep the cache no longer than its source.
struct CoefficientVolume;  // prefiltered.h

class RenderCache {
 public:
  static constexpr size_t kSelectors = 8;

  Result<std::shared_ptr<const TransferFunction>> transferFunction(const TransferFunctionDesc& desc, double lo,
                                                                   double hi);
  // The selector for (source, t, key), built by `build` when absent. `owner` (e.g. the transfer
  // function whose address is part of the key) is kept alive with the entry, so no later object
  // can reuse that address while the entry exists.
  std::shared_ptr<const ValueSelector> selector(const BrickSource* source, int64_t t, const std::string& key,
                                                std::shared_ptr<const void> owner,
                                                const std::function<std::shared_ptr<ValueSelector>()>& build);
  int transferFunctionsBuilt() const;
  int selectorsBuilt() const;
  // The B-spline coefficients of (source, t) (prefiltered.h), built by `build` when absent;
  // those of one time step are kept, for every source (a frame over levels of detail uses one
  // per level; another time step replaces them all).
  Result<std::shared_ptr<const CoefficientVolume>> coefficients(
      const BrickSource* source, int64_t t,
      const std::function<Result<std::shared_ptr<const CoefficientVolume>>()>& build);
  // The transfer function last handed out (null before the first).
  std::shared_ptr<const TransferFunction> currentTransferFunction() const;

 private:
  struct Entry {
    const BrickSource* source = nullptr;
    Vec3l dims{0, 0, 0};
    int64_t timestep = -1;
    std::string key;
    std::shared_ptr<const void> owner;
    std::shared_ptr<const ValueSelector> selector;
  };
  mutable std::mutex mutex_;
  TransferFunctionDesc desc_;
  double lo_ = 0, hi_ = 0;
  std::shared_ptr<const TransferFunction> tf_;
  std::vector<Entry> entries_;  // most recent last
  struct Coefficients {
    const BrickSource* source = nullptr;
    int64_t timestep = -1;
    std::shared_ptr<const CoefficientVolume> volume;
  };
  std::vector<Coefficients> coefficients_;  // of one time step
  std::mutex coefMutex_;  // held while coefficients are built (one build per time step)
  int tfBuilt_ = 0, selectorsBuilt_ = 0;
};

}  // namespace brickray::render

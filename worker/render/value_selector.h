// The value selector (as Open VKL's VKLValueSelector): which parts of one time step's min/max
// grid can hold what a render mode looks for. One predicate over value ranges marks the
// active leaves; per leaf it keeps the chessboard distance (in leaves) to the nearest active
// one, so a walk in a leaf at distance k ≥ 2 leaps out of the cube of 2k−1 leaves around it,
// all inactive, in one step (proximity clouds, Cohen & Sheffer 1994).
//
// The distances are two-level, so memory follows the active region and not the box (a sparse
// VDB grid in a 4096³ box): leaf distances are exact up to kLeafCap = 8 and stored in blocks
// of 8³ leaves (BlockedArray: a block farther than that from every active leaf is one shared
// block); beyond, the chessboard distance in level-1 nodes (blocks of 8³ leaves, a plain
// array: 1/512 of the leaves) gives the leap (farLeap).
//
// Inside active leaves the same question is asked per cell, of its eight corners: a bit per
// cell, kept per aligned block of 8³ cells (a leaf is one block, but for the last along an
// axis, which holds 8–15 cells) together with the box of the block's set cells, computed from
// the brick the first time a walk enters the block. A rejected cell then costs a bit test
// instead of eight voxel loads, and a walk is clipped to the box. Those bits are allocated a
// group of 8³ blocks at a time, when a walk first needs one of them.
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

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "common/blocked_array.h"
#include "common/minmax_grid.h"
#include "common/scene.h"
#include "common/transfer_function.h"
#include "worker/render/brick_source.h"
#include "worker/render/iso_intersect.h"
#include "worker/render/lazy_table.h"

namespace brickray::render {

class ValueSelector {
 public:
  // Leaf predicate: may a leaf whose values lie in [lo, hi] hold what the mode looks for? (An
  // empty leaf, no finite value, has lo > hi.) Called once per distinct leaf range, from
  // several threads.
  using RangePredicate = std::function<bool(float lo, float hi)>;
  // Cell predicate: may a cell with these corners hold it? (Called once per cell of a block.)
  using CellPredicate = std::function<bool(const CellCorners& corners)>;

  // A selector over the grid of time step t of `source` (or over `grid`, which it keeps: a
  // dilated grid for the tricubic filters); block bits are read from its bricks.
  static std::shared_ptr<ValueSelector> build(BrickSource& source, int64_t t, const RangePredicate& leaf,
                                              CellPredicate cell, std::shared_ptr<const MinMaxGrid> grid = nullptr);
  ValueSelector(const ValueSelector&) = delete;
  ValueSelector& operator=(const ValueSelector&) = delete;

  const MinMaxGrid& grid() const { return *grid_; }

  // Leaves: 0 for an active leaf, else the chessboard distance to the nearest active one,
  // capped at kLeafCap (meaning "at least kLeafCap").
  static constexpr int kLeafCap = 8;
  uint8_t leafDistance(const Vec3l& l) const { return distance_(l); }
  bool leafActive(const Vec3l& l) const { return distance_(l) == 0; }
  // The distances of the 8³ leaves (a level-1 node) holding leaf l, for walks inside it.
  BlockedArray<uint8_t>::BlockRef distanceBlock(const Vec3l& l) const { return distance_.blockOf(l); }
  // For a leaf at distance kLeafCap: a k ≥ kLeafCap such that the cube of 2k−1 leaves around it
  // holds no active leaf (from its level-1 node's distance to the nearest node with one).
  int farLeap(const Vec3l& l) const {
    const int kb = nodeDistance_[size_t((l.x >> 3) + nodeDims_.x * ((l.y >> 3) + nodeDims_.y * (l.z >> 3)))];
    if (kb < 2) return kLeafCap;
    const int64_t ox = l.x & 7, oy = l.y & 7, oz = l.z & 7;
    const int64_t margin = std::min({ox, 7 - ox, oy, 7 - oy, oz, 7 - oz});
    return int(8 * (kb - 1) + margin + 1);
  }
  // Level-1 nodes (8³ leaves each): whether one holds an active leaf.
  const Vec3l& nodeDims() const { return nodeDims_; }
  bool nodeHasActiveLeaf(const Vec3l& n) const {
    return nodeDistance_[size_t(n.x + nodeDims_.x * (n.y + nodeDims_.y * n.z))] == 0;
  }
  // Leaves flagged active.
  int64_t activeLeaves() const { return activeLeaves_; }

  // Aligned 8³ cell blocks: block b holds cells [8b, min(8b + 8, cellDims)).
  const Vec3l& blockDims() const { return blockDims_; }
  // The block's cell bits (8 words, bit x + 8(y + 8z) of the cell's offset in the block) and
  // the box of its set cells (packed lo.xyz | hi.xyz << 12, see clipToCellBox; 0 when no bit
  // is set), computed on first use.
  struct BlockCells {
    const std::atomic<uint64_t>* bits;
    uint32_t box;
  };
  template <class T>
  BlockCells blockCells(const Vec3l& block) const {
    const CellGroup& g = group(block);
    const int i = g.slotOf[BlockedArray<uint8_t>::inner(block.x, block.y, block.z)];
    if (i == kNoSlot) return {kNoBits, 0};  // a block of an inactive leaf: no cell set
    if (!g.ready[size_t(i)].load(std::memory_order_acquire)) {
      computeBlock<T>(block, g, i);
      // Not computed (a progressive frame's brick was not resident: this ray is thrown away):
      // no cell, rather than the slot's unwritten words.
      if (!g.ready[size_t(i)].load(std::memory_order_acquire)) return {kNoBits, 0};
    }
    return {&g.bits[size_t(i) * 8], g.box[size_t(i)].load(std::memory_order_relaxed)};
  }
  static bool bitSet(const std::atomic<uint64_t>* bits, const Vec3l& cellInBlock) {
    const int bit = int(cellInBlock.x + 8 * (cellInBlock.y + 8 * cellInBlock.z));
    return (bits[bit >> 6].load(std::memory_order_relaxed) >> (bit & 63)) & 1;
  }

  // Bytes held (distances, cell bits so far), for --stats.
  size_t bytes() const;

 private:
  // The cell bits of a group of 8³ blocks, made on first use with a slot per block of an
  // active leaf (memory follows the active leaves).
  static constexpr uint16_t kNoSlot = 0xFFFF;
  static const std::atomic<uint64_t> kNoBits[8];
  struct CellGroup {
    uint16_t slotOf[512];  // by the block's place in the group; kNoSlot: an inactive leaf's
    int slots = 0;
    std::unique_ptr<std::atomic<uint8_t>[]> ready;
    std::unique_ptr<std::atomic<uint32_t>[]> box;
    std::unique_ptr<std::atomic<uint64_t>[]> bits;
  };
  ValueSelector() = default;
  const CellGroup& group(const Vec3l& block) const {
    const Vec3l gc{block.x >> 3, block.y >> 3, block.z >> 3};
    return groups_.get(size_t(gc.x + groupDims_.x * (gc.y + groupDims_.y * gc.z)), [&] { return newGroup(gc); });
  }
  std::unique_ptr<CellGroup> newGroup(const Vec3l& gc) const;
  template <class T>
  void computeBlock(const Vec3l& block, const CellGroup& g, int i) const;

  BrickSource* source_ = nullptr;
  int64_t timestep_ = 0;
  const MinMaxGrid* grid_ = nullptr;
  std::shared_ptr<const MinMaxGrid> ownGrid_;  // a grid of its own (build's `grid`), else null
  int brickShift_ = 5;
  CellPredicate cell_;
  BlockedArray<uint8_t> distance_;
  Vec3l nodeDims_{0, 0, 0};
  std::vector<uint8_t> nodeDistance_;
  int64_t activeLeaves_ = 0;
  Vec3l blockDims_{0, 0, 0}, groupDims_{0, 0, 0};
  LazyTable<CellGroup> groups_;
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

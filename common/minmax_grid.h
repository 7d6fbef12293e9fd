// The multi-level min/max grid of one time step (DESIGN.md).
//
// Level 0 holds the leaves: macrocells of 8³ cells whose range covers their 9³ voxels (the
// boundary voxels shared with neighbours included). Along each axis the last leaf also takes
// the remainder of the cell count (so it spans 8 to 15 cells; a volume under 8 cells wide has
// one leaf of that width): this keeps the leaf count at floor(cells/8)³ and the grid within
// its memory budget for every size, where a sliver leaf for a remainder of one cell would
// not (a 66³ volume would need 0.54% instead of 0.37%). Each level above groups 8³ nodes of
// the level below (fewer at the border), the last one ending where its last leaf ends; the
// top level is a single root node. Node boundaries along an axis: i·nodeCells(level), except
// the far end of the last node, which is the volume's cell count (nodeBoundary()).
//
// Ranges cover finite voxel values only (NaN and ±Inf are ignored; a cell with a non-finite
// corner is never intersected). They are conservative: a node's [min, max] contains the range
// of every cell inside it. Leaves are quantised to one byte per bound over the global finite
// range (min rounded down, max rounded up), which is exact for uint8 data and keeps the leaf
// level at 2 bytes per 512 cells (≈0.39% of uint8 voxel bytes); upper levels hold floats.
//
// The leaf level is stored in blocks of 8³ leaves, one per level-1 node (BlockedArray): a
// node whose leaves all have the same bounds is one shared block. A sparse volume in a huge
// box (an OpenVDB grid read in place, mostly background) then holds the leaves of the nodes
// around its active voxels and one pointer per level-1 node, not 2 bytes per leaf of the box;
// the levels above are 1/512 of the leaves and stay plain arrays.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <limits>
#include <memory>
#include <string>
#include <cstdint>
#include <vector>

#include "common/blocked_array.h"
#include "common/error.h"
#include "common/vec.h"

namespace brickray {

class MinMaxGrid {
 public:
  static constexpr int kLeafCells = 8;  // cells per leaf edge
  static constexpr int kBranching = 8;  // children per node edge

  MinMaxGrid() = default;

  // Builds the grid over a dense volume (x fastest, dims voxels). Parallel (oneTBB).
  static MinMaxGrid build(const float* voxels, const Vec3l& dims);

  // The finite range of a set of values (a leaf's 9³ voxels while it is built).
  struct LeafRange {
    float lo = std::numeric_limits<float>::infinity();
    float hi = -std::numeric_limits<float>::infinity();
    bool nonFinite = false;
    bool fractional = false;  // some finite value is not an integer
    void add(float v) {
      if (std::isfinite(v)) {
        lo = std::min(lo, v);
        hi = std::max(hi, v);
        fractional |= std::floor(v) != v;
      } else {
        nonFinite = true;
      }
    }
    void merge(const LeafRange& o) {
      lo = std::min(lo, o.lo);
      hi = std::max(hi, o.hi);
      nonFinite |= o.nonFinite;
      fractional |= o.fractional;
    }
    bool empty() const { return lo > hi; }
  };

  // Streaming construction (ingest, index): slices in any order, each exactly once; the
  // result equals build() over the whole volume bit for bit. Memory: the leaf ranges.
  class Builder {
   public:
    explicit Builder(const Vec3l& dims);
    // Slices [z0, z0 + n), x fastest, n·X·Y values.
    void addSlices(int64_t z0, int64_t n, const float* voxels);
    MinMaxGrid finish();

    // Leaf by leaf instead (a sparse source, whose leaves mostly hold one value): every leaf
    // set to `r`, then the leaves that may hold more set one by one with their exact range.
    // Same grid as addSlices over the same voxels when the ranges are theirs.
    const Vec3l& leafDims() const { return leafDims_; }
    // The voxels of leaf l along each axis: [first, last] (boundaries shared with neighbours;
    // the last leaf takes the remainder).
    void leafVoxels(const Vec3l& l, Vec3l& first, Vec3l& last) const;
    // The leaves along one axis whose voxels meet [v0, v1].
    void leavesMeeting(int axis, int64_t v0, int64_t v1, int64_t& l0, int64_t& l1) const;
    void setAll(const LeafRange& r);
    void setLeaf(const Vec3l& l, const LeafRange& r);

    // The leaf ranges so far: blocks of 8³ leaves (level-1 nodes), allocated when a leaf of
    // theirs is first set; the others hold `base` (setAll's range, else empty).
    struct Ranges {
      Vec3l dims{0, 0, 0}, blockDims{0, 0, 0};
      LeafRange base;
      std::vector<std::unique_ptr<LeafRange[]>> blocks;
      int64_t blockOf(const Vec3l& l) const {
        return (l.x >> 3) + blockDims.x * ((l.y >> 3) + blockDims.y * (l.z >> 3));
      }
      // The leaves of block b: [first, end) along each axis.
      void leavesOf(int64_t b, Vec3l& first, Vec3l& end) const {
        first = {(b % blockDims.x) * 8, ((b / blockDims.x) % blockDims.y) * 8, (b / (blockDims.x * blockDims.y)) * 8};
        end = vmin(first + Vec3l(8, 8, 8), dims);
      }
      LeafRange* block(int64_t b);  // allocated (filled with base) on first use
      LeafRange& at(const Vec3l& l) { return block(blockOf(l))[BlockedArray<uint16_t>::inner(l.x, l.y, l.z)]; }
    };

   private:
    Vec3l dims_, cellDims_, leafDims_;
    Ranges ranges_;
  };

  // A documented little-endian binary form (the store's sidecar):
  //   "BRGRID02" | u32 levels | i64 cellDims[3] | f32 valueMin, valueMax, qLo, qStep |
  //   u8 hasNonFinite, 3 zero bytes | per level i64 dims[3] | leaf (qmin, qmax) bytes |
  //   per upper level (min, max) f32 pairs | u32 CRC-32C of everything before it.
  // deserialize also reads version 1 ("BRGRID01", the same without the checksum) and fails
  // with DATA_LOSS on a checksum mismatch.
  std::vector<uint8_t> serialize() const;
  static Result<MinMaxGrid> deserialize(const std::vector<uint8_t>& bytes, const std::string& where);

  // Number of levels; 0 when the volume has no cell (a dimension of 1 voxel).
  int levelCount() const { return int(levelDims_.size()); }
  const Vec3l& levelDims(int level) const { return levelDims_[size_t(level)]; }
  static constexpr int kMaxLevels = 20;  // 8^20 cells per edge: beyond any volume, within int64

  // Cells per node edge at a level: 8^(level+1) (the last node along an axis may differ).
  int64_t nodeCells(int level) const { return nodeCells_[level]; }
  // First cell of node i along an axis (i == levelDims(level)[axis] gives the far end).
  int64_t nodeBoundary(int level, int axis, int64_t i) const {
    return i >= levelDims_[size_t(level)][axis] ? cellDims_[axis] : i * nodeCells_[level];
  }
  // The cells of node n: [nodeFirstCell, nodeEndCell) along each axis.
  Vec3l nodeFirstCell(int level, const Vec3l& n) const {
    return {nodeBoundary(level, 0, n.x), nodeBoundary(level, 1, n.y), nodeBoundary(level, 2, n.z)};
  }
  Vec3l nodeEndCell(int level, const Vec3l& n) const {
    return {nodeBoundary(level, 0, n.x + 1), nodeBoundary(level, 1, n.y + 1), nodeBoundary(level, 2, n.z + 1)};
  }
  const Vec3l& cellDims() const { return cellDims_; }

  // Conservative range of node n at a level. An empty node (no finite voxel) has min > max.
  float nodeMin(int level, const Vec3l& n) const;
  float nodeMax(int level, const Vec3l& n) const;

  // Leaf l directly: its quantised bounds (monotone in the bound, 0..255; the minimum in the
  // low byte, the maximum in the high byte) and the bounds they stand for (nodeMin/nodeMax at
  // level 0). An empty leaf has codes (255, 0).
  uint16_t leafCode(const Vec3l& l) const { return leaf_(l); }
  static uint8_t codeMin(uint16_t c) { return uint8_t(c & 255); }
  static uint8_t codeMax(uint16_t c) { return uint8_t(c >> 8); }
  float leafBound(uint8_t code) const { return dequant(code); }
  // All leaf codes, in blocks of 8³ leaves: block b is level-1 node b (the same dims).
  const BlockedArray<uint16_t>& leafCodes() const { return leaf_; }

  // True when the range of node n may contain one of the values.
  bool mayContainAny(int level, const Vec3l& n, const float* values, int count) const {
    float lo, hi;
    if (level == 0) {
      const uint16_t c = leaf_(n);
      lo = dequant(codeMin(c));
      hi = dequant(codeMax(c));
    } else {
      const int64_t idx = index(level, n);
      const auto& u = upper_[size_t(level - 1)];
      lo = u[size_t(2 * idx)];
      hi = u[size_t(2 * idx + 1)];
    }
    for (int i = 0; i < count; ++i)
      if (lo <= values[i] && values[i] <= hi) return true;
    return false;
  }

  // True when some voxel is NaN or ±Inf (the render core then checks cell corners for it).
  bool hasNonFinite() const { return hasNonFinite_; }

  // The grid with every node's range widened to the union of its own and its 26 neighbours'
  // at the same level: a range of every value a filter wider than a cell can reconstruct in the
  // node (the tricubic filters read the voxels one beyond the cell, and one node is at least
  // 8 cells wide).
  MinMaxGrid dilated() const;

  // Global finite value range; min > max when the volume holds no finite value.
  float valueMin() const { return valueMin_; }
  float valueMax() const { return valueMax_; }

  // Bytes held by the grid's node data (what --stats reports and the budget limits).
  size_t bytes() const;
  int64_t nodeCount() const;

 private:
  // Leaf bound of quantised value q; monotone in q, dequant(255) >= valueMax().
  float dequant(uint8_t q) const { return qLo_ + float(q) * qStep_; }

  static void finishLeaves(MinMaxGrid& g, const Vec3l& leafDims, Builder::Ranges&& leafRanges);
  uint16_t quantise(const LeafRange& r, double inv) const;  // inv = 1 / qStep_ (0 when it is 0)

  int64_t index(int level, const Vec3l& n) const {
    const Vec3l& d = levelDims_[size_t(level)];
    return n.x + d.x * (n.y + d.y * n.z);
  }

  Vec3l cellDims_{0, 0, 0};
  int64_t nodeCells_[kMaxLevels] = {};
  std::vector<Vec3l> levelDims_;
  float valueMin_ = 0, valueMax_ = -1;
  bool hasNonFinite_ = false;
  float qLo_ = 0, qStep_ = 0;  // leaf quantisation: value = qLo_ + q * qStep_
  BlockedArray<uint16_t> leaf_;              // qmin | qmax << 8 per leaf
  std::vector<std::vector<float>> upper_;    // (min, max) per node, levels 1..top
};

}  // namespace brickray

#include "common/minmax_grid.h"

#include <tbb/parallel_for.h>
#include <tbb/parallel_reduce.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

namespace brickray {

namespace {

struct Range {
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
  void merge(const Range& o) {
    lo = std::min(lo, o.lo);
    hi = std::max(hi, o.hi);
    nonFinite |= o.nonFinite;
    fractional |= o.fractional;
  }
  bool empty() const { return lo > hi; }
};

int64_t ceilDiv(int64_t a, int64_t b) { return (a + b - 1) / b; }

}  // namespace

MinMaxGrid MinMaxGrid::build(const float* voxels, const Vec3l& dims) {
  MinMaxGrid g;
  g.cellDims_ = {std::max<int64_t>(dims.x - 1, 0), std::max<int64_t>(dims.y - 1, 0),
                 std::max<int64_t>(dims.z - 1, 0)};
  if (g.cellDims_.x == 0 || g.cellDims_.y == 0 || g.cellDims_.z == 0) return g;
  g.nodeCells_[0] = kLeafCells;
  for (int l = 1; l < kMaxLevels; ++l) g.nodeCells_[l] = g.nodeCells_[l - 1] * kBranching;

  auto leafCount1 = [](int64_t cells) { return std::max<int64_t>(1, cells / kLeafCells); };
  const Vec3l leafDims{leafCount1(g.cellDims_.x), leafCount1(g.cellDims_.y), leafCount1(g.cellDims_.z)};
  const int64_t leafCount = leafDims.x * leafDims.y * leafDims.z;

  // Leaf ranges in float, one z-slab of leaves per task.
  std::vector<Range> leafRanges(static_cast<size_t>(leafCount));
  tbb::parallel_for(int64_t(0), leafDims.z, [&](int64_t lz) {
    for (int64_t ly = 0; ly < leafDims.y; ++ly)
      for (int64_t lx = 0; lx < leafDims.x; ++lx) {
        Range r;
        const int64_t x0 = lx * kLeafCells, y0 = ly * kLeafCells, z0 = lz * kLeafCells;
        // The last leaf along an axis runs to the last voxel (it absorbs the remainder).
        const int64_t x1 = lx + 1 == leafDims.x ? dims.x - 1 : x0 + kLeafCells;
        const int64_t y1 = ly + 1 == leafDims.y ? dims.y - 1 : y0 + kLeafCells;
        const int64_t z1 = lz + 1 == leafDims.z ? dims.z - 1 : z0 + kLeafCells;
        for (int64_t z = z0; z <= z1; ++z)
          for (int64_t y = y0; y <= y1; ++y) {
            const float* row = voxels + dims.x * (y + dims.y * z);
            for (int64_t x = x0; x <= x1; ++x) r.add(row[x]);
          }
        leafRanges[size_t(lx + leafDims.x * (ly + leafDims.y * lz))] = r;
      }
  });

  Range global;
  for (const Range& r : leafRanges) global.merge(r);
  g.valueMin_ = global.lo;
  g.valueMax_ = global.hi;
  g.hasNonFinite_ = global.nonFinite;

  // Quantisation: value(q) = lo + q·step in float. step is nudged up until value(255) >= hi,
  // so every finite value has a q at or above it; bounds are then rounded outward against the
  // very function the queries use, which makes the leaf ranges conservative bit for bit.
  const float lo = global.empty() ? 0.0f : global.lo;
  const float hi = global.empty() ? 0.0f : global.hi;
  g.qLo_ = lo;
  g.qStep_ = hi > lo ? float((double(hi) - double(lo)) / 255.0) : 0.0f;
  // Integer data spanning at most 256 values (all uint8 data) quantises with step 1: exact.
  // (Every value must be an integer: float data in [0, 1] needs the fine step.)
  if (hi > lo && double(hi) - double(lo) <= 255.0 && !global.fractional) g.qStep_ = 1.0f;
  while (g.dequant(255) < hi) g.qStep_ = std::nextafter(g.qStep_, std::numeric_limits<float>::infinity());

  g.leaf_.resize(size_t(2 * leafCount));
  const double inv = g.qStep_ > 0 ? 1.0 / double(g.qStep_) : 0.0;
  for (int64_t i = 0; i < leafCount; ++i) {
    const Range& r = leafRanges[size_t(i)];
    int qmin = 255, qmax = 0;  // empty leaf: min > max (never contains a value unless lo == hi)
    if (!r.empty()) {
      qmin = std::clamp(int(std::floor((double(r.lo) - lo) * inv)), 0, 255);
      qmax = std::clamp(int(std::ceil((double(r.hi) - lo) * inv)), 0, 255);
      while (qmin > 0 && g.dequant(uint8_t(qmin)) > r.lo) --qmin;
      while (qmax < 255 && g.dequant(uint8_t(qmax)) < r.hi) ++qmax;
    }
    g.leaf_[size_t(2 * i)] = uint8_t(qmin);
    g.leaf_[size_t(2 * i + 1)] = uint8_t(qmax);
  }
  g.levelDims_.push_back(leafDims);

  // Upper levels from the (dequantised, hence conservative) ranges of their children.
  std::vector<Range> below = std::move(leafRanges);
  for (int64_t i = 0; i < leafCount; ++i) {
    if (!below[size_t(i)].empty()) {
      below[size_t(i)].lo = g.dequant(g.leaf_[size_t(2 * i)]);
      below[size_t(i)].hi = g.dequant(g.leaf_[size_t(2 * i + 1)]);
    }
  }
  Vec3l belowDims = leafDims;
  while (belowDims.x > 1 || belowDims.y > 1 || belowDims.z > 1) {
    const Vec3l d{ceilDiv(belowDims.x, kBranching), ceilDiv(belowDims.y, kBranching),
                  ceilDiv(belowDims.z, kBranching)};
    std::vector<Range> level(static_cast<size_t>(d.x * d.y * d.z));
    for (int64_t z = 0; z < belowDims.z; ++z)
      for (int64_t y = 0; y < belowDims.y; ++y)
        for (int64_t x = 0; x < belowDims.x; ++x)
          level[size_t(x / kBranching + d.x * (y / kBranching + d.y * (z / kBranching)))].merge(
              below[size_t(x + belowDims.x * (y + belowDims.y * z))]);
    std::vector<float> packed(2 * level.size());
    for (size_t i = 0; i < level.size(); ++i) {
      packed[2 * i] = level[i].lo;
      packed[2 * i + 1] = level[i].hi;
    }
    g.upper_.push_back(std::move(packed));
    g.levelDims_.push_back(d);
    below = std::move(level);
    belowDims = d;
  }
  return g;
}

float MinMaxGrid::nodeMin(int level, const Vec3l& n) const {
  const int64_t idx = index(level, n);
  return level == 0 ? dequant(leaf_[size_t(2 * idx)]) : upper_[size_t(level - 1)][size_t(2 * idx)];
}

float MinMaxGrid::nodeMax(int level, const Vec3l& n) const {
  const int64_t idx = index(level, n);
  return level == 0 ? dequant(leaf_[size_t(2 * idx + 1)]) : upper_[size_t(level - 1)][size_t(2 * idx + 1)];
}

size_t MinMaxGrid::bytes() const {
  size_t b = leaf_.size() * sizeof(uint8_t) + sizeof(qLo_) + sizeof(qStep_);
  for (const auto& u : upper_) b += u.size() * sizeof(float);
  return b;
}

int64_t MinMaxGrid::nodeCount() const {
  int64_t n = 0;
  for (const auto& d : levelDims_) n += d.x * d.y * d.z;
  return n;
}

}  // namespace brickray

#include "common/minmax_grid.h"

#include "common/crc32c.h"

#include <tbb/parallel_for.h>
#include <tbb/parallel_reduce.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <utility>

namespace brickray {

namespace {

using Range = MinMaxGrid::LeafRange;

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

  finishLeaves(g, leafDims, std::move(leafRanges));
  return g;
}

MinMaxGrid::Builder::Builder(const Vec3l& dims) : dims_(dims) {
  cellDims_ = {std::max<int64_t>(dims.x - 1, 0), std::max<int64_t>(dims.y - 1, 0), std::max<int64_t>(dims.z - 1, 0)};
  auto leafCount1 = [](int64_t cells) { return std::max<int64_t>(1, cells / kLeafCells); };
  leafDims_ = {leafCount1(cellDims_.x), leafCount1(cellDims_.y), leafCount1(cellDims_.z)};
  if (cellDims_.x > 0 && cellDims_.y > 0 && cellDims_.z > 0) ranges_.resize(size_t(leafDims_.x * leafDims_.y * leafDims_.z));
}

void MinMaxGrid::Builder::addSlices(int64_t z0, int64_t n, const float* voxels) {
  if (ranges_.empty()) return;
  // Voxel v of an axis lies in leaf min(v / 8, L − 1), and also in the leaf before when it is
  // that leaf's far boundary (v = 8·l): leaves share their boundary voxels.
  auto leavesOf = [](int64_t v, int64_t L, int64_t out[2]) {
    int c = 0;
    const int64_t l = std::min(v / kLeafCells, L - 1);
    out[c++] = l;
    if (l >= 1 && v == l * kLeafCells) out[c++] = l - 1;
    return c;
  };
  const Vec3l& d = dims_;
  std::vector<LeafRange> rowRanges(size_t(leafDims_.x));
  for (int64_t k = 0; k < n; ++k) {
    int64_t lz[2];
    const int nz = leavesOf(z0 + k, leafDims_.z, lz);
    for (int64_t y = 0; y < d.y; ++y) {
      int64_t ly[2];
      const int ny = leavesOf(y, leafDims_.y, ly);
      const float* row = voxels + size_t((k * d.y + y) * d.x);
      // Each x-leaf's range over this row (boundary voxels go to both neighbours).
      for (int64_t lx = 0; lx < leafDims_.x; ++lx) {
        LeafRange r;
        const int64_t x0 = lx * kLeafCells, x1 = lx + 1 == leafDims_.x ? d.x - 1 : x0 + kLeafCells;
        for (int64_t x = x0; x <= x1; ++x) r.add(row[x]);
        rowRanges[size_t(lx)] = r;
      }
      for (int iz = 0; iz < nz; ++iz)
        for (int iy = 0; iy < ny; ++iy) {
          LeafRange* dst = &ranges_[size_t(leafDims_.x * (ly[iy] + leafDims_.y * lz[iz]))];
          for (int64_t lx = 0; lx < leafDims_.x; ++lx) dst[lx].merge(rowRanges[size_t(lx)]);
        }
    }
  }
}

void MinMaxGrid::Builder::leafVoxels(const Vec3l& l, Vec3l& first, Vec3l& last) const {
  for (int a = 0; a < 3; ++a) {
    first[a] = l[a] * kLeafCells;
    last[a] = l[a] + 1 == leafDims_[a] ? dims_[a] - 1 : first[a] + kLeafCells;
  }
}

void MinMaxGrid::Builder::leavesMeeting(int axis, int64_t v0, int64_t v1, int64_t& l0, int64_t& l1) const {
  // Leaf l holds voxels [8l, 8l + 8] (the last one to the end): it meets [v0, v1] from
  // l = ceil((v0 − 8) / 8) to l = v1 / 8.
  const int64_t L = leafDims_[axis];
  l0 = v0 <= 0 ? 0 : std::min((v0 - 1) / kLeafCells, L - 1);
  l1 = std::min(std::max<int64_t>(v1, 0) / kLeafCells, L - 1);
}

void MinMaxGrid::Builder::setAll(const LeafRange& r) { std::fill(ranges_.begin(), ranges_.end(), r); }

void MinMaxGrid::Builder::setLeaf(const Vec3l& l, const LeafRange& r) {
  if (!ranges_.empty()) ranges_[size_t(l.x + leafDims_.x * (l.y + leafDims_.y * l.z))] = r;
}

MinMaxGrid MinMaxGrid::Builder::finish() {
  MinMaxGrid g;
  g.cellDims_ = cellDims_;
  if (ranges_.empty()) return g;
  g.nodeCells_[0] = kLeafCells;
  for (int l = 1; l < kMaxLevels; ++l) g.nodeCells_[l] = g.nodeCells_[l - 1] * kBranching;
  finishLeaves(g, leafDims_, std::move(ranges_));
  return g;
}

// Global range, quantisation of the leaves and the upper levels, from the leaves' float ranges
// (shared by build() and the streaming Builder, so both give the same grid bit for bit).
void MinMaxGrid::finishLeaves(MinMaxGrid& g, const Vec3l& leafDims, std::vector<LeafRange>&& leafRanges) {
  const int64_t leafCount = int64_t(leafRanges.size());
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
}

float MinMaxGrid::nodeMin(int level, const Vec3l& n) const {
  const int64_t idx = index(level, n);
  return level == 0 ? dequant(leaf_[size_t(2 * idx)]) : upper_[size_t(level - 1)][size_t(2 * idx)];
}

float MinMaxGrid::nodeMax(int level, const Vec3l& n) const {
  const int64_t idx = index(level, n);
  return level == 0 ? dequant(leaf_[size_t(2 * idx + 1)]) : upper_[size_t(level - 1)][size_t(2 * idx + 1)];
}

MinMaxGrid MinMaxGrid::dilated() const {
  MinMaxGrid g = *this;
  for (int l = 0; l < levelCount(); ++l) {
    const Vec3l& d = levelDims_[size_t(l)];
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          // Leaf codes are monotone in their values: the union of ranges is the min of the
          // minimum codes and the max of the maximum codes (empty nodes never win either).
          float lo = std::numeric_limits<float>::infinity(), hi = -lo;
          uint8_t qlo = 255, qhi = 0;
          for (int64_t dz = std::max<int64_t>(z - 1, 0); dz <= std::min(z + 1, d.z - 1); ++dz)
            for (int64_t dy = std::max<int64_t>(y - 1, 0); dy <= std::min(y + 1, d.y - 1); ++dy)
              for (int64_t dx = std::max<int64_t>(x - 1, 0); dx <= std::min(x + 1, d.x - 1); ++dx) {
                const int64_t m = index(l, {dx, dy, dz});
                if (l == 0) {
                  qlo = std::min(qlo, leaf_[size_t(2 * m)]);
                  qhi = std::max(qhi, leaf_[size_t(2 * m + 1)]);
                } else {
                  lo = std::min(lo, upper_[size_t(l - 1)][size_t(2 * m)]);
                  hi = std::max(hi, upper_[size_t(l - 1)][size_t(2 * m + 1)]);
                }
              }
          const int64_t i = index(l, {x, y, z});
          if (l == 0) {
            g.leaf_[size_t(2 * i)] = qlo;
            g.leaf_[size_t(2 * i + 1)] = qhi;
          } else {
            g.upper_[size_t(l - 1)][size_t(2 * i)] = lo;
            g.upper_[size_t(l - 1)][size_t(2 * i + 1)] = hi;
          }
        }
  }
  return g;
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

namespace brickray {

namespace {

template <class T>
void put(std::vector<uint8_t>& out, T v) {
  uint8_t b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));  // little-endian hosts only (checked in deserialize too)
  out.insert(out.end(), b, b + sizeof(T));
}

}  // namespace

std::vector<uint8_t> MinMaxGrid::serialize() const {
  const char magic[8] = {'B', 'R', 'G', 'R', 'I', 'D', '0', '2'};
  std::vector<uint8_t> out(magic, magic + 8);
  out.reserve(bytes() + 64 + 24 * levelDims_.size());
  put<uint32_t>(out, uint32_t(levelDims_.size()));
  for (int a = 0; a < 3; ++a) put<int64_t>(out, cellDims_[a]);
  put<float>(out, valueMin_);
  put<float>(out, valueMax_);
  put<float>(out, qLo_);
  put<float>(out, qStep_);
  out.push_back(hasNonFinite_ ? 1 : 0);
  out.insert(out.end(), 3, 0);
  for (const Vec3l& d : levelDims_)
    for (int a = 0; a < 3; ++a) put<int64_t>(out, d[a]);
  out.insert(out.end(), leaf_.begin(), leaf_.end());
  for (const auto& u : upper_)
    for (float f : u) put<float>(out, f);
  put<uint32_t>(out, crc32c(out.data(), out.size()));
  return out;
}

Result<MinMaxGrid> MinMaxGrid::deserialize(const std::vector<uint8_t>& b, const std::string& where) {
  // Version 2 ends with the CRC-32C of everything before it; version 1 (older stores) has none.
  const bool v1 = b.size() >= 8 && std::memcmp(b.data(), "BRGRID01", 8) == 0;
  const bool v2 = b.size() >= 8 && std::memcmp(b.data(), "BRGRID02", 8) == 0;
  if (!v1 && !v2) return dataLoss(where + ": not a brickray grid (bad magic)");
  size_t end = b.size();
  if (v2) {
    if (end < 12) return dataLoss(where + ": truncated");
    end -= 4;
    uint32_t stored;
    std::memcpy(&stored, b.data() + end, 4);
    if (crc32c(b.data(), end) != stored)
      return dataLoss(where + ": checksum mismatch (the grid is corrupt; `brickray index` rewrites a store's grids)");
  }
  size_t pos = 8;
  auto take = [&](void* dst, size_t n) {
    if (pos + n > end) return false;
    std::memcpy(dst, b.data() + pos, n);
    pos += n;
    return true;
  };
  MinMaxGrid g;
  uint32_t levels = 0;
  uint8_t flags[4];
  bool ok = take(&levels, 4);
  for (int a = 0; a < 3; ++a) ok = ok && take(&g.cellDims_[a], 8);
  ok = ok && take(&g.valueMin_, 4) && take(&g.valueMax_, 4) && take(&g.qLo_, 4) && take(&g.qStep_, 4) && take(flags, 4);
  if (!ok || levels > uint32_t(kMaxLevels)) return dataLoss(where + ": truncated or corrupt header");
  g.hasNonFinite_ = flags[0] != 0;
  g.nodeCells_[0] = kLeafCells;
  for (int l = 1; l < kMaxLevels; ++l) g.nodeCells_[l] = g.nodeCells_[l - 1] * kBranching;
  for (uint32_t l = 0; l < levels; ++l) {
    Vec3l d;
    for (int a = 0; a < 3; ++a)
      if (!take(&d[a], 8) || d[a] < 1 || d[a] > (int64_t(1) << 40)) return dataLoss(where + ": corrupt level dimensions");
    g.levelDims_.push_back(d);
  }
  // A level's (min, max) pairs, if the bytes left hold them: sizes are checked before anything
  // is allocated (each dimension may be up to 2^40, so the product may overflow).
  auto pairsLeft = [&](const Vec3l& d, size_t pairBytes) -> size_t {
    const uint64_t limit = (end - pos) / pairBytes;
    uint64_t n = 1;
    for (int a = 0; a < 3; ++a) {
      if (uint64_t(d[a]) > limit / n) return 0;
      n *= uint64_t(d[a]);
    }
    return size_t(n);
  };
  if (levels > 0) {
    const size_t leaves = pairsLeft(g.levelDims_[0], 2);
    if (leaves == 0) return dataLoss(where + ": truncated leaf level");
    g.leaf_.resize(2 * leaves);
    if (!take(g.leaf_.data(), g.leaf_.size())) return dataLoss(where + ": truncated leaf level");
    for (uint32_t l = 1; l < levels; ++l) {
      const size_t nodes = pairsLeft(g.levelDims_[l], 8);
      if (nodes == 0) return dataLoss(where + ": truncated level " + std::to_string(l));
      std::vector<float> u(2 * nodes);
      if (!take(u.data(), u.size() * 4)) return dataLoss(where + ": truncated level " + std::to_string(l));
      g.upper_.push_back(std::move(u));
    }
  }
  if (pos != end) return dataLoss(where + ": " + std::to_string(end - pos) + " bytes of trailing data");
  return g;
}

}  // namespace brickray

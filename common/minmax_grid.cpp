#include "common/minmax_grid.h"

#include "common/crc32c.h"

#include <tbb/parallel_for.h>
#include <tbb/parallel_reduce.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <utility>

namespace brickray {

namespace {

using Range = MinMaxGrid::LeafRange;

int64_t ceilDiv(int64_t a, int64_t b) { return (a + b - 1) / b; }

Vec3l leafDimsOf(const Vec3l& cellDims) {
  auto leafCount1 = [](int64_t cells) { return std::max<int64_t>(1, cells / MinMaxGrid::kLeafCells); };
  return {leafCount1(cellDims.x), leafCount1(cellDims.y), leafCount1(cellDims.z)};
}

MinMaxGrid::Builder::Ranges rangesOver(const Vec3l& leafDims) {
  MinMaxGrid::Builder::Ranges r;
  r.dims = leafDims;
  r.blockDims = {ceilDiv(leafDims.x, 8), ceilDiv(leafDims.y, 8), ceilDiv(leafDims.z, 8)};
  r.blocks.resize(size_t(r.blockDims.x * r.blockDims.y * r.blockDims.z));
  return r;
}

}  // namespace

MinMaxGrid::LeafRange* MinMaxGrid::Builder::Ranges::block(int64_t b) {
  auto& p = blocks[size_t(b)];
  if (!p) {
    p.reset(new LeafRange[size_t(BlockedArray<uint16_t>::kElements)]);
    std::fill_n(p.get(), BlockedArray<uint16_t>::kElements, base);
  }
  return p.get();
}

MinMaxGrid MinMaxGrid::build(const float* voxels, const Vec3l& dims) {
  MinMaxGrid g;
  g.cellDims_ = {std::max<int64_t>(dims.x - 1, 0), std::max<int64_t>(dims.y - 1, 0),
                 std::max<int64_t>(dims.z - 1, 0)};
  if (g.cellDims_.x == 0 || g.cellDims_.y == 0 || g.cellDims_.z == 0) return g;
  g.nodeCells_[0] = kLeafCells;
  for (int l = 1; l < kMaxLevels; ++l) g.nodeCells_[l] = g.nodeCells_[l - 1] * kBranching;

  const Vec3l leafDims = leafDimsOf(g.cellDims_);
  // Leaf ranges in float, one block of 8³ leaves per task.
  Builder::Ranges ranges = rangesOver(leafDims);
  tbb::parallel_for(int64_t(0), int64_t(ranges.blocks.size()), [&](int64_t b) {
    Vec3l f, e;
    ranges.leavesOf(b, f, e);
    LeafRange* block = ranges.block(b);
    for (int64_t lz = f.z; lz < e.z; ++lz)
      for (int64_t ly = f.y; ly < e.y; ++ly)
        for (int64_t lx = f.x; lx < e.x; ++lx) {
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
          block[BlockedArray<uint16_t>::inner(lx, ly, lz)] = r;
        }
  });

  finishLeaves(g, leafDims, std::move(ranges));
  return g;
}

MinMaxGrid::Builder::Builder(const Vec3l& dims) : dims_(dims) {
  cellDims_ = {std::max<int64_t>(dims.x - 1, 0), std::max<int64_t>(dims.y - 1, 0), std::max<int64_t>(dims.z - 1, 0)};
  leafDims_ = leafDimsOf(cellDims_);
  if (cellDims_.x > 0 && cellDims_.y > 0 && cellDims_.z > 0) ranges_ = rangesOver(leafDims_);
}

void MinMaxGrid::Builder::addSlices(int64_t z0, int64_t n, const float* voxels) {
  if (ranges_.blocks.empty()) return;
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
        for (int iy = 0; iy < ny; ++iy)
          for (int64_t bx = 0; bx < ranges_.blockDims.x; ++bx) {
            LeafRange* dst = ranges_.block(ranges_.blockOf({bx * 8, ly[iy], lz[iz]}));
            const int rowStart = BlockedArray<uint16_t>::inner(0, ly[iy], lz[iz]);
            for (int64_t lx = bx * 8; lx < std::min(bx * 8 + 8, leafDims_.x); ++lx)
              dst[rowStart + int(lx - bx * 8)].merge(rowRanges[size_t(lx)]);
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

void MinMaxGrid::Builder::setAll(const LeafRange& r) {
  ranges_.base = r;
  for (auto& b : ranges_.blocks) b.reset();
}

void MinMaxGrid::Builder::setLeaf(const Vec3l& l, const LeafRange& r) {
  if (!ranges_.blocks.empty()) ranges_.at(l) = r;
}

MinMaxGrid MinMaxGrid::Builder::finish() {
  MinMaxGrid g;
  g.cellDims_ = cellDims_;
  if (ranges_.blocks.empty()) return g;
  g.nodeCells_[0] = kLeafCells;
  for (int l = 1; l < kMaxLevels; ++l) g.nodeCells_[l] = g.nodeCells_[l - 1] * kBranching;
  finishLeaves(g, leafDims_, std::move(ranges_));
  return g;
}

uint16_t MinMaxGrid::quantise(const LeafRange& r, double inv) const {
  int qmin = 255, qmax = 0;  // empty leaf: min > max (never contains a value unless lo == hi)
  if (!r.empty()) {
    qmin = std::clamp(int(std::floor((double(r.lo) - qLo_) * inv)), 0, 255);
    qmax = std::clamp(int(std::ceil((double(r.hi) - qLo_) * inv)), 0, 255);
    while (qmin > 0 && dequant(uint8_t(qmin)) > r.lo) --qmin;
    while (qmax < 255 && dequant(uint8_t(qmax)) < r.hi) ++qmax;
  }
  return uint16_t(qmin | qmax << 8);
}

// Global range, quantisation of the leaves and the upper levels, from the leaves' float ranges
// (shared by build() and the streaming Builder, so both give the same grid bit for bit).
void MinMaxGrid::finishLeaves(MinMaxGrid& g, const Vec3l& leafDims, Builder::Ranges&& ranges) {
  const Vec3l& bd = ranges.blockDims;
  const int64_t blocks = bd.x * bd.y * bd.z;
  Range global;
  bool baseShown = false;
  for (int64_t b = 0; b < blocks; ++b) {
    const LeafRange* r = ranges.blocks[size_t(b)].get();
    if (!r) {
      baseShown = true;
      continue;
    }
    Vec3l f, e;
    ranges.leavesOf(b, f, e);
    for (int64_t z = f.z; z < e.z; ++z)
      for (int64_t y = f.y; y < e.y; ++y)
        for (int64_t x = f.x; x < e.x; ++x) global.merge(r[BlockedArray<uint16_t>::inner(x, y, z)]);
  }
  if (baseShown) global.merge(ranges.base);
  // A zero bound is +0 whichever sign its voxels had: min/max keep the first of equal values,
  // and the merge order (block by block, base last) differs between a dense and a sparse
  // build of the same voxels.
  if (global.lo == 0.0f) global.lo = 0.0f;
  if (global.hi == 0.0f) global.hi = 0.0f;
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

  const double inv = g.qStep_ > 0 ? 1.0 / double(g.qStep_) : 0.0;
  const uint16_t baseCode = g.quantise(ranges.base, inv);
  g.leaf_ = BlockedArray<uint16_t>(leafDims, baseCode);
  g.leaf_.fillBlocks([&](const Vec3l& bc, uint16_t* out) {
    const LeafRange* r = ranges.blocks[size_t(g.leaf_.blockIndex(bc))].get();
    for (int64_t i = 0; i < BlockedArray<uint16_t>::kElements; ++i) out[i] = r ? g.quantise(r[i], inv) : baseCode;
  });
  g.levelDims_.push_back(leafDims);

  // Level 1 (a node per block of leaves) from the dequantised, hence conservative, ranges of
  // its leaves; the levels above from theirs.
  auto dequantised = [&](uint16_t c) {  // of a non-empty leaf (empty ones add nothing)
    Range r;
    r.lo = g.dequant(codeMin(c));
    r.hi = g.dequant(codeMax(c));
    return r;
  };
  std::vector<Range> below(static_cast<size_t>(blocks));
  tbb::this_task_arena::isolate([&] { tbb::parallel_for(int64_t(0), blocks, [&](int64_t b) {
    const LeafRange* r = ranges.blocks[size_t(b)].get();
    Range n;
    if (!r) {
      if (!ranges.base.empty()) n = dequantised(g.leaf_.uniformValue(b));
    } else {
      Vec3l f, e;
      ranges.leavesOf(b, f, e);
      for (int64_t z = f.z; z < e.z; ++z)
        for (int64_t y = f.y; y < e.y; ++y)
          for (int64_t x = f.x; x < e.x; ++x)
            if (!r[BlockedArray<uint16_t>::inner(x, y, z)].empty())
              n.merge(dequantised(g.leaf_.inBlock(b, x - f.x, y - f.y, z - f.z)));
    }
    below[size_t(b)] = n;
  }); });  // isolated, as fillBlocks
  ranges.blocks.clear();
  auto pack = [&](const std::vector<Range>& level, const Vec3l& d) {
    std::vector<float> packed(2 * level.size());
    for (size_t i = 0; i < level.size(); ++i) {
      packed[2 * i] = level[i].lo;
      packed[2 * i + 1] = level[i].hi;
    }
    g.upper_.push_back(std::move(packed));
    g.levelDims_.push_back(d);
  };
  Vec3l belowDims = leafDims;
  if (belowDims.x > 1 || belowDims.y > 1 || belowDims.z > 1) {
    pack(below, bd);
    belowDims = bd;
  }
  while (belowDims.x > 1 || belowDims.y > 1 || belowDims.z > 1) {
    const Vec3l d{ceilDiv(belowDims.x, kBranching), ceilDiv(belowDims.y, kBranching),
                  ceilDiv(belowDims.z, kBranching)};
    std::vector<Range> level(static_cast<size_t>(d.x * d.y * d.z));
    for (int64_t z = 0; z < belowDims.z; ++z)
      for (int64_t y = 0; y < belowDims.y; ++y)
        for (int64_t x = 0; x < belowDims.x; ++x)
          level[size_t(x / kBranching + d.x * (y / kBranching + d.y * (z / kBranching)))].merge(
              below[size_t(x + belowDims.x * (y + belowDims.y * z))]);
    pack(level, d);
    below = std::move(level);
    belowDims = d;
  }
}

float MinMaxGrid::nodeMin(int level, const Vec3l& n) const {
  return level == 0 ? dequant(codeMin(leaf_(n))) : upper_[size_t(level - 1)][size_t(2 * index(level, n))];
}

float MinMaxGrid::nodeMax(int level, const Vec3l& n) const {
  return level == 0 ? dequant(codeMax(leaf_(n))) : upper_[size_t(level - 1)][size_t(2 * index(level, n) + 1)];
}

MinMaxGrid MinMaxGrid::dilated() const {
  if (levelCount() == 0) return *this;
  // Everything but the leaves, which are all replaced (not copied first: no second copy of
  // them is held while they are dilated).
  MinMaxGrid g;
  g.cellDims_ = cellDims_;
  std::copy(std::begin(nodeCells_), std::end(nodeCells_), std::begin(g.nodeCells_));
  g.levelDims_ = levelDims_;
  g.valueMin_ = valueMin_;
  g.valueMax_ = valueMax_;
  g.hasNonFinite_ = hasNonFinite_;
  g.qLo_ = qLo_;
  g.qStep_ = qStep_;
  g.upper_ = upper_;
  // Leaves, block by block: leaf codes are monotone in their values, so the union of ranges is
  // the min of the minimum codes and the max of the maximum codes (empty leaves never win
  // either). A shared block whose 26 neighbours are shared blocks of the same codes stays so.
  const Vec3l& ld = levelDims_[0];
  const BlockedArray<uint16_t>& codes = leaf_;
  g.leaf_ = BlockedArray<uint16_t>(ld, 0);
  g.leaf_.fillBlocks([&](const Vec3l& bc, uint16_t* out) {
    const uint16_t c0 = codes.uniformValue(codes.blockIndex(bc));
    bool same = true;
    for (int64_t z = std::max<int64_t>(bc.z - 1, 0); same && z <= std::min(bc.z + 1, codes.blockDims().z - 1); ++z)
      for (int64_t y = std::max<int64_t>(bc.y - 1, 0); same && y <= std::min(bc.y + 1, codes.blockDims().y - 1); ++y)
        for (int64_t x = std::max<int64_t>(bc.x - 1, 0); same && x <= std::min(bc.x + 1, codes.blockDims().x - 1); ++x) {
          const int64_t b = codes.blockIndex({x, y, z});
          same = codes.uniform(b) && codes.uniformValue(b) == c0;
        }
    if (same) {
      std::fill_n(out, BlockedArray<uint16_t>::kElements, c0);
      return;
    }
    const Vec3l e = codes.blockExtent(bc);
    for (int64_t iz = 0; iz < e.z; ++iz)
      for (int64_t iy = 0; iy < e.y; ++iy)
        for (int64_t ix = 0; ix < e.x; ++ix) {
          const Vec3l l{bc.x * 8 + ix, bc.y * 8 + iy, bc.z * 8 + iz};
          uint8_t qlo = 255, qhi = 0;
          for (int64_t dz = std::max<int64_t>(l.z - 1, 0); dz <= std::min(l.z + 1, ld.z - 1); ++dz)
            for (int64_t dy = std::max<int64_t>(l.y - 1, 0); dy <= std::min(l.y + 1, ld.y - 1); ++dy)
              for (int64_t dx = std::max<int64_t>(l.x - 1, 0); dx <= std::min(l.x + 1, ld.x - 1); ++dx) {
                const uint16_t c = codes(dx, dy, dz);
                qlo = std::min(qlo, codeMin(c));
                qhi = std::max(qhi, codeMax(c));
              }
          out[BlockedArray<uint16_t>::inner(ix, iy, iz)] = uint16_t(qlo | qhi << 8);
        }
  });
  for (int l = 1; l < levelCount(); ++l) {
    const Vec3l& d = levelDims_[size_t(l)];
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          float lo = std::numeric_limits<float>::infinity(), hi = -lo;
          for (int64_t dz = std::max<int64_t>(z - 1, 0); dz <= std::min(z + 1, d.z - 1); ++dz)
            for (int64_t dy = std::max<int64_t>(y - 1, 0); dy <= std::min(y + 1, d.y - 1); ++dy)
              for (int64_t dx = std::max<int64_t>(x - 1, 0); dx <= std::min(x + 1, d.x - 1); ++dx) {
                const int64_t m = index(l, {dx, dy, dz});
                lo = std::min(lo, upper_[size_t(l - 1)][size_t(2 * m)]);
                hi = std::max(hi, upper_[size_t(l - 1)][size_t(2 * m + 1)]);
              }
          const int64_t i = index(l, {x, y, z});
          g.upper_[size_t(l - 1)][size_t(2 * i)] = lo;
          g.upper_[size_t(l - 1)][size_t(2 * i + 1)] = hi;
        }
  }
  return g;
}

size_t MinMaxGrid::bytes() const {
  size_t b = leaf_.bytes() + sizeof(qLo_) + sizeof(qStep_);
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
  if (levelCount() > 0) {
    const Vec3l& ld = levelDims_[0];
    for (int64_t z = 0; z < ld.z; ++z)
      for (int64_t y = 0; y < ld.y; ++y)
        for (int64_t x = 0; x < ld.x; ++x) {
          const uint16_t c = leaf_(x, y, z);
          out.push_back(codeMin(c));
          out.push_back(codeMax(c));
        }
  }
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
    if (pos + 2 * leaves > end) return dataLoss(where + ": truncated leaf level");
    const uint8_t* codes = b.data() + pos;
    const Vec3l ld = g.levelDims_[0];
    g.leaf_ = BlockedArray<uint16_t>(ld, uint16_t(255));
    g.leaf_.fillBlocks([&](const Vec3l& bc, uint16_t* out) {
      const Vec3l e = g.leaf_.blockExtent(bc);
      std::fill_n(out, BlockedArray<uint16_t>::kElements, uint16_t(255));
      for (int64_t z = 0; z < e.z; ++z)
        for (int64_t y = 0; y < e.y; ++y)
          for (int64_t x = 0; x < e.x; ++x) {
            const size_t i = size_t((bc.x * 8 + x) + ld.x * ((bc.y * 8 + y) + ld.y * (bc.z * 8 + z)));
            out[BlockedArray<uint16_t>::inner(x, y, z)] = uint16_t(codes[2 * i] | codes[2 * i + 1] << 8);
          }
    });
    pos += 2 * leaves;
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

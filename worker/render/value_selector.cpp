#include "worker/render/value_selector.h"

#include <algorithm>

#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include "worker/render/cell_access.h"
#include "worker/render/prefiltered.h"
#include "worker/render/dda.h"

namespace brickray::render {

std::vector<uint8_t> chessboardDistance(const std::vector<uint8_t>& flags, const Vec3l& dims) {
  // The two-pass chamfer with the 26-neighbourhood at unit weights (exact for L∞), on a copy
  // padded by one node of 255 on every side so that no neighbour read is bounds-checked. A
  // row's 12 neighbours in rows already done are taken row-wide (vectorised: the sizes are
  // locals, which byte stores cannot alias), then the row's own neighbour in one serial sweep.
  // 255 + 1 saturates.
  const int64_t nx = dims.x, ny = dims.y, nz = dims.z;
  const int64_t px = nx + 2, py = ny + 2, pz = nz + 2;
  std::vector<uint8_t> p(size_t(px * py * pz), 255);
  for (int64_t z = 0; z < nz; ++z)
    for (int64_t y = 0; y < ny; ++y) {
      const uint8_t* f = &flags[size_t(nx * (y + ny * z))];
      uint8_t* row = &p[size_t(px * ((y + 1) + py * (z + 1))) + 1];
      for (int64_t x = 0; x < nx; ++x) row[x] = f[x] ? 0 : 255;
    }
  std::vector<uint8_t> m(static_cast<size_t>(px));
  auto pass = [&](int64_t dir) {
    // Offsets (in the padded array) of the 12 neighbours in the plane and row before, in this
    // pass's order.
    int64_t off[12];
    int n = 0;
    for (int64_t dy = -1; dy <= 1; ++dy)
      for (int64_t dx = -1; dx <= 1; ++dx) off[n++] = dir * (-px * py + dy * px + dx);
    for (int64_t dx = -1; dx <= 1; ++dx) off[n++] = dir * (-px + dx);
    uint8_t* __restrict mm = m.data();
    for (int64_t zi = 0; zi < nz; ++zi)
      for (int64_t yi = 0; yi < ny; ++yi) {
        const int64_t z = dir > 0 ? zi + 1 : nz - zi, y = dir > 0 ? yi + 1 : ny - yi;
        uint8_t* row = &p[size_t(px * (y + py * z))];
        const uint8_t* __restrict q0 = row + off[0];
        for (int64_t x = 1; x <= nx; ++x) mm[x] = q0[x];
        for (int k = 1; k < 12; ++k) {
          const uint8_t* __restrict q = row + off[k];
          for (int64_t x = 1; x <= nx; ++x) mm[x] = mm[x] < q[x] ? mm[x] : q[x];
        }
        for (int64_t x = 1; x <= nx; ++x) mm[x] = uint8_t(mm[x] + (mm[x] != 255));
        uint8_t prev = 255;
        for (int64_t i = 1; i <= nx; ++i) {
          const int64_t x = dir > 0 ? i : nx + 1 - i;
          const uint8_t c = std::min({row[x], mm[x], uint8_t(prev + (prev != 255))});
          row[x] = c;
          prev = c;
        }
      }
  };
  pass(1);
  pass(-1);
  std::vector<uint8_t> dist(flags.size());
  for (int64_t z = 0; z < nz; ++z)
    for (int64_t y = 0; y < ny; ++y)
      std::copy_n(&p[size_t(px * ((y + 1) + py * (z + 1))) + 1], nx, &dist[size_t(nx * (y + ny * z))]);
  return dist;
}

namespace {

using Leaves = BlockedArray<uint8_t>;

// Leaf distances, capped at kLeafCap, of the leaves of node `bc` (a block of 8³ leaves) from the
// activity of the nodes around it (kLeafCap ≤ 8: an active leaf that near lies in one of the 27).
// By dilation of bit rows over the 24³ leaves of the 27 nodes: after r steps a bit is set
// where the cube of 2r+1 leaves around it holds an active leaf, so a leaf's distance is the
// first step that sets it.
void nearDistances(const Leaves& active, const Vec3l& bc, uint8_t* out) {
  constexpr int kR = 24;
  uint32_t rows[kR][kR] = {};
  for (int64_t nz = -1; nz <= 1; ++nz)
    for (int64_t ny = -1; ny <= 1; ++ny)
      for (int64_t nx = -1; nx <= 1; ++nx) {
        const Vec3l n{bc.x + nx, bc.y + ny, bc.z + nz};
        if (n.x < 0 || n.y < 0 || n.z < 0 || n.x >= active.blockDims().x || n.y >= active.blockDims().y ||
            n.z >= active.blockDims().z)
          continue;
        const int64_t b = active.blockIndex(n);
        if (active.uniform(b) && active.uniformValue(b) == 0) continue;
        const Vec3l e = active.blockExtent(n);
        for (int64_t z = 0; z < e.z; ++z)
          for (int64_t y = 0; y < e.y; ++y) {
            uint32_t bits = 0;
            for (int64_t x = 0; x < e.x; ++x) bits |= uint32_t(active.inBlock(b, x, y, z) != 0) << x;
            rows[(nz + 1) * 8 + z][(ny + 1) * 8 + y] |= bits << ((nx + 1) * 8);
          }
      }
  std::fill_n(out, Leaves::kElements, uint8_t(ValueSelector::kLeafCap));
  uint8_t assigned[8][8] = {};
  auto record = [&](int r) {
    for (int z = 0; z < 8; ++z)
      for (int y = 0; y < 8; ++y) {
        uint8_t fresh = uint8_t((rows[8 + z][8 + y] >> 8) & 0xFF) & uint8_t(~assigned[z][y]);
        assigned[z][y] |= fresh;
        while (fresh) {
          const int x = __builtin_ctz(fresh);
          fresh &= uint8_t(fresh - 1);
          out[Leaves::inner(x, y, z)] = uint8_t(r);
        }
      }
  };
  record(0);
  uint32_t tmp[kR][kR];
  for (int r = 1; r < ValueSelector::kLeafCap; ++r) {
    for (int z = 0; z < kR; ++z)
      for (int y = 0; y < kR; ++y) {
        const uint32_t w = rows[z][y];
        tmp[z][y] = w | (w << 1) | (w >> 1);
      }
    for (int z = 0; z < kR; ++z)
      for (int y = 0; y < kR; ++y)
        rows[z][y] = tmp[z][y] | (y > 0 ? tmp[z][y - 1] : 0) | (y + 1 < kR ? tmp[z][y + 1] : 0);
    for (int z = 0; z < kR; ++z)
      for (int y = 0; y < kR; ++y) tmp[z][y] = rows[z][y] | (z > 0 ? rows[z - 1][y] : 0) | (z + 1 < kR ? rows[z + 1][y] : 0);
    std::copy(&tmp[0][0], &tmp[0][0] + kR * kR, &rows[0][0]);
    record(r);
  }
}

}  // namespace

std::shared_ptr<ValueSelector> ValueSelector::build(BrickSource& source, int64_t t, const RangePredicate& leaf,
                                                     CellPredicate cell, std::shared_ptr<const MinMaxGrid> grid) {
  std::shared_ptr<ValueSelector> s(new ValueSelector);
  s->source_ = &source;
  s->timestep_ = t;
  s->ownGrid_ = std::move(grid);
  s->grid_ = s->ownGrid_ ? s->ownGrid_.get() : &source.grid(t);
  s->brickShift_ = BrickCursor::shiftOf(source.brickCells());
  s->cell_ = std::move(cell);
  const MinMaxGrid& g = *s->grid_;
  if (g.levelCount() == 0) return s;
  // Leaf activity, block by block: the predicate is asked once per distinct leaf code (the
  // answers are kept, racing threads compute the same one), once per shared block.
  const BlockedArray<uint16_t>& codes = g.leafCodes();
  std::unique_ptr<std::atomic<int8_t>[]> answer(new std::atomic<int8_t>[65536]);
  for (int i = 0; i < 65536; ++i) answer[size_t(i)].store(-1, std::memory_order_relaxed);
  auto activeCode = [&](uint16_t c) -> uint8_t {
    int8_t a = answer[c].load(std::memory_order_relaxed);
    if (a < 0) {
      a = leaf(g.leafBound(MinMaxGrid::codeMin(c)), g.leafBound(MinMaxGrid::codeMax(c))) ? 1 : 0;
      answer[c].store(a, std::memory_order_relaxed);
    }
    return uint8_t(a);
  };
  Leaves active(codes.dims(), 0);
  active.fillBlocks([&](const Vec3l& bc, uint8_t* out) {
    const int64_t b = codes.blockIndex(bc);
    if (codes.uniform(b)) {
      std::fill_n(out, Leaves::kElements, activeCode(codes.uniformValue(b)));
      return;
    }
    const Vec3l e = codes.blockExtent(bc);
    for (int64_t z = 0; z < e.z; ++z)
      for (int64_t y = 0; y < e.y; ++y)
        for (int64_t x = 0; x < e.x; ++x) out[Leaves::inner(x, y, z)] = activeCode(codes.inBlock(b, x, y, z));
  });
  // Nodes (blocks of leaves) holding an active leaf, their distances, then the leaf distances
  // of the nodes next to one (the others are at least kLeafCap from every active leaf).
  s->nodeDims_ = active.blockDims();
  const int64_t nodes = active.blockCount();
  std::vector<int64_t> counts(size_t(nodes), 0);
  tbb::this_task_arena::isolate([&] { tbb::parallel_for(int64_t(0), nodes, [&](int64_t b) {
    const Vec3l e = active.blockExtent(active.blockCoord(b));
    int64_t count = e.x * e.y * e.z * active.uniformValue(b);
    if (!active.uniform(b)) {
      count = 0;
      for (int64_t z = 0; z < e.z; ++z)
        for (int64_t y = 0; y < e.y; ++y)
          for (int64_t x = 0; x < e.x; ++x) count += active.inBlock(b, x, y, z);
    }
    counts[size_t(b)] = count;
  }); });  // isolated, as fillBlocks: selectors are built lazily from render tasks
  std::vector<uint8_t> nodeActive(size_t(nodes), 0);
  for (int64_t b = 0; b < nodes; ++b) {
    s->activeLeaves_ += counts[size_t(b)];
    nodeActive[size_t(b)] = counts[size_t(b)] > 0;
  }
  s->nodeDistance_ = chessboardDistance(nodeActive, s->nodeDims_);
  s->distance_ = Leaves(codes.dims(), uint8_t(kLeafCap));
  s->distance_.fillBlocks([&](const Vec3l& bc, uint8_t* out) {
    const int64_t b = active.blockIndex(bc);
    if (s->nodeDistance_[size_t(b)] >= 2) {
      std::fill_n(out, Leaves::kElements, uint8_t(kLeafCap));
    } else if (active.uniform(b) && active.uniformValue(b) == 1) {
      std::fill_n(out, Leaves::kElements, uint8_t(0));
    } else {
      nearDistances(active, bc, out);
    }
  });
  // Aligned 8³ cell blocks; the remainder cells of the last leaf along an axis form extra
  // blocks, which belong to that leaf. Their bits come in groups of 8³ blocks, made on use.
  const Vec3l& cd = g.cellDims();
  s->blockDims_ = {(cd.x + 7) / 8, (cd.y + 7) / 8, (cd.z + 7) / 8};
  s->groupDims_ = {(s->blockDims_.x + 7) / 8, (s->blockDims_.y + 7) / 8, (s->blockDims_.z + 7) / 8};
  s->groups_.reset(size_t(s->groupDims_.x * s->groupDims_.y * s->groupDims_.z));
  return s;
}

const std::atomic<uint64_t> ValueSelector::kNoBits[8] = {};

std::unique_ptr<ValueSelector::CellGroup> ValueSelector::newGroup(const Vec3l& gc) const {
  // A slot per block whose leaf is active (the remainder blocks past the last leaf along an
  // axis belong to it).
  std::unique_ptr<CellGroup> g(new CellGroup);
  const Vec3l& ld = grid_->levelDims(0);
  int n = 0;
  for (int64_t z = 0; z < 8; ++z)
    for (int64_t y = 0; y < 8; ++y)
      for (int64_t x = 0; x < 8; ++x) {
        const Vec3l b{gc.x * 8 + x, gc.y * 8 + y, gc.z * 8 + z};
        const bool inside = b.x < blockDims_.x && b.y < blockDims_.y && b.z < blockDims_.z;
        const Vec3l leaf{std::min(b.x, ld.x - 1), std::min(b.y, ld.y - 1), std::min(b.z, ld.z - 1)};
        g->slotOf[BlockedArray<uint8_t>::inner(x, y, z)] = inside && leafActive(leaf) ? uint16_t(n++) : kNoSlot;
      }
  g->slots = n;
  g->ready.reset(new std::atomic<uint8_t>[size_t(n)]);
  g->box.reset(new std::atomic<uint32_t>[size_t(n)]);
  g->bits.reset(new std::atomic<uint64_t>[size_t(n) * 8]);
  for (int i = 0; i < n; ++i) g->ready[size_t(i)].store(0, std::memory_order_relaxed);
  return g;
}

template <class T>
void ValueSelector::computeBlock(const Vec3l& block, const CellGroup& grp, int slot) const {
  // A block lies inside one brick (bricks are multiples of 8 cells wide).
  const Vec3l lo{block.x * 8, block.y * 8, block.z * 8};
  const Vec3l hi = vmin(lo + Vec3l(8, 8, 8), grid_->cellDims());
  const Vec3l b{lo.x >> brickShift_, lo.y >> brickShift_, lo.z >> brickShift_};
  // A progressive frame's brick that is not resident must not become the block's bits: the
  // block stays to be computed, and this thread's ray (which reads whatever bits are there) is
  // thrown away and rendered again coarser (resident.h).
  const bool missedBefore = residentOnly.missed;
  residentOnly.missed = false;
  const BrickView v = source_->brick(timestep_, b);
  source_->touches.touch(b);
  const bool missed = residentOnly.missed;
  residentOnly.missed = missedBefore || missed;
  if (missed) return;
  uint64_t words[8] = {};
  uint32_t bl[3] = {8, 8, 8}, bh[3] = {0, 0, 0};
  for (int64_t z = lo.z; z < hi.z; ++z)
    for (int64_t y = lo.y; y < hi.y; ++y)
      for (int64_t x = lo.x; x < hi.x; ++x) {
        if (!cell_(loadCorners<T>(v, {x, y, z}))) continue;
        const uint32_t off[3] = {uint32_t(x - lo.x), uint32_t(y - lo.y), uint32_t(z - lo.z)};
        const int bit = int(off[0] + 8 * (off[1] + 8 * off[2]));
        words[bit >> 6] |= uint64_t(1) << (bit & 63);
        for (int a = 0; a < 3; ++a) {
          bl[a] = std::min(bl[a], off[a]);
          bh[a] = std::max(bh[a], off[a] + 1);
        }
      }
  const uint32_t box = bh[0] == 0 ? 0u : (bl[0] | bl[1] << 4 | bl[2] << 8 | bh[0] << 12 | bh[1] << 16 | bh[2] << 20);
  // Racing threads compute identical words; the release store publishes them.
  for (int i = 0; i < 8; ++i) grp.bits[size_t(slot) * 8 + size_t(i)].store(words[i], std::memory_order_relaxed);
  grp.box[size_t(slot)].store(box, std::memory_order_relaxed);
  grp.ready[size_t(slot)].store(1, std::memory_order_release);
}

template void ValueSelector::computeBlock<uint8_t>(const Vec3l&, const CellGroup&, int) const;
template void ValueSelector::computeBlock<uint16_t>(const Vec3l&, const CellGroup&, int) const;
template void ValueSelector::computeBlock<int16_t>(const Vec3l&, const CellGroup&, int) const;
template void ValueSelector::computeBlock<float>(const Vec3l&, const CellGroup&, int) const;

size_t ValueSelector::bytes() const {
  size_t n = distance_.bytes() + nodeDistance_.size() + groups_.pointerBytes();
  groups_.forEachMade([&](const CellGroup& g) {
    n += sizeof(CellGroup) + size_t(g.slots) * (1 + sizeof(uint32_t) + 8 * sizeof(uint64_t));
  });
  return n;
}

// ---------------------------------------------------------------------------------------------
// RenderCache

namespace {

bool sameDesc(const TransferFunctionDesc& a, const TransferFunctionDesc& b) {
  if (a.given != b.given || a.colormap != b.colormap || a.hasRange != b.hasRange || a.rangeLo != b.rangeLo ||
      a.rangeHi != b.rangeHi || a.colors.size() != b.colors.size() || a.opacity.size() != b.opacity.size())
    return false;
  for (size_t i = 0; i < a.colors.size(); ++i)
    if (a.colors[i].value != b.colors[i].value || !(a.colors[i].rgb == b.colors[i].rgb)) return false;
  for (size_t i = 0; i < a.opacity.size(); ++i)
    if (a.opacity[i].value != b.opacity[i].value || a.opacity[i].alpha != b.opacity[i].alpha) return false;
  return true;
}

}  // namespace

Result<std::shared_ptr<const TransferFunction>> RenderCache::transferFunction(const TransferFunctionDesc& desc,
                                                                              double lo, double hi) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (tf_ && lo == lo_ && hi == hi_ && sameDesc(desc, desc_)) return tf_;
  auto tf = resolveTransferFunction(desc, lo, hi);
  if (!tf) return tf.error();
  tf_ = std::make_shared<const TransferFunction>(std::move(tf).value());
  desc_ = desc;
  lo_ = lo;
  hi_ = hi;
  ++tfBuilt_;
  return tf_;
}

std::shared_ptr<const ValueSelector> RenderCache::selector(
    const BrickSource* source, int64_t t, const std::string& key, std::shared_ptr<const void> owner,
    const std::function<std::shared_ptr<ValueSelector>()>& build) {
  std::lock_guard<std::mutex> lock(mutex_);
  for (size_t i = 0; i < entries_.size(); ++i) {
    const Entry& e = entries_[i];
    if (e.source == source && e.dims == source->info().dims && e.timestep == t && e.key == key) {
      std::rotate(entries_.begin() + long(i), entries_.begin() + long(i) + 1, entries_.end());  // most recent last
      return entries_.back().selector;
    }
  }
  if (entries_.size() >= kSelectors) entries_.erase(entries_.begin());
  entries_.push_back(Entry{source, source->info().dims, t, key, std::move(owner), build()});
  ++selectorsBuilt_;
  return entries_.back().selector;
}

Result<std::shared_ptr<const CoefficientVolume>> RenderCache::coefficients(
    const BrickSource* source, int64_t t,
    const std::function<Result<std::shared_ptr<const CoefficientVolume>>()>& build) {
  std::lock_guard<std::mutex> lock(coefMutex_);
  for (const Coefficients& e : coefficients_)
    if (e.source == source && e.timestep == t) return e.volume;
  auto c = build();
  if (!c) return c.error();
  coefficients_.erase(std::remove_if(coefficients_.begin(), coefficients_.end(),
                                     [t](const Coefficients& e) { return e.timestep != t; }),
                      coefficients_.end());
  coefficients_.push_back({source, t, *c});
  return *c;
}

int RenderCache::transferFunctionsBuilt() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return tfBuilt_;
}

int RenderCache::selectorsBuilt() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return selectorsBuilt_;
}

std::shared_ptr<const TransferFunction> RenderCache::currentTransferFunction() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return tf_;
}

}  // namespace brickray::render

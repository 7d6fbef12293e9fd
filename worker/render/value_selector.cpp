#include "worker/render/value_selector.h"

#include <algorithm>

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

std::shared_ptr<ValueSelector> ValueSelector::build(BrickSource& source, int64_t t, const NodePredicate& node,
                                                     CellPredicate cell, std::shared_ptr<const MinMaxGrid> grid) {
  std::shared_ptr<ValueSelector> s(new ValueSelector);
  s->source_ = &source;
  s->timestep_ = t;
  s->ownGrid_ = std::move(grid);
  s->grid_ = s->ownGrid_ ? s->ownGrid_.get() : &source.grid(t);
  s->brickShift_ = BrickCursor::shiftOf(source.brickCells());
  s->cell_ = std::move(cell);
  const MinMaxGrid& g = *s->grid_;
  s->levels_.resize(size_t(g.levelCount()));
  for (int l = 0; l < g.levelCount(); ++l) {
    const Vec3l& d = g.levelDims(l);
    auto& flags = s->levels_[size_t(l)];
    flags.resize(size_t(d.x * d.y * d.z));
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) flags[size_t(x + d.x * (y + d.y * z))] = node(g, l, {x, y, z}) ? 1 : 0;
  }
  if (g.levelCount() == 0) return s;
  for (uint8_t f : s->levels_[0]) s->activeLeaves_ += f;
  s->leafDistance_ = chessboardDistance(s->levels_[0], g.levelDims(0));
  // Aligned 8³ cell blocks; the remainder cells of the last leaf along an axis form extra
  // blocks, which belong to that leaf.
  const Vec3l& cd = g.cellDims();
  const Vec3l& ld = g.levelDims(0);
  const Vec3l bd{(cd.x + 7) / 8, (cd.y + 7) / 8, (cd.z + 7) / 8};
  s->blockDims_ = bd;
  s->blockSlot_.assign(size_t(bd.x * bd.y * bd.z), -1);
  int32_t slots = 0;
  for (int64_t z = 0; z < bd.z; ++z)
    for (int64_t y = 0; y < bd.y; ++y)
      for (int64_t x = 0; x < bd.x; ++x) {
        const Vec3l leaf{std::min(x, ld.x - 1), std::min(y, ld.y - 1), std::min(z, ld.z - 1)};
        if (s->levels_[0][size_t(leaf.x + ld.x * (leaf.y + ld.y * leaf.z))])
          s->blockSlot_[size_t(x + bd.x * (y + bd.y * z))] = slots++;
      }
  s->ready_.reset(new std::atomic<uint8_t>[size_t(slots)]);
  s->bits_.reset(new std::atomic<uint64_t>[size_t(slots) * 8]);
  s->box_.reset(new std::atomic<uint32_t>[size_t(slots)]);
  for (int32_t i = 0; i < slots; ++i) s->ready_[size_t(i)].store(0, std::memory_order_relaxed);
  return s;
}

template <class T>
void ValueSelector::computeBlock(const Vec3l& block, int32_t slot) const {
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
  for (int i = 0; i < 8; ++i) bits_[size_t(slot) * 8 + size_t(i)].store(words[i], std::memory_order_relaxed);
  box_[size_t(slot)].store(box, std::memory_order_relaxed);
  ready_[size_t(slot)].store(1, std::memory_order_release);
}

template void ValueSelector::computeBlock<uint8_t>(const Vec3l&, int32_t) const;
template void ValueSelector::computeBlock<uint16_t>(const Vec3l&, int32_t) const;
template void ValueSelector::computeBlock<int16_t>(const Vec3l&, int32_t) const;
template void ValueSelector::computeBlock<float>(const Vec3l&, int32_t) const;

ValueSelector::BlockCells ValueSelector::blockCellsAny(const Vec3l& block, int32_t slot) const {
  return withBrickType(source_->brickType(), [&](auto tag) {
    using T = typename decltype(tag)::type;
    return blockCells<T>(block, slot);
  });
}

size_t ValueSelector::bytes() const {
  size_t n = leafDistance_.size() + blockSlot_.size() * sizeof(int32_t);
  for (const auto& l : levels_) n += l.size();
  int64_t slots = 0;
  for (int32_t s : blockSlot_) slots += s >= 0;
  return n + size_t(slots) * (8 * sizeof(uint64_t) + sizeof(uint32_t) + 1);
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

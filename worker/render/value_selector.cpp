#include "worker/render/value_selector.h"

#include <algorithm>

#include "worker/render/cell_access.h"
#include "worker/render/dda.h"

namespace brickray::render {

std::vector<uint8_t> chessboardDistance(const std::vector<uint8_t>& flags, const Vec3l& d) {
  std::vector<uint8_t> dist(flags.size());
  for (size_t i = 0; i < flags.size(); ++i) dist[i] = flags[i] ? 0 : 255;
  auto at = [&](int64_t x, int64_t y, int64_t z) -> uint8_t& { return dist[size_t(x + d.x * (y + d.y * z))]; };
  auto pass = [&](int dir) {
    const int64_t zb = dir > 0 ? 0 : d.z - 1, yb = dir > 0 ? 0 : d.y - 1, xb = dir > 0 ? 0 : d.x - 1;
    for (int64_t z = zb; z >= 0 && z < d.z; z += dir)
      for (int64_t y = yb; y >= 0 && y < d.y; y += dir)
        for (int64_t x = xb; x >= 0 && x < d.x; x += dir) {
          uint8_t& c = at(x, y, z);
          if (c == 0) continue;
          int best = c;
          // The 13 neighbours already visited in this raster order.
          for (int dz = -1; dz <= 0; ++dz)
            for (int dy = -1; dy <= 1; ++dy)
              for (int dx = -1; dx <= 1; ++dx) {
                if (dz == 0 && (dy > 0 || (dy == 0 && dx >= 0))) continue;
                const int64_t nx = x + dir * dx, ny = y + dir * dy, nz = z + dir * dz;
                if (nx < 0 || ny < 0 || nz < 0 || nx >= d.x || ny >= d.y || nz >= d.z) continue;
                best = std::min(best, at(nx, ny, nz) + 1);
              }
          c = uint8_t(std::min(best, 255));
        }
  };
  pass(1);
  pass(-1);
  return dist;
}

std::shared_ptr<ValueSelector> ValueSelector::build(BrickSource& source, int64_t t, const NodePredicate& node,
                                                     CellPredicate cell) {
  std::shared_ptr<ValueSelector> s(new ValueSelector);
  s->source_ = &source;
  s->timestep_ = t;
  s->grid_ = &source.grid(t);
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

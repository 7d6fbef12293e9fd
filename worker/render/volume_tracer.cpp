#include "worker/render/volume_tracer.h"

#include <algorithm>
#include <array>
#include <cstdio>
#include <cmath>
#include <limits>
#include <string>

#include "worker/render/iso_intersect.h"
#include "worker/render/walk_common.h"

namespace brickray::render {

// The per-sample lambdas of the hot loops: inlined (GCC otherwise keeps some out of line).
#if defined(__GNUC__)
#define BRICKRAY_INLINE __attribute__((always_inline))
#else
#define BRICKRAY_INLINE
#endif

namespace {

int shiftOf(int64_t b) {
  int s = 0;
  while ((int64_t(1) << s) < b) ++s;
  return s;
}

inline float lerpf(float a, float b, float t) { return a + (b - a) * t; }

// The trilinear interpolant of a cell at local coordinates f ∈ [0, 1]³ (corner order of
// CellCorners: x fastest).
inline float trilinear(const CellCorners& c, const Vec3f& f) {
  const float* v = c.v;
  const float x00 = lerpf(v[0], v[1], f.x), x10 = lerpf(v[2], v[3], f.x);
  const float x01 = lerpf(v[4], v[5], f.x), x11 = lerpf(v[6], v[7], f.x);
  return lerpf(lerpf(x00, x10, f.y), lerpf(x01, x11, f.y), f.z);
}

inline Vec3l cellOf(const Vec3d& p, const Vec3l& cellDims) {
  auto one = [](double x, int64_t n) { return int64_t(std::min(std::max(std::floor(x), 0.0), double(n - 1))); };
  return {one(p.x, cellDims.x), one(p.y, cellDims.y), one(p.z, cellDims.z)};
}

inline Vec3f localOf(const Vec3d& p, const Vec3l& c) {
  auto one = [](double x) { return float(std::min(std::max(x, 0.0), 1.0)); };
  return {one(p.x - double(c.x)), one(p.y - double(c.y)), one(p.z - double(c.z))};
}

}  // namespace

// Exact evaluation of the transfer function's piecewise-linear pieces in O(1) (typical): a
// table of 1024 bins over the points' span holds, per bin, a segment at or before the first
// one the bin's values can fall in; a short forward scan finds the segment.
struct VolumeTracer::Lookup {
  template <int N>
  struct Pwl {
    static constexpr int kBins = 1024;
    std::vector<float> x;
    std::vector<std::array<float, N>> y;
    float x0 = 0, xn = 0, scale = 0;
    std::vector<uint16_t> seg;

    void build() {
      x0 = x.front();
      xn = x.back();
      scale = xn > x0 ? float(kBins) / (xn - x0) : 0.0f;
      seg.assign(kBins, 0);
      invWidth.assign(x.size(), 0.0f);
      for (size_t j = 0; j + 1 < x.size(); ++j)
        if (x[j + 1] > x[j]) invWidth[j] = 1.0f / (x[j + 1] - x[j]);
      size_t i = 0;
      for (int b = 0; b < kBins; ++b) {
        // One bin of margin: rounding of (v − x0)·scale may put v one bin high.
        const float start = x0 + float(b - 1) / (scale > 0 ? scale : 1.0f);
        while (i + 1 < x.size() && x[i + 1] <= start) ++i;
        seg[size_t(b)] = uint16_t(std::min<size_t>(i, x.size() - 1));
      }
    }
    inline void eval(float v, float* out) const {
      if (!(v > x0)) {
        for (int c = 0; c < N; ++c) out[c] = y.front()[size_t(c)];
        return;
      }
      if (!(v < xn)) {
        for (int c = 0; c < N; ++c) out[c] = y.back()[size_t(c)];
        return;
      }
      const int b = std::min(int((v - x0) * scale), kBins - 1);
      size_t i = seg[size_t(b)];
      while (x[i + 1] <= v) ++i;
      const float w = (v - x[i]) * invWidth[i];
      for (int c = 0; c < N; ++c) out[c] = lerpf(y[i][size_t(c)], y[i + 1][size_t(c)], w);
    }
    std::vector<float> invWidth;  // 1 / (x[i+1] − x[i]) (0 for a step)
  };
  Pwl<1> opacity;
  Pwl<3> color;

  explicit Lookup(const TransferFunction& tf) {
    for (const auto& p : tf.opacityPoints()) {
      opacity.x.push_back(float(p.value));
      opacity.y.push_back({p.alpha});
    }
    for (const auto& p : tf.colorPoints()) {
      color.x.push_back(float(p.value));
      color.y.push_back({p.rgb.x, p.rgb.y, p.rgb.z});
    }
    opacity.build();
    color.build();
  }
};

VolumeSampler::VolumeSampler(BrickSource& source, int64_t timestep)
    : source_(&source), timestep_(timestep), origin_(source.info().origin),
      worldToIndex_(source.info().axes.inverse()), brickShift_(shiftOf(source.brickCells())),
      type_(source.brickType()) {
  const Vec3l& d = source.info().dims;
  cellDims_ = {std::max<int64_t>(d.x - 1, 0), std::max<int64_t>(d.y - 1, 0), std::max<int64_t>(d.z - 1, 0)};
}

bool VolumeSampler::valueAt(const Vec3d& world, float& value) const {
  if (cellDims_.x == 0 || cellDims_.y == 0 || cellDims_.z == 0) return false;
  const Vec3d p = worldToIndex_ * (world - origin_);
  for (int a = 0; a < 3; ++a)
    if (!(p[a] >= 0.0 && p[a] <= double(cellDims_[a]))) return false;
  const Vec3l c = cellOf(p, cellDims_);
  const BrickView v = source_->brick(timestep_, {c.x >> brickShift_, c.y >> brickShift_, c.z >> brickShift_});
  CellCorners cc;
  switch (type_) {
    case BrickType::kUInt8: cc = loadCorners<uint8_t>(v, c); break;
    case BrickType::kUInt16: cc = loadCorners<uint16_t>(v, c); break;
    case BrickType::kInt16: cc = loadCorners<int16_t>(v, c); break;
    case BrickType::kFloat32: cc = loadCorners<float>(v, c); break;
  }
  value = trilinear(cc, localOf(p, c));
  return std::isfinite(value);
}

Result<VolumeTracer> VolumeTracer::create(BrickSource& source, int64_t timestep, const VolumeTracerOptions& options,
                                          std::shared_ptr<const TransferFunction> tf) {
  const VolumeInfo& info = source.info();
  if (timestep < 0 || timestep >= info.timesteps)
    return invalidArgument("volume.timestep " + std::to_string(timestep) + " is out of range: the volume has " +
                           std::to_string(info.timesteps) + " time step(s)");
  if (!(options.step > 0.0) || !std::isfinite(options.step))
    return invalidArgument("the sample step must be positive and finite");
  if (info.axes.determinant() == 0.0) return invalidArgument("volume axes are degenerate");
  if (options.mode == VolumeMode::kDvr && !tf) return invalidArgument("dvr needs a transfer function");
  const int64_t b = source.brickCells();
  if (b < MinMaxGrid::kLeafCells || (b & (b - 1)) != 0)
    return internalError("brick size must be a power of two of at least 8 cells");

  VolumeTracer vt;
  vt.source_ = &source;
  vt.timestep_ = timestep;
  vt.options_ = options;
  vt.tf_ = std::move(tf);
  vt.origin_ = info.origin;
  vt.worldToIndex_ = info.axes.inverse();
  vt.normalMatrix_ = vt.worldToIndex_.transposed();
  vt.cellDims_ = {std::max<int64_t>(info.dims.x - 1, 0), std::max<int64_t>(info.dims.y - 1, 0),
                  std::max<int64_t>(info.dims.z - 1, 0)};
  vt.brickShift_ = shiftOf(b);
  vt.type_ = source.brickType();
  const Vec3d sp = info.spacing();
  vt.dt_ = options.step * std::min({sp.x, sp.y, sp.z});
  vt.opacityExp_ = float(options.step);
  vt.perSampleCells_ = options.step >= 1.0;
  for (int a = 0; a < 3; ++a) vt.leafDims_[a] = std::max<int64_t>(1, vt.cellDims_[a] / MinMaxGrid::kLeafCells);
  if (options.mode == VolumeMode::kDvr) {
    vt.lookup_ = std::make_shared<Lookup>(*vt.tf_);
    // The opacity is 0 up to the last zero point before the first non-zero one (and from the
    // first zero point after the last non-zero one): cells entirely there are transparent.
    const auto& op = vt.tf_->opacityPoints();
    size_t first = 0;
    while (first < op.size() && op[first].alpha == 0.0f) ++first;
    if (first == op.size()) {
      vt.zeroBelow_ = std::numeric_limits<float>::infinity();
    } else if (first > 0) {
      vt.zeroBelow_ = float(op[first - 1].value);
      if (double(vt.zeroBelow_) > op[first - 1].value) vt.zeroBelow_ = std::nextafter(vt.zeroBelow_, -INFINITY);
    }
    // Zero stretches between non-zero points need the range-max table per cell.
    for (size_t i = first; i + 1 < op.size(); ++i)
      if (op[i].alpha == 0.0f && i > first) vt.tfHasGaps_ = true;
    size_t last = op.size();
    while (last > 0 && op[last - 1].alpha == 0.0f) --last;
    if (last > 0 && last < op.size()) {
      vt.zeroAbove_ = float(op[last].value);
      if (double(vt.zeroAbove_) < op[last].value) vt.zeroAbove_ = std::nextafter(vt.zeroAbove_, INFINITY);
    }
  }
  // The grid is built only when skipping needs it (nothing for a reference render).
  if (options.skipping && vt.cellDims_.x > 0 && vt.cellDims_.y > 0 && vt.cellDims_.z > 0) {
    vt.grid_ = &source.grid(timestep);
    vt.checkFinite_ = vt.grid_->hasNonFinite();
    if (options.mode == VolumeMode::kDvr || options.mode == VolumeMode::kXray) {
      const MinMaxGrid& g = *vt.grid_;
      const TransferFunction* tfp = vt.tf_.get();
      auto build = [&g, tfp, options] {
        LeafFlags f;
        // A value can exceed its node's range by an ulp of interpolation rounding: the X-ray
        // test widens the range by a relative 1e-6 of the volume range (maxOpacity has its own
        // margin).
        const double slack = 1e-6 * std::max(1.0, double(g.valueMax()) - double(g.valueMin()));
        auto mu = [&](double v) { return options.muScale * (v - options.valueOffset); };
        f.active.resize(size_t(g.levelCount()));
        for (int l = 0; l < g.levelCount(); ++l) {
          const Vec3l& d = g.levelDims(l);
          auto& flags = f.active[size_t(l)];
          flags.assign(size_t(d.x * d.y * d.z), 0);
          for (int64_t z = 0; z < d.z; ++z)
            for (int64_t y = 0; y < d.y; ++y)
              for (int64_t x = 0; x < d.x; ++x) {
                const float lo = g.nodeMin(l, {x, y, z}), hi = g.nodeMax(l, {x, y, z});
                if (!(lo <= hi)) continue;  // no finite voxel
                const bool on = options.mode == VolumeMode::kDvr ? tfp->maxOpacity(lo, hi) > 0.0f
                                                                 : (mu(lo - slack) > 0.0 || mu(hi + slack) > 0.0);
                flags[size_t(x + d.x * (y + d.y * z))] = on ? 1 : 0;
              }
        }
        f.distance = chessboardDistance(f.active[0], g.levelDims(0));
        const Vec3l& ld = g.levelDims(0);
        const Vec3l& cd = g.cellDims();
        f.slot.assign(f.active[0].size(), -1);
        int32_t slots = 0;
        for (int64_t z = 0; z < ld.z; ++z)
          for (int64_t y = 0; y < ld.y; ++y)
            for (int64_t x = 0; x < ld.x; ++x) {
              const size_t li = size_t(x + ld.x * (y + ld.y * z));
              // 8³ cells exactly (the last leaf along an axis may hold 8–15)
              const bool regular = (x + 1 < ld.x || cd.x == (x + 1) * 8) && (y + 1 < ld.y || cd.y == (y + 1) * 8) &&
                                   (z + 1 < ld.z || cd.z == (z + 1) * 8);
              if (f.active[0][li] && regular) f.slot[li] = slots++;
            }
        f.ready.reset(new std::atomic<uint8_t>[size_t(slots)]);
        f.bits.reset(new std::atomic<uint64_t>[size_t(slots) * 8]);
        f.box.reset(new std::atomic<uint32_t>[size_t(slots)]);
        for (int32_t i = 0; i < slots; ++i) f.ready[size_t(i)].store(0, std::memory_order_relaxed);
        return f;
      };
      if (options.cache) {
        char key[160];
        std::snprintf(key, sizeof key, "%d %p %.17g %.17g", int(options.mode),
                      options.mode == VolumeMode::kDvr ? static_cast<const void*>(tfp) : nullptr,
                      options.mode == VolumeMode::kXray ? options.muScale : 0.0,
                      options.mode == VolumeMode::kXray ? options.valueOffset : 0.0);
        vt.flags_ = options.cache->leafFlags(&source, timestep, key, vt.tf_, build);
      } else {
        vt.flags_ = std::make_shared<const LeafFlags>(build());
      }
      vt.leafActive_ = vt.flags_->active[0].data();
      vt.leafDistance_ = vt.flags_->distance.data();
    }
  } else {
    vt.checkFinite_ = true;
  }
  return vt;
}

std::vector<float> VolumeTracer::startBounds(const Camera& camera) const {
  if (!grid_ || !flags_) return {};
  return leafStartBounds(camera, source_->info(), *grid_, flags_->active[0]);
}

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

Result<std::shared_ptr<const TransferFunction>> VolumeCache::transferFunction(const TransferFunctionDesc& desc,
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

std::shared_ptr<const LeafFlags> VolumeCache::leafFlags(const BrickSource* source, int64_t timestep,
                                                        const std::string& key, std::shared_ptr<const void> owner,
                                                        const std::function<LeafFlags()>& build) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (!flags_ || source != source_ || source->info().dims != dims_ || timestep != timestep_ || key != key_) {
    flags_ = std::make_shared<const LeafFlags>(build());
    source_ = source;
    dims_ = source->info().dims;
    timestep_ = timestep;
    key_ = key;
    owner_ = std::move(owner);
    ++flagsBuilt_;
  }
  return flags_;
}

int VolumeCache::transferFunctionsBuilt() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return tfBuilt_;
}

std::shared_ptr<const TransferFunction> VolumeCache::currentTransferFunction() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return tf_;
}

int VolumeCache::leafFlagsBuilt() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return flagsBuilt_;
}

VolumeTracer::RayContext VolumeTracer::prepare(const Ray& ray, double jitter) const {
  RayContext rc;
  rc.u = jitter;
  rc.worldDir = ray.dir;
  if (cellDims_.x == 0 || cellDims_.y == 0 || cellDims_.z == 0) return rc;
  const Vec3d o = worldToIndex_ * (ray.org - origin_);
  const Vec3d d = worldToIndex_ * ray.dir;
  // Parallel rays within 1e-9 voxel of the box count as inside (they are snapped below).
  double t0, t1;
  if (!clipToIndexBox(o, d, cellDims_, 1e-9, rc, t0, t1)) return rc;
  rc.inside = true;
  rc.tEntry = t0;
  rc.tExit = t1;
  rc.o = o + d * t0;
  rc.d = d;
  // A ray parallel to an axis within 1e-9 voxel of a voxel plane (an orthographic view down
  // an axis through voxel centres, after the world-to-index rounding) lies on it: its samples
  // are then exactly the voxels' interpolant along the line.
  for (int a = 0; a < 3; ++a)
    if (!rc.moves[a]) {
      const double r = std::round(rc.o[a]);
      if (std::abs(rc.o[a] - r) < 1e-9) rc.o[a] = r;
    }
  return rc;
}

void VolumeTracer::integrate(const RayContext& rc, double ta, double tb, RayAccumulator& acc,
                             RenderStats& stats) const {
  if (!rc.inside || acc.done) return;
  const double sa = std::max(ta, rc.tEntry) - rc.tEntry;
  const double sb = std::min(tb, rc.tExit) - rc.tEntry;
  if (!(sa < sb)) return;
  switch (type_) {
    case BrickType::kUInt8: walkLeaves<uint8_t>(rc, sa, sb, acc, stats); break;
    case BrickType::kUInt16: walkLeaves<uint16_t>(rc, sa, sb, acc, stats); break;
    case BrickType::kInt16: walkLeaves<int16_t>(rc, sa, sb, acc, stats); break;
    case BrickType::kFloat32: walkLeaves<float>(rc, sa, sb, acc, stats); break;
  }
}

bool VolumeTracer::cellCannotContribute(const CellCorners& cc, const RayAccumulator& acc) const {
  float cmin = cc.v[0], cmax = cc.v[0];
  for (int i = 1; i < 8; ++i) {
    cmin = std::min(cmin, cc.v[i]);
    cmax = std::max(cmax, cc.v[i]);
  }
  // Strict comparisons: an interpolated value exceeds the corners by at most an ulp.
  bool skip = false;
  switch (options_.mode) {
    case VolumeMode::kDvr:
      skip = cmax < zeroBelow_ || cmin > zeroAbove_ || (tfHasGaps_ && tf_->maxOpacity(cmin, cmax) == 0.0f);
      break;
    case VolumeMode::kMip: skip = acc.any && cmax < acc.extremum; break;
    case VolumeMode::kMinIp: skip = acc.any && cmin > acc.extremum; break;
    case VolumeMode::kXray:
      skip = options_.muScale * (double(cmax) - options_.valueOffset) < 0.0 &&
             options_.muScale * (double(cmin) - options_.valueOffset) < 0.0;
      break;
  }
  return skip && std::isfinite(cmin) && std::isfinite(cmax);
}

template <class T>
int32_t VolumeTracer::readySlot(int64_t li, const Vec3l& leafLo) const {
  const int32_t slot = flags_->slot[size_t(li)];
  if (slot < 0 || flags_->ready[size_t(slot)].load(std::memory_order_acquire)) return slot;
  // A regular leaf lies inside one brick (bricks are multiples of 8 cells wide).
  const BrickView v = source_->brick(timestep_, {leafLo.x >> brickShift_, leafLo.y >> brickShift_, leafLo.z >> brickShift_});
  uint64_t words[8] = {};
  uint32_t bl[3] = {8, 8, 8}, bh[3] = {0, 0, 0};
  const RayAccumulator none;
  for (int z = 0; z < 8; ++z)
    for (int y = 0; y < 8; ++y)
      for (int x = 0; x < 8; ++x) {
        const CellCorners cc = loadCorners<T>(v, {leafLo.x + x, leafLo.y + y, leafLo.z + z});
        if (cellCannotContribute(cc, none)) continue;
        const int bit = x + 8 * (y + 8 * z);
        words[bit >> 6] |= uint64_t(1) << (bit & 63);
        const uint32_t off[3] = {uint32_t(x), uint32_t(y), uint32_t(z)};
        for (int a = 0; a < 3; ++a) {
          bl[a] = std::min(bl[a], off[a]);
          bh[a] = std::max(bh[a], off[a] + 1);
        }
      }
  const uint32_t box = bh[0] == 0 ? 0u : (bl[0] | bl[1] << 4 | bl[2] << 8 | bh[0] << 12 | bh[1] << 16 | bh[2] << 20);
  // Racing threads compute the same words; the release store publishes them.
  for (int i = 0; i < 8; ++i) flags_->bits[size_t(slot) * 8 + size_t(i)].store(words[i], std::memory_order_relaxed);
  flags_->box[size_t(slot)].store(box, std::memory_order_relaxed);
  flags_->ready[size_t(slot)].store(1, std::memory_order_release);
  return slot;
}

// The leaf-level DDA over [sa, sb): leaves that cannot contribute are passed over (dvr and
// xray with proximity leaps over the inactive cube around them, as the iso walk does; the
// others are clipped to the box of their contributing cells); mip/minip visit the leaves by
// their bound. With skipping off the same walk visits every leaf.
template <class T>
void VolumeTracer::walkLeaves(const RayContext& rc, double sa, double sb, RayAccumulator& acc,
                              RenderStats& stats) const {
  const Vec3l& ld = leafDims_;
  auto bound = [&](int a, int64_t i) { return i >= ld[a] ? cellDims_[a] : i * MinMaxGrid::kLeafCells; };
  const double invSize = 1.0 / double(MinMaxGrid::kLeafCells);
  auto planeS = [&](int a, int64_t leafBoundary) { return (double(bound(a, leafBoundary)) - rc.o[a]) * rc.invd[a]; };
  Vec3l idx;
  auto startIndex = [&](int a, double pa, double s) { return startNode(rc, a, pa, invSize, s, 0, ld[a], bound); };
  {
    const Vec3d p = rc.o + rc.d * sa;
    for (int a = 0; a < 3; ++a) idx[a] = startIndex(a, p[a], sa);
  }
  auto crossing = [&](int a) { return rc.moves[a] ? planeS(a, idx[a] + (rc.step[a] > 0 ? 1 : 0)) : kInf; };
  double tn[3] = {crossing(0), crossing(1), crossing(2)};
  double s = sa;
  const bool skipping = grid_ != nullptr;
  const bool staticFlags = leafActive_ != nullptr;
  const bool extremum = options_.mode == VolumeMode::kMip || options_.mode == VolumeMode::kMinIp;
  const bool exact = options_.exact && extremum;
  // mip/minip with skipping: the leaves along the ray first (no voxel touched), then visited
  // from the most promising range down, until no remaining leaf can change the result.
  struct Candidate {
    float bound;
    double s0, s1;
    Vec3l leaf;
  };
  // Per thread, reused across rays (a stack array of this size would cost its stack probes
  // on every call).
  thread_local std::vector<Candidate> candidates;
  constexpr int kMaxOrdered = 4096;
  if (candidates.size() < size_t(kMaxOrdered)) candidates.resize(kMaxOrdered);
  Candidate* cand = candidates.data();
  int nc = 0;
  const bool ordered = skipping && extremum;
  const bool isMax = options_.mode == VolumeMode::kMip;
  auto visitLeaf = [&](const Vec3l& leaf, double s0, double s1) {
    const Vec3l lo{bound(0, leaf.x), bound(1, leaf.y), bound(2, leaf.z)};
    const Vec3l hi{bound(0, leaf.x + 1), bound(1, leaf.y + 1), bound(2, leaf.z + 1)};
    if (exact) {
      exactCells<T>(rc, lo, hi, s0, s1, acc, stats);
      return;
    }
    const int32_t slot = skipping && staticFlags ? readySlot<T>(leaf.x + ld.x * (leaf.y + ld.y * leaf.z), lo) : -1;
    if (slot < 0) {
      leafSamples<T>(rc, lo, hi, s0, s1, acc, stats);
      return;
    }
    const std::atomic<uint64_t>* bits = &flags_->bits[size_t(slot) * 8];
    const uint32_t box = flags_->box[size_t(slot)].load(std::memory_order_relaxed);
    if (box == 0) return;
    if (perSampleCells_) {  // the samples find their cells: the bits do the work, no clipping
      leafSamples<T>(rc, lo, hi, s0, s1, acc, stats, bits, lo);
      return;
    }
    Vec3l blo, bhi;
    double ta = s0, tb = s1;
    if (clipToCellBox(rc, box, lo, hi, blo, bhi, ta, tb)) leafSamples<T>(rc, blo, bhi, ta, tb, acc, stats, bits, lo);
  };
  // A leaf whose bound cannot beat the extremum so far, or only tie it behind its depth.
  auto hopeless = [&](float b, double s0) {
    if (!acc.any) return false;
    if (isMax ? b < acc.extremum : b > acc.extremum) return true;
    return b == acc.extremum && rc.tEntry + s0 >= acc.depth;
  };
  auto finishOrdered = [&] {
    std::sort(cand, cand + nc, [&](const Candidate& a, const Candidate& b) {
      if (a.bound != b.bound) return isMax ? a.bound > b.bound : a.bound < b.bound;
      return a.s0 < b.s0;
    });
    for (int i = 0; i < nc; ++i) {
      if (hopeless(cand[i].bound, cand[i].s0)) {
        // Sorted: every later leaf is at best tied; the ties still need their depth test.
        if (isMax ? cand[i].bound < acc.extremum : cand[i].bound > acc.extremum) {
          stats.nodesSkipped += nc - i;
          break;
        }
        ++stats.nodesSkipped;
        continue;
      }
      visitLeaf(cand[i].leaf, cand[i].s0, cand[i].s1);
    }
    nc = 0;
  };
  for (;;) {
    const int64_t li = idx.x + ld.x * (idx.y + ld.y * idx.z);
    if (skipping && staticFlags) {
      const int k = leafDistance_[li];
      if (k >= 2) {
        ++stats.nodesSkipped;
        if (!proximityLeap(rc, k, Vec3l{0, 0, 0}, ld, sb, idx, s, planeS, startIndex)) return;
        for (int a = 0; a < 3; ++a) tn[a] = crossing(a);
        continue;
      }
    }
    const int a = tn[0] <= tn[1] ? (tn[0] <= tn[2] ? 0 : 2) : (tn[1] <= tn[2] ? 1 : 2);
    const double sc = std::min(tn[a], sb);
    if (sc > s) {
      ++stats.nodesVisited;
      if (ordered) {
        const float b = isMax ? grid_->nodeMax(0, idx) : grid_->nodeMin(0, idx);
        if (!(isMax ? b >= grid_->nodeMin(0, idx) : b <= grid_->nodeMax(0, idx))) {
          ++stats.nodesSkipped;  // no finite voxel
        } else {
          if (nc == kMaxOrdered) finishOrdered();
          cand[nc++] = {b, s, sc, idx};
        }
      } else if (!skipping || !staticFlags || leafActive_[li] != 0) {
        visitLeaf(idx, s, sc);
        if (acc.done) return;
      } else {
        ++stats.nodesSkipped;
      }
    }
    if (tn[a] >= sb || (idx[a] += rc.step[a], idx[a] < 0 || idx[a] >= ld[a])) {
      if (ordered) finishOrdered();
      return;
    }
    s = std::max(s, tn[a]);
    tn[a] = crossing(a);
  }
}

// The samples with s0 ≤ s_k < s1 of one leaf (cells lo..hi−1). Below one sample per cell
// crossing (steps under a voxel) the cells along the ray come from the cell DDA (the same cell
// segments whatever the skipping) and each cell's samples are interpolated at (o − cell) + d·s;
// from a step of one voxel on, each sample finds its cell (floor of its position) and cells
// without samples are never touched. Either way a cell's corners are loaded once.
template <class T>
void VolumeTracer::leafSamples(const RayContext& rc, const Vec3l& lo, const Vec3l& hi, double s0, double s1,
                               RayAccumulator& acc, RenderStats& stats, const std::atomic<uint64_t>* bits,
                               const Vec3l& leafLo) const {
  const double dt = dt_, u = rc.u;
  auto sOf = [&](int64_t k) { return (double(k) + u) * dt; };
  int64_t k = std::max<int64_t>(0, int64_t(std::ceil(s0 / dt - u)));
  while (k > 0 && sOf(k - 1) >= s0) --k;
  while (sOf(k) < s0) ++k;
  if (!(sOf(k) < s1)) return;

  Vec3l brick{-1, -1, -1};
  BrickView view;
  const Lookup* lk = lookup_.get();
  const bool early = options_.earlyTermination;
  const float ertT = float(1.0 - options_.ertThreshold);  // stop when T ≤ 1 − threshold
  const VolumeMode mode = options_.mode;
  const bool cellSkipping = grid_ != nullptr;
  int64_t taken = 0;

  auto load = [&](const Vec3l& c) BRICKRAY_INLINE {
    const Vec3l b{c.x >> brickShift_, c.y >> brickShift_, c.z >> brickShift_};
    if (b != brick) {
      view = source_->brick(timestep_, b);
      brick = b;
    }
    ++stats.cellsVisited;
    return loadCorners<T>(view, c);
  };
  // With skipping, a cell whose corner range cannot contribute gives up its samples; with
  // cell bits that test was made with the leaf's bits (and the corners are not loaded).
  auto skipCell = [&](const CellCorners& cc) BRICKRAY_INLINE {
    if (!cellSkipping || bits) return false;
    const bool skip = cellCannotContribute(cc, acc);
    if (skip) ++stats.cellsSkipped;
    return skip;
  };
  auto bitClear = [&](const Vec3l& c) BRICKRAY_INLINE {
    if (!bits) return false;
    const int bit = int((c.x - leafLo.x) + 8 * ((c.y - leafLo.y) + 8 * (c.z - leafLo.z)));
    if ((bits[bit >> 6].load(std::memory_order_relaxed) >> (bit & 63)) & 1) return false;
    ++stats.cellsSkipped;
    return true;
  };
  // One sample at local coordinates f of a cell; true when the ray is done (early termination).
  auto sample = [&](const CellCorners& cc, const Vec3f& f, double s) BRICKRAY_INLINE {
    const float v = trilinear(cc, f);
    if (checkFinite_ && !std::isfinite(v)) return false;
    ++taken;
    switch (mode) {
      case VolumeMode::kDvr: {
        float a;
        lk->opacity.eval(v, &a);
        if (!(a > 0.0f)) return false;
        // Opacity correction 1 − (1 − α)^e; the common steps 1/2 and 1/4 by square roots.
        if (opacityExp_ == 0.5f)
          a = 1.0f - std::sqrt(1.0f - a);
        else if (opacityExp_ == 0.25f)
          a = 1.0f - std::sqrt(std::sqrt(1.0f - a));
        else if (opacityExp_ != 1.0f)
          a = 1.0f - std::exp2(opacityExp_ * std::log2(1.0f - a));
        float rgb[3];
        lk->color.eval(v, rgb);
        Vec3f col{rgb[0], rgb[1], rgb[2]};
        if (options_.shading) {
          const Vec3f g = cellGradient(cc, f);
          Vec3d n = normalMatrix_ * Vec3d(g);
          const double len = length(n);
          n = (len > 0.0 && std::isfinite(len)) ? n / len : -rc.worldDir;
          if (dot(n, rc.worldDir) > 0.0) n = -n;
          col = shade(col, n, rc.worldDir);
        }
        if (acc.depth == kInf) acc.depth = rc.tEntry + s;
        acc.composite(col, a);
        if (early && acc.transmittance <= ertT) {
          acc.done = true;
          return true;
        }
        return false;
      }
      case VolumeMode::kMip:
      case VolumeMode::kMinIp:
        // The extremum and, among equal values, the nearest: the same whatever order the
        // leaves come in.
        if (!acc.any || (mode == VolumeMode::kMip ? v > acc.extremum : v < acc.extremum) ||
            (v == acc.extremum && rc.tEntry + s < acc.depth)) {
          acc.extremum = v;
          acc.any = true;
          acc.depth = rc.tEntry + s;
        }
        return false;
      case VolumeMode::kXray: {
        const double mu = options_.muScale * (double(v) - options_.valueOffset);
        if (mu > 0.0) {
          if (acc.depth == kInf) acc.depth = rc.tEntry + s;
          acc.optical += mu * dt;
        }
        return false;
      }
    }
    return false;
  };
  auto clamp01 = [](double x) { return std::min(std::max(float(x), 0.0f), 1.0f); };

  if (perSampleCells_) {
    Vec3l cell{-1, -1, -1};
    CellCorners cc{};
    bool skip = false;
    for (double s = sOf(k); s < s1; s = sOf(++k)) {
      const Vec3d p = rc.o + rc.d * s;
      const Vec3l c{std::min(std::max(int64_t(std::floor(p.x)), lo.x), hi.x - 1),
                    std::min(std::max(int64_t(std::floor(p.y)), lo.y), hi.y - 1),
                    std::min(std::max(int64_t(std::floor(p.z)), lo.z), hi.z - 1)};
      if (c != cell) {
        cell = c;
        skip = bitClear(c);
        if (!skip) {
          cc = load(c);
          skip = skipCell(cc);
        }
      }
      if (skip) continue;
      const Vec3f f{clamp01(p.x - double(c.x)), clamp01(p.y - double(c.y)), clamp01(p.z - double(c.z))};
      if (sample(cc, f, s)) break;
    }
    stats.samplesTaken += taken;
    return;
  }

  Vec3l idx;
  {
    const Vec3d p = rc.o + rc.d * sOf(k);
    for (int a = 0; a < 3; ++a)
      idx[a] = startNode(rc, a, p[a], 1.0, sOf(k), lo[a], hi[a], [](int, int64_t i) { return i; });
  }
  auto crossing = [&](int a) {
    return rc.moves[a] ? (double(idx[a] + (rc.step[a] > 0 ? 1 : 0)) - rc.o[a]) * rc.invd[a] : kInf;
  };
  double tn[3] = {crossing(0), crossing(1), crossing(2)};
  double s = sOf(k);
  bool done = false;
  for (;;) {
    const int ax = tn[0] <= tn[1] ? (tn[0] <= tn[2] ? 0 : 2) : (tn[1] <= tn[2] ? 1 : 2);
    const double sc = std::min(tn[ax], s1);
    if (s < sc && bitClear(idx)) {
      while (s < sc) s = sOf(++k);
    }
    if (s < sc) {
      const CellCorners cc = load(idx);
      const Vec3d e = rc.o - Vec3d(idx);
      if (skipCell(cc)) {
        while (s < sc) s = sOf(++k);
      }
      for (; s < sc; s = sOf(++k)) {
        const Vec3d q = e + rc.d * s;
        if (sample(cc, Vec3f{clamp01(q.x), clamp01(q.y), clamp01(q.z)}, s)) {
          done = true;
          break;
        }
      }
      if (done) break;
    }
    if (!(s < s1) || tn[ax] >= s1) break;
    idx[ax] += rc.step[ax];
    if (idx[ax] < lo[ax] || idx[ax] >= hi[ax]) break;
    tn[ax] = crossing(ax);
  }
  stats.samplesTaken += taken;
}

// MIP/MinIP exact: the cells of one leaf along the ray (the cell DDA of the iso walk, the
// same crossing expressions), and in each the extremum of the interpolant over the cell's
// segment, at its ends or where the cubic's derivative vanishes inside it.
template <class T>
void VolumeTracer::exactCells(const RayContext& rc, const Vec3l& lo, const Vec3l& hi, double s0, double s1,
                              RayAccumulator& acc, RenderStats& stats) const {
  const bool isMax = options_.mode == VolumeMode::kMip;
  Vec3l idx;
  {
    const Vec3d p = rc.o + rc.d * s0;
    for (int a = 0; a < 3; ++a)
      idx[a] = startNode(rc, a, p[a], 1.0, s0, lo[a], hi[a], [](int, int64_t i) { return i; });
  }
  auto crossing = [&](int a) {
    return rc.moves[a] ? (double(idx[a] + (rc.step[a] > 0 ? 1 : 0)) - rc.o[a]) * rc.invd[a] : kInf;
  };
  double tn[3] = {crossing(0), crossing(1), crossing(2)};
  double s = s0;
  Vec3l brick{-1, -1, -1};
  BrickView view;
  auto better = [&](float v) { return !acc.any || (isMax ? v > acc.extremum : v < acc.extremum); };
  auto consider = [&](float v, double sv) {
    if (std::isfinite(v) && (better(v) || (v == acc.extremum && rc.tEntry + sv < acc.depth))) {
      acc.extremum = v;
      acc.any = true;
      acc.depth = rc.tEntry + sv;
    }
  };
  for (;;) {
    const int a = tn[0] <= tn[1] ? (tn[0] <= tn[2] ? 0 : 2) : (tn[1] <= tn[2] ? 1 : 2);
    const double sc = std::min(tn[a], s1);
    if (sc > s) {
      const Vec3l b{idx.x >> brickShift_, idx.y >> brickShift_, idx.z >> brickShift_};
      if (b != brick) {
        view = source_->brick(timestep_, b);
        brick = b;
      }
      const CellCorners cc = loadCorners<T>(view, idx);
      ++stats.cellsVisited;
      float cmin = cc.v[0], cmax = cc.v[0];
      bool finite = true;
      for (int i = 0; i < 8; ++i) {
        cmin = std::min(cmin, cc.v[i]);
        cmax = std::max(cmax, cc.v[i]);
        finite &= std::isfinite(cc.v[i]);
      }
      if (finite && (better(isMax ? cmax : cmin) || (isMax ? cmax : cmin) == acc.extremum)) {
        const Vec3d e0 = rc.o + rc.d * s - Vec3d(idx);
        auto valueAt = [&](double x) {
          const Vec3d q = e0 + rc.d * x;
          return trilinear(cc, Vec3f(float(std::min(std::max(q.x, 0.0), 1.0)), float(std::min(std::max(q.y, 0.0), 1.0)),
                                     float(std::min(std::max(q.z, 0.0), 1.0))));
        };
        const double len = sc - s;
        stats.samplesTaken += 2;
        consider(valueAt(0.0), s);
        consider(valueAt(len), sc);
        double coef[4];
        cellCubic<double>(cc, e0, rc.d, coef);
        // f'(x) = 3a x² + 2b x + c; its roots inside the segment are the interior extrema.
        const double qa = 3.0 * coef[0], qb = 2.0 * coef[1], qc = coef[2];
        double roots[2];
        int nr = 0;
        if (qa != 0.0) {
          const double disc = qb * qb - 4.0 * qa * qc;
          if (disc >= 0.0) {
            const double sq = std::sqrt(disc);
            const double qq = -0.5 * (qb + (qb >= 0 ? sq : -sq));
            if (qq != 0.0) {
              roots[nr++] = qq / qa;
              roots[nr++] = qc / qq;
            } else {
              roots[nr++] = 0.0;
            }
          }
        } else if (qb != 0.0) {
          roots[nr++] = -qc / qb;
        }
        for (int i = 0; i < nr; ++i)
          if (roots[i] > 0.0 && roots[i] < len) {
            ++stats.samplesTaken;
            consider(valueAt(roots[i]), s + roots[i]);
          }
      }
    }
    if (tn[a] >= s1) return;
    idx[a] += rc.step[a];
    if (idx[a] < lo[a] || idx[a] >= hi[a]) return;
    s = std::max(s, tn[a]);
    tn[a] = crossing(a);
  }
}

}  // namespace brickray::render

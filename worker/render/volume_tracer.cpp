#include "worker/render/volume_tracer.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <string>

#include "worker/render/cell_access.h"
#include "worker/render/dda.h"
#include "worker/render/iso_intersect.h"
#include "worker/render/start_bounds.h"
#include "worker/render/transfer_lookup.h"

namespace brickray::render {

// The per-sample code of the hot loops: inlined (GCC otherwise keeps some lambdas out of line).
#if defined(__GNUC__)
#define BRICKRAY_INLINE __attribute__((always_inline))
#else
#define BRICKRAY_INLINE
#endif

namespace {

inline Vec3l cellOf(const Vec3d& p, const Vec3l& cellDims) {
  auto one = [](double x, int64_t n) { return int64_t(std::min(std::max(std::floor(x), 0.0), double(n - 1))); };
  return {one(p.x, cellDims.x), one(p.y, cellDims.y), one(p.z, cellDims.z)};
}

inline Vec3f localOf(const Vec3d& p, const Vec3l& c) {
  auto one = [](double x) { return float(std::min(std::max(x, 0.0), 1.0)); };
  return {one(p.x - double(c.x)), one(p.y - double(c.y)), one(p.z - double(c.z))};
}

// The cell of leaf [lo, hi) holding p (floor, clamped to the leaf).
inline Vec3l cellInLeaf(const Vec3d& p, const Vec3l& lo, const Vec3l& hi) {
  return {std::min(std::max(int64_t(std::floor(p.x)), lo.x), hi.x - 1),
          std::min(std::max(int64_t(std::floor(p.y)), lo.y), hi.y - 1),
          std::min(std::max(int64_t(std::floor(p.z)), lo.z), hi.z - 1)};
}

}  // namespace

VolumeSampler::VolumeSampler(BrickSource& source, int64_t timestep)
    : source_(&source), timestep_(timestep), origin_(source.info().origin),
      worldToIndex_(source.info().axes.inverse()), brickShift_(BrickCursor::shiftOf(source.brickCells())),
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
  const CellCorners cc = withBrickType(type_, [&](auto tag) {
    using T = typename decltype(tag)::type;
    return loadCorners<T>(v, c);
  });
  value = trilinear(cc, localOf(p, c));
  return std::isfinite(value);
}

Result<VolumeTracer> VolumeTracer::create(BrickSource& source, int64_t timestep, const VolumeTracerOptions& options,
                                          std::shared_ptr<const TransferFunction> tf) {
  auto space = VolumeSpace::of(source, timestep);
  if (!space) return space.error();
  if (!(options.step > 0.0) || !std::isfinite(options.step))
    return invalidArgument("the sample step must be positive and finite");
  if (options.mode == VolumeMode::kDvr && !tf) return invalidArgument("dvr needs a transfer function");
  VolumeTracer vt;
  vt.source_ = &source;
  vt.timestep_ = timestep;
  vt.options_ = options;
  vt.tf_ = std::move(tf);
  vt.space_ = *space;
  vt.type_ = source.brickType();
  vt.dt_ = options.step * vt.space_.minSpacing;
  vt.opacityExp_ = float(options.step);
  CellTest& ct = vt.cellTest_;
  ct.mode = options.mode;
  ct.muScale = options.muScale;
  ct.valueOffset = options.valueOffset;
  if (options.mode == VolumeMode::kDvr) {
    vt.lookup_ = std::make_shared<TransferLookup>(*vt.tf_);
    ct.tf = vt.tf_;
    // The opacity is 0 up to the last zero point before the first non-zero one (and from the
    // first zero point after the last non-zero one): cells entirely there are transparent.
    const auto& op = vt.tf_->opacityPoints();
    size_t first = 0;
    while (first < op.size() && op[first].alpha == 0.0f) ++first;
    if (first == op.size()) {
      ct.zeroBelow = std::numeric_limits<float>::infinity();
    } else if (first > 0) {
      ct.zeroBelow = float(op[first - 1].value);
      if (double(ct.zeroBelow) > op[first - 1].value) ct.zeroBelow = std::nextafter(ct.zeroBelow, -INFINITY);
    }
    // Zero stretches between non-zero points need the range-max table per cell.
    for (size_t i = first; i + 1 < op.size(); ++i)
      if (op[i].alpha == 0.0f && i > first) ct.tfHasGaps = true;
    size_t last = op.size();
    while (last > 0 && op[last - 1].alpha == 0.0f) --last;
    if (last > 0 && last < op.size()) {
      ct.zeroAbove = float(op[last].value);
      if (double(ct.zeroAbove) < op[last].value) ct.zeroAbove = std::nextafter(ct.zeroAbove, INFINITY);
    }
  }
  // The grid and the selector only when skipping needs them (nothing for a reference render).
  if (!options.skipping || vt.space_.empty()) {
    vt.checkFinite_ = true;
    return vt;
  }
  vt.grid_ = &source.grid(timestep);
  vt.checkFinite_ = vt.grid_->hasNonFinite();
  const MinMaxGrid& g = *vt.grid_;
  ValueSelector::NodePredicate node;
  std::string key;
  std::shared_ptr<const void> owner;
  char buf[160];
  // A value can exceed its node's range by an ulp of interpolation rounding: the X-ray test
  // widens the range by a relative 1e-6 of the volume range (maxOpacity has its own margin).
  const double slack = 1e-6 * std::max(1.0, double(g.valueMax()) - double(g.valueMin()));
  switch (options.mode) {
    case VolumeMode::kDvr: {
      std::shared_ptr<const TransferFunction> tfp = vt.tf_;
      node = [tfp](const MinMaxGrid& grid, int level, const Vec3l& n) {
        const float lo = grid.nodeMin(level, n), hi = grid.nodeMax(level, n);
        return lo <= hi && tfp->maxOpacity(lo, hi) > 0.0f;
      };
      std::snprintf(buf, sizeof buf, "dvr %p", static_cast<const void*>(tfp.get()));
      owner = tfp;
      break;
    }
    case VolumeMode::kXray: {
      const double mu = options.muScale, off = options.valueOffset;
      node = [mu, off, slack](const MinMaxGrid& grid, int level, const Vec3l& n) {
        const float lo = grid.nodeMin(level, n), hi = grid.nodeMax(level, n);
        return lo <= hi && (mu * (double(lo) - slack - off) > 0.0 || mu * (double(hi) + slack - off) > 0.0);
      };
      std::snprintf(buf, sizeof buf, "xray %a %a", mu, off);
      break;
    }
    case VolumeMode::kMip:
    case VolumeMode::kMinIp:
      // The static part of "can beat the running extremum": the leaf holds a finite value.
      node = [](const MinMaxGrid& grid, int level, const Vec3l& n) {
        return grid.nodeMin(level, n) <= grid.nodeMax(level, n);
      };
      std::snprintf(buf, sizeof buf, "finite");
      break;
  }
  key = buf;
  // The cell predicate owns a copy of what it needs: a cached selector outlives this tracer.
  auto cell = [test = ct](const CellCorners& cc) { return !test.cannotContribute(cc, RayAccumulator{}); };
  auto build = [&] { return ValueSelector::build(source, timestep, node, cell); };
  vt.selector_ = options.cache ? options.cache->selector(&source, timestep, key, owner, build)
                               : std::shared_ptr<const ValueSelector>(build());
  return vt;
}

std::vector<float> VolumeTracer::startBounds(const Camera& camera) const {
  if (!selector_ || (options_.mode != VolumeMode::kDvr && options_.mode != VolumeMode::kXray)) return {};
  return leafStartBounds(camera, source_->info(), *grid_, selector_->leafFlags());
}

VolumeTracer::RayContext VolumeTracer::prepare(const Ray& ray, double jitter) const {
  RayContext rc;
  static_cast<IndexRay&>(rc) = space_.ray(ray, BoxPolicy::kSnapParallel);
  rc.u = jitter;
  rc.worldDir = ray.dir;
  return rc;
}

void VolumeTracer::integrate(const RayContext& rc, double ta, double tb, RayAccumulator& acc,
                             RenderStats& stats) const {
  if (!rc.inside || acc.done) return;
  const double sa = std::max(ta, rc.tEntry) - rc.tEntry;
  const double sb = std::min(tb, rc.tExit) - rc.tEntry;
  if (!(sa < sb)) return;
  withBrickType(type_, [&](auto tag) {
    using T = typename decltype(tag)::type;
    const bool ordered = selector_ != nullptr;
    switch (options_.mode) {
      case VolumeMode::kDvr: walkInOrder<T, VolumeMode::kDvr>(rc, sa, sb, acc, stats); break;
      case VolumeMode::kXray: walkInOrder<T, VolumeMode::kXray>(rc, sa, sb, acc, stats); break;
      case VolumeMode::kMip:
        if (ordered)
          walkOrdered<T, VolumeMode::kMip>(rc, sa, sb, acc, stats);
        else
          walkInOrder<T, VolumeMode::kMip>(rc, sa, sb, acc, stats);
        break;
      case VolumeMode::kMinIp:
        if (ordered)
          walkOrdered<T, VolumeMode::kMinIp>(rc, sa, sb, acc, stats);
        else
          walkInOrder<T, VolumeMode::kMinIp>(rc, sa, sb, acc, stats);
        break;
    }
  });
}

bool VolumeTracer::CellTest::cannotContribute(const CellCorners& cc, const RayAccumulator& acc) const {
  float cmin = cc.v[0], cmax = cc.v[0];
  for (int i = 1; i < 8; ++i) {
    cmin = std::min(cmin, cc.v[i]);
    cmax = std::max(cmax, cc.v[i]);
  }
  // Strict comparisons: an interpolated value exceeds the corners by at most an ulp.
  bool skip = false;
  switch (mode) {
    case VolumeMode::kDvr:
      skip = cmax < zeroBelow || cmin > zeroAbove || (tfHasGaps && tf->maxOpacity(cmin, cmax) == 0.0f);
      break;
    case VolumeMode::kMip: skip = acc.any && cmax < acc.extremum; break;
    case VolumeMode::kMinIp: skip = acc.any && cmin > acc.extremum; break;
    case VolumeMode::kXray:
      skip = muScale * (double(cmax) - valueOffset) < 0.0 && muScale * (double(cmin) - valueOffset) < 0.0;
      break;
  }
  return skip && std::isfinite(cmin) && std::isfinite(cmax);
}

// The leaves front to back (dvr, xray; mip/minip without skipping): each segment's samples in
// order, until the ray terminates.
template <class T, VolumeMode M>
void VolumeTracer::walkInOrder(const RayContext& rc, double sa, double sb, RayAccumulator& acc,
                               RenderStats& stats) const {
  SegmentIterator it;
  it.start(rc, space_.leaves, selector_.get(), sa, sb);
  LeafSegment seg;
  const bool exact = (M == VolumeMode::kMip || M == VolumeMode::kMinIp) && options_.exact;
  while (it.next(seg, stats)) {
    if (exact)
      exactCells<T, M>(rc, seg, acc, stats);
    else
      leafSamples<T, M>(rc, seg, seg.s0, seg.s1, acc, stats);
    if (acc.done) return;
  }
}

// mip/minip with skipping: the leaves along the ray first (no voxel touched), then visited from
// the most promising range down, until no remaining leaf can change the result.
template <class T, VolumeMode M>
void VolumeTracer::walkOrdered(const RayContext& rc, double sa, double sb, RayAccumulator& acc,
                               RenderStats& stats) const {
  constexpr bool isMax = M == VolumeMode::kMip;
  struct Candidate {
    float bound;
    LeafSegment seg;
  };
  // Per thread, reused across rays (a stack array of this size would cost its stack probes on
  // every call).
  thread_local std::vector<Candidate> candidates;
  constexpr int kMaxOrdered = 4096;
  if (candidates.size() < size_t(kMaxOrdered)) candidates.resize(kMaxOrdered);
  Candidate* cand = candidates.data();
  int nc = 0;
  auto visit = [&](const LeafSegment& seg) {
    if (options_.exact)
      exactCells<T, M>(rc, seg, acc, stats);
    else
      leafSamples<T, M>(rc, seg, seg.s0, seg.s1, acc, stats);
  };
  // A leaf whose bound cannot beat the extremum so far, or only tie it behind its depth.
  auto hopeless = [&](float b, double s0) {
    if (!acc.any) return false;
    if (isMax ? b < acc.extremum : b > acc.extremum) return true;
    return b == acc.extremum && rc.tEntry + s0 >= acc.depth;
  };
  auto finish = [&] {
    std::sort(cand, cand + nc, [&](const Candidate& a, const Candidate& b) {
      if (a.bound != b.bound) return isMax ? a.bound > b.bound : a.bound < b.bound;
      return a.seg.s0 < b.seg.s0;
    });
    for (int i = 0; i < nc; ++i) {
      if (hopeless(cand[i].bound, cand[i].seg.s0)) {
        // Sorted: every later leaf is at best tied; the ties still need their depth test.
        if (isMax ? cand[i].bound < acc.extremum : cand[i].bound > acc.extremum) {
          stats.nodesSkipped += nc - i;
          break;
        }
        ++stats.nodesSkipped;
        continue;
      }
      visit(cand[i].seg);
    }
    nc = 0;
  };
  SegmentIterator it;
  it.start(rc, space_.leaves, selector_.get(), sa, sb);
  LeafSegment seg;
  while (it.next(seg, stats)) {
    if (nc == kMaxOrdered) finish();
    cand[nc++] = {isMax ? grid_->nodeMax(0, seg.leaf) : grid_->nodeMin(0, seg.leaf), seg};
  }
  finish();
}

// The samples of one leaf segment with s0 ≤ s_k < s1. Each sample is interpolated in the cell
// of the leaf holding its position (floor, clamped to the leaf); a cell's corners are loaded
// once for the run of samples inside it. With the selector, a regular leaf's samples are first
// clipped to the box of its contributing cells (widened by a ten-millionth of a step, so a
// sample whose position rounds into the box is never cut: the cell bits, not the box, decide),
// and a sample in a cell without its bit is passed without loading the corners.
template <class T, VolumeMode M>
void VolumeTracer::leafSamples(const RayContext& rc, const LeafSegment& seg, double s0, double s1,
                               RayAccumulator& acc, RenderStats& stats) const {
  const double dt = dt_, u = rc.u;
  const ValueSelector* sel = selector_.get();
  const std::atomic<uint64_t>* bits = nullptr;  // a regular leaf's bits (one block)
  const bool regular = space_.leaves.regular(seg.leaf);
  if (sel && M != VolumeMode::kMip && M != VolumeMode::kMinIp && regular) {
    const ValueSelector::BlockCells bc = sel->blockCells<T>(seg.leaf, sel->blockSlot(seg.leaf));
    if (bc.box == 0) return;
    Vec3l blo, bhi;
    double ca = s0, cb = s1;
    if (!clipToCellBox(rc, bc.box, seg.cellLo, seg.cellHi, blo, bhi, ca, cb)) return;
    const double margin = 1e-7 * dt;
    s0 = std::max(s0, ca - margin);
    s1 = std::min(s1, cb + margin);
    bits = bc.bits;
  }
  auto sOf = [&](int64_t k) BRICKRAY_INLINE { return (double(k) + u) * dt; };
  int64_t k = std::max<int64_t>(0, int64_t(std::ceil(s0 / dt - u)));
  while (k > 0 && sOf(k - 1) >= s0) --k;
  while (sOf(k) < s0) ++k;
  if (!(sOf(k) < s1)) return;

  BrickCursor cursor(*source_, timestep_);
  const TransferLookup* lk = lookup_.get();
  const bool early = options_.earlyTermination;
  const float ertT = float(1.0 - options_.ertThreshold);  // stop when T ≤ 1 − threshold
  // Cells rejected statically: a regular leaf's bits; elsewhere (the last leaf along an axis)
  // the per-cell corner test, and for mip/minip the running extremum.
  const bool cellTest = sel != nullptr && bits == nullptr;
  int64_t taken = 0;
  Vec3l cell{-1, -1, -1};
  CellCorners cc{};
  bool skip = false;
  for (double s = sOf(k); s < s1; s = sOf(++k)) {
    const Vec3d p = rc.o + rc.d * s;
    const Vec3l c = cellInLeaf(p, seg.cellLo, seg.cellHi);
    if (c != cell) {
      cell = c;
      ++stats.cellsVisited;
      skip = bits && !ValueSelector::bitSet(bits, {c.x - seg.cellLo.x, c.y - seg.cellLo.y, c.z - seg.cellLo.z});
      if (!skip) {
        cc = cursor.template corners<T>(c);
        skip = cellTest && cellTest_.cannotContribute(cc, acc);
      }
      if (skip) ++stats.cellsSkipped;
    }
    if (skip) continue;
    const Vec3f f = localOf(p, c);
    const float v = trilinear(cc, f);
    if (checkFinite_ && !std::isfinite(v)) continue;
    ++taken;
    if constexpr (M == VolumeMode::kDvr) {
      float a;
      lk->opacity.eval(v, &a);
      if (!(a > 0.0f)) continue;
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
      if (options_.shading) col = shade(col, cellNormal(cc, f, space_.normalMatrix, rc.worldDir), rc.worldDir);
      if (acc.depth == kInf) acc.depth = rc.tEntry + s;
      acc.composite(col, a);
      if (early && acc.transmittance <= ertT) {
        acc.done = true;
        break;
      }
    } else if constexpr (M == VolumeMode::kMip || M == VolumeMode::kMinIp) {
      // The extremum and, among equal values, the nearest: the same whatever order the leaves
      // come in.
      if (!acc.any || (M == VolumeMode::kMip ? v > acc.extremum : v < acc.extremum) ||
          (v == acc.extremum && rc.tEntry + s < acc.depth)) {
        acc.extremum = v;
        acc.any = true;
        acc.depth = rc.tEntry + s;
      }
    } else {  // xray
      const double mu = options_.muScale * (double(v) - options_.valueOffset);
      if (mu > 0.0) {
        if (acc.depth == kInf) acc.depth = rc.tEntry + s;
        acc.optical += mu * dt;
      }
    }
  }
  stats.samplesTaken += taken;
}

// MIP/MinIP exact: the cells of one leaf along the ray (the cell walk of the iso tracer, the
// same crossing expressions), and in each the extremum of the interpolant over the cell's
// segment, at its ends or where the cubic's derivative vanishes inside it.
template <class T, VolumeMode M>
void VolumeTracer::exactCells(const RayContext& rc, const LeafSegment& seg, RayAccumulator& acc,
                              RenderStats& stats) const {
  constexpr bool isMax = M == VolumeMode::kMip;
  Dda<IndexRay, CellBounds> w(rc, CellBounds{}, 1, seg.cellLo, seg.cellHi, seg.s0);
  BrickCursor cursor(*source_, timestep_);
  auto better = [&](float v) { return !acc.any || (isMax ? v > acc.extremum : v < acc.extremum); };
  auto consider = [&](float v, double sv) {
    if (std::isfinite(v) && (better(v) || (v == acc.extremum && rc.tEntry + sv < acc.depth))) {
      acc.extremum = v;
      acc.any = true;
      acc.depth = rc.tEntry + sv;
    }
  };
  for (;;) {
    const double sc = w.segmentEnd(seg.s1);
    const double s = w.s;
    if (sc > s) {
      const Vec3l& c = w.idx;
      const CellCorners cc = cursor.template corners<T>(c);
      ++stats.cellsVisited;
      float cmin = cc.v[0], cmax = cc.v[0];
      bool finite = true;
      for (int i = 0; i < 8; ++i) {
        cmin = std::min(cmin, cc.v[i]);
        cmax = std::max(cmax, cc.v[i]);
        finite &= std::isfinite(cc.v[i]);
      }
      if (finite && (better(isMax ? cmax : cmin) || (isMax ? cmax : cmin) == acc.extremum)) {
        const Vec3d e0 = rc.o + rc.d * s - Vec3d(c);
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
    if (!w.advance(seg.s1)) return;
  }
}

}  // namespace brickray::render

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
#include "worker/render/sample_kernels.h"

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
  return {std::min(std::max(int64_t(floorFast(p.x)), lo.x), hi.x - 1),
          std::min(std::max(int64_t(floorFast(p.y)), lo.y), hi.y - 1),
          std::min(std::max(int64_t(floorFast(p.z)), lo.z), hi.z - 1)};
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
  vt.invDt_ = 1.0 / vt.dt_;
  vt.opacityExp_ = float(options.step);
  CellTest& ct = vt.cellTest_;
  ct.mode = options.mode;
  ct.muScale = options.muScale;
  ct.valueOffset = options.valueOffset;
  if (options.mode == VolumeMode::kDvr) {
    vt.classifier_ = std::make_shared<DvrClassifier>(*vt.tf_, vt.opacityExp_);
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
  BrickCursor cursor(*source_, timestep_);
  const bool exact = (M == VolumeMode::kMip || M == VolumeMode::kMinIp) && options_.exact;
  while (it.next(seg, stats)) {
    if (exact)
      exactCells<T, M>(rc, seg, cursor, acc, stats);
    else
      leafSamples<T, M>(rc, seg, seg.s0, seg.s1, cursor, acc, stats);
    if (acc.done) return;
  }
}

// mip/minip with skipping: the leaves along the ray first (no voxel touched), then visited from
// the most promising range down, until no remaining leaf can change the result.
template <class T, VolumeMode M>
void VolumeTracer::walkOrdered(const RayContext& rc, double sa, double sb, RayAccumulator& acc,
                               RenderStats& stats) const {
  constexpr bool isMax = M == VolumeMode::kMip;
  // The leaves along the ray (segments, in order) and their bounds; visited from the best bound
  // down (a heap: most leaves turn hopeless after the first few visits, so a full sort is
  // wasted), equal bounds front first.
  struct Candidate {
    float bound;
    int32_t index;   // into segments
    double s0;
  };
  // Per thread, reused across rays (stack arrays of this size would cost their stack probes on
  // every call).
  thread_local std::vector<Candidate> candidates;
  thread_local std::vector<LeafSegment> segments;
  constexpr int kMaxOrdered = 4096;
  if (candidates.size() < size_t(kMaxOrdered)) {
    candidates.resize(kMaxOrdered);
    segments.resize(kMaxOrdered);
  }
  Candidate* cand = candidates.data();
  int nc = 0;
  BrickCursor cursor(*source_, timestep_);
  auto visit = [&](const LeafSegment& seg) {
    if (options_.exact)
      exactCells<T, M>(rc, seg, cursor, acc, stats);
    else
      leafSamples<T, M>(rc, seg, seg.s0, seg.s1, cursor, acc, stats);
  };
  // A leaf whose bound cannot beat the extremum so far, or only tie it behind its depth.
  auto hopeless = [&](float b, double s0) {
    if (!acc.any) return false;
    if (isMax ? b < acc.extremum : b > acc.extremum) return true;
    return b == acc.extremum && rc.tEntry + s0 >= acc.depth;
  };
  // Heap order: the best bound on top; among equal bounds the nearest.
  auto worse = [](const Candidate& a, const Candidate& b) {
    if (a.bound != b.bound) return isMax ? a.bound < b.bound : a.bound > b.bound;
    return a.s0 > b.s0;
  };
  auto finish = [&] {
    std::make_heap(cand, cand + nc, worse);
    for (int left = nc; left > 0; --left) {
      std::pop_heap(cand, cand + left, worse);
      const Candidate& c = cand[left - 1];
      if (hopeless(c.bound, c.s0)) {
        // Every later leaf is at best tied; the ties still need their depth test.
        if (isMax ? c.bound < acc.extremum : c.bound > acc.extremum) {
          stats.nodesSkipped += left;
          break;
        }
        ++stats.nodesSkipped;
        continue;
      }
      visit(segments[size_t(c.index)]);
    }
    nc = 0;
  };
  SegmentIterator it;
  it.start(rc, space_.leaves, selector_.get(), sa, sb);
  while (it.next(segments[size_t(nc)], stats)) {
    const LeafSegment& seg = segments[size_t(nc)];
    cand[nc] = {isMax ? grid_->nodeMax(0, seg.leaf) : grid_->nodeMin(0, seg.leaf), nc, seg.s0};
    if (++nc == kMaxOrdered) finish();
  }
  finish();
}

// The samples of one leaf segment with s0 ≤ s_k < s1. Each sample is interpolated in the cell
// of the leaf holding its position (floor, clamped to the leaf). With the selector, a regular
// leaf's samples are first clipped to the box of its contributing cells (widened by a
// ten-millionth of a step, so a sample whose position rounds into the box is never cut: what a
// sample outside the box adds is exactly nothing, as its cell cannot contribute).
//
// The values come from the SIMD kernel (sample_kernels.h) a batch at a time; what depends on
// the order of the samples (compositing and early termination, the extremum and its depth, the
// optical depth) runs over the batch in order. A leaf that straddles two bricks (the last leaf
// along an axis can) and dvr with gradient shading take the samples one by one with the same
// formulas, so every sample has the same value on every path.
template <class T, VolumeMode M>
bool VolumeTracer::sampleRange(const RayContext& rc, const LeafSegment& seg, double s0, double s1, int64_t& k,
                               int64_t& kEnd) const {
  const double dt = dt_, u = rc.u;
  const ValueSelector* sel = selector_.get();
  if (sel && M != VolumeMode::kMip && M != VolumeMode::kMinIp && space_.leaves.regular(seg.leaf)) {
    const ValueSelector::BlockCells bc = sel->blockCells<T>(seg.leaf, sel->blockSlot(seg.leaf));
    if (bc.box == 0) return false;
    Vec3l blo, bhi;
    double ca = s0, cb = s1;
    if (!clipToCellBox(rc, bc.box, seg.cellLo, seg.cellHi, blo, bhi, ca, cb)) return false;
    const double margin = 1e-7 * dt;
    s0 = std::max(s0, ca - margin);
    s1 = std::min(s1, cb + margin);
  }
  auto sOf = [&](int64_t i) BRICKRAY_INLINE { return (double(i) + u) * dt; };
  // A first guess from the step's reciprocal, then exact by the samples' own parameters.
  k = std::max<int64_t>(0, int64_t(ceilFast(s0 * invDt_ - u)));
  while (k > 0 && sOf(k - 1) >= s0) --k;
  while (sOf(k) < s0) ++k;
  if (!(sOf(k) < s1)) return false;
  kEnd = std::max<int64_t>(k + 1, int64_t(ceilFast(s1 * invDt_ - u)));
  while (kEnd > k && sOf(kEnd - 1) >= s1) --kEnd;
  while (sOf(kEnd) < s1) ++kEnd;
  return true;
}

bool VolumeTracer::kernelLeaf(const BrickCursor& cursor, const LeafSegment& seg) const {
  const int shift = cursor.shift();
  return (seg.cellLo.x >> shift) == ((seg.cellHi.x - 1) >> shift) &&
         (seg.cellLo.y >> shift) == ((seg.cellHi.y - 1) >> shift) &&
         (seg.cellLo.z >> shift) == ((seg.cellHi.z - 1) >> shift) &&
         !(options_.mode == VolumeMode::kDvr && options_.shading) && options_.kernels;
}

template <class T, VolumeMode M>
void VolumeTracer::leafSamples(const RayContext& rc, const LeafSegment& seg, double s0, double s1,
                               BrickCursor& cursor, RayAccumulator& acc, RenderStats& stats) const {
  const double dt = dt_, u = rc.u;
  auto sOf = [&](int64_t i) BRICKRAY_INLINE { return (double(i) + u) * dt; };
  int64_t k, kEnd;
  if (!sampleRange<T, M>(rc, seg, s0, s1, k, kEnd)) return;
  const BrickView& view = cursor.viewOf(seg.cellLo);
  const bool batched = kernelLeaf(cursor, seg);
  const bool early = options_.earlyTermination;
  const float ertT = float(1.0 - options_.ertThreshold);  // stop when T ≤ 1 − threshold

  if (batched) {
    SampleRun run;
    fillRun(view, seg, run.voxels, run.type, run.strideY, run.strideZ, run.first, run.lo, run.hi);
    for (int ax = 0; ax < 3; ++ax) {
      run.o[ax] = rc.o[ax];
      run.d[ax] = rc.d[ax];
    }
    run.u = u;
    run.dt = dt;
    RunState st;
    st.tEntry = rc.tEntry;
    st.checkFinite = checkFinite_;
    st.color = acc.color;
    st.transmittance = acc.transmittance;
    st.depth = acc.depth;
    st.extremum = acc.extremum;
    st.any = acc.any;
    st.optical = acc.optical;
    if constexpr (M == VolumeMode::kDvr) {
      st.early = early;
      st.ertT = ertT;
      st.opacityExp = classifier_->rawAlpha() ? opacityExp_ : 0.0f;
      dvrRun(run, *classifier_, k, kEnd, st);
    } else if constexpr (M == VolumeMode::kXray) {
      st.muScale = options_.muScale;
      st.valueOffset = options_.valueOffset;
      xrayRun(run, k, kEnd, st);
    } else {
      st.isMax = M == VolumeMode::kMip;
      extremumRun(run, k, kEnd, st);
    }
    acc.color = st.color;
    acc.transmittance = st.transmittance;
    acc.depth = st.depth;
    acc.done = st.done;
    acc.extremum = st.extremum;
    acc.any = st.any;
    acc.optical = st.optical;
    stats.samplesTaken += st.taken;
    return;
  }

  // One sample at a time: the kernels' formulas (and the classifier's classifyOne).
  int64_t taken = 0;
  auto take = [&](float val, double s, float alpha, const Vec3f& col) BRICKRAY_INLINE {
    if (checkFinite_ && !std::isfinite(val)) return false;
    ++taken;
    if constexpr (M == VolumeMode::kDvr) {
      if (!(alpha > 0.0f)) return false;
      if (classifier_->rawAlpha()) alpha = 1.0f - std::exp2(opacityExp_ * std::log2(1.0f - alpha));
      if (acc.depth == kInf) acc.depth = rc.tEntry + s;
      acc.composite(col, alpha);
      if (early && acc.transmittance <= ertT) {
        acc.done = true;
        return true;
      }
    } else if constexpr (M == VolumeMode::kMip || M == VolumeMode::kMinIp) {
      // The extremum and, among equal values, the nearest: the same whatever order the leaves
      // come in.
      if (!acc.any || (M == VolumeMode::kMip ? val > acc.extremum : val < acc.extremum) ||
          (val == acc.extremum && rc.tEntry + s < acc.depth)) {
        acc.extremum = val;
        acc.any = true;
        acc.depth = rc.tEntry + s;
      }
    } else {  // xray
      const double mu = options_.muScale * (double(val) - options_.valueOffset);
      if (mu > 0.0) {
        if (acc.depth == kInf) acc.depth = rc.tEntry + s;
        acc.optical += mu * dt;
      }
    }
    return false;
  };
  Vec3l cell{-1, -1, -1};
  CellCorners cc{};
  for (; k < kEnd; ++k) {
    const double s = sOf(k);
    const Vec3d p = rc.o + rc.d * s;
    const Vec3l c = cellInLeaf(p, seg.cellLo, seg.cellHi);
    if (c != cell) {
      cell = c;
      cc = cursor.template corners<T>(c);
    }
    const Vec3f f = localOf(p, c);
    const float val = trilinear(cc, f);
    float alpha = 0.0f;
    Vec3f col{0, 0, 0};
    if constexpr (M == VolumeMode::kDvr) {
      classifier_->classifyOne(val, alpha, col);
      if (options_.shading && alpha > 0.0f && std::isfinite(val))
        col = shade(col, cellNormal(cc, f, space_.normalMatrix, rc.worldDir), rc.worldDir);
    }
    if (take(val, s, alpha, col)) break;
  }
  stats.samplesTaken += taken;
}

void VolumeTracer::fillRun(const BrickView& view, const LeafSegment& seg, const uint8_t*& voxels, BrickType& type,
                           int32_t& strideY, int32_t& strideZ, int32_t first[3], int32_t lo[3], int32_t hi[3]) const {
  voxels = static_cast<const uint8_t*>(view.voxels);
  type = type_;
  strideY = int32_t(view.strideY);
  strideZ = int32_t(view.strideZ);
  for (int ax = 0; ax < 3; ++ax) {
    first[ax] = int32_t(view.firstVoxel[ax]);
    lo[ax] = int32_t(seg.cellLo[ax]);
    hi[ax] = int32_t(seg.cellHi[ax]);
  }
}

bool VolumeTracer::packetsApply() const {
  return options_.mode == VolumeMode::kDvr && !options_.shading && options_.kernels;
}

// A packet of rays, lanes grouped by the leaf their next segment is in (SegmentPacket): each
// group's samples go through the packet kernel in lockstep, one brick view for all. Lanes of
// other leaves wait for a later round, so each ray still meets its segments front to back and
// gets exactly the pixels integrate() gives it.
void VolumeTracer::integratePacket(const RayContext* rc, const double* ta, RayAccumulator* acc, int n,
                                   RenderStats& stats) const {
  withBrickType(type_, [&](auto tag) {
    using T = typename decltype(tag)::type;
    SegmentPacket<kPacketLanes> sp;
    for (int i = 0; i < n; ++i) {
      if (!rc[i].inside || acc[i].done) continue;
      const double sa = std::max(ta[i], rc[i].tEntry) - rc[i].tEntry, sb = rc[i].sEnd();
      if (sa < sb) sp.start(i, rc[i], space_.leaves, selector_.get(), sa, sb, stats);
    }
    PacketState ps;
    ps.checkFinite = checkFinite_;
    ps.early = options_.earlyTermination;
    ps.ertT = float(1.0 - options_.ertThreshold);
    ps.opacityExp = classifier_->rawAlpha() ? opacityExp_ : 0.0f;
    for (int i = 0; i < n; ++i) {
      ps.color[0][i] = acc[i].color.x;
      ps.color[1][i] = acc[i].color.y;
      ps.color[2][i] = acc[i].color.z;
      ps.transmittance[i] = acc[i].transmittance;
      ps.depth[i] = acc[i].depth;
    }
    BrickCursor cursor(*source_, timestep_);
    PacketRun pr;
    pr.dt = dt_;
    const int shift = cursor.shift();
    auto brickOf = [&](const LeafSegment& sg) {
      return Vec3l{sg.cellLo.x >> shift, sg.cellLo.y >> shift, sg.cellLo.z >> shift};
    };
    for (uint32_t pending; (pending = sp.pending) != 0;) {
      // The lanes whose next segment lies in the brick of the first pending lane's (and in one
      // brick: the last leaf along an axis may straddle two, and is taken lane by lane).
      const LeafSegment& first = sp.seg[__builtin_ctz(pending)];
      const Vec3l brick = brickOf(first);
      const BrickView& view = cursor.viewOf(first.cellLo);
      uint32_t group = 0, single = 0;
      for (uint32_t p = pending; p; p &= p - 1) {
        const int i = __builtin_ctz(p);
        if (!kernelLeaf(cursor, sp.seg[i]))
          single |= (i == __builtin_ctz(pending)) ? 1u << i : 0u;
        else if (brickOf(sp.seg[i]) == brick)
          group |= 1u << i;
      }
      if (single) group = single;
      if (single) {
        // A leaf across two bricks: on its own (the same samples, the same values).
        const int i = __builtin_ctz(single);
        RayAccumulator a = acc[i];
        a.color = {ps.color[0][i], ps.color[1][i], ps.color[2][i]};
        a.transmittance = ps.transmittance[i];
        a.depth = ps.depth[i];
        BrickCursor own(*source_, timestep_);
        leafSamples<T, VolumeMode::kDvr>(rc[i], sp.seg[i], sp.seg[i].s0, sp.seg[i].s1, own, a, stats);
        ps.color[0][i] = a.color.x;
        ps.color[1][i] = a.color.y;
        ps.color[2][i] = a.color.z;
        ps.transmittance[i] = a.transmittance;
        ps.depth[i] = a.depth;
        if (a.done) ps.done |= 1u << i;
      } else {
        int32_t lo[3], hi[3];
        fillRun(view, first, pr.voxels, pr.type, pr.strideY, pr.strideZ, pr.first, lo, hi);
        for (int i = 0; i < kPacketLanes; ++i) pr.k[i] = pr.kEnd[i] = 0;
        for (uint32_t g = group; g; g &= g - 1) {
          const int i = __builtin_ctz(g);
          const LeafSegment& sg = sp.seg[i];
          if (!sampleRange<T, VolumeMode::kDvr>(rc[i], sg, sg.s0, sg.s1, pr.k[i], pr.kEnd[i])) pr.k[i] = pr.kEnd[i] = 0;
          for (int ax = 0; ax < 3; ++ax) {
            pr.o[ax][i] = rc[i].o[ax];
            pr.d[ax][i] = rc[i].d[ax];
            pr.lo[ax][i] = int32_t(sg.cellLo[ax]);
            pr.hi[ax][i] = int32_t(sg.cellHi[ax]);
          }
          pr.u[i] = rc[i].u;
          pr.tEntry[i] = rc[i].tEntry;
        }
        dvrPacket(pr, *classifier_, ps);
      }
      for (uint32_t g = group; g; g &= g - 1) {
        const int i = __builtin_ctz(g);
        if (ps.done >> i & 1)
          sp.retire(i);
        else
          sp.advance(i, stats);
      }
    }
    for (int i = 0; i < n; ++i) {
      acc[i].color = {ps.color[0][i], ps.color[1][i], ps.color[2][i]};
      acc[i].transmittance = ps.transmittance[i];
      acc[i].depth = ps.depth[i];
      acc[i].done = acc[i].done || (ps.done >> i & 1);
    }
    stats.samplesTaken += ps.taken;
  });
}

// MIP/MinIP exact: the cells of one leaf along the ray (the cell walk of the iso tracer, the
// same crossing expressions), and in each the extremum of the interpolant over the cell's
// segment, at its ends or where the cubic's derivative vanishes inside it.
template <class T, VolumeMode M>
void VolumeTracer::exactCells(const RayContext& rc, const LeafSegment& seg, BrickCursor& cursor, RayAccumulator& acc,
                              RenderStats& stats) const {
  constexpr bool isMax = M == VolumeMode::kMip;
  Dda<IndexRay, CellBounds> w(rc, CellBounds{}, 1, seg.cellLo, seg.cellHi, seg.s0);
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

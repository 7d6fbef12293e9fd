#include "worker/render/volume_tracer.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <optional>
#include <string>

#include "worker/render/cell_access.h"
#include "worker/render/dda.h"
#include "worker/render/iso_intersect.h"
#include "worker/render/start_bounds.h"
#include "worker/render/filters.h"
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

}  // namespace

VolumeSampler::VolumeSampler(BrickSource& source, int64_t timestep, FilterMode filter,
                             std::shared_ptr<const CoefficientVolume> coefficients)
    : source_(&source), timestep_(timestep), origin_(source.info().origin),
      worldToIndex_(source.info().axes.inverse()), brickShift_(BrickCursor::shiftOf(source.brickCells())),
      type_(source.brickType()), filter_(filter), coefficients_(std::move(coefficients)) {
  const Vec3l& d = source.info().dims;
  cellDims_ = {std::max<int64_t>(d.x - 1, 0), std::max<int64_t>(d.y - 1, 0), std::max<int64_t>(d.z - 1, 0)};
}

bool VolumeSampler::valueAt(const Vec3d& world, float& value) const {
  if (cellDims_.x == 0 || cellDims_.y == 0 || cellDims_.z == 0) return false;
  const Vec3d p = worldToIndex_ * (world - origin_);
  for (int a = 0; a < 3; ++a)
    if (!(p[a] >= 0.0 && p[a] <= double(cellDims_[a]))) return false;
  const Vec3l c = cellOf(p, cellDims_);
  if (isTricubic(filter_)) {  // a non-finite voxel (coefficient) in the stencil makes the value NaN
    Stencil4 st;
    if (coefficients_) {
      st = gatherStencil(c, coefficients_->dims, *coefficients_, StencilBoundary::kMirror);
    } else {
      VoxelReader voxels(*source_, timestep_);
      voxels.stencil(c, st);
    }
    value = bsplineValue<float>(st, localOf(p, c));
    return std::isfinite(value);
  }
  const Vec3l b{c.x >> brickShift_, c.y >> brickShift_, c.z >> brickShift_};
  const BrickView v = source_->brick(timestep_, b);
  source_->touches.touch(b);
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
  vt.brickShift_ = BrickCursor::shiftOf(source.brickCells());
  CellTest& ct = vt.cellTest_;
  ct.mode = options.mode;
  ct.muScale = options.muScale;
  ct.valueOffset = options.valueOffset;
  if (options.mode == VolumeMode::kDvr) {
    // The opacity correction's exponent: the step in the unit the opacity is for.
    const double e = options.opacityUnit > 0.0 ? options.step * (vt.space_.minSpacing / options.opacityUnit)
                                                : options.step;
    vt.classifier_ = std::make_shared<DvrClassifier>(*vt.tf_, e);
    ct.classifier = vt.classifier_;
  }
  // The grid and the selector only when skipping needs them (nothing for a reference render).
  if (!options.skipping || vt.space_.empty()) {
    vt.checkFinite_ = true;
    return vt;
  }
  // The tricubic filters reconstruct a cell from the voxels (or coefficients) one beyond it:
  // their leaves are tested on the grid dilated by a node, and every cell of an active leaf
  // takes its samples (no corner test). The selector keeps that grid.
  const bool cubic = isTricubic(options.filter);
  const MinMaxGrid& base = options.coefficients ? options.coefficients->grid : source.grid(timestep);
  std::shared_ptr<const MinMaxGrid> dilated;
  if (cubic) dilated = std::make_shared<const MinMaxGrid>(base.dilated());
  const MinMaxGrid& g = cubic ? *dilated : base;
  std::string key;
  std::shared_ptr<const void> owner;
  ValueSelector::RangePredicate node = rangeTest(options, vt.tf_, g, &key, &owner);
  key = std::string(filterModeName(options.filter)) + " " + key;
  // The cell predicate owns a copy of what it needs: a cached selector outlives this tracer.
  ValueSelector::CellPredicate cell = [test = ct](const CellCorners& cc) {
    return !test.cannotContribute(cc, RayAccumulator{});
  };
  if (cubic) cell = [](const CellCorners&) { return true; };
  auto build = [&] { return ValueSelector::build(source, timestep, node, cell, dilated); };
  vt.selector_ = options.cache ? options.cache->selector(&source, timestep, key, owner, build)
                               : std::shared_ptr<const ValueSelector>(build());
  vt.grid_ = &vt.selector_->grid();  // the selector's (a cached one keeps the grid it was built on)
  vt.checkFinite_ = vt.grid_->hasNonFinite() || base.hasNonFinite();
  return vt;
}

ValueSelector::RangePredicate VolumeTracer::rangeTest(const VolumeTracerOptions& options,
                                                  std::shared_ptr<const TransferFunction> tf, const MinMaxGrid& g,
                                                  std::string* key, std::shared_ptr<const void>* owner) {
  ValueSelector::RangePredicate node;
  char buf[160];
  // A value can exceed its node's range by an ulp of interpolation rounding: the X-ray test
  // widens the range by a relative 1e-6 of the volume range (maxOpacity has its own margin).
  const double slack = 1e-6 * std::max(1.0, double(g.valueMax()) - double(g.valueMin()));
  switch (options.mode) {
    case VolumeMode::kDvr: {
      // The classifier's transparent stretches (the same for every step: see mayContribute).
      auto cl = std::make_shared<const DvrClassifier>(*tf, 1.0);
      node = [cl](float lo, float hi) { return cl->mayContribute(lo, hi); };
      std::snprintf(buf, sizeof buf, "dvr %p table %d", static_cast<const void*>(tf.get()), DvrClassifier::kNodes);
      if (owner) *owner = tf;
      break;
    }
    case VolumeMode::kXray: {
      const double mu = options.muScale, off = options.valueOffset;
      node = [mu, off, slack](float lo, float hi) {
        return lo <= hi && (mu * (double(lo) - slack - off) > 0.0 || mu * (double(hi) + slack - off) > 0.0);
      };
      std::snprintf(buf, sizeof buf, "xray %a %a", mu, off);
      break;
    }
    case VolumeMode::kMip:
    case VolumeMode::kMinIp:
      // The static part of "can beat the running extremum": the leaf holds a finite value.
      node = [](float lo, float hi) { return lo <= hi; };
      std::snprintf(buf, sizeof buf, "finite");
      break;
  }
  if (key) *key = buf;
  return node;
}

std::vector<float> VolumeTracer::startBounds(const Camera& camera) const {
  if (!selector_ || (options_.mode != VolumeMode::kDvr && options_.mode != VolumeMode::kXray)) return {};
  return leafStartBounds(camera, source_->info(), *selector_);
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
    case VolumeMode::kDvr: skip = !classifier->mayContribute(cmin, cmax); break;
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
  AnchorCache anchors;
  const bool exact = (M == VolumeMode::kMip || M == VolumeMode::kMinIp) && options_.exact;
  while (it.next(seg, stats)) {
    if (exact) {
      exactCells<T, M>(rc, seg, cursor, acc, stats);
    } else {
      int64_t k, kEnd;
      if (sampleRange<T, M>(rc, seg, seg.s0, seg.s1, k, kEnd)) runSamples<T, M>(rc, seg, k, kEnd, cursor, acc, stats, &anchors);
    }
    if (acc.done) return;
  }
}

// mip/minip with skipping: the leaves along the ray first (no voxel touched), then visited from
// the most promising range down, until no remaining leaf can change the result.
template <class T, VolumeMode M>
void VolumeTracer::walkOrdered(const RayContext& rc, double sa, double sb, RayAccumulator& acc,
                               RenderStats& stats) const {
  constexpr bool isMax = M == VolumeMode::kMip;
  // The leaves along the ray (segments, in order) and their bounds, visited from the best bound
  // down, equal bounds front first: a heap (most leaves turn hopeless after the first few
  // visits, so a full sort is wasted) of 32-bit keys, the leaf's quantised bound (the grid's
  // code, monotone in the bound; inverted for minip) above its place along the ray, inverted.
  // The result does not depend on this order (ties go to the nearest sample); only the work does.
  constexpr int kIndexBits = 12, kMaxOrdered = 1 << kIndexBits;
  // Per thread, reused across rays (stack arrays of this size would cost their stack probes on
  // every call).
  thread_local std::vector<uint32_t> candidates;
  thread_local std::vector<LeafSegment> segments;
  if (candidates.size() < size_t(kMaxOrdered)) {
    candidates.resize(kMaxOrdered);
    segments.resize(kMaxOrdered);
  }
  uint32_t* cand = candidates.data();
  int nc = 0;
  BrickCursor cursor(*source_, timestep_);
  AnchorCache anchors;
  auto visit = [&](const LeafSegment& seg) {
    if (options_.exact) {
      exactCells<T, M>(rc, seg, cursor, acc, stats);
      return;
    }
    int64_t k, kEnd;
    if (sampleRange<T, M>(rc, seg, seg.s0, seg.s1, k, kEnd)) runSamples<T, M>(rc, seg, k, kEnd, cursor, acc, stats, &anchors);
  };
  const MinMaxGrid& grid = *grid_;
  auto boundOf = [&](uint32_t key) {
    const uint32_t code = key >> kIndexBits;
    return grid.leafBound(uint8_t(isMax ? code : 255 - code));
  };
  auto finish = [&] {
    std::make_heap(cand, cand + nc);
    for (int left = nc; left > 0; --left) {
      std::pop_heap(cand, cand + left);
      const uint32_t key = cand[left - 1];
      LeafSegment& seg = segments[size_t(kMaxOrdered - 1 - int(key & (kMaxOrdered - 1)))];
      if (acc.any) {
        const float b = boundOf(key);
        // Every later leaf is at best tied; the ties still need their depth test.
        if (isMax ? b < acc.extremum : b > acc.extremum) {
          stats.nodesSkipped += left;
          break;
        }
        if (b == acc.extremum && rc.tEntry + seg.s0 >= acc.depth) {
          ++stats.nodesSkipped;
          continue;
        }
      }
      seg.cellLo = space_.leaves.firstCell(seg.leaf);
      seg.cellHi = space_.leaves.endCell(seg.leaf);
      visit(seg);
    }
    nc = 0;
  };
  // The leaves along the ray: the leaf walk (dda.h's expressions on local copies), the leaves
  // without a finite value passed; their codes read a level-1 block at a time.
  if (!rc.inside || !(sa < sb) || grid.levelCount() == 0) return;
  const LeafGeometry& geo = space_.leaves;
  Dda<IndexRay, LeafBounds> w(rc, LeafBounds{&geo}, MinMaxGrid::kLeafCells, {0, 0, 0}, geo.leafDims, sa);
  Vec3l idx = w.idx;
  double tn[3] = {w.tn[0], w.tn[1], w.tn[2]};
  double s = w.s;
  int axis = w.axis;
  BlockedArray<uint16_t>::BlockRef codes{nullptr, 0, 0};
  Vec3l node{-1, -1, -1};
  int64_t visited = 0, skipped = 0;
  for (;;) {
    const double sc = std::min(tn[axis], sb);
    if (sc > s) {
      ++visited;
      const Vec3l nd{idx.x >> 3, idx.y >> 3, idx.z >> 3};
      if (nd != node) {
        node = nd;
        codes = grid.leafCodes().blockOf(idx);
      }
      const uint16_t c = codes(idx);
      if (MinMaxGrid::codeMin(c) <= MinMaxGrid::codeMax(c)) {  // a finite value
        LeafSegment& seg = segments[size_t(nc)];
        seg.s0 = s;
        seg.s1 = sc;
        seg.leaf = idx;
        const uint32_t code = isMax ? MinMaxGrid::codeMax(c) : 255u - MinMaxGrid::codeMin(c);
        cand[nc] = code << kIndexBits | uint32_t(kMaxOrdered - 1 - nc);
        if (++nc == kMaxOrdered) finish();
      } else {
        ++skipped;
      }
    }
    // advance (Dda::advance)
    const int a = axis;
    if (tn[a] >= sb) break;
    idx[a] += rc.step[a];
    if (idx[a] < 0 || idx[a] >= geo.leafDims[a]) break;
    s = std::max(s, tn[a]);
    tn[a] = (double(geo(a, idx[a] + (rc.step[a] > 0 ? 1 : 0))) - rc.o[a]) * rc.invd[a];
    axis = tn[0] <= tn[1] ? (tn[0] <= tn[2] ? 0 : 2) : (tn[1] <= tn[2] ? 1 : 2);
  }
  stats.nodesVisited += visited;
  stats.nodesSkipped += skipped;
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
  if (M != VolumeMode::kMip && M != VolumeMode::kMinIp && !clipToContributing<T>(rc, seg, s0, s1)) return false;
  k = firstSample(rc, s0);
  kEnd = firstSample(rc, s1);
  return k < kEnd;
}

int64_t VolumeTracer::firstSample(const RayContext& rc, double s) const {
  const double dt = dt_, u = rc.u;
  auto sOf = [&](int64_t i) BRICKRAY_INLINE { return (double(i) + u) * dt; };
  // A first guess from the step's reciprocal, then exact by the samples' own parameters.
  int64_t k = std::max<int64_t>(0, int64_t(ceilFast(s * invDt_ - u)));
  while (k > 0 && sOf(k - 1) >= s) --k;
  while (sOf(k) < s) ++k;
  return k;
}

template <class T>
bool VolumeTracer::clipToContributing(const RayContext& rc, const LeafSegment& seg, double& s0, double& s1) const {
  return clipSides<T, true, true>(rc, seg, s0, s1);
}

template <class T, bool kEntry, bool kExit>
bool VolumeTracer::clipSides(const RayContext& rc, const LeafSegment& seg, double& s0, double& s1) const {
  const ValueSelector* sel = selector_.get();
  if (!sel || !space_.leaves.regular(seg.leaf)) return s0 < s1;
  const ValueSelector::BlockCells bc = sel->blockCells<T>(seg.leaf);
  if (bc.box == 0) return false;
  double ca = s0, cb = s1;
  bool hit;
  if (kEntry && kExit) {
    Vec3l blo, bhi;
    hit = clipToCellBox(rc, bc.box, seg.cellLo, seg.cellHi, blo, bhi, ca, cb);
  } else {
    hit = clipToCellBoxSide<IndexRay, kEntry>(rc, bc.box, seg.cellLo, seg.cellHi, ca, cb);
  }
  if (!hit) return false;
  const double margin = 1e-7 * dt_;
  if (kEntry) s0 = std::max(s0, ca - margin);
  if (kExit) s1 = std::min(s1, cb + margin);
  return s0 < s1;
}

bool VolumeTracer::kernelLeaf(const BrickCursor& cursor, const LeafSegment& seg) const {
  const int shift = cursor.shift();
  return (seg.cellLo.x >> shift) == ((seg.cellHi.x - 1) >> shift) &&
         (seg.cellLo.y >> shift) == ((seg.cellHi.y - 1) >> shift) &&
         (seg.cellLo.z >> shift) == ((seg.cellHi.z - 1) >> shift) &&
         !(options_.mode == VolumeMode::kDvr && options_.shading) && options_.kernels &&
         options_.filter == FilterMode::kTrilinear;
}

template <class T, VolumeMode M>
void VolumeTracer::leafSamples(const RayContext& rc, const LeafSegment& seg, double s0, double s1,
                               BrickCursor& cursor, RayAccumulator& acc, RenderStats& stats) const {
  int64_t k, kEnd;
  if (sampleRange<T, M>(rc, seg, s0, s1, k, kEnd)) runSamples<T, M>(rc, seg, k, kEnd, cursor, acc, stats);
}

template <class T, VolumeMode M>
void VolumeTracer::runSamples(const RayContext& rc, const LeafSegment& seg, int64_t k, int64_t kEnd,
                              BrickCursor& cursor, RayAccumulator& acc, RenderStats& stats, AnchorCache* anchors) const {
  const double dt = dt_, u = rc.u;
  auto sOf = [&](int64_t i) BRICKRAY_INLINE { return (double(i) + u) * dt; };
  const BrickView& view = cursor.viewOf(seg.cellLo);
  const bool batched = kernelLeaf(cursor, seg);
  const bool early = options_.earlyTermination;
  const float ertT = float(1.0 - options_.ertThreshold);  // stop when T ≤ 1 − threshold

  Vec3l boxLo;
  const BoxRay box = boxRay(rc, seg, boxLo, anchors);
  if (batched) {
    SampleRun run;
    run.voxels = boxVoxels(view, boxLo);
    run.type = type_;
    run.strideY = int32_t(view.strideY);
    run.strideZ = int32_t(view.strideZ);
    run.box = box;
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
      if (acc.depth == kInf) acc.depth = rc.tEntry + s;
      acc.compositePremultiplied(col, alpha);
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
  // The tricubic filter and the wider gradients read the 4³ voxels around the cell.
  const bool cubic = isTricubic(options_.filter);
  const GradientMode gradient = options_.gradient == GradientMode::kFilter && !cubic ? GradientMode::kCell
                                                                                     : options_.gradient;
  const bool central = M == VolumeMode::kDvr && options_.shading && gradient == GradientMode::kCentral;
  const CoefficientVolume* coef = options_.coefficients.get();
  const bool wide = cubic || central;
  std::optional<VoxelReader> voxels;
  if (wide) voxels.emplace(*source_, timestep_);
  Stencil4 st4, data4;  // the filter's stencil (the coefficients when prefiltered), the voxels'
  const Stencil4& central4 = coef ? data4 : st4;
  for (; k < kEnd; ++k) {
    const double s = sOf(k);
    int32_t cl[3];
    float fl[3];
    boxSample(box, k, cl, fl);
    const Vec3l c{boxLo.x + cl[0], boxLo.y + cl[1], boxLo.z + cl[2]};
    const Vec3f f{fl[0], fl[1], fl[2]};
    if (c != cell) {
      cell = c;
      cc = cursor.template corners<T>(c);
      if (coef) st4 = gatherStencil(c, coef->dims, *coef, StencilBoundary::kMirror);
      else if (wide) voxels->stencil(c, st4);
      if (coef && central) voxels->stencil(c, data4);
    }
    const float val = cubic ? bsplineValue<float>(st4, f) : trilinearSample(cc.v, fl);
    float alpha = 0.0f;
    Vec3f col{0, 0, 0};
    if constexpr (M == VolumeMode::kDvr) {
      float cl[4];
      classifier_->classifyOne(val, cl);
      alpha = cl[0];
      col = {cl[1], cl[2], cl[3]};  // premultiplied
      if (options_.shading && alpha > 0.0f && std::isfinite(val)) {
        const Vec3d n = gradient == GradientMode::kCell
                            ? cellNormal(cc, f, space_.normalMatrix, rc.worldDir)
                            : normalFromGradient(gradient == GradientMode::kCentral
                                                     ? Vec3d(centralGradient<float>(central4, f))
                                                     : Vec3d(bsplineGradient<float>(st4, f)),
                                                 space_.normalMatrix, rc.worldDir);
        col = shadePremultiplied(col, alpha, n, rc.worldDir);
      }
    }
    if (take(val, s, alpha, col)) break;
  }
  stats.samplesTaken += taken;
}

const uint8_t* VolumeTracer::boxVoxels(const BrickView& view, const Vec3l& lo) const {
  // (integer arithmetic: the region's first cell may lie outside the view; only cells of the
  // clamp box, inside it, are read)
  const int64_t at = (lo.x - view.firstVoxel.x) + (lo.y - view.firstVoxel.y) * view.strideY +
                     (lo.z - view.firstVoxel.z) * view.strideZ;
  return reinterpret_cast<const uint8_t*>(reinterpret_cast<intptr_t>(view.voxels) +
                                          intptr_t(at * int64_t(brickElementSize(type_))));
}

BoxRay VolumeTracer::boxRay(const RayContext& rc, const LeafSegment& seg, Vec3l& regionLo, AnchorCache* cache) const {
  for (int a = 0; a < 3; ++a) regionLo[a] = (seg.cellLo[a] >> kAnchorShift) << kAnchorShift;
  BoxRay b;
  int slot = -1;
  if (cache)
    for (int i = 0; i < cache->n; ++i)
      if (cache->region[i] == regionLo) slot = i;
  if (slot >= 0) {
    b = cache->box[slot];
  } else {
    // The anchor region: the 64³ cells holding the leaf's first cell (the last one along an
    // axis reaches to the volume's end, holding the last leaf whole).
    Vec3l hi;
    for (int a = 0; a < 3; ++a) {
      const int64_t last = (space_.leaves(a, space_.leaves.leafDims[a] - 1) >> kAnchorShift);
      const int64_t i = seg.cellLo[a] >> kAnchorShift;
      hi[a] = i == last ? space_.cellDims[a] : (i + 1) << kAnchorShift;
    }
    // The anchor: the first sample at or beyond where the ray enters the region (the entry
    // crossings with the walk's expressions, the latest of them).
    double se = 0.0;
    for (int a = 0; a < 3; ++a)
      if (rc.moves[a]) se = std::max(se, (double(rc.step[a] > 0 ? regionLo[a] : hi[a]) - rc.o[a]) * rc.invd[a]);
    b.kA = firstSample(rc, se);
    const double s = (double(b.kA) + rc.u) * dt_;
    for (int a = 0; a < 3; ++a) {
      b.pA[a] = float(rc.o[a] + rc.d[a] * s - double(regionLo[a]));
      b.dF[a] = float(rc.d[a] * dt_);
    }
    if (cache) {
      const int i = cache->n < AnchorCache::kSize ? cache->n++ : (cache->next++ % AnchorCache::kSize);
      cache->region[i] = regionLo;
      cache->box[i] = b;
    }
  }
  Vec3l cLo, cHi;
  clampBox(seg, cLo, cHi);
  for (int a = 0; a < 3; ++a) {
    b.lo[a] = int32_t(cLo[a] - regionLo[a]);
    b.hi[a] = int32_t(cHi[a] - 1 - regionLo[a]);
  }
  return b;
}

void VolumeTracer::clampBox(const LeafSegment& seg, Vec3l& lo, Vec3l& hi) const {
  const int sh = brickShift_;
  for (int a = 0; a < 3; ++a) {
    lo[a] = (seg.cellLo[a] >> sh) << sh;
    hi[a] = std::min((((seg.cellHi[a] - 1) >> sh) + 1) << sh, space_.cellDims[a]);
  }
}

bool VolumeTracer::packetsApply() const {
  return ((options_.mode == VolumeMode::kDvr && !options_.shading) || options_.mode == VolumeMode::kXray) &&
         options_.kernels && options_.filter == FilterMode::kTrilinear;
}

namespace {

// Lane i runs samples [k, kEnd) of one brick view: its region's address, strides and positions.
void setLane(StreamLanes& sl, int i, const BrickView& v, const Vec3l& regionLo, const BoxRay& box, int64_t k,
             int64_t kEnd) {
  const int64_t at = (regionLo.x - v.firstVoxel.x) + (regionLo.y - v.firstVoxel.y) * v.strideY +
                     (regionLo.z - v.firstVoxel.z) * v.strideZ;
  sl.addr[i] = int64_t(reinterpret_cast<intptr_t>(v.voxels)) + at * int64_t(brickElementSize(sl.type));
  sl.strideY[i] = int32_t(v.strideY);
  sl.strideZ[i] = int32_t(v.strideZ);
  for (int ax = 0; ax < 3; ++ax) {
    sl.pA[ax][i] = box.pA[ax];
    sl.dF[ax][i] = box.dF[ax];
    sl.lo[ax][i] = box.lo[ax];
    sl.hi[ax][i] = box.hi[ax];
  }
  sl.kA[i] = int32_t(box.kA);
  sl.k[i] = int32_t(k);
  sl.kEnd[i] = int32_t(kEnd);
}

// A lane that never got a run describes another lane's (the kernels read every lane's cells).
void copyRunToEmptyLanes(StreamLanes& sl, uint32_t empty) {
  constexpr uint32_t kAll = (1u << kPacketLanes) - 1;
  if (empty == kAll) return;
  const int v = __builtin_ctz(~empty);
  for (int i = 0; i < kPacketLanes; ++i) {
    if (!(empty >> i & 1)) continue;
    sl.addr[i] = sl.addr[v];
    sl.strideY[i] = sl.strideY[v];
    sl.strideZ[i] = sl.strideZ[v];
    sl.kA[i] = sl.kA[v];
    for (int a = 0; a < 3; ++a) {
      sl.pA[a][i] = sl.pA[a][v];
      sl.dF[a][i] = sl.dF[a][v];
      sl.lo[a][i] = sl.lo[a][v];
      sl.hi[a][i] = sl.hi[a][v];
    }
  }
}

}  // namespace

// A stream of rays through the lanes of the stream kernel (sample_kernels.h): each lane walks one
// ray's segments front to back (SegmentPacket) and runs them a stretch at a time: the active
// leaves the ray meets in one brick, one after the other, become one run of samples (the
// inactive samples between them, up to kBridge, are taken too: they classify as exactly nothing,
// and a run costs less than a refill). A lane whose run ends takes its ray's next stretch, and a
// lane whose ray ends takes the stream's next ray, so the lanes stay busy however the rays
// diverge. A leaf the kernel cannot take (across two bricks, or a view too far from the others
// for 32-bit offsets) goes through leafSamples on the lane's ray. Each ray meets its samples in
// order and gets exactly the bits integrate() gives it: a sample's value, classification and
// compositing do not depend on which stretch or lane took it.
void VolumeTracer::integrateStream(const RayContext* rc, const double* ta, const double* tb, RayAccumulator* acc,
                                   int n, RenderStats& stats) const {
  withBrickType(type_, [&](auto tag) {
    using T = typename decltype(tag)::type;
    constexpr int L = kPacketLanes;
    constexpr uint32_t kAll = (1u << L) - 1;
    // The kernel hands lanes back when this many are idle (and rays are left to give them).
    constexpr int kRefill = 4;
    // Inactive leaves a stretch bridges between two active leaves of one brick.
    constexpr int kBridgeLeaves = 2;
    SegmentPacket<L> sp;
    std::optional<BrickCursor> cursor[L];
    StreamLanes sl;
    sl.type = type_;
    sl.dt = dt_;
    sl.checkFinite = checkFinite_;
    sl.early = options_.earlyTermination;
    sl.ertT = float(1.0 - options_.ertThreshold);
    int nextRay = 0;
    // Per lane: the anchor of the region its ray's last run was in (a ray's next stretch is
    // often in the same region).
    Vec3l anchorRegion[L];
    BoxRay anchorBox[L];
    const bool xray = options_.mode == VolumeMode::kXray;
    sl.muScale = options_.muScale;
    sl.valueOffset = options_.valueOffset;
    auto get = [&](int i, RayAccumulator& a) {  // lane i's accumulation into a
      a.color = {sl.color[0][i], sl.color[1][i], sl.color[2][i]};
      a.transmittance = sl.transmittance[i];
      a.optical = sl.optical[i];
      a.depth = sl.depth[i];
      a.done = a.done || (sl.done >> i & 1);
    };
    auto save = [&](int i) { get(i, acc[sp.ray[i]]); };
    auto load = [&](int i, const RayAccumulator& a) {
      sl.color[0][i] = a.color.x;
      sl.color[1][i] = a.color.y;
      sl.color[2][i] = a.color.z;
      sl.transmittance[i] = a.transmittance;
      sl.optical[i] = a.optical;
      sl.depth[i] = a.depth;
      sl.done = a.done ? sl.done | 1u << i : sl.done & ~(1u << i);
    };
    auto takeRay = [&](int i) {
      while (nextRay < n) {
        const int r = nextRay++;
        if (!rc[r].inside || acc[r].done) continue;
        const double sa = std::max(ta[r], rc[r].tEntry) - rc[r].tEntry;
        const double sb = tb ? std::min(tb[r], rc[r].tExit) - rc[r].tEntry : rc[r].sEnd();
        if (!(sa < sb)) continue;
        sp.start(i, r, rc[r], space_.leaves, selector_.get(), sa, sb);
        anchorRegion[i] = {-1, -1, -1};
        load(i, acc[r]);
        sl.u[i] = rc[r].u;
        sl.tEntry[i] = rc[r].tEntry;
        return true;
      }
      return false;
    };
    // A stretch stays in one brick and one anchor region: boxes of 2^leafShift leaves per axis.
    const int leafShift = std::min(brickShift_, kAnchorShift) - 3;
    const int shift = brickShift_;
    const LeafGeometry& geo = space_.leaves;
    auto segmentOf = [&](const Vec3l& leaf, double s0, double s1) {
      LeafSegment seg;
      seg.s0 = s0;
      seg.s1 = s1;
      seg.leaf = leaf;
      seg.cellLo = geo.firstCell(leaf);
      seg.cellHi = geo.endCell(leaf);
      return seg;
    };
    // Gives lane i its next run; false when no ray is left for it.
    auto refill = [&](int i) {
      sl.k[i] = sl.kEnd[i] = 0;
      for (;;) {
        if (!(sp.active >> i & 1) && !takeRay(i)) return false;
        const int r = sp.ray[i];
        SegmentIterator::Stretch st;
        if ((sl.done >> i & 1) || !sp.it[i].nextStretch(st, leafShift, kBridgeLeaves, stats)) {
          save(i);
          sp.retire(i);
          continue;
        }
        const LeafSegment seg = segmentOf(st.first, st.firstS0, st.firstS1);
        BrickCursor& cur = *cursor[i];
        const bool oneBrick = (seg.cellLo.x >> shift) == ((seg.cellHi.x - 1) >> shift) &&
                              (seg.cellLo.y >> shift) == ((seg.cellHi.y - 1) >> shift) &&
                              (seg.cellLo.z >> shift) == ((seg.cellHi.z - 1) >> shift);
        // The run: from the first leaf's contributing cells to the last one's (the leaves
        // between whole: what is not contributing in them classifies as exactly nothing).
        const bool alone = st.alone();
        double c0 = seg.s0, c1 = seg.s1;
        const bool firstHas =
            alone ? clipToContributing<T>(rc[r], seg, c0, c1) : clipSides<T, true, false>(rc[r], seg, c0, c1);
        if (!firstHas && alone) continue;
        const int64_t k = firstSample(rc[r], firstHas ? c0 : seg.s1);
        int64_t kEnd;
        if (alone) {
          kEnd = firstSample(rc[r], c1);
        } else {
          const LeafSegment last = segmentOf(st.last, st.lastS0, st.lastS1);
          double l0 = last.s0, l1 = last.s1;
          kEnd = firstSample(rc[r], clipSides<T, false, true>(rc[r], last, l0, l1) ? l1 : last.s0);
        }
        if (k >= kEnd) continue;
        if (oneBrick && kEnd < int64_t(INT32_MAX)) {
          const BrickView& v = cur.viewOf(seg.cellLo);
          const Vec3l region{(seg.cellLo.x >> kAnchorShift) << kAnchorShift, (seg.cellLo.y >> kAnchorShift) << kAnchorShift,
                             (seg.cellLo.z >> kAnchorShift) << kAnchorShift};
          Vec3l regionLo;
          if (region != anchorRegion[i]) {
            anchorBox[i] = boxRay(rc[r], seg, regionLo);
            anchorRegion[i] = region;
          } else {
            regionLo = region;
            Vec3l cLo, cHi;
            clampBox(seg, cLo, cHi);
            for (int ax = 0; ax < 3; ++ax) {
              anchorBox[i].lo[ax] = int32_t(cLo[ax] - regionLo[ax]);
              anchorBox[i].hi[ax] = int32_t(cHi[ax] - 1 - regionLo[ax]);
            }
          }
          setLane(sl, i, v, regionLo, anchorBox[i], k, kEnd);
          ++stats.sampleRuns;
          return true;
        }
        // Through the single-ray path: a leaf across two bricks, or a stretch beyond 32-bit
        // sample indices.
        RayAccumulator a;
        get(i, a);
        if (xray)
          runSamples<T, VolumeMode::kXray>(rc[r], seg, k, kEnd, cur, a, stats);
        else
          runSamples<T, VolumeMode::kDvr>(rc[r], seg, k, kEnd, cur, a, stats);
        load(i, a);
      }
    };
    uint32_t empty = 0;  // lanes with no ray left
    for (int i = 0; i < L; ++i) {
      cursor[i].emplace(*source_, timestep_);
      if (!refill(i)) empty |= 1u << i;
    }
    copyRunToEmptyLanes(sl, empty);
    while (empty != kAll) {
      const int refillAt = std::min(L, __builtin_popcount(empty) + (nextRay < n ? kRefill : 1));
      if (xray)
        xrayStream(sl, refillAt);
      else
        dvrStream(sl, *classifier_, refillAt);
      for (int i = 0; i < L; ++i)
        if (!(empty >> i & 1) && (sl.k[i] >= sl.kEnd[i] || (sl.done >> i & 1)) && !refill(i)) empty |= 1u << i;
    }
    stats.samplesTaken += sl.taken;
    stats.laneSteps += sl.laneSteps;
  });
}

// mip/minip through the lanes of the extremum stream kernel: each lane holds one ray, its leaves
// collected along it as walkOrdered does (the same keys: best bound first, equal bounds front
// first) and visited in that order, a leaf's samples as a run; a lane whose candidates cannot
// beat its extremum any more writes its ray's result and takes the next ray. The extremum and
// its depth are those walkOrdered gives (the result does not depend on the order).
void VolumeTracer::extremumStream(const RayContext* rc, const double* ta, const double* tb, RayAccumulator* acc, int n,
                                  RenderStats& stats) const {
  withBrickType(type_, [&](auto tag) {
    using T = typename decltype(tag)::type;
    constexpr int L = kPacketLanes;
    constexpr uint32_t kAll = (1u << L) - 1;
    constexpr int kRefill = 4;
    const bool isMax = options_.mode == VolumeMode::kMip;
    const MinMaxGrid& grid = *grid_;
    const LeafGeometry& geo = space_.leaves;
    struct Leaf {
      double s0, s1;
      Vec3l leaf;
    };
    struct Lane {
      int ray = -1;
      std::vector<uint32_t> keys;  // code << 20 | (kMax − 1 − index): a max-heap, the best on top
      std::vector<Leaf> leaves;
      AnchorCache anchors;
    };
    constexpr int kIndexBits = 20;
    constexpr uint32_t kIndexMask = (1u << kIndexBits) - 1;
    thread_local std::vector<Lane> lanes;
    if (lanes.size() < size_t(L)) lanes.resize(L);
    std::optional<BrickCursor> cursor[L];
    StreamLanes sl;
    sl.type = type_;
    sl.dt = dt_;
    sl.checkFinite = checkFinite_;
    sl.isMax = isMax;
    int nextRay = 0;
    auto boundOf = [&](uint32_t key) {
      const uint32_t code = key >> kIndexBits;
      return grid.leafBound(uint8_t(isMax ? code : 255 - code));
    };
    // The ray's leaves with a finite value, as candidates (walkOrdered's walk).
    auto collect = [&](Lane& lane, const RayContext& r, double sa, double sb) {
      lane.keys.clear();
      lane.leaves.clear();
      lane.anchors = AnchorCache{};
      Dda<IndexRay, LeafBounds> w(r, LeafBounds{&geo}, MinMaxGrid::kLeafCells, {0, 0, 0}, geo.leafDims, sa);
      BlockedArray<uint16_t>::BlockRef codes{nullptr, 0, 0};
      Vec3l node{-1, -1, -1};
      int64_t visited = 0, skipped = 0;
      for (;;) {
        const double sc = w.segmentEnd(sb);
        if (sc > w.s) {
          ++visited;
          const Vec3l nd{w.idx.x >> 3, w.idx.y >> 3, w.idx.z >> 3};
          if (nd != node) {
            node = nd;
            codes = grid.leafCodes().blockOf(w.idx);
          }
          const uint16_t c = codes(w.idx);
          if (MinMaxGrid::codeMin(c) <= MinMaxGrid::codeMax(c) && lane.leaves.size() < kIndexMask) {
            const uint32_t code = isMax ? MinMaxGrid::codeMax(c) : 255u - MinMaxGrid::codeMin(c);
            lane.keys.push_back(code << kIndexBits | (kIndexMask - uint32_t(lane.leaves.size())));
            lane.leaves.push_back({w.s, sc, w.idx});
          } else {
            ++skipped;
          }
        }
        if (!w.advance(sb)) break;
      }
      std::make_heap(lane.keys.begin(), lane.keys.end());
      stats.nodesVisited += visited;
      stats.nodesSkipped += skipped;
    };
    auto save = [&](int i) {
      const Lane& lane = lanes[size_t(i)];
      RayAccumulator& a = acc[lane.ray];
      a.any = sl.any >> i & 1;
      a.extremum = sl.extremum[i];
      if (a.any) a.depth = rc[lane.ray].tEntry + (double(sl.kExtremum[i]) + rc[lane.ray].u) * dt_;
    };
    auto takeRay = [&](int i) {
      Lane& lane = lanes[size_t(i)];
      while (nextRay < n) {
        const int r = nextRay++;
        if (!rc[r].inside) continue;
        const double sa = std::max(ta[r], rc[r].tEntry) - rc[r].tEntry;
        const double sb = tb ? std::min(tb[r], rc[r].tExit) - rc[r].tEntry : rc[r].sEnd();
        if (!(sa < sb)) continue;
        lane.ray = r;
        collect(lane, rc[r], sa, sb);
        sl.any &= ~(1u << i);
        sl.extremum[i] = 0.0f;
        sl.kExtremum[i] = 0;
        return true;
      }
      lane.ray = -1;
      return false;
    };
    auto refill = [&](int i) {
      sl.k[i] = sl.kEnd[i] = 0;
      Lane& lane = lanes[size_t(i)];
      for (;;) {
        if (lane.ray < 0 && !takeRay(i)) return false;
        const RayContext& r = rc[lane.ray];
        bool found = false;
        while (!lane.keys.empty() && !found) {
          std::pop_heap(lane.keys.begin(), lane.keys.end());
          const uint32_t key = lane.keys.back();
          lane.keys.pop_back();
          const Leaf& lf = lane.leaves[size_t(kIndexMask - (key & kIndexMask))];
          if (sl.any >> i & 1) {
            const float b = boundOf(key);
            const float e = sl.extremum[i];
            // Every later candidate is at best tied; the ties still need their depth test.
            if (isMax ? b < e : b > e) {
              stats.nodesSkipped += int64_t(lane.keys.size()) + 1;
              lane.keys.clear();
              break;
            }
            if (b == e && r.tEntry + lf.s0 >= r.tEntry + (double(sl.kExtremum[i]) + r.u) * dt_) {
              ++stats.nodesSkipped;
              continue;
            }
          }
          LeafSegment seg;
          seg.s0 = lf.s0;
          seg.s1 = lf.s1;
          seg.leaf = lf.leaf;
          seg.cellLo = geo.firstCell(lf.leaf);
          seg.cellHi = geo.endCell(lf.leaf);
          const int64_t k = firstSample(r, seg.s0), kEnd = firstSample(r, seg.s1);
          if (k >= kEnd) continue;
          BrickCursor& cur = *cursor[i];
          const BrickView& v = cur.viewOf(seg.cellLo);
          if (kernelLeaf(cur, seg) && kEnd < int64_t(INT32_MAX)) {
            Vec3l regionLo;
            const BoxRay box = boxRay(r, seg, regionLo, &lane.anchors);
            setLane(sl, i, v, regionLo, box, k, kEnd);
            ++stats.sampleRuns;
            return true;
          }
          // A leaf across two bricks: its samples one at a time.
          RayAccumulator a;
          a.any = sl.any >> i & 1;
          a.extremum = sl.extremum[i];
          a.depth = a.any ? r.tEntry + (double(sl.kExtremum[i]) + r.u) * dt_ : kInf;
          const double depthBefore = a.depth;
          if (isMax)
            runSamples<T, VolumeMode::kMip>(r, seg, k, kEnd, cur, a, stats, &lane.anchors);
          else
            runSamples<T, VolumeMode::kMinIp>(r, seg, k, kEnd, cur, a, stats, &lane.anchors);
          if (a.any && a.depth != depthBefore) {
            // The sample the depth came from (runSamples records tEntry + (k + u)·dt).
            int64_t ke = int64_t(std::llround((a.depth - r.tEntry) / dt_ - r.u));
            for (int64_t c = ke - 1; c <= ke + 1; ++c)
              if (r.tEntry + (double(c) + r.u) * dt_ == a.depth) ke = c;
            sl.kExtremum[i] = int32_t(ke);
          }
          sl.any = a.any ? sl.any | 1u << i : sl.any;
          sl.extremum[i] = a.extremum;
        }
        save(i);
        lane.ray = -1;
      }
    };
    uint32_t empty = 0;
    for (int i = 0; i < L; ++i) {
      lanes[size_t(i)].ray = -1;
      cursor[i].emplace(*source_, timestep_);
      if (!refill(i)) empty |= 1u << i;
    }
    copyRunToEmptyLanes(sl, empty);
    while (empty != kAll) {
      const int refillAt = std::min(L, __builtin_popcount(empty) + (nextRay < n ? kRefill : 1));
      render::extremumStream(sl, refillAt);
      for (int i = 0; i < L; ++i)
        if (!(empty >> i & 1) && sl.k[i] >= sl.kEnd[i] && !refill(i)) empty |= 1u << i;
    }
    stats.samplesTaken += sl.taken;
    stats.laneSteps += sl.laneSteps;
  });
}

bool VolumeTracer::extremumStreamApplies() const {
  return (options_.mode == VolumeMode::kMip || options_.mode == VolumeMode::kMinIp) && !options_.exact &&
         options_.kernels && options_.filter == FilterMode::kTrilinear && selector_ != nullptr;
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

// The segment iterator (as Open VKL's interval iterator and pbrt-v4's RayMajorantIterator): a
// ray's segments through the leaves of one time step's min/max grid, front to back, with their
// conservative value range. With a value selector it yields only the leaves the selector marks
// active, leaping over the inactive ones; without one it yields every leaf (the walk the
// skipping tests compare against). The caller integrates each segment: iso-surfaces walk its
// cells (iso_tracer.h), the volume modes take their samples in it (volume_tracer.h).
//
// Every segment is the exact [s_in, s_out) of the plain leaf walk (dda.h: crossings are
// computed, never accumulated), so integrators see the same segments with and without a
// selector, and whichever leaf the walk started in.
//
// Storage: an iterator is a small value (no heap, static_assert below), kept by the caller on
// its stack; SegmentPacket holds W of them with a lane mask for packets of rays.
#pragma once

#include <algorithm>
#include <cstdint>
#include <string>

#include "common/camera.h"
#include "common/error.h"
#include "worker/render/brick_source.h"

#include "common/minmax_grid.h"
#include "worker/render/dda.h"
#include "worker/render/index_ray.h"
#include "worker/render/render_stats.h"
#include "worker/render/value_selector.h"

// Hot loops' small lambdas, inlined (GCC otherwise may keep them out of line, their captured
// locals in memory).
#if defined(__GNUC__)
#define BRICKRAY_ALWAYS_INLINE __attribute__((always_inline))
#else
#define BRICKRAY_ALWAYS_INLINE
#endif

namespace brickray::render {

// The leaves of a volume of cellDims cells: floor(cells / 8) per axis (at least one), the last
// taking the remainder, exactly as MinMaxGrid's level 0 (whether or not a grid was built).
struct LeafGeometry {
  Vec3l cellDims{0, 0, 0};
  Vec3l leafDims{1, 1, 1};

  LeafGeometry() = default;
  explicit LeafGeometry(const Vec3l& cells) : cellDims(cells) {
    for (int a = 0; a < 3; ++a) leafDims[a] = std::max<int64_t>(1, cells[a] / MinMaxGrid::kLeafCells);
  }
  // First cell of leaf i along axis a (i == leafDims[a]: the far end).
  int64_t operator()(int a, int64_t i) const { return i >= leafDims[a] ? cellDims[a] : i * MinMaxGrid::kLeafCells; }
  int64_t index(const Vec3l& l) const { return l.x + leafDims.x * (l.y + leafDims.y * l.z); }
  Vec3l firstCell(const Vec3l& l) const { return {(*this)(0, l.x), (*this)(1, l.y), (*this)(2, l.z)}; }
  Vec3l endCell(const Vec3l& l) const { return {(*this)(0, l.x + 1), (*this)(1, l.y + 1), (*this)(2, l.z + 1)}; }
  // A leaf of exactly 8³ cells (all but the last along an axis, unless the cells divide evenly).
  bool regular(const Vec3l& l) const {
    for (int a = 0; a < 3; ++a)
      if ((*this)(a, l[a] + 1) - (*this)(a, l[a]) != MinMaxGrid::kLeafCells) return false;
    return true;
  }
};

// LeafGeometry as a Dda partition (held by pointer: iterators stay small).
struct LeafBounds {
  const LeafGeometry* g = nullptr;
  int64_t operator()(int a, int64_t i) const { return (*g)(a, i); }
};

// The index space of a source's time steps (DESIGN.md conventions): where its voxels sit in the
// world, its cells and leaves. What every tracer of the render core starts from.
struct VolumeSpace {
  Vec3d origin{0, 0, 0};
  Mat3d worldToIndex;
  Mat3d normalMatrix;  // (index→world)^-T: maps index-space gradients to world space
  Vec3l cellDims{0, 0, 0};
  LeafGeometry leaves;
  double minSpacing = 1.0;  // smallest voxel spacing (world units)

  // The space of `source`, checking what every tracer needs: the time step exists, bricks are
  // a power of two of at least a leaf, the axes are not degenerate.
  static Result<VolumeSpace> of(BrickSource& source, int64_t timestep);
  bool empty() const { return cellDims.x == 0 || cellDims.y == 0 || cellDims.z == 0; }
  IndexRay ray(const Ray& r, BoxPolicy policy) const {
    return makeIndexRay(r, origin, worldToIndex, cellDims, policy);
  }
};

inline Result<VolumeSpace> VolumeSpace::of(BrickSource& source, int64_t timestep) {
  const VolumeInfo& info = source.info();
  if (timestep < 0 || timestep >= info.timesteps)
    return invalidArgument("volume.timestep " + std::to_string(timestep) + " is out of range: the volume has " +
                           std::to_string(info.timesteps) + " time step(s)");
  const int64_t b = source.brickCells();
  if (b < MinMaxGrid::kLeafCells || (b & (b - 1)) != 0)
    return internalError("brick size must be a power of two of at least 8 cells");
  if (info.axes.determinant() == 0.0) return invalidArgument("volume axes are degenerate");
  VolumeSpace v;
  v.origin = info.origin;
  v.worldToIndex = info.axes.inverse();
  v.normalMatrix = v.worldToIndex.transposed();
  v.cellDims = {std::max<int64_t>(info.dims.x - 1, 0), std::max<int64_t>(info.dims.y - 1, 0),
                std::max<int64_t>(info.dims.z - 1, 0)};
  v.leaves = LeafGeometry(v.cellDims);
  const Vec3d sp = info.spacing();
  v.minSpacing = std::min({sp.x, sp.y, sp.z});
  return v;
}

struct LeafSegment {
  double s0 = 0.0, s1 = 0.0;  // [s0, s1) along the IndexRay (s = t − tEntry)
  Vec3l leaf{0, 0, 0};
  Vec3l cellLo{0, 0, 0}, cellHi{0, 0, 0};  // the leaf's cells
};

class SegmentIterator {
 public:
  SegmentIterator() = default;
  // The segments of r within [s0, s1) (s0 ≥ 0, s1 ≤ r.sEnd()). sel == nullptr: every leaf.
  void start(const IndexRay& r, const LeafGeometry& geo, const ValueSelector* sel, double s0, double s1) {
    geo_ = &geo;
    sel_ = sel;
    s1_ = s1;
    done_ = !r.inside || !(s0 < s1) || (sel && sel->activeLeaves() == 0);
    if (!done_) dda_.init(r, LeafBounds{&geo}, MinMaxGrid::kLeafCells, Vec3l{0, 0, 0}, geo.leafDims, s0);
  }

  // The next segment front to back; false when there is none left.
  bool next(LeafSegment& out, RenderStats& st) {
    if (residentOnly.missed || done_) return false;  // missed: a progressive frame's batch is rendered coarser
    Local w(*this);
    const bool found = w.toActive(st);
    if (found) {
      out.s0 = w.s;
      out.s1 = std::min(w.tn[w.axis], s1_);
      out.leaf = w.idx;
      out.cellLo = geo_->firstCell(w.idx);
      out.cellHi = geo_->endCell(w.idx);
      if (!w.advance()) done_ = true;
    }
    w.store();
    return found;
  }

  // A stretch of active leaves in one box (nextStretch): the first and the last active leaf taken
  // and their segments (first == last when alone).
  struct Stretch {
    Vec3l first{0, 0, 0}, last{0, 0, 0};
    double firstS0 = 0.0, firstS1 = 0.0, lastS0 = 0.0, lastS1 = 0.0;
    bool alone() const { return first == last; }
  };
  // The next stretch of active leaves in one box (dvr's packets take a stretch as one run of
  // samples): the next active leaf, then the leaves after it along the ray while they lie in the
  // same box of 2^leafShift leaves per axis and at most maxGap inactive leaves separate two
  // active ones. The walk stops at the first leaf it does not take, which the next call starts
  // from. A leaf that straddles two such boxes (the last along an axis can) stands alone. The
  // leaves and segments are those next() yields, and the counts the same.
  bool nextStretch(Stretch& out, int leafShift, int maxGap, RenderStats& st) {
    if (residentOnly.missed || done_) return false;
    Local w(*this);
    if (!w.toActive(st)) {
      w.store();
      return false;
    }
    out.first = out.last = w.idx;
    out.firstS0 = out.lastS0 = w.s;
    out.firstS1 = out.lastS1 = std::min(w.tn[w.axis], s1_);
    // The box's leaves [lo, hi) per axis; the last leaf along an axis, when its cells reach past
    // the box, is left out of it (and alone when it is the first).
    const LeafGeometry& g = *geo_;
    Vec3l lo, hi;
    bool alone = false;
    for (int a = 0; a < 3; ++a) {
      lo[a] = (w.idx[a] >> leafShift) << leafShift;
      hi[a] = std::min(lo[a] + (int64_t(1) << leafShift), g.leafDims[a]);
      if (hi[a] == g.leafDims[a] && ((g.leafDims[a] - 1) >> leafShift) != ((g.cellDims[a] - 1) >> (leafShift + 3))) {
        if (w.idx[a] == hi[a] - 1) alone = true;
        --hi[a];
      }
    }
    if (!w.advance()) done_ = true;
    if (done_ || alone) {
      w.store();
      return true;
    }
    // The following leaves of the box.
    int gap = 0;
    int64_t visited = 0, skipped = 0;
    for (;;) {
      const Vec3l& l = w.idx;
      if (l.x < lo.x || l.x >= hi.x || l.y < lo.y || l.y >= hi.y || l.z < lo.z || l.z >= hi.z) break;
      const int k = w.distance(l);
      if (k >= 2 || (k == 1 && gap >= maxGap)) break;  // left for the next call (a leap, or a new stretch)
      ++visited;
      const double sc = std::min(w.tn[w.axis], s1_);
      if (k == 0 && sc > w.s) {
        out.last = l;
        out.lastS0 = w.s;
        out.lastS1 = sc;
        gap = 0;
      } else {
        ++skipped;
        ++gap;
      }
      if (!w.advance()) {
        done_ = true;
        break;
      }
    }
    st.nodesVisited += visited;
    st.nodesSkipped += skipped;
    w.store();
    return true;
  }

 private:
  using Walk = Dda<IndexRay, LeafBounds>;
  // The walk on local copies (registers, not the iterator's memory), Dda::advance's expressions
  // (the same crossings), the leaves' distances read a level-1 block at a time; store() writes
  // the state back.
  struct Local {
    SegmentIterator& it;
    const IndexRay& r;
    const LeafGeometry& g;
    Vec3l idx;
    double tn[3];
    double s;
    int axis;
    BlockedArray<uint8_t>::BlockRef dist{nullptr, 0, 0};
    Vec3l node{-1, -1, -1};
    explicit Local(SegmentIterator& i) : it(i), r(*i.dda_.r), g(*i.geo_) { load(); }
    void load() BRICKRAY_ALWAYS_INLINE {
      idx = it.dda_.idx;
      for (int a = 0; a < 3; ++a) tn[a] = it.dda_.tn[a];
      s = it.dda_.s;
      axis = it.dda_.axis;
    }
    void store() BRICKRAY_ALWAYS_INLINE {
      it.dda_.idx = idx;
      for (int a = 0; a < 3; ++a) it.dda_.tn[a] = tn[a];
      it.dda_.s = s;
      it.dda_.axis = axis;
    }
    bool advance() BRICKRAY_ALWAYS_INLINE {
      const int a = axis;
      if (tn[a] >= it.s1_) return false;
      idx[a] += r.step[a];
      if (idx[a] < 0 || idx[a] >= g.leafDims[a]) return false;
      s = std::max(s, tn[a]);
      tn[a] = (double(g(a, idx[a] + (r.step[a] > 0 ? 1 : 0))) - r.o[a]) * r.invd[a];
      axis = tn[0] <= tn[1] ? (tn[0] <= tn[2] ? 0 : 2) : (tn[1] <= tn[2] ? 1 : 2);
      return true;
    }
    int distance(const Vec3l& l) BRICKRAY_ALWAYS_INLINE {
      if (!it.sel_) return 0;
      const Vec3l nd{l.x >> 3, l.y >> 3, l.z >> 3};
      if (nd != node) {
        node = nd;
        dist = it.sel_->distanceBlock(l);
      }
      return dist(l);
    }
    // To the next active leaf with a non-empty segment (the walk stays there); false (and the
    // iterator done) when there is none.
    bool toActive(RenderStats& st) BRICKRAY_ALWAYS_INLINE {
      int64_t visited = 0, skipped = 0;
      bool found = false;
      for (;;) {
        int k = distance(idx);
        ++visited;
        if (k >= 2) {
          if (k == ValueSelector::kLeafCap) k = it.sel_->farLeap(idx);
          ++skipped;
          store();
          if (!it.dda_.leap(k, it.s1_)) {
            it.done_ = true;
            break;
          }
          load();
          continue;
        }
        if (k == 0 && std::min(tn[axis], it.s1_) > s) {
          found = true;
          break;
        }
        ++skipped;
        if (!advance()) {
          it.done_ = true;
          break;
        }
      }
      st.nodesVisited += visited;
      st.nodesSkipped += skipped;
      return found;
    }
  };
  Walk dda_;
  const LeafGeometry* geo_ = nullptr;
  const ValueSelector* sel_ = nullptr;
  double s1_ = 0.0;
  bool done_ = true;
};

// An iterator is caller storage (no allocation per ray): keep it within a cache line pair.
static_assert(sizeof(SegmentIterator) <= 192, "SegmentIterator grew: it lives on the stack of every ray");

// The packet form, in caller storage: W lanes, each walking one ray of a stream of rays (its
// own iterator), with a lane mask. A lane whose ray has no segment left takes the next ray;
// lanes are integrated together while they have samples (sample_kernels.h, dvrStream).
template <int W>
struct SegmentPacket {
  static_assert(W >= 1 && W <= 32, "lane masks are 32-bit");
  SegmentIterator it[W];
  int32_t ray[W];
  uint32_t active = 0;  // lanes walking a ray

  // Lane i walks ray `index` (r) over [s0, s1).
  void start(int i, int32_t index, const IndexRay& r, const LeafGeometry& geo, const ValueSelector* sel, double s0,
             double s1) {
    it[i].start(r, geo, sel, s0, s1);
    ray[i] = index;
    active |= 1u << i;
  }
  // Lane i's next segment; false (and the lane inactive) when its ray has none left.
  bool next(int i, LeafSegment& out, RenderStats& st) {
    if (it[i].next(out, st)) return true;
    active &= ~(1u << i);
    return false;
  }
  // Lane i stops walking its ray (early termination).
  void retire(int i) { active &= ~(1u << i); }
};

}  // namespace brickray::render

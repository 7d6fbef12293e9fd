// A ray in the index space of a volume, the common input of every walk of the render core.
//
// World point p maps to index point worldToIndex·(p − origin); voxel (i, j, k) sits at index
// point (i, j, k) and cell (i, j, k) spans [i, i+1] × [j, j+1] × [k, k+1] (DESIGN.md). The ray
// keeps the world parameter t; the walks use s = t − tEntry, with the origin moved to the box
// entry, so every crossing parameter (and so every cell segment and sample position) is the one
// a walk from the entry computes, whichever node a walk starts in.
#pragma once

#include <algorithm>
#include <cmath>
#include <limits>

#include "common/camera.h"
#include "common/vec.h"

namespace brickray::render {

constexpr double kInf = std::numeric_limits<double>::infinity();

// floor(x) for |x| < 2^62, inline (std::floor is a libm call on the x86-64 baseline, which has
// no SSE4.1 rounding instruction). Exactly std::floor on that range.
inline double floorFast(double x) {
  const double t = double(int64_t(x));
  return t > x ? t - 1.0 : t;
}
inline double ceilFast(double x) {
  const double t = double(int64_t(x));
  return t < x ? t + 1.0 : t;
}

struct IndexRay {
  bool inside = false;               // the ray meets the box [0, cellDims]
  double tEntry = 0.0, tExit = 0.0;  // world t of the box
  Vec3d o{0, 0, 0};                  // index-space point at tEntry
  Vec3d d{0, 0, 0};                  // index units per world unit of t
  Vec3d invd{0, 0, 0};               // 1/d on moving axes, 0 on the others
  bool moves[3] = {false, false, false};
  int step[3] = {1, 1, 1};
  double sEnd() const { return tExit - tEntry; }
};

// The part [t0, t1) (t0 ≥ 0) of the index-space ray o + d·t inside the box [0, cellDims], and
// per axis in rs: whether the ray moves, its step sign and 1/d. Zero and denormal components
// (1/d overflows) move the ray by less than a cell over any reachable distance: the ray is
// treated as parallel to that axis, and is inside when its coordinate lies in
// [−slack, cellDims + slack]. False when the ray misses the box.
template <class State>
inline bool clipToIndexBox(const Vec3d& o, const Vec3d& d, const Vec3l& cellDims, double slack, State& rs,
                           double& t0, double& t1) {
  t0 = 0.0;
  t1 = kInf;
  for (int a = 0; a < 3; ++a) {
    const double inv = 1.0 / d[a];
    rs.moves[a] = std::isfinite(inv) && d[a] != 0.0;
    rs.step[a] = d[a] > 0.0 ? 1 : -1;
    rs.invd[a] = rs.moves[a] ? inv : 0.0;
    if (!rs.moves[a]) {
      if (!(o[a] >= -slack && o[a] <= double(cellDims[a]) + slack)) return false;
      continue;
    }
    double ta = (0.0 - o[a]) * inv, tb = (double(cellDims[a]) - o[a]) * inv;
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  return t0 < t1 && std::isfinite(t1);
}

// How a walk meets the box. Iso-surfaces take the box as it is; the volume modes accept rays
// parallel to an axis within 1e-9 voxel of the box, and snap such a ray onto a voxel plane it
// lies within 1e-9 of (an orthographic view down an axis through voxel centres, after the
// world-to-index rounding), so its samples are exactly the voxels' interpolant along the line.
enum class BoxPolicy { kExact, kSnapParallel };

inline IndexRay makeIndexRay(const Ray& ray, const Vec3d& origin, const Mat3d& worldToIndex, const Vec3l& cellDims,
                             BoxPolicy policy) {
  IndexRay r;
  if (cellDims.x == 0 || cellDims.y == 0 || cellDims.z == 0) return r;
  const Vec3d o = worldToIndex * (ray.org - origin);
  const Vec3d d = worldToIndex * ray.dir;
  const double slack = policy == BoxPolicy::kSnapParallel ? 1e-9 : 0.0;
  double t0, t1;
  if (!clipToIndexBox(o, d, cellDims, slack, r, t0, t1)) return r;
  r.inside = true;
  r.tEntry = t0;
  r.tExit = t1;
  r.o = o + d * t0;
  r.d = d;
  if (policy == BoxPolicy::kSnapParallel)
    for (int a = 0; a < 3; ++a)
      if (!r.moves[a]) {
        const double s = std::round(r.o[a]);
        if (std::abs(r.o[a] - s) < 1e-9) r.o[a] = s;
      }
  return r;
}

}  // namespace brickray::render

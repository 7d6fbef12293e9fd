// Pieces shared by the render core's walks (iso-surfaces, volume modes, slices): the start
// node of a DDA, corner loads from a brick view, headlight shading. Internal to worker/render.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "common/camera.h"
#include "common/minmax_grid.h"
#include "common/vec.h"
#include "common/volume.h"
#include "worker/render/brick_source.h"
#include "worker/render/iso_intersect.h"

namespace brickray::render {

constexpr double kInf = std::numeric_limits<double>::infinity();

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

// A proximity leap in a leaf walk over the leaves [lo, hi): from leaf idx at distance k ≥ 2 to
// the nearest active leaf, to where the ray leaves the inactive cube [idx − (k−1), idx + (k−1)]
// (clipped to [lo, hi)). planeT(a, i) is the ray parameter of leaf boundary i on axis a,
// startIndex(a, pa, t) the leaf of position pa at t on the other axes. On return idx and t
// are the leaf and parameter where the walk goes on; false when the ray leaves [lo, hi) or
// reaches tEnd first. Crossings recomputed from idx are those of the plain leaf DDA.
template <class State, class PlaneT, class StartIndex>
inline bool proximityLeap(const State& rs, int k, const Vec3l& lo, const Vec3l& hi, double tEnd, Vec3l& idx,
                          double& t, PlaneT&& planeT, StartIndex&& startIndex) {
  double tb = kInf;
  int ab = -1;
  int64_t target = 0;
  for (int a = 0; a < 3; ++a) {
    if (!rs.moves[a]) continue;
    const int64_t b = rs.step[a] > 0 ? std::min(idx[a] + k, hi[a]) : std::max(idx[a] - k + 1, lo[a]);
    const double ta = planeT(a, b);
    if (ta < tb) {
      tb = ta;
      ab = a;
      target = rs.step[a] > 0 ? b : b - 1;
    }
  }
  if (ab < 0 || tb >= tEnd) return false;
  if (target < lo[ab] || target >= hi[ab]) return false;
  t = std::max(t, tb);
  const Vec3d q = rs.o + rs.d * t;
  for (int a = 0; a < 3; ++a) idx[a] = a == ab ? target : startIndex(a, q[a], t);
  return true;
}

// Per pixel (row-major, camera.width() x camera.height()), a lower bound of the ray parameter
// at which the pixel's ray can meet a leaf flagged in `active` (level-0 flags of g): the least
// depth of the flagged leaves whose projected box covers the pixel, +inf where none does.
// Conservative by a pixel (rasterised in 4x4 blocks).
std::vector<float> leafStartBounds(const Camera& camera, const VolumeInfo& info, const MinMaxGrid& g,
                                   const std::vector<uint8_t>& active);

// The node along axis a that a walk starting at parameter t is in, among [lo, hi): floor of the
// position, then corrected with the crossing parameters themselves, so that a ray lying within
// rounding of a boundary starts where a walk that stepped there would be (for a tiny direction
// component, floor(o + d·t) and the crossing (b − o)/d can disagree). bound(a, i) is the first
// cell of node i; crossing(i) = (bound(a, i) − o)·invd; stepping up, node i spans
// [crossing(i), crossing(i+1)), stepping down [crossing(i+1), crossing(i)).
template <class State, class Bound>
inline int64_t startNode(const State& rs, int a, double pa, double invSize, double t, int64_t lo, int64_t hi,
                         Bound&& bound) {
  const double q = pa * invSize;
  const double fl = std::floor(q);
  const double f = std::min(std::max(fl, double(lo)), double(hi - 1));
  int64_t i = int64_t(f);
  if (!rs.moves[a]) return i;
  // Well inside a node (rounding of o + d·t is ~1e-13 of a node here) floor and crossings
  // agree; only positions next to a face need the crossing test.
  const double frac = q - fl;
  if (f == fl && frac > 1e-7 && frac < 1.0 - 1e-7) return i;
  auto crossing = [&](int64_t n) { return (double(bound(a, n)) - rs.o[a]) * rs.invd[a]; };
  if (rs.step[a] > 0) {
    while (i > lo && crossing(i) > t) --i;
    while (i < hi - 1 && crossing(i + 1) <= t) ++i;
  } else {
    while (i < hi - 1 && crossing(i + 1) > t) ++i;
    while (i > lo && crossing(i) <= t) --i;
  }
  return i;
}

// The box of a block's set cells, packed as offsets from the leaf's first cell cLo
// (lo.xyz | hi.xyz << 12, 4 bits each, hi exclusive), unpacked into [lo, hi), and the ray
// segment [ta, tb] clipped to it with the DDA's own crossing expressions, so the cells walked
// keep their exact segments. Only faces strictly inside the leaf [cLo, cHi) clip: at a face
// the box shares with the leaf the segment already starts or ends where the walk's does (at
// the volume's face the walk starts at the entry itself, which a recomputed crossing can miss
// by an ulp). False when the ray misses the box.
template <class State>
inline bool clipToCellBox(const State& rs, uint32_t box, const Vec3l& cLo, const Vec3l& cHi, Vec3l& lo, Vec3l& hi,
                          double& ta, double& tb) {
  lo = {cLo.x + (box & 15), cLo.y + ((box >> 4) & 15), cLo.z + ((box >> 8) & 15)};
  hi = {cLo.x + ((box >> 12) & 15), cLo.y + ((box >> 16) & 15), cLo.z + ((box >> 20) & 15)};
  for (int a = 0; a < 3; ++a) {
    if (!rs.moves[a]) {
      // The walk's cell on this axis is floor(o) clamped to the leaf (a ray on the volume's
      // far face walks the last cell): the ray meets the box iff that cell is inside it.
      const int64_t c = int64_t(std::min(std::max(std::floor(rs.o[a]), double(cLo[a])), double(cHi[a] - 1)));
      if (c < lo[a] || c >= hi[a]) return false;
      continue;
    }
    const double tl = lo[a] > cLo[a] ? (double(lo[a]) - rs.o[a]) * rs.invd[a] : (rs.step[a] > 0 ? -kInf : kInf);
    const double th = hi[a] < cHi[a] ? (double(hi[a]) - rs.o[a]) * rs.invd[a] : (rs.step[a] > 0 ? kInf : -kInf);
    ta = std::max(ta, std::min(tl, th));
    tb = std::min(tb, std::max(tl, th));
  }
  return ta < tb;
}

// The 8 corner values of cell c from a view of the brick holding it.
template <class T>
inline CellCorners loadCorners(const BrickView& v, const Vec3l& c) {
  const int64_t sy = v.strideY, sz = v.strideZ;
  const T* base = static_cast<const T*>(v.voxels) + (c.x - v.firstVoxel.x) + (c.y - v.firstVoxel.y) * sy +
                  (c.z - v.firstVoxel.z) * sz;
  return {{float(base[0]), float(base[1]), float(base[sy]), float(base[sy + 1]), float(base[sz]), float(base[sz + 1]),
           float(base[sz + sy]), float(base[sz + sy + 1])}};
}


// Blinn–Phong with a headlight: the light sits at the eye, so L = V = −dir and H = L.
inline Vec3f shade(const Vec3f& base, const Vec3d& n, const Vec3d& dir) {
  constexpr float kAmbient = 0.12f, kDiffuse = 0.78f, kSpecular = 0.25f, kShininess = 32.0f;
  const float ndl = float(std::max(0.0, -dot(n, dir)));
  static_assert(kShininess == 32.0f, "the specular power below is five squarings");
  float p = ndl * ndl;  // ndl^2
  p *= p;               // ^4
  p *= p;               // ^8
  p *= p;               // ^16
  p *= p;               // ^32
  const float spec = kSpecular * p;
  return base * (kAmbient + kDiffuse * ndl) + Vec3f(spec, spec, spec);
}


// Chessboard distance from each cell of a grid to the nearest flagged one, capped at 255:
// two raster passes with the 26-neighbourhood, all weights 1 (exact for this metric).
inline std::vector<uint8_t> chessboardDistance(const std::vector<uint8_t>& flags, const Vec3l& d) {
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


}  // namespace brickray::render

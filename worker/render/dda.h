// The one grid walk of the render core: an Amanatides–Woo DDA over a partition of each axis
// into intervals (cells, or the min/max grid's leaves), used by the segment iterator (leaves)
// and by every walk over the cells inside a leaf (iso-surfaces, exact MIP, the brute-force
// reference). Internal to worker/render.
//
// Path independence: interval i along axis a spans [bound(a, i), bound(a, i + 1)), and a
// crossing parameter is always computed from the boundary's coordinate itself,
// (bound − o)·invd, never accumulated. So a cell's [s_in, s_out] is the same whichever walk
// (cells of a leaf, of a box inside it, of the whole volume) reaches it, and the pixels of the
// skipping walks equal those of the brute-force walk bit for bit.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "common/vec.h"
#include "worker/render/index_ray.h"

namespace brickray::render {

// The interval along axis a that a walk starting at parameter s is in, among [lo, hi): floor
// of the position, then corrected with the crossing parameters themselves, so that a ray lying
// within rounding of a boundary starts where a walk that stepped there would be (for a tiny
// direction component, floor(o + d·s) and the crossing (b − o)/d can disagree). bound(a, i) is
// the first cell of interval i; crossing(i) = (bound(a, i) − o)·invd; stepping up, interval i
// spans [crossing(i), crossing(i+1)), stepping down [crossing(i+1), crossing(i)).
template <class Ray, class Bound>
inline int64_t startInterval(const Ray& r, int a, double pa, double invSize, double s, int64_t lo, int64_t hi,
                             Bound&& bound) {
  const double q = pa * invSize;
  const double fl = floorFast(q);
  const double f = std::min(std::max(fl, double(lo)), double(hi - 1));
  int64_t i = int64_t(f);
  if (!r.moves[a]) return i;
  // Well inside an interval (rounding of o + d·s is ~1e-13 of it here) floor and crossings
  // agree; only positions next to a face need the crossing test.
  const double frac = q - fl;
  if (f == fl && frac > 1e-7 && frac < 1.0 - 1e-7) return i;
  auto crossing = [&](int64_t n) { return (double(bound(a, n)) - r.o[a]) * r.invd[a]; };
  if (r.step[a] > 0) {
    while (i > lo && crossing(i) > s) --i;
    while (i < hi - 1 && crossing(i + 1) <= s) ++i;
  } else {
    while (i < hi - 1 && crossing(i + 1) > s) ++i;
    while (i > lo && crossing(i) <= s) --i;
  }
  return i;
}

// Boundaries of unit intervals: the cells.
struct CellBounds {
  int64_t operator()(int, int64_t i) const { return i; }
};

// The walk's state over intervals [lo, hi) of a partition `Bound` with regular interval size
// `size` (the last interval along an axis may be wider). Usage:
//   Dda<IndexRay, B> w(ray, bound, size, lo, hi, s0);
//   for (;;) { const double sc = w.segmentEnd(s1); if (sc > w.s) visit(w.idx, w.s, sc);
//              if (!w.advance(s1)) break; }
template <class Ray, class Bound>
struct Dda {
  const Ray* r = nullptr;
  Bound bound{};
  Vec3l lo{0, 0, 0}, hi{0, 0, 0};
  Vec3l idx{0, 0, 0};
  double tn[3] = {kInf, kInf, kInf};  // next crossing per axis (+inf on axes the ray does not move along)
  double s = 0.0;  // where the current interval's segment starts
  int axis = 0;    // the axis of the nearest crossing (ties: x, then y, then z)
  double invSize = 1.0;

  Dda() = default;
  Dda(const Ray& ray, Bound b, int64_t size, const Vec3l& l, const Vec3l& h, double s0) { init(ray, b, size, l, h, s0); }
  void init(const Ray& ray, Bound b, int64_t size, const Vec3l& l, const Vec3l& h, double s0) {
    r = &ray;
    bound = b;
    lo = l;
    hi = h;
    s = s0;
    invSize = 1.0 / double(size);
    const Vec3d p = ray.o + ray.d * s0;
    for (int a = 0; a < 3; ++a) idx[a] = startInterval(ray, a, p[a], invSize, s0, lo[a], hi[a], bound);
    for (int a = 0; a < 3; ++a) tn[a] = crossing(a);
    pickAxis();
  }
  double crossing(int a) const {
    return r->moves[a] ? (double(bound(a, idx[a] + (r->step[a] > 0 ? 1 : 0))) - r->o[a]) * r->invd[a] : kInf;
  }
  void pickAxis() { axis = tn[0] <= tn[1] ? (tn[0] <= tn[2] ? 0 : 2) : (tn[1] <= tn[2] ? 1 : 2); }
  // End of the current interval's segment, clipped to s1.
  double segmentEnd(double s1) const { return std::min(tn[axis], s1); }
  // Steps into the next interval; false when the walk reaches s1 or leaves [lo, hi).
  bool advance(double s1) {
    const int a = axis;
    if (tn[a] >= s1) return false;
    idx[a] += r->step[a];
    if (idx[a] < lo[a] || idx[a] >= hi[a]) return false;
    s = std::max(s, tn[a]);
    tn[a] = crossing(a);
    pickAxis();
    return true;
  }
  // Proximity leap from interval idx at chessboard distance k ≥ 2 to the nearest interval of
  // interest: to where the ray leaves the uninteresting cube [idx − (k−1), idx + (k−1)]
  // (clipped to [lo, hi)). False when the ray leaves [lo, hi) or reaches s1 first. The
  // crossings recomputed from the new idx are those of the plain walk.
  bool leap(int k, double s1) {
    double tb = kInf;
    int ab = -1;
    int64_t target = 0;
    for (int a = 0; a < 3; ++a) {
      if (!r->moves[a]) continue;
      const int64_t b = r->step[a] > 0 ? std::min(idx[a] + k, hi[a]) : std::max(idx[a] - k + 1, lo[a]);
      const double ta = (double(bound(a, b)) - r->o[a]) * r->invd[a];
      if (ta < tb) {
        tb = ta;
        ab = a;
        target = r->step[a] > 0 ? b : b - 1;
      }
    }
    if (ab < 0 || tb >= s1) return false;
    if (target < lo[ab] || target >= hi[ab]) return false;
    s = std::max(s, tb);
    const Vec3d q = r->o + r->d * s;
    for (int a = 0; a < 3; ++a)
      idx[a] = a == ab ? target : startInterval(*r, a, q[a], invSize, s, lo[a], hi[a], bound);
    for (int a = 0; a < 3; ++a) tn[a] = crossing(a);
    pickAxis();
    return true;
  }
};

// The box [lo, hi) of a block's set cells, packed as offsets from the block's first cell cLo
// (lo.xyz | hi.xyz << 12, 4 bits each, hi exclusive), and the ray segment [sa, sb] clipped to
// it with the walk's own crossing expressions, so the cells walked keep their exact segments.
// Only faces strictly inside [cLo, cHi) clip: at a face the box shares with the leaf the
// segment already starts or ends where the walk's does (at the volume's face the walk starts at
// the entry itself, which a recomputed crossing can miss by an ulp). False when the ray misses
// the box.
template <class Ray>
inline bool clipToCellBox(const Ray& r, uint32_t box, const Vec3l& cLo, const Vec3l& cHi, Vec3l& lo, Vec3l& hi,
                          double& sa, double& sb) {
  lo = {cLo.x + (box & 15), cLo.y + ((box >> 4) & 15), cLo.z + ((box >> 8) & 15)};
  hi = {cLo.x + ((box >> 12) & 15), cLo.y + ((box >> 16) & 15), cLo.z + ((box >> 20) & 15)};
  for (int a = 0; a < 3; ++a) {
    if (!r.moves[a]) {
      // The walk's cell on this axis is floor(o) clamped to the leaf (a ray on the volume's
      // far face walks the last cell): the ray meets the box iff that cell is inside it.
      const int64_t c = int64_t(std::min(std::max(floorFast(r.o[a]), double(cLo[a])), double(cHi[a] - 1)));
      if (c < lo[a] || c >= hi[a]) return false;
      continue;
    }
    const double tl = lo[a] > cLo[a] ? (double(lo[a]) - r.o[a]) * r.invd[a] : (r.step[a] > 0 ? -kInf : kInf);
    const double th = hi[a] < cHi[a] ? (double(hi[a]) - r.o[a]) * r.invd[a] : (r.step[a] > 0 ? kInf : -kInf);
    sa = std::max(sa, std::min(tl, th));
    sb = std::min(sb, std::max(tl, th));
  }
  return sa < sb;
}

// One side of clipToCellBox: the same parameters, computed for the entry side (sa) or the exit
// side (sb) only, where the caller needs just one (the first and the last leaf of a stretch).
// Per axis the entry face is lo when the ray steps up and hi when it steps down (so min(tl, th)
// above is the entry face's crossing, or −inf where that face is the leaf's own), the exit face
// the other. False when the ray misses the box on an axis it does not move along, or when the
// side computed leaves nothing of [sa, sb).
template <class Ray, bool kEntry>
inline bool clipToCellBoxSide(const Ray& r, uint32_t box, const Vec3l& cLo, const Vec3l& cHi, double& sa, double& sb) {
  const int64_t lo[3] = {cLo.x + (box & 15), cLo.y + ((box >> 4) & 15), cLo.z + ((box >> 8) & 15)};
  const int64_t hi[3] = {cLo.x + ((box >> 12) & 15), cLo.y + ((box >> 16) & 15), cLo.z + ((box >> 20) & 15)};
  for (int a = 0; a < 3; ++a) {
    if (!r.moves[a]) {
      const int64_t c = int64_t(std::min(std::max(floorFast(r.o[a]), double(cLo[a])), double(cHi[a] - 1)));
      if (c < lo[a] || c >= hi[a]) return false;
      continue;
    }
    const bool up = r.step[a] > 0;
    if (kEntry) {
      const bool inner = up ? lo[a] > cLo[a] : hi[a] < cHi[a];
      if (inner) sa = std::max(sa, (double(up ? lo[a] : hi[a]) - r.o[a]) * r.invd[a]);
    } else {
      const bool inner = up ? hi[a] < cHi[a] : lo[a] > cLo[a];
      if (inner) sb = std::min(sb, (double(up ? hi[a] : lo[a]) - r.o[a]) * r.invd[a]);
    }
  }
  return sa < sb;
}

// Chessboard distance from each node of a grid level to the nearest flagged one, capped at
// 255: two raster passes with the 26-neighbourhood, all weights 1 (exact for this metric).
std::vector<uint8_t> chessboardDistance(const std::vector<uint8_t>& flags, const Vec3l& d);

}  // namespace brickray::render

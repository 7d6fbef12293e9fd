// Ray / iso-surface intersection inside one cell: the speed/accuracy axis (DESIGN.md).
//
// Along a ray segment inside a cell the trilinear interpolant is a cubic in the ray parameter
// s: f(s) = a s³ + b s² + c s + d. Every method below finds the first s in [0, len] with
// f(s) = iso, or reports none:
//   marmitt   the extrema of f (roots of f') split [0, len] into monotone pieces; the first
//             piece with a sign change holds the first root, refined by safeguarded Newton
//             steps to a tolerance (Marmitt et al., VMV 2004). A Bernstein-hull test
//             first rejects segments that provably hold no root.
//   neubauer  a sign change between the segment's ends, then repeated linear interpolation
//             (3 steps); misses an even number of crossings inside one cell (Neubauer 2002).
//   cardano   the real roots of the cubic in closed form, in double precision, each polished
//             by Newton steps; the smallest one in [0, len] (Schwarze, Graphics Gems).
#pragma once

#include <algorithm>
#include <cmath>

#include "common/vec.h"

namespace brickray::render {

// Corner values of a cell, index x + 2y + 4z (x fastest, as in the volume).
struct CellCorners {
  float v[8];
};

// Cubic coefficients of the interpolant along e + s·dir, e the entry point in the cell's
// local coordinates ([0,1]³), dir the ray direction in index units per unit s. coef[3]
// holds d = f(0); subtract the iso-value from it to get the root-finding polynomial.
template <class T>
inline void cellCubic(const CellCorners& c, const Vec3<T>& e, const Vec3<T>& dir, T coef[4]) {
  // Along x: four linear polynomials g_jk(s) = A + B s.
  T A[4], B[4];
  for (int jk = 0; jk < 4; ++jk) {
    const T c0 = T(c.v[2 * jk]), c1 = T(c.v[2 * jk + 1]);
    const T dc = c1 - c0;
    A[jk] = c0 + dc * e.x;
    B[jk] = dc * dir.x;
  }
  // Along y: two quadratics h_k(s) = g_0k + (g_1k − g_0k)(e.y + s·dir.y).
  T H[2][3];
  for (int k = 0; k < 2; ++k) {
    const T a0 = A[2 * k], b0 = B[2 * k];
    const T da = A[2 * k + 1] - a0, db = B[2 * k + 1] - b0;
    H[k][0] = a0 + da * e.y;
    H[k][1] = b0 + db * e.y + da * dir.y;
    H[k][2] = db * dir.y;
  }
  // Along z: the cubic f(s) = h_0 + (h_1 − h_0)(e.z + s·dir.z).
  const T q0 = H[1][0] - H[0][0], q1 = H[1][1] - H[0][1], q2 = H[1][2] - H[0][2];
  coef[3] = H[0][0] + q0 * e.z;
  coef[2] = H[0][1] + q1 * e.z + q0 * dir.z;
  coef[1] = H[0][2] + q2 * e.z + q1 * dir.z;
  coef[0] = q2 * dir.z;
}

template <class T>
inline T evalCubic(const T coef[4], T s) {
  return ((coef[0] * s + coef[1]) * s + coef[2]) * s + coef[3];
}

// Gradient of the trilinear interpolant at local point p, in index space.
inline Vec3f cellGradient(const CellCorners& c, const Vec3f& p) {
  const float* v = c.v;
  auto lerp = [](float a, float b, float t) { return a + (b - a) * t; };
  const float gx = lerp(lerp(v[1] - v[0], v[3] - v[2], p.y), lerp(v[5] - v[4], v[7] - v[6], p.y), p.z);
  const float gy = lerp(lerp(v[2] - v[0], v[3] - v[1], p.x), lerp(v[6] - v[4], v[7] - v[5], p.x), p.z);
  const float gz = lerp(lerp(v[4] - v[0], v[5] - v[1], p.x), lerp(v[6] - v[2], v[7] - v[3], p.x), p.y);
  return {gx, gy, gz};
}

// Safeguarded Newton on a bracket [s0, s1] with f(s0)·f(s1) < 0: Newton steps while they stay
// inside the shrinking bracket, regula falsi from the bracket otherwise; stops when a step is
// below tol. Near a simple root it converges quadratically (2–3 evaluations).
template <class T>
inline T refineRoot(const T coef[4], T s0, T f0, T s1, T f1, T tol, int maxIter) {
  T s = (s0 * f1 - s1 * f0) / (f1 - f0);
  if (!(s >= s0 && s <= s1)) s = T(0.5) * (s0 + s1);  // guards against f1 == f0 rounding
  for (int it = 0; it < maxIter; ++it) {
    const T fs = evalCubic(coef, s);
    if (fs == T(0)) return s;
    if ((fs < T(0)) == (f0 < T(0))) {
      s0 = s;
      f0 = fs;
    } else {
      s1 = s;
      f1 = fs;
    }
    const T df = (T(3) * coef[0] * s + T(2) * coef[1]) * s + coef[2];
    T next = df != T(0) ? s - fs / df : s0 - T(1);
    if (!(next > s0 && next < s1)) {
      next = (s0 * f1 - s1 * f0) / (f1 - f0);
      if (!(next >= s0 && next <= s1)) next = T(0.5) * (s0 + s1);
    }
    const T step = next - s;
    s = next;
    if ((step < T(0) ? -step : step) <= tol || s1 - s0 <= tol) break;
  }
  return s;
}

inline bool signChange(float a, float b) { return (a <= 0.0f && b >= 0.0f) || (a >= 0.0f && b <= 0.0f); }

// Marmitt et al. 2004. coef is f(s) − iso; tol is the refinement tolerance in s. Always
// inlined: it is the per-cell test of the fastest method (GCC stopped inlining it into
// IsoTracer::visitCell when the walk's code around it grew, costing a few percent).
#if defined(__GNUC__)
__attribute__((always_inline))
#endif
inline bool intersectMarmitt(const float coef[4], float len, float tol, float& sHit) {
  const float f0 = coef[3];
  if (f0 == 0.0f) {
    sHit = 0.0f;
    return true;
  }
  // Early out: on [0, len] the cubic lies in the convex hull of its Bernstein control points
  // f(0), f(0) + f'(0)·len/3, f(len) − f'(len)·len/3, f(len); when all four have f(0)'s strict
  // sign there is no root, and the extrema (a square root, two divisions) are not needed.
  {
    const float f1 = evalCubic(coef, len);
    const float d0 = coef[2], d1 = (3.0f * coef[0] * len + 2.0f * coef[1]) * len + coef[2];
    const float b1 = f0 + d0 * len * (1.0f / 3.0f), b2 = f1 - d1 * len * (1.0f / 3.0f);
    if (f0 > 0.0f ? (f1 > 0.0f && b1 > 0.0f && b2 > 0.0f) : (f1 < 0.0f && b1 < 0.0f && b2 < 0.0f)) return false;
  }
  // Extrema of f in (0, len): roots of 3a s² + 2b s + c.
  float split[3];
  int n = 0;
  const float qa = 3.0f * coef[0], qb = 2.0f * coef[1], qc = coef[2];
  if (qa != 0.0f) {
    const float disc = qb * qb - 4.0f * qa * qc;
    if (disc > 0.0f) {
      const float sq = std::sqrt(disc);
      // Numerically stable pair of roots.
      const float q = -0.5f * (qb + (qb >= 0.0f ? sq : -sq));
      float r0 = q / qa, r1 = q != 0.0f ? qc / q : r0;
      if (r0 > r1) std::swap(r0, r1);
      if (r0 > 0.0f && r0 < len) split[n++] = r0;
      if (r1 > 0.0f && r1 < len && r1 != r0) split[n++] = r1;
    }
  } else if (qb != 0.0f) {
    const float r = -qc / qb;
    if (r > 0.0f && r < len) split[n++] = r;
  }
  split[n++] = len;

  float s0 = 0.0f, fa = f0;
  for (int i = 0; i < n; ++i) {
    const float s1 = split[i];
    const float fb = evalCubic(coef, s1);
    if (signChange(fa, fb)) {
      if (fb == 0.0f) {
        sHit = s1;
        return true;
      }
      sHit = refineRoot(coef, s0, fa, s1, fb, tol, 24);
      return true;
    }
    s0 = s1;
    fa = fb;
  }
  return false;
}

// Neubauer et al. 2002: sign change between the ends, then three linear interpolation steps.
inline bool intersectNeubauer(const float coef[4], float len, float& sHit) {
  float s0 = 0.0f, f0 = coef[3];
  float s1 = len, f1 = evalCubic(coef, len);
  if (!signChange(f0, f1)) return false;
  if (f0 == f1) {  // both zero: the segment lies on the surface
    sHit = 0.0f;
    return true;
  }
  for (int it = 0; it < 3; ++it) {
    const float s = std::min(std::max((s0 * f1 - s1 * f0) / (f1 - f0), s0), s1);
    const float fs = evalCubic(coef, s);
    if ((fs < 0.0f) == (f0 < 0.0f)) {
      s0 = s;
      f0 = fs;
    } else {
      s1 = s;
      f1 = fs;
    }
  }
  sHit = f1 != f0 ? (s0 * f1 - s1 * f0) / (f1 - f0) : s0;
  // Rounding can put the interpolated root just outside the bracket: clamp, never bisect
  // (a bracket whose end never moved would give a root half a segment off).
  sHit = std::min(std::max(sHit, s0), s1);
  return true;
}

// Real roots of a s³ + b s² + c s + d in closed form (double precision), sorted ascending.
// Returns the number of roots (0–3). Cardano/Viète give the root of largest magnitude, which
// they compute accurately; the other two come from the quadratic left by backward deflation,
// solved in its stable form (the normalised cubic alone loses the small roots when a is tiny next to b,
// as in near-quadratic cells). A zero leading coefficient falls back to the quadratic or
// linear case. Each root is then polished by Newton steps on the original cubic.
int solveCubic(double a, double b, double c, double d, double roots[3]);

// Schwarze/Cardano: the smallest root of coef (f − iso) in [0, len], accepting roots within
// a relative 1e-9 outside the segment (clamped in) so a root on a cell face is not lost.
inline bool intersectCardano(const double coef[4], double len, double& sHit) {
  if (coef[0] == 0.0 && coef[1] == 0.0 && coef[2] == 0.0 && coef[3] == 0.0) {
    sHit = 0.0;  // the segment lies on the surface (constant cell equal to the iso-value)
    return true;
  }
  double roots[3];
  const int n = solveCubic(coef[0], coef[1], coef[2], coef[3], roots);
  const double slack = 1e-9 * (len + 1e-300);
  for (int i = 0; i < n; ++i) {
    if (roots[i] >= -slack && roots[i] <= len + slack) {
      sHit = roots[i] < 0.0 ? 0.0 : (roots[i] > len ? len : roots[i]);
      return true;
    }
  }
  return false;
}

}  // namespace brickray::render

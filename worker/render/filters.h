// Tricubic B-spline reconstruction and gradient filters on a 4×4×4 voxel stencil, and the
// recursive B-spline prefilter. Header-only, no allocation, reentrant.
//
// Coordinates are index space (DESIGN.md): voxel (i, j, k) sits at position (i, j, k); cell c
// spans [c, c+1]³; a sample point is (cell c, local f ∈ [0, 1]³). The stencil of cell c holds
// voxels c + (−1..2) per axis; cell corner (a, b, c), a, b, c ∈ {0, 1}, is stencil index
// (1+a, 1+b, 1+c).
//
// Two uses of the same cubic B-spline:
// - On raw samples it is *approximating*: it smooths (does not pass through the samples) and
//   is C² continuous across cells. Its weights are ≥ 0 and sum to 1, so the value anywhere in
//   cell c is a convex combination of the 64 stencil voxels and lies within their min/max.
//   The renderer's min/max grid relies on this for empty-space skipping: a macrocell's range
//   bounds the B-spline inside it once the range is dilated by one voxel per side (clamp and
//   mirror boundaries only repeat voxels of that dilated box, so the bound holds at borders).
// - On prefiltered coefficients (bsplinePrefilterVolume) it is *interpolating*: evaluation at
//   integer positions returns the original samples. Prefiltered coefficients overshoot the
//   data range, so the convex-hull bound above holds for the coefficients, not the samples: a
//   min/max grid for a prefiltered volume must be built from the coefficients.
//
// Boundaries: gatherStencil reads out-of-range voxels by clamp-to-edge (default) or by
// whole-sample mirror. The prefilter assumes the whole-sample mirror extension
// (x[−k] = x[k], x[n−1+k] = x[n−1−k]); evaluating prefiltered coefficients with the mirror
// stencil reproduces every sample; with clamp-to-edge, those whose index is 1..n−2 on every
// axis (the first and last along an axis read a clamped neighbour the prefilter mirrored).
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "common/vec.h"

namespace brickray::render {

// ---- 1D cubic B-spline weights ----------------------------------------------------------
// For fractional position t ∈ [0, 1): weights of the voxels at floor−1, floor, floor+1,
// floor+2. The formulas are the cubic pieces, so t = 1 is valid too (the limit from the left,
// equal to t = 0 of the next cell by C² continuity).
template <class T>
using CubicWeights = std::array<T, 4>;

template <class T>
constexpr CubicWeights<T> bsplineWeights(T t) {
  const T s = T(1) - t, t2 = t * t, t3 = t2 * t;
  return {s * s * s / T(6), (T(3) * t3 - T(6) * t2 + T(4)) / T(6), (-T(3) * t3 + T(3) * t2 + T(3) * t + T(1)) / T(6),
          t3 / T(6)};
}

// dw/dt; the four sum to 0.
template <class T>
constexpr CubicWeights<T> bsplineWeightsD1(T t) {
  const T s = T(1) - t, t2 = t * t;
  return {-s * s / T(2), T(1.5) * t2 - T(2) * t, -T(1.5) * t2 + t + T(0.5), t2 / T(2)};
}

// d²w/dt²; the four sum to 0.
template <class T>
constexpr CubicWeights<T> bsplineWeightsD2(T t) {
  return {T(1) - t, T(3) * t - T(2), T(1) - T(3) * t, t};
}

// ---- The 4×4×4 stencil -------------------------------------------------------------------
// Voxels base + (−1..2)³ of one cell, x fastest: v[x + 4y + 16z] is voxel
// base + (x−1, y−1, z−1).
struct Stencil4 {
  float v[64];

  constexpr float at(int x, int y, int z) const { return v[x + 4 * y + 16 * z]; }
  float& at(int x, int y, int z) { return v[x + 4 * y + 16 * z]; }
};

template <class T>
struct ValueGradient {
  T value;
  Vec3<T> gradient;  // index space: d value / d position, per voxel step
};

namespace detail {

// Σ wx[x] wy[y] wz[z] v[x, y, z]: x rows first, then y, then z.
template <class T>
inline T contract(const Stencil4& s, const CubicWeights<T>& wx, const CubicWeights<T>& wy, const CubicWeights<T>& wz) {
  T sum = 0;
  for (int z = 0; z < 4; ++z) {
    T plane = 0;
    for (int y = 0; y < 4; ++y) {
      const float* r = s.v + 4 * y + 16 * z;
      plane += wy[y] * (wx[0] * T(r[0]) + wx[1] * T(r[1]) + wx[2] * T(r[2]) + wx[3] * T(r[3]));
    }
    sum += wz[z] * plane;
  }
  return sum;
}

template <class T>
constexpr T lerp(T a, T b, T t) {
  return a + (b - a) * t;
}

}  // namespace detail

// ---- Tricubic B-spline ---------------------------------------------------------------------
// Value at local position f of the stencil's cell (f ∈ [0, 1]³). T = float or double: the
// arithmetic precision (the stencil itself is float).
template <class T>
inline T bsplineValue(const Stencil4& s, const Vec3<T>& f) {
  return detail::contract(s, bsplineWeights(f.x), bsplineWeights(f.y), bsplineWeights(f.z));
}

// Value and exact index-space gradient together (one pass over the 64 voxels; for Newton
// steps on an iso-surface).
template <class T>
inline ValueGradient<T> bsplineValueGradient(const Stencil4& s, const Vec3<T>& f) {
  const CubicWeights<T> wx = bsplineWeights(f.x), wy = bsplineWeights(f.y), wz = bsplineWeights(f.z);
  const CubicWeights<T> dx = bsplineWeightsD1(f.x), dy = bsplineWeightsD1(f.y), dz = bsplineWeightsD1(f.z);
  T val = 0, gx = 0, gy = 0, gz = 0;
  for (int z = 0; z < 4; ++z) {
    T pv = 0, px = 0, py = 0;  // the z-plane contracted in x and y: value, d/dx, d/dy
    for (int y = 0; y < 4; ++y) {
      const float* r = s.v + 4 * y + 16 * z;
      const T r0 = T(r[0]), r1 = T(r[1]), r2 = T(r[2]), r3 = T(r[3]);
      const T a = wx[0] * r0 + wx[1] * r1 + wx[2] * r2 + wx[3] * r3;
      const T b = dx[0] * r0 + dx[1] * r1 + dx[2] * r2 + dx[3] * r3;
      pv += wy[y] * a;
      py += dy[y] * a;
      px += wy[y] * b;
    }
    val += wz[z] * pv;
    gx += wz[z] * px;
    gy += wz[z] * py;
    gz += dz[z] * pv;
  }
  return {val, {gx, gy, gz}};
}

// Exact index-space gradient of the tricubic B-spline.
template <class T>
inline Vec3<T> bsplineGradient(const Stencil4& s, const Vec3<T>& f) {
  return bsplineValueGradient(s, f).gradient;
}

// ---- Trilinear ---------------------------------------------------------------------------
// The cell's trilinear interpolant from the stencil's central 2×2×2 (the renderer's default
// reconstruction, for tests and consistency checks).
template <class T>
inline T trilinearFromStencil(const Stencil4& s, const Vec3<T>& f) {
  using detail::lerp;
  const auto c = [&](int a, int b, int d) { return T(s.at(1 + a, 1 + b, 1 + d)); };
  const T x00 = lerp(c(0, 0, 0), c(1, 0, 0), f.x), x10 = lerp(c(0, 1, 0), c(1, 1, 0), f.x);
  const T x01 = lerp(c(0, 0, 1), c(1, 0, 1), f.x), x11 = lerp(c(0, 1, 1), c(1, 1, 1), f.x);
  return lerp(lerp(x00, x10, f.y), lerp(x01, x11, f.y), f.z);
}

// Interpolated central differences: the central-difference gradient at the cell's 8 corners
// ((v[+1] − v[−1]) / 2 per axis, index space), trilinearly interpolated at f. Exact for
// fields whose gradient is affine (all quadratics); continuous across cells, not smooth.
template <class T>
inline Vec3<T> centralGradient(const Stencil4& s, const Vec3<T>& f) {
  using detail::lerp;
  Vec3<T> g[8];  // corner (a, b, c) at a + 2b + 4c
  for (int c = 0; c < 2; ++c)
    for (int b = 0; b < 2; ++b)
      for (int a = 0; a < 2; ++a) {
        const int x = 1 + a, y = 1 + b, z = 1 + c;
        g[a + 2 * b + 4 * c] = {(T(s.at(x + 1, y, z)) - T(s.at(x - 1, y, z))) / T(2),
                                (T(s.at(x, y + 1, z)) - T(s.at(x, y - 1, z))) / T(2),
                                (T(s.at(x, y, z + 1)) - T(s.at(x, y, z - 1))) / T(2)};
      }
  Vec3<T> r;
  for (int i = 0; i < 3; ++i) {
    const T x00 = lerp(g[0][i], g[1][i], f.x), x10 = lerp(g[2][i], g[3][i], f.x);
    const T x01 = lerp(g[4][i], g[5][i], f.x), x11 = lerp(g[6][i], g[7][i], f.x);
    r[i] = lerp(lerp(x00, x10, f.y), lerp(x01, x11, f.y), f.z);
  }
  return r;
}

// ---- Gathering a stencil -----------------------------------------------------------------
enum class StencilBoundary {
  kClampToEdge,  // index −1 reads voxel 0, index n reads voxel n−1
  kMirror,       // whole-sample mirror: index −1 reads voxel 1, index n reads voxel n−2 (the
                 // prefilter's extension; n == 1 reads voxel 0)
};

// Index i ∈ ℤ mapped into [0, n) by the boundary rule; n ≥ 1.
inline int64_t boundaryIndex(int64_t i, int64_t n, StencilBoundary b) {
  if (i >= 0 && i < n) return i;
  if (n == 1) return 0;
  if (b == StencilBoundary::kClampToEdge) return i < 0 ? 0 : n - 1;
  const int64_t period = 2 * (n - 1);
  int64_t m = i % period;
  if (m < 0) m += period;
  return m < n ? m : period - m;
}

// The stencil of cell `cell` of a volume of `dims` voxels. voxel(i, j, k) (int64_t indices)
// returns the value of an in-range voxel (convertible to float) and is only called with
// in-range indices; out-of-range stencil entries follow `boundary`. Any cell index works,
// including the border cells 0 and dims−2 and degenerate axes with dims == 1.
template <class Voxel>
inline Stencil4 gatherStencil(const Vec3l& cell, const Vec3l& dims, Voxel&& voxel,
                              StencilBoundary boundary = StencilBoundary::kClampToEdge) {
  int64_t ix[4], iy[4], iz[4];
  for (int d = 0; d < 4; ++d) {
    ix[d] = boundaryIndex(cell.x - 1 + d, dims.x, boundary);
    iy[d] = boundaryIndex(cell.y - 1 + d, dims.y, boundary);
    iz[d] = boundaryIndex(cell.z - 1 + d, dims.z, boundary);
  }
  Stencil4 s;
  for (int z = 0; z < 4; ++z)
    for (int y = 0; y < 4; ++y)
      for (int x = 0; x < 4; ++x) s.at(x, y, z) = float(voxel(ix[x], iy[y], iz[z]));
  return s;
}

// ---- B-spline prefilter ------------------------------------------------------------------
// Unser (1999) / Thévenaz, Blu & Unser (2000): the coefficients c whose cubic B-spline
// interpolates the samples s are s filtered by 6 / (z⁻¹ + 4 + z), i.e. gain 6, one causal and
// one anti-causal first-order recursion with pole z = √3 − 2.
inline constexpr double kBSplinePole = -0.267949192431122706;  // √3 − 2

// In place on the n samples data[0], data[stride], ..., data[(n−1)·stride]; n ≤ 1 leaves
// them unchanged. Boundary: whole-sample mirror symmetry. The causal initialisation is the
// exact mirror-on-bounds sum (Thévenaz et al.'s full loop) when the line is shorter than the
// horizon h = ⌈log ε / log |z|⌉ (ε = epsilon of T: h = 13 for float, 28 for double), else the
// sum truncated after h terms, equal to the exact one to within ε relative; the anti-causal
// initialisation is the exact mirror one. Initial sums accumulate in double.
template <class T>
inline void bsplinePrefilterLine(T* data, int64_t n, int64_t stride) {
  if (n < 2) return;
  const double z = kBSplinePole;
  const T zt = T(z);
  const auto at = [&](int64_t k) -> T& { return data[k * stride]; };
  for (int64_t k = 0; k < n; ++k) at(k) *= T(6);

  // Causal initialisation: c⁺[0] = Σ_{k≥0} z^k s_mirror[k].
  const int64_t horizon =
      int64_t(std::ceil(std::log(double(std::numeric_limits<T>::epsilon())) / std::log(std::fabs(z))));
  double sum;
  if (horizon < n) {
    double zk = z;
    sum = double(at(0));
    for (int64_t k = 1; k < horizon; ++k, zk *= z) sum += zk * double(at(k));
  } else {
    // The mirrored sequence has period 2n − 2; summing one period in closed form.
    double zk = z, z2k = std::pow(z, double(n - 1));
    const double iz = 1.0 / z;
    sum = double(at(0)) + z2k * double(at(n - 1));
    z2k *= z2k * iz;
    for (int64_t k = 1; k <= n - 2; ++k) {
      sum += (zk + z2k) * double(at(k));
      zk *= z;
      z2k *= iz;
    }
    sum /= (1.0 - zk * zk);
  }
  at(0) = T(sum);
  for (int64_t k = 1; k < n; ++k) at(k) += zt * at(k - 1);

  // Anti-causal initialisation (exact for the mirror extension) and recursion.
  at(n - 1) = T((z / (z * z - 1.0)) * (z * double(at(n - 2)) + double(at(n - 1))));
  for (int64_t k = n - 2; k >= 0; --k) at(k) = zt * (at(k + 1) - at(k));
}

// All three axes of a volume of dims voxels (x fastest), in place, separable. Each line is
// filtered in double (the recursion's intermediates reach 6x the samples: float would overflow
// for samples above ~5e37) and stored back as float, clamped to ±FLT_MAX (coefficients beyond
// float's range, from samples near it, are the only ones not exact). Not a per-sample path
// (O(voxels), strided lines along y and z).
inline void bsplinePrefilterVolume(float* data, const Vec3l& dims) {
  const int64_t sy = dims.x, sz = dims.x * dims.y;
  std::vector<double> line(size_t(std::max({dims.x, dims.y, dims.z, int64_t(1)})));
  auto filter = [&](float* first, int64_t n, int64_t stride) {
    for (int64_t i = 0; i < n; ++i) line[size_t(i)] = double(first[i * stride]);
    bsplinePrefilterLine(line.data(), n, int64_t(1));
    constexpr double kMax = double(std::numeric_limits<float>::max());
    for (int64_t i = 0; i < n; ++i) first[i * stride] = float(std::clamp(line[size_t(i)], -kMax, kMax));
  };
  for (int64_t k = 0; k < dims.z; ++k)
    for (int64_t j = 0; j < dims.y; ++j) filter(data + j * sy + k * sz, dims.x, int64_t(1));
  for (int64_t k = 0; k < dims.z; ++k)
    for (int64_t i = 0; i < dims.x; ++i) filter(data + i + k * sz, dims.y, sy);
  for (int64_t j = 0; j < dims.y; ++j)
    for (int64_t i = 0; i < dims.x; ++i) filter(data + i + j * sy, dims.z, sz);
}

}  // namespace brickray::render

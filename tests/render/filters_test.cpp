// Reconstruction filters (worker/render/filters.h): the cubic B-spline weights, the tricubic
// value and its exact gradient, interpolated central differences, the trilinear interpolant
// from a stencil, stencil gathering at the border, and the recursive B-spline prefilter.
// Expected values are analytic: polynomial fields that each filter reproduces exactly, the
// convex-hull bound, finite differences, and the interpolation property after prefiltering.
#include "worker/render/filters.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <random>
#include <sstream>
#include <string>
#include <vector>

namespace {

using namespace brickray;
using namespace brickray::render;

// A dense float volume, x fastest.
struct Volume {
  Vec3l dims;
  std::vector<float> v;

  explicit Volume(const Vec3l& d) : dims(d), v(size_t(d.x * d.y * d.z), 0.0f) {}
  float& at(int64_t i, int64_t j, int64_t k) { return v[size_t(i + dims.x * (j + dims.y * k))]; }
  float at(int64_t i, int64_t j, int64_t k) const { return v[size_t(i + dims.x * (j + dims.y * k))]; }
  void fill(const std::function<double(double, double, double)>& f) {
    for (int64_t k = 0; k < dims.z; ++k)
      for (int64_t j = 0; j < dims.y; ++j)
        for (int64_t i = 0; i < dims.x; ++i) at(i, j, k) = float(f(double(i), double(j), double(k)));
  }
  Stencil4 stencil(const Vec3l& cell, StencilBoundary b = StencilBoundary::kClampToEdge) const {
    return gatherStencil(
        cell, dims, [this](int64_t i, int64_t j, int64_t k) { return at(i, j, k); }, b);
  }
};

// Index-space position p ∈ [0, n−1]³ → (cell ∈ [0, n−2], f ∈ [0, 1]) per axis.
void locate(const Vec3d& p, const Vec3l& dims, Vec3l& cell, Vec3d& f) {
  for (int a = 0; a < 3; ++a) {
    const int64_t c = std::clamp(int64_t(std::floor(p[a])), int64_t(0), std::max<int64_t>(dims[a] - 2, 0));
    cell[a] = c;
    f[a] = p[a] - double(c);
  }
}

double splineAt(const Volume& vol, const Vec3d& p, StencilBoundary b = StencilBoundary::kClampToEdge) {
  Vec3l c;
  Vec3d f;
  locate(p, vol.dims, c, f);
  return bsplineValue(vol.stencil(c, b), f);
}

Stencil4 randomStencil(std::mt19937& rng, float lo, float hi) {
  std::uniform_real_distribution<float> u(lo, hi);
  Stencil4 s;
  for (float& x : s.v) x = u(rng);
  return s;
}

std::string sci(double x) {
  std::ostringstream o;
  o.precision(3);
  o << std::scientific << x;
  return o.str();
}

double relErr(double got, double want, double scale) { return std::fabs(got - want) / scale; }

// ---- Weights ----------------------------------------------------------------------------

TEST(Filters, WeightsArePartitionOfUnityAndNonNegative) {
  for (int i = 0; i <= 1000; ++i) {
    const double t = i / 1000.0;
    const auto w = bsplineWeights(t), d1 = bsplineWeightsD1(t), d2 = bsplineWeightsD2(t);
    EXPECT_NEAR(w[0] + w[1] + w[2] + w[3], 1.0, 1e-15) << t;
    EXPECT_NEAR(d1[0] + d1[1] + d1[2] + d1[3], 0.0, 1e-15) << t;
    EXPECT_NEAR(d2[0] + d2[1] + d2[2] + d2[3], 0.0, 1e-15) << t;
    for (int k = 0; k < 4; ++k) EXPECT_GE(w[k], 0.0) << t << " k=" << k;
    // First and second moments: linear fields are reproduced, the smoothing variance is 1/3.
    double m1 = 0, m2 = 0;
    for (int k = 0; k < 4; ++k) {
      m1 += w[k] * (k - 1);
      m2 += w[k] * (k - 1 - t) * (k - 1 - t);
    }
    EXPECT_NEAR(m1, t, 1e-15);
    EXPECT_NEAR(m2, 1.0 / 3.0, 1e-15);

    const auto wf = bsplineWeights(float(t));
    EXPECT_NEAR(wf[0] + wf[1] + wf[2] + wf[3], 1.0f, 1e-6f) << t;
    for (int k = 0; k < 4; ++k) EXPECT_GE(wf[k], 0.0f) << t << " k=" << k;
  }
  const auto w0 = bsplineWeights(0.0), wh = bsplineWeights(0.5);
  EXPECT_DOUBLE_EQ(w0[0], 1.0 / 6.0);
  EXPECT_DOUBLE_EQ(w0[1], 4.0 / 6.0);
  EXPECT_DOUBLE_EQ(w0[2], 1.0 / 6.0);
  EXPECT_DOUBLE_EQ(w0[3], 0.0);
  EXPECT_DOUBLE_EQ(wh[0], 1.0 / 48.0);
  EXPECT_DOUBLE_EQ(wh[1], 23.0 / 48.0);
  EXPECT_DOUBLE_EQ(wh[2], 23.0 / 48.0);
  EXPECT_DOUBLE_EQ(wh[3], 1.0 / 48.0);
}

TEST(Filters, WeightDerivativesMatchFiniteDifferences) {
  const double h = 1e-5;
  for (int i = 1; i < 100; ++i) {
    const double t = i / 100.0;
    const auto wp = bsplineWeights(t + h), wm = bsplineWeights(t - h);
    const auto dp = bsplineWeightsD1(t + h), dm = bsplineWeightsD1(t - h);
    const auto d1 = bsplineWeightsD1(t), d2 = bsplineWeightsD2(t);
    for (int k = 0; k < 4; ++k) {
      // Truncation error h²/6·|w'''| ≤ 5e-11 (w''' ∈ {−1, 3, −3, 1}); D1 is quadratic, so its
      // central difference is exact up to rounding.
      EXPECT_NEAR((wp[k] - wm[k]) / (2 * h), d1[k], 1e-9) << t << " k=" << k;
      EXPECT_NEAR((dp[k] - dm[k]) / (2 * h), d2[k], 1e-9) << t << " k=" << k;
    }
  }
}

// ---- Tricubic B-spline on raw samples -------------------------------------------------------

TEST(Filters, BSplineReproducesLinearFieldInInteriorCells) {
  const Vec3d a{0.75, -1.25, 2.5};
  const double b = 3.0;
  Volume vol({9, 8, 7});
  vol.fill([&](double x, double y, double z) { return a.x * x + a.y * y + a.z * z + b; });
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  // Interior cells: the whole stencil c−1..c+2 lies inside, c ∈ [1, n−3].
  for (int64_t k = 1; k <= vol.dims.z - 3; ++k)
    for (int64_t j = 1; j <= vol.dims.y - 3; ++j)
      for (int64_t i = 1; i <= vol.dims.x - 3; ++i) {
        const Stencil4 s = vol.stencil({i, j, k});
        for (int n = 0; n < 8; ++n) {
          const Vec3d f{u(rng), u(rng), u(rng)};
          const Vec3d p = Vec3d{double(i), double(j), double(k)} + f;
          const double want = dot(a, p) + b;
          const auto vg = bsplineValueGradient(s, f);
          EXPECT_NEAR(vg.value, want, 1e-12 * std::fabs(want) + 1e-12);
          EXPECT_NEAR(bsplineValue(s, f), want, 1e-12 * std::fabs(want) + 1e-12);
          for (int ax = 0; ax < 3; ++ax) EXPECT_NEAR(vg.gradient[ax], a[ax], 1e-12);
          // Float arithmetic: float rounding only.
          const Vec3f ff(f);
          EXPECT_NEAR(bsplineValue(s, ff), want, 1e-5 * std::fabs(want));
          const Vec3f gf = bsplineGradient(s, ff);
          for (int ax = 0; ax < 3; ++ax) EXPECT_NEAR(gf[ax], a[ax], 1e-5);
        }
      }

  // Border cells: clamp-to-edge breaks linearity. At x = 0 of cell 0 the stencil reads voxel 0
  // for voxel −1, whose linear value would be a.x lower: the spline is a.x · w0(0) = a.x / 6
  // above the line. Everywhere at the border it is finite and inside the clamped neighbourhood.
  {
    const Stencil4 s = vol.stencil({0, 2, 2});
    const Vec3d f{0.0, 0.3, 0.6};
    EXPECT_NEAR(bsplineValue(s, f), dot(a, Vec3d{0.0, 2.3, 2.6}) + b + a.x / 6.0, 1e-12);
  }
  for (int64_t k = 0; k <= vol.dims.z - 2; ++k)
    for (int64_t j = 0; j <= vol.dims.y - 2; ++j)
      for (int64_t i = 0; i <= vol.dims.x - 2; ++i) {
        const Stencil4 s = vol.stencil({i, j, k});
        const float lo = *std::min_element(s.v, s.v + 64), hi = *std::max_element(s.v, s.v + 64);
        for (int n = 0; n < 4; ++n) {
          const Vec3d f{u(rng), u(rng), u(rng)};
          const double v = bsplineValue(s, f);
          ASSERT_TRUE(std::isfinite(v));
          EXPECT_GE(v, lo - 1e-12);
          EXPECT_LE(v, hi + 1e-12);
          const Vec3d g = bsplineGradient(s, f);
          EXPECT_TRUE(std::isfinite(g.x) && std::isfinite(g.y) && std::isfinite(g.z));
        }
      }
}

TEST(Filters, BSplineOfQuadraticFieldHasExactGradient) {
  // The raw B-spline of samples of q is q + (cxx + cyy + czz) / 3 (variance 1/3 per axis,
  // mixed terms reproduced), so its gradient is ∇q exactly. Dyadic coefficients keep the
  // float samples exact.
  const double cxx = 0.5, cyy = -0.25, czz = 0.75, cxy = 0.125, cyz = -0.5, cxz = 0.25, lx = 1.5, ly = -2.0, lz = 0.5;
  const auto q = [&](double x, double y, double z) {
    return cxx * x * x + cyy * y * y + czz * z * z + cxy * x * y + cyz * y * z + cxz * x * z + lx * x + ly * y + lz * z;
  };
  Volume vol({8, 8, 8});
  vol.fill(q);
  std::mt19937 rng(2);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int n = 0; n < 500; ++n) {
    const Vec3l c{1 + int64_t(rng() % 5), 1 + int64_t(rng() % 5), 1 + int64_t(rng() % 5)};
    const Vec3d f{u(rng), u(rng), u(rng)};
    const Vec3d p = Vec3d(c) + f;
    const auto vg = bsplineValueGradient(vol.stencil(c), f);
    EXPECT_NEAR(vg.value, q(p.x, p.y, p.z) + (cxx + cyy + czz) / 3.0, 1e-12);
    const Vec3d g{2 * cxx * p.x + cxy * p.y + cxz * p.z + lx, 2 * cyy * p.y + cxy * p.x + cyz * p.z + ly,
                  2 * czz * p.z + cyz * p.y + cxz * p.x + lz};
    for (int ax = 0; ax < 3; ++ax) EXPECT_NEAR(vg.gradient[ax], g[ax], 1e-12) << ax;
  }
}

TEST(Filters, BSplineValueLiesWithinStencilMinMax) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int n = 0; n < 2000; ++n) {
    Stencil4 s = randomStencil(rng, -5.0f, 5.0f);
    if (n % 4 == 0)  // spiky: one large voxel among small ones
      s.v[rng() % 64] = 1000.0f;
    const double lo = *std::min_element(s.v, s.v + 64), hi = *std::max_element(s.v, s.v + 64);
    const Vec3d f{u(rng), u(rng), u(rng)};
    const double v = bsplineValue(s, f);
    EXPECT_GE(v, lo - 1e-12 * (hi - lo));
    EXPECT_LE(v, hi + 1e-12 * (hi - lo));
    const float vf = bsplineValue(s, Vec3f(f));
    EXPECT_GE(vf, float(lo) - 1e-6f * float(hi - lo));
    EXPECT_LE(vf, float(hi) + 1e-6f * float(hi - lo));
  }
  // A single non-zero voxel: the spline is ≥ 0 everywhere, and at a corner its weight is
  // w1·w1·w1 = (2/3)³ for the corner voxel itself.
  Stencil4 s{};
  s.at(1, 1, 1) = 1.0f;
  EXPECT_NEAR(bsplineValue(s, Vec3d{0, 0, 0}), 8.0 / 27.0, 1e-15);
  for (int n = 0; n < 200; ++n) EXPECT_GE(bsplineValue(s, Vec3d{u(rng), u(rng), u(rng)}), 0.0);
}

TEST(Filters, BSplineGradientMatchesFiniteDifferenceOfValue) {
  std::mt19937 rng(4);
  std::uniform_real_distribution<double> u(0.05, 0.95);
  const double h = 1e-3;
  double worst2 = 0, worst4 = 0;
  for (int n = 0; n < 500; ++n) {
    const Stencil4 s = randomStencil(rng, 0.0f, 1.0f);
    const Vec3d f{u(rng), u(rng), u(rng)};
    const auto vg = bsplineValueGradient(s, f);
    EXPECT_NEAR(vg.value, bsplineValue(s, f), 1e-14);
    const double gn = length(vg.gradient);
    for (int ax = 0; ax < 3; ++ax) {
      Vec3d e{0, 0, 0};
      e[ax] = h;
      const double fp = bsplineValue(s, f + e), fm = bsplineValue(s, f - e);
      const double fp2 = bsplineValue(s, f + e * 2.0), fm2 = bsplineValue(s, f - e * 2.0);
      // Central difference: truncation h²/6·|∂³v| ≤ h²/6·4 (|Σ d³w| ≤ 4 for data in [0, 1]).
      const double d2 = (fp - fm) / (2 * h);
      // Five-point difference: exact for the cubic pieces, only rounding (~1e-13) remains.
      const double d4 = (-fp2 + 8 * fp - 8 * fm + fm2) / (12 * h);
      EXPECT_NEAR(d2, vg.gradient[ax], 4.0 * h * h / 6.0 + 1e-10);
      EXPECT_NEAR(d4, vg.gradient[ax], 1e-6 * gn);
      worst2 = std::max(worst2, std::fabs(d2 - vg.gradient[ax]));
      worst4 = std::max(worst4, std::fabs(d4 - vg.gradient[ax]) / gn);
    }
  }
  RecordProperty("worst_central_abs", sci(worst2));
  RecordProperty("worst_five_point_rel", sci(worst4));
  EXPECT_LT(worst4, 1e-9);
}

TEST(Filters, BSplineIsContinuousAcrossCells) {
  // C²: value and gradient agree on shared faces (cell c at f = 1 vs cell c+1 at f = 0).
  Volume vol({10, 10, 10});
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> uv(0.0f, 1.0f);
  for (float& x : vol.v) x = uv(rng);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int n = 0; n < 200; ++n) {
    const int ax = n % 3;
    Vec3l c{1 + int64_t(rng() % 7), 1 + int64_t(rng() % 7), 1 + int64_t(rng() % 7)};
    c[ax] = std::min<int64_t>(c[ax], 7);
    Vec3d f{u(rng), u(rng), u(rng)}, g = f;
    f[ax] = 1.0;
    g[ax] = 0.0;
    Vec3l c1 = c;
    c1[ax] += 1;
    const auto a = bsplineValueGradient(vol.stencil(c), f), b = bsplineValueGradient(vol.stencil(c1), g);
    EXPECT_NEAR(a.value, b.value, 1e-12);
    for (int i = 0; i < 3; ++i) EXPECT_NEAR(a.gradient[i], b.gradient[i], 1e-12);
  }
}

// ---- Interpolated central differences and trilinear ---------------------------------------

TEST(Filters, CentralGradientIsExactForLinearAndQuadraticFields) {
  std::mt19937 rng(6);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  {
    const Vec3d a{-0.5, 1.75, 0.25};
    Volume vol({6, 6, 6});
    vol.fill([&](double x, double y, double z) { return a.x * x + a.y * y + a.z * z - 2.0; });
    for (int n = 0; n < 200; ++n) {
      const Vec3l c{1 + int64_t(rng() % 3), 1 + int64_t(rng() % 3), 1 + int64_t(rng() % 3)};
      const Vec3d g = centralGradient(vol.stencil(c), Vec3d{u(rng), u(rng), u(rng)});
      for (int ax = 0; ax < 3; ++ax) EXPECT_NEAR(g[ax], a[ax], 1e-12);
    }
  }
  // Quadratic: central differences are exact at the sample points, and the gradient is affine,
  // which the trilinear interpolation reproduces, so the result is exact inside the cell too.
  const auto q = [](double x, double y, double z) { return 0.5 * x * x - 0.25 * y * y + x * z - 0.75 * y * z + 2 * y; };
  const auto dq = [](const Vec3d& p) { return Vec3d{p.x + p.z, -0.5 * p.y - 0.75 * p.z + 2, p.x - 0.75 * p.y}; };
  Volume vol({7, 7, 7});
  vol.fill(q);
  for (int64_t c = 1; c <= 4; ++c) {
    const Vec3l cell{c, 5 - c, 2};
    const Stencil4 s = vol.stencil(cell);
    for (int k = 0; k < 8; ++k) {
      const Vec3d f{double(k & 1), double((k >> 1) & 1), double((k >> 2) & 1)};
      const Vec3d g = centralGradient(s, f), want = dq(Vec3d(cell) + f);
      for (int ax = 0; ax < 3; ++ax) EXPECT_NEAR(g[ax], want[ax], 1e-12) << "corner " << k;
    }
    for (int n = 0; n < 20; ++n) {
      const Vec3d f{u(rng), u(rng), u(rng)};
      const Vec3d g = centralGradient(s, f), want = dq(Vec3d(cell) + f);
      for (int ax = 0; ax < 3; ++ax) EXPECT_NEAR(g[ax], want[ax], 1e-12);
    }
  }
  // Not exact for cubics: ((x+1)³ − (x−1)³) / 2 = 3x² + 1 at a corner.
  Volume cub({6, 4, 4});
  cub.fill([](double x, double, double) { return x * x * x; });
  EXPECT_NEAR(centralGradient(cub.stencil({2, 1, 1}), Vec3d{0, 0, 0}).x, 3.0 * 4 + 1, 1e-12);
}

TEST(Filters, TrilinearFromStencilUsesTheCentralCell) {
  std::mt19937 rng(7);
  const Stencil4 s = randomStencil(rng, -1.0f, 1.0f);
  for (int k = 0; k < 8; ++k) {
    const int a = k & 1, b = (k >> 1) & 1, c = (k >> 2) & 1;
    EXPECT_EQ(trilinearFromStencil(s, Vec3d{double(a), double(b), double(c)}), double(s.at(1 + a, 1 + b, 1 + c)));
  }
  // Multilinear fields (here x·y·z + x − y) are reproduced exactly.
  Volume vol({5, 5, 5});
  vol.fill([](double x, double y, double z) { return x * y * z + x - y; });
  const Vec3d f{0.25, 0.5, 0.75};
  const Vec3d p = Vec3d{2, 1, 3} + f;
  EXPECT_NEAR(trilinearFromStencil(vol.stencil({2, 1, 3}), f), p.x * p.y * p.z + p.x - p.y, 1e-12);
  EXPECT_NEAR(trilinearFromStencil(vol.stencil({2, 1, 3}), Vec3f(f)), p.x * p.y * p.z + p.x - p.y, 1e-5);
}

// ---- Gathering ------------------------------------------------------------------------------

TEST(Filters, GatherStencilClampsAtTheBorder) {
  const Vec3l dims{5, 4, 1};
  int outOfRange = 0;
  const auto voxel = [&](int64_t i, int64_t j, int64_t k) {
    if (i < 0 || j < 0 || k < 0 || i >= dims.x || j >= dims.y || k >= dims.z) ++outOfRange;
    return float(i + 10 * j + 100 * k);
  };
  const Stencil4 s0 = gatherStencil(Vec3l{0, 0, 0}, dims, voxel);
  EXPECT_EQ(s0.at(0, 0, 0), 0.0f);  // voxel (−1, −1, −1) → (0, 0, 0)
  EXPECT_EQ(s0.at(0, 1, 1), 0.0f);  // voxel (−1, 0, 0) → (0, 0, 0)
  EXPECT_EQ(s0.at(1, 1, 1), 0.0f);
  EXPECT_EQ(s0.at(3, 2, 0), 2.0f + 10.0f);  // (2, 1, −1) → (2, 1, 0)
  // Upper corner cell (3, 2): x indices 2, 3, 4, 5 → 2, 3, 4, 4; y 1, 2, 3, 4 → 1, 2, 3, 3.
  const Stencil4 s1 = gatherStencil(Vec3l{3, 2, 0}, dims, voxel);
  const float wantX[4] = {2, 3, 4, 4}, wantY[4] = {1, 2, 3, 3};
  for (int z = 0; z < 4; ++z)
    for (int y = 0; y < 4; ++y)
      for (int x = 0; x < 4; ++x) EXPECT_EQ(s1.at(x, y, z), wantX[x] + 10 * wantY[y]) << x << y << z;
  // Mirror: −1 → 1, n → n−2; a one-voxel axis always reads 0.
  const Stencil4 m0 = gatherStencil(Vec3l{0, 0, 0}, dims, voxel, StencilBoundary::kMirror);
  EXPECT_EQ(m0.at(0, 1, 1), 1.0f);
  EXPECT_EQ(m0.at(1, 0, 3), 10.0f);
  const Stencil4 m1 = gatherStencil(Vec3l{3, 2, 0}, dims, voxel, StencilBoundary::kMirror);
  EXPECT_EQ(m1.at(3, 3, 2), 3.0f + 20.0f);
  EXPECT_EQ(outOfRange, 0);

  EXPECT_EQ(boundaryIndex(-3, 4, StencilBoundary::kMirror), 3);
  EXPECT_EQ(boundaryIndex(5, 4, StencilBoundary::kMirror), 1);
  EXPECT_EQ(boundaryIndex(7, 4, StencilBoundary::kMirror), 1);
  EXPECT_EQ(boundaryIndex(6, 4, StencilBoundary::kMirror), 0);
  EXPECT_EQ(boundaryIndex(-5, 4, StencilBoundary::kClampToEdge), 0);
  EXPECT_EQ(boundaryIndex(9, 4, StencilBoundary::kClampToEdge), 3);
  EXPECT_EQ(boundaryIndex(-1, 1, StencilBoundary::kMirror), 0);
}

// ---- Prefilter ------------------------------------------------------------------------------

// The 1D interpolant at integer i from mirror-extended coefficients (double).
double lineAtInteger(const std::vector<double>& c, int64_t i) {
  const int64_t n = int64_t(c.size());
  const auto m = [&](int64_t k) { return c[size_t(boundaryIndex(k, n, StencilBoundary::kMirror))]; };
  return (m(i - 1) + 4 * m(i) + m(i + 1)) / 6.0;
}

double lineAt(const std::vector<double>& c, double x) {
  const int64_t n = int64_t(c.size());
  const int64_t i = std::clamp(int64_t(std::floor(x)), int64_t(0), n - 2);
  const auto w = bsplineWeights(x - double(i));
  double v = 0;
  for (int k = 0; k < 4; ++k) v += w[k] * c[size_t(boundaryIndex(i - 1 + k, n, StencilBoundary::kMirror))];
  return v;
}

TEST(Filters, PrefilterLineInterpolatesForEveryLengthAndBothInitialisations) {
  // Double horizon is 28: n ≤ 28 takes the exact mirror sum, n > 28 the truncated one.
  std::mt19937 rng(8);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int64_t n : {2, 3, 4, 5, 12, 13, 14, 27, 28, 29, 30, 100, 1000}) {
    std::vector<double> s(static_cast<size_t>(n));
    for (double& x : s) x = u(rng);
    std::vector<double> c = s;
    bsplinePrefilterLine(c.data(), n, 1);
    double worst = 0;
    for (int64_t i = 0; i < n; ++i) worst = std::max(worst, std::fabs(lineAtInteger(c, i) - s[size_t(i)]));
    EXPECT_LT(worst, 1e-14) << "n=" << n;
  }
  // Float, around its horizon of 13, with a stride.
  for (int64_t n : {2, 7, 12, 13, 14, 40}) {
    std::vector<float> buf(static_cast<size_t>(3 * n), -7.0f);
    std::vector<double> s(static_cast<size_t>(n));
    for (int64_t i = 0; i < n; ++i) buf[size_t(3 * i)] = float(s[size_t(i)] = u(rng));
    bsplinePrefilterLine(buf.data(), n, 3);
    std::vector<double> c(static_cast<size_t>(n));
    for (int64_t i = 0; i < n; ++i) c[size_t(i)] = buf[size_t(3 * i)];
    for (int64_t i = 0; i < n; ++i) EXPECT_NEAR(lineAtInteger(c, i), s[size_t(i)], 2e-6) << "n=" << n << " i=" << i;
    for (int64_t i = 0; i < n; ++i) {  // the gaps are untouched
      EXPECT_EQ(buf[size_t(3 * i + 1)], -7.0f);
      EXPECT_EQ(buf[size_t(3 * i + 2)], -7.0f);
    }
  }
  // n == 1 (and 0) leave the data alone.
  double one = 0.3;
  bsplinePrefilterLine(&one, 1, 1);
  EXPECT_EQ(one, 0.3);
  bsplinePrefilterLine(&one, 0, 1);
  EXPECT_EQ(one, 0.3);
}

// Max |spline − sample| over integer positions, split into positions interior on every axis
// (1..n−2) and the rest, relative to the data's max magnitude.
struct InterpErrors {
  double interior = 0, border = 0;
};
InterpErrors interpolationErrors(const Volume& coeffs, const Volume& samples, StencilBoundary b) {
  const float scale = std::max(std::fabs(*std::max_element(samples.v.begin(), samples.v.end())),
                               std::fabs(*std::min_element(samples.v.begin(), samples.v.end())));
  InterpErrors e;
  const Vec3l d = samples.dims;
  for (int64_t k = 0; k < d.z; ++k)
    for (int64_t j = 0; j < d.y; ++j)
      for (int64_t i = 0; i < d.x; ++i) {
        const double err = relErr(splineAt(coeffs, Vec3d{double(i), double(j), double(k)}, b), samples.at(i, j, k), scale);
        const bool inner = i >= 1 && i <= d.x - 2 && j >= 1 && j <= d.y - 2 && k >= 1 && k <= d.z - 2;
        (inner ? e.interior : e.border) = std::max(inner ? e.interior : e.border, err);
      }
  return e;
}

TEST(Filters, PrefilteredVolumeInterpolatesRandomData) {
  Volume s({17, 13, 11});
  std::mt19937 rng(9);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  for (float& x : s.v) x = u(rng);
  Volume c = s;
  bsplinePrefilterVolume(c.v.data(), c.dims);
  // Mirror evaluation matches the prefilter's extension: exact everywhere, float rounding only.
  const InterpErrors m = interpolationErrors(c, s, StencilBoundary::kMirror);
  EXPECT_LT(m.interior, 1e-5);
  EXPECT_LT(m.border, 1e-5);
  // Clamp-to-edge: exact where the 3×3×3 support stays inside; the first/last sample of an axis
  // reads a clamped coefficient where the prefilter assumed a mirrored one.
  const InterpErrors e = interpolationErrors(c, s, StencilBoundary::kClampToEdge);
  EXPECT_LT(e.interior, 1e-5);
  EXPECT_GT(e.border, 1e-3);
  RecordProperty("clamp_border_rel_err", sci(e.border));
  // The coefficients are not the samples (the test would pass trivially otherwise).
  double diff = 0;
  for (size_t i = 0; i < s.v.size(); ++i) diff = std::max(diff, double(std::fabs(s.v[i] - c.v[i])));
  EXPECT_GT(diff, 0.1);
}

TEST(Filters, PrefilteredVolumeInterpolatesSmoothFunction) {
  const auto fn = [](double x, double y, double z) { return std::sin(0.3 * x) * std::cos(0.2 * y) + 0.05 * z + 2.0; };
  Volume s({24, 20, 16});
  s.fill(fn);
  Volume c = s;
  bsplinePrefilterVolume(c.v.data(), c.dims);
  const InterpErrors m = interpolationErrors(c, s, StencilBoundary::kMirror);
  EXPECT_LT(m.interior, 1e-5);
  EXPECT_LT(m.border, 1e-5);
  EXPECT_LT(interpolationErrors(c, s, StencilBoundary::kClampToEdge).interior, 1e-5);
  // Between samples, far from the border: the interpolating spline is O(h⁴) close to the
  // function; the raw (approximating) spline is off by about ∇²f / 6.
  double errPre = 0, errRaw = 0;
  for (double x = 6.5; x < 17; x += 1.0)
    for (double y = 6.5; y < 13; y += 1.0)
      for (double z = 5.5; z < 10; z += 1.0) {
        const Vec3d p{x, y, z};
        errPre = std::max(errPre, std::fabs(splineAt(c, p) - fn(x, y, z)));
        errRaw = std::max(errRaw, std::fabs(splineAt(s, p) - fn(x, y, z)));
      }
  RecordProperty("prefiltered_err", sci(errPre));
  RecordProperty("raw_err", sci(errRaw));
  EXPECT_LT(errPre, 1e-4);
  EXPECT_GT(errRaw, 5e-3);
}

TEST(Filters, PrefilteredSplineReproducesCubicAwayFromTheBorder) {
  // On an infinite grid the interpolating cubic spline of a cubic is the cubic. The mirror
  // extension of a cubic is not a cubic, so the coefficients deviate near each end, and the
  // deviation decays like |z|^d with the distance d from the end.
  const int64_t n = 64;
  const auto p = [](double x) { return 1e-4 * (x - 20) * (x - 31.5) * (x - 50) + 0.5; };
  std::vector<double> c(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i) c[size_t(i)] = p(double(i));
  bsplinePrefilterLine(c.data(), n, 1);
  std::vector<double> errAt(size_t(n / 2), 0.0);  // max error by distance ⌊d⌋ from the nearer end
  for (double x = 0; x <= double(n - 1); x += 0.125) {
    const double d = std::min(x, double(n - 1) - x);
    errAt[size_t(d)] = std::max(errAt[size_t(d)], std::fabs(lineAt(c, x) - p(x)));
  }
  const double z = std::fabs(kBSplinePole);
  EXPECT_GT(errAt[0], 1e-4);  // there is a boundary effect to decay
  for (size_t d = 1; d < errAt.size(); ++d)
    EXPECT_LE(errAt[d], 4.0 * errAt[0] * std::pow(z, double(d)) + 1e-13) << "d=" << d;
  for (size_t d = 24; d < errAt.size(); ++d) EXPECT_LT(errAt[d], 1e-12) << "d=" << d;

  // The same in a float volume along x (constant in y and z), at 12 voxels from the border.
  Volume s({n, 4, 4});
  s.fill([&](double x, double, double) { return p(x); });
  Volume cv = s;
  bsplinePrefilterVolume(cv.v.data(), cv.dims);
  double worst = 0;
  for (double x = 12; x <= double(n - 13); x += 0.3)
    for (double y : {0.0, 1.4, 3.0}) worst = std::max(worst, std::fabs(splineAt(cv, Vec3d{x, y, 2.2}) - p(x)));
  EXPECT_LT(worst, 1e-5);
}

TEST(Filters, PrefilterLeavesDegenerateAxesAndConstantsAlone) {
  Volume s({6, 1, 5});
  s.fill([](double x, double, double z) { return x - 2 * z; });
  Volume c = s;
  bsplinePrefilterVolume(c.v.data(), c.dims);
  EXPECT_LT(interpolationErrors(c, s, StencilBoundary::kMirror).border, 1e-5);
  Volume k({7, 5, 3});
  k.fill([](double, double, double) { return 1.5; });
  bsplinePrefilterVolume(k.v.data(), k.dims);
  for (float x : k.v) EXPECT_NEAR(x, 1.5f, 1e-5f);  // constants are their own coefficients
}

}  // namespace

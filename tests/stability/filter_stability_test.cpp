// Numerical stability of the accurate end: the tricubic filters (render.filter tricubic,
// tricubic-prefiltered) and the wider gradients (render.gradient central, filter), on the
// extreme cases of the stability suite: degenerate and axis-aligned rays, rays on voxel planes
// and through corners, a camera inside the volume, non-finite voxels, volumes one and two
// voxels thick, constant fields, huge values, anisotropic spacing. Every case checks: no crash,
// no NaN or Inf in any colour, alpha in [0, 1], and the answer where it is known exactly (a
// linear field: both B-splines reproduce it in the interior, every gradient is exact there).
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "common/camera.h"
#include "common/scene.h"
#include "common/volume.h"
#include "tests/support/test_support.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/iso_tracer.h"
#include "worker/render/prefiltered.h"
#include "worker/render/renderer.h"

namespace {

using namespace brickray;
using render::InMemoryBrickSource;
using render::IsoHit;
using render::IsoTracer;
using render::RenderStats;
using render::TracerOptions;

constexpr FilterMode kCubic[2] = {FilterMode::kTricubic, FilterMode::kTricubicPrefiltered};

struct Vol {
  std::shared_ptr<Volume> volume;
  std::unique_ptr<InMemoryBrickSource> source;
};

Vol makeVolume(const Vec3l& dims, const Vec3d& origin, const Vec3d& spacing,
               const std::function<float(int64_t, int64_t, int64_t)>& value) {
  Vol t;
  t.volume = test::volumeOf(dims, origin, spacing, value);
  t.source = std::make_unique<InMemoryBrickSource>(t.volume);
  return t;
}

// f = x + 2y + 4z on [−2, 2]³ (33³ voxels of 0.125). Both B-splines reproduce a linear field
// away from the border: the plain one exactly one cell in (its stencil is clamped at the
// border), the prefiltered one to float precision from about 8 voxels in (its mirror boundary's
// effect decays as |√3 − 2|^d); the rays below cross the planes there.
const Vec3d kGrad{1.0, 2.0, 4.0};
Vol ramp(const Vec3d& spacing = {0.125, 0.125, 0.125}, const Vec3l& dims = {33, 33, 33}) {
  const Vec3d origin{-0.5 * spacing.x * double(dims.x - 1), -0.5 * spacing.y * double(dims.y - 1),
                     -0.5 * spacing.z * double(dims.z - 1)};
  return makeVolume(dims, origin, spacing, [=](int64_t i, int64_t j, int64_t k) {
    return float(dot(kGrad, origin + Vec3d{spacing.x * double(i), spacing.y * double(j), spacing.z * double(k)}));
  });
}

IsoTracer tracer(Vol& v, FilterMode filter, GradientMode gradient, double iso) {
  TracerOptions o;
  o.filter = filter;
  o.gradient = gradient;
  o.useHierarchy = filter == FilterMode::kTrilinear;
  if (filter == FilterMode::kTricubicPrefiltered) {
    auto c = render::prefilteredVolume(*v.source, 0, nullptr);
    EXPECT_TRUE(c.ok());
    o.coefficients = *c;
  }
  auto t = IsoTracer::create(*v.source, 0, {iso}, o);
  EXPECT_TRUE(t.ok());
  return std::move(t).value();
}

std::string what(FilterMode f, GradientMode g) {
  return std::string(filterModeName(f)) + "/" + gradientModeName(g);
}

// The plane a·p = iso crossed by the ray at t (the exact answer on a linear field).
double planeT(const Ray& r, double iso) { return (iso - dot(kGrad, r.org)) / dot(kGrad, r.dir); }

Ray makeRay(const Vec3d& org, const Vec3d& dir) { return Ray{org, normalize(dir)}; }

// Every filter and gradient hits the plane where it is and gets its normal exactly.
void expectPlaneHit(Vol& v, const Ray& ray, double iso, double tol, const std::string& where) {
  const double t = planeT(ray, iso);
  const Vec3d n = normalize(kGrad * (dot(kGrad, ray.dir) > 0 ? -1.0 : 1.0));
  for (FilterMode f : kCubic)
    for (GradientMode g : {GradientMode::kCell, GradientMode::kCentral, GradientMode::kFilter}) {
      RenderStats st;
      const IsoHit h = tracer(v, f, g, iso).trace(ray, st);
      ASSERT_TRUE(h.hit) << where << " " << what(f, g);
      EXPECT_NEAR(h.t, t, tol) << where << " " << what(f, g);
      EXPECT_NEAR(dot(h.normal, n), 1.0, 1e-5) << where << " " << what(f, g);
    }
}

TEST(FilterStability, DirectionComponentsZeroTinyAndDenormal) {
  Vol v = ramp();
  const double iso = 0.625, tol = 1e-4;
  const Vec3d p{0.3, -0.2, 0.1};
  for (int a = 0; a < 3; ++a)
    for (double sense : {1.0, -1.0}) {
      Vec3d org = p, dir{0, 0, 0};
      org[a] = -3.0 * sense;
      dir[a] = sense;
      expectPlaneHit(v, Ray{org, dir}, iso, tol, "axis " + std::to_string(a));
      for (double tiny : {1e-30, -1e-30, std::numeric_limits<double>::denorm_min()}) {
        Vec3d d2{tiny, tiny, tiny};
        d2[a] = sense;
        expectPlaneHit(v, Ray{org, d2}, iso, tol, "axis with tiny components");
      }
    }
  expectPlaneHit(v, Ray{{-3.0, 0.3, -0.2}, {1.0, -0.0, -0.0}}, iso, tol, "negative zeros");
}

TEST(FilterStability, RaysOnVoxelPlanesAndThroughVoxelCorners) {
  Vol v = ramp();
  const double iso = 0.3, tol = 1e-4;
  // In the voxel plane y = 0 (index 8, a brick-interior plane) and z = 0.5 (index 10).
  expectPlaneHit(v, makeRay({-3.0, 0.0, 0.1}, {1.0, 0.0, 0.05}), iso, tol, "in plane y = 0");
  expectPlaneHit(v, makeRay({0.1, -3.0, 0.5}, {0.0, 1.0, 0.0}), iso, tol, "in plane z = 0.5");
  // Along a voxel edge and through voxel corners on the diagonal.
  expectPlaneHit(v, makeRay({-3.0, 0.25, -0.25}, {1.0, 0.0, 0.0}), iso, tol, "along an edge");
  expectPlaneHit(v, makeRay({-1.5, -1.5, -1.5}, {1.0, 1.0, 1.0}), 1.0, tol, "through corners");
}

TEST(FilterStability, CameraInsideTheVolume) {
  Vol v = ramp();
  // From a point inside, both senses: the plane ahead is hit; a ray moving away from it misses.
  const Vec3d inside{0.1, 0.2, -0.3};
  const double iso = dot(kGrad, inside) + 0.8;
  expectPlaneHit(v, makeRay(inside, {0.2, 0.3, 1.0}), iso, 1e-4, "inside, towards the plane");
  for (FilterMode f : kCubic) {
    RenderStats st;
    EXPECT_FALSE(tracer(v, f, GradientMode::kFilter, iso).trace(makeRay(inside, {-0.2, -0.3, -1.0}), st).hit)
        << filterModeName(f);
  }
}

// Whole frames of every mode with each filter and gradient: finite colours, alpha in [0, 1].
void expectFiniteFrames(Vol& v, double iso, const std::string& where, const Vec3d& eye = {3.0, 2.2, 2.6}) {
  for (const char* mode : {"iso", "dvr", "mip", "minip", "xray"})
    for (FilterMode f : {FilterMode::kTricubic, FilterMode::kTricubicPrefiltered})
      for (GradientMode g : {GradientMode::kCentral, GradientMode::kFilter}) {
        Scene s;
        s.mode = test::modeNamed(mode);
        s.camera.eye = eye;
        s.camera.lookAt = {0, 0, 0};
        s.camera.up = {0, 0, 1};
        s.width = s.height = 20;
        s.iso = {{iso}};
        s.shading = true;
        s.filter = f;
        s.gradient = g;
        s.transferFunction.given = true;
        s.transferFunction.colormap = "viridis";
        s.transferFunction.opacity = {{-1.0, 0.0f}, {0.0, 0.3f}, {1.0, 0.9f}};
        s.xray.muScale = 0.5;
        auto r = render::renderFrame(s, *v.source, {});
        ASSERT_TRUE(r.ok()) << where << " " << mode << " " << what(f, g) << ": " << r.error().message;
        for (size_t i = 0; i < r->image.rgba.size(); ++i) {
          ASSERT_TRUE(std::isfinite(r->image.rgba[i])) << where << " " << mode << " " << what(f, g) << " channel " << i;
          if (i % 4 == 3) ASSERT_TRUE(r->image.rgba[i] >= 0.0f && r->image.rgba[i] <= 1.0f);
        }
      }
}

TEST(FilterStability, NonFiniteVoxelsNaNAndInf) {
  Vol v = makeVolume({12, 12, 12}, {-1, -1, -1}, {2.0 / 11, 2.0 / 11, 2.0 / 11}, [](int64_t i, int64_t j, int64_t k) {
    if (i == 5 && j == 6 && k == 4) return std::numeric_limits<float>::quiet_NaN();
    if (i == 7 && j == 3 && k == 8) return std::numeric_limits<float>::infinity();
    if (i == 2 && j == 9 && k == 6) return -std::numeric_limits<float>::infinity();
    return float(0.1 * double(i) - 0.05 * double(j) + 0.02 * double(k));
  });
  expectFiniteFrames(v, 0.4, "non-finite voxels");
  // A ray through the NaN voxel's stencils: the cells whose 4³ voxels hold it are never
  // intersected, the ray goes on behind them.
  for (FilterMode f : kCubic) {
    RenderStats st;
    const IsoHit h = tracer(v, f, GradientMode::kFilter, 0.4).trace(makeRay({-3, 0.09, -0.27}, {1, 0, 0}), st);
    if (h.hit) {
      EXPECT_TRUE(std::isfinite(h.t));
      EXPECT_TRUE(std::isfinite(h.normal.x) && std::isfinite(h.normal.y) && std::isfinite(h.normal.z));
    }
  }
}

TEST(FilterStability, VolumesOneAndTwoVoxelsThick) {
  for (int64_t thin : {1, 2}) {
    Vol v = makeVolume({10, 10, thin}, {-1, -1, 0}, {2.0 / 9, 2.0 / 9, 0.1}, [](int64_t i, int64_t j, int64_t k) {
      return float(0.1 * double(i) + 0.05 * double(j) + 0.3 * double(k));
    });
    expectFiniteFrames(v, 0.5, "thickness " + std::to_string(thin), {0.3, 0.2, 3.0});
    // The prefilter leaves a line of one voxel as it is.
    auto c = render::prefilteredVolume(*v.source, 0, nullptr);
    ASSERT_TRUE(c.ok());
    if (thin == 1) EXPECT_EQ((*c)->dims.z, 1);
  }
}

TEST(FilterStability, ConstantFieldsAndVanishingGradients) {
  // A constant field equal to the iso-value: a hit at the entry (the segment lies on the
  // surface), the normal facing the ray (the gradient vanishes).
  Vol v = makeVolume({9, 9, 9}, {-1, -1, -1}, {0.25, 0.25, 0.25}, [](int64_t, int64_t, int64_t) { return 0.5f; });
  const Ray ray = makeRay({-3, 0.1, 0.2}, {1, 0.01, 0.02});
  for (FilterMode f : kCubic)
    for (GradientMode g : {GradientMode::kCell, GradientMode::kCentral, GradientMode::kFilter}) {
      RenderStats st;
      const IsoHit h = tracer(v, f, g, 0.5).trace(ray, st);
      ASSERT_TRUE(h.hit) << what(f, g);
      EXPECT_TRUE(std::isfinite(h.t));
      EXPECT_NEAR(dot(h.normal, -ray.dir), 1.0, 1e-9) << what(f, g);
      RenderStats st2;
      EXPECT_FALSE(tracer(v, f, g, 0.6).trace(ray, st2).hit) << what(f, g);
    }
  expectFiniteFrames(v, 0.5, "constant field");
}

TEST(FilterStability, HugeValuesStayFinite) {
  // 1e37 near float's limit: the prefiltered coefficients overshoot the samples (gain 6), and
  // must still be finite.
  Vol v = makeVolume({10, 10, 10}, {-1, -1, -1}, {2.0 / 9, 2.0 / 9, 2.0 / 9}, [](int64_t i, int64_t j, int64_t k) {
    return float(((i + j + k) % 2 ? 1e37 : -1e37));
  });
  auto c = render::prefilteredVolume(*v.source, 0, nullptr);
  ASSERT_TRUE(c.ok());
  for (float x : (*c)->c) ASSERT_TRUE(std::isfinite(x));
  expectFiniteFrames(v, 0.0, "huge values");
}

TEST(FilterStability, AnisotropicSpacingKeepsNormalsExact) {
  // Spacing (0.05, 0.25, 1.25): world normals from index gradients through the normal matrix.
  Vol v = ramp({0.05, 0.125, 0.625}, {65, 33, 33});
  expectPlaneHit(v, makeRay({-2, 0.1, -0.2}, {1, 0.3, 0.2}), 0.4, 1e-4, "anisotropic");
  expectPlaneHit(v, makeRay({0.1, 0.2, -12}, {0.01, 0.005, 1}), -0.7, 1e-4, "anisotropic, along z");
}

// Empty-space skipping with the tricubic filters tests leaves on the grid dilated by one node
// (the 4³ stencils reach a voxel beyond a cell): it changes which samples and cells are
// visited, never a pixel. A blob in 81³ voxels (10³ leaves) with empty space around it.
TEST(FilterStability, SkippingChangesNoPixelOfTheTricubicFilters) {
  Vol v = makeVolume({81, 81, 81}, {-1, -1, -1}, {0.025, 0.025, 0.025}, [](int64_t i, int64_t j, int64_t k) {
    const double r2 = (i - 45.5) * (i - 45.5) + (j - 35.5) * (j - 35.5) + (k - 40.0) * (k - 40.0);
    return float(std::exp(-r2 / 300.0));
  });
  for (const char* mode : {"iso", "dvr", "mip", "xray"})
    for (FilterMode f : kCubic)
      for (GradientMode g : {GradientMode::kCell, GradientMode::kCentral, GradientMode::kFilter}) {
        Scene s;
        s.mode = test::modeNamed(mode);
        s.camera.eye = {2.6, 1.9, 1.4};
        s.camera.lookAt = {0, 0, 0};
        s.camera.up = {0, 0, 1};
        s.width = s.height = 40;
        s.iso = {{0.35}};
        s.shading = true;
        s.filter = f;
        s.gradient = g;
        s.transferFunction.given = true;
        s.transferFunction.colormap = "viridis";
        s.transferFunction.opacity = {{0.0, 0.0f}, {0.2, 0.0f}, {0.5, 0.3f}, {1.0, 0.8f}};
        s.xray.muScale = 2.0;
        s.xray.valueOffset = 0.2;
        render::FrameOptions on, off;
        off.useHierarchy = false;
        auto a = render::renderFrame(s, *v.source, on), b = render::renderFrame(s, *v.source, off);
        ASSERT_TRUE(a.ok() && b.ok());
        test::expectNonTrivial(a->image, std::string(mode) + " " + what(f, g), 0.02, 4);
        test::expectSameImage(a->image, b->image, std::string(mode) + " " + what(f, g) + ": skipping on against off");
        if (std::string(mode) != "mip") EXPECT_LT(a->stats.samplesTaken + a->stats.cellsVisited,
                                                  b->stats.samplesTaken + b->stats.cellsVisited)
            << mode << " " << what(f, g) << ": skipping skipped nothing";
      }
}

// Slices sample by the scene's filter too: on a linear field the three filters agree away from
// the border (the B-splines reproduce it), and the tricubic slice is not the trilinear one on a
// curved field.
TEST(FilterStability, SlicesSampleByTheFilter) {
  auto sliceOf = [](Vol& v, FilterMode f) {
    Scene s;
    s.mode = RenderMode::kSlice;
    s.camera.eye = {0, 0, 6};
    s.camera.lookAt = {0, 0, 0};
    s.camera.up = {0, 1, 0};
    s.camera.fovy = 12;  // the middle of the slice, away from the border
    s.width = s.height = 24;
    s.filter = f;
    SliceDesc d;
    d.point = {0, 0, 0.1};
    d.normal = {0.1, 0.2, 1.0};
    s.slices = {d};
    s.transferFunction.given = true;
    s.transferFunction.colormap = "viridis";
    s.transferFunction.hasRange = true;
    s.transferFunction.rangeLo = -3;
    s.transferFunction.rangeHi = 3;
    auto r = render::renderFrame(s, *v.source, {});
    EXPECT_TRUE(r.ok()) << r.error().message;
    return r.ok() ? r->image : Image();
  };
  Vol lin = ramp();
  const Image tri = sliceOf(lin, FilterMode::kTrilinear);
  test::expectNonTrivial(tri, "the ramp's slice", 0.5, 8);
  for (FilterMode f : kCubic) {
    const Image cub = sliceOf(lin, f);
    ASSERT_EQ(cub.rgba.size(), tri.rgba.size());
    for (size_t i = 0; i < tri.rgba.size(); ++i) ASSERT_NEAR(cub.rgba[i], tri.rgba[i], 2e-3) << filterModeName(f) << " " << i;
  }
  Vol curved = makeVolume({17, 17, 17}, {-2, -2, -2}, {0.25, 0.25, 0.25}, [](int64_t i, int64_t j, int64_t k) {
    return float(std::sin(0.9 * double(i)) * std::cos(0.7 * double(j)) + 0.1 * double(k));
  });
  const Image a = sliceOf(curved, FilterMode::kTrilinear), b = sliceOf(curved, FilterMode::kTricubic);
  double diff = 0;
  for (size_t i = 0; i < a.rgba.size(); ++i) diff = std::max(diff, double(std::abs(a.rgba[i] - b.rgba[i])));
  EXPECT_GT(diff, 0.01) << "the tricubic slice should differ from the trilinear one on a curved field";
}

TEST(FilterStability, MipExactNeedsTheTrilinearFilter) {
  auto s = parseScene(R"({"volume": {"path": "procedural:sphere:9"}, "camera": {"eye": [3, 0, 0], "lookAt": [0, 0, 0]},
                          "render": {"mode": "mip", "filter": "tricubic", "mip": {"exact": true}}})",
                      "");
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.error().message.find("render.mip.exact"), std::string::npos) << s.error().message;
  auto bad = parseScene(R"({"volume": {"path": "procedural:sphere:9"}, "camera": {"eye": [3, 0, 0], "lookAt": [0, 0, 0]},
                            "render": {"filter": "bicubic", "iso": {"values": [0.5]}}})", "");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.error().message.find("render.filter"), std::string::npos);
  EXPECT_NE(bad.error().message.find("tricubic-prefiltered"), std::string::npos);
}

}  // namespace

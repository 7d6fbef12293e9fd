// Numerical stability of the iso renderer: degenerate rays, cameras, iso-values, volumes and
// images. Every case runs the three methods (and, for single rays, the hierarchical and the
// brute-force walk) and checks: no crash, no NaN or Inf in any colour, depth either finite and
// inside the volume's ray span or +inf, and, wherever the answer is known exactly, the answer.
//
// Exact answers come from fields whose trilinear interpolant is known in closed form: linear
// ramps (the interpolant is the plane itself), x·y (bilinear, reproduced exactly), constant
// volumes, single-voxel peaks. Voxel values and iso-values are chosen exact in float so the
// renderer (which holds both as float) and the expectation see the same numbers.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "common/camera.h"
#include "common/image.h"
#include "common/procedural.h"
#include "common/scene.h"
#include "common/volume.h"
#include "worker/render/in_memory_brick_source.h"
#include "tests/support/test_support.h"
#include "worker/render/renderer.h"

namespace {

using brickray::Camera;
using brickray::CameraDesc;
using brickray::Image;
using brickray::IsoMethod;
using brickray::Ray;
using brickray::Scene;
using brickray::Vec3d;
using brickray::Vec3l;
using brickray::Volume;
using brickray::VolumeInfo;
using brickray::render::BrickSource;
using brickray::render::FrameOptions;
using brickray::render::FrameResult;
using brickray::render::InMemoryBrickSource;
using brickray::render::IsoHit;
using brickray::render::IsoTracer;
using brickray::render::RenderStats;
using brickray::render::TracerOptions;

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr IsoMethod kMethods[3] = {IsoMethod::kMarmitt, IsoMethod::kNeubauer, IsoMethod::kCardano};
// Exact-answer tolerance, in cell widths. The accuracy suite holds marmitt and cardano to 1e-4
// cell; here the question is stability, so 1e-3 cell: a factor 10 above the accuracy bar, far
// below any real failure (a lost root, a hit in the wrong cell).
constexpr double kCellTol = 1e-3;

struct Config {
  IsoMethod method;
  bool hierarchy;
};
constexpr Config kConfigs[6] = {{IsoMethod::kMarmitt, true},   {IsoMethod::kNeubauer, true},
                                {IsoMethod::kCardano, true},   {IsoMethod::kMarmitt, false},
                                {IsoMethod::kNeubauer, false}, {IsoMethod::kCardano, false}};

std::string name(const Config& c) {
  return std::string(brickray::isoMethodName(c.method)) + (c.hierarchy ? "/hierarchy" : "/brute-force");
}

// ---------------------------------------------------------------------------------------------
// Volumes

struct TestVolume {
  std::shared_ptr<Volume> volume;
  std::unique_ptr<InMemoryBrickSource> source;
  const VolumeInfo& info() const { return volume->info(); }
};

TestVolume makeVolume(const Vec3l& dims, const Vec3d& origin, const Vec3d& spacing,
                      const std::function<float(int64_t, int64_t, int64_t)>& value) {
  TestVolume t;
  t.volume = brickray::test::volumeOf(dims, origin, spacing, value);
  t.source = std::make_unique<InMemoryBrickSource>(t.volume);
  return t;
}

TestVolume fromVolume(Volume v) {
  TestVolume t;
  t.volume = std::make_shared<Volume>(std::move(v));
  t.source = std::make_unique<InMemoryBrickSource>(t.volume);
  return t;
}

// The ramp used by most exact cases: f = x + 2y + 4z on 17³ voxels spanning [−2, 2]³
// (spacing 0.25). Voxel values are multiples of 0.25 up to 14: exact in float; the
// interpolant is the plane x + 2y + 4z exactly.
const Vec3d kRampGrad{1.0, 2.0, 4.0};
constexpr double kRampH = 0.25;

TestVolume rampVolume() {
  return makeVolume({17, 17, 17}, {-2, -2, -2}, {kRampH, kRampH, kRampH}, [](int64_t i, int64_t j, int64_t k) {
    return float((-2.0 + kRampH * double(i)) + 2.0 * (-2.0 + kRampH * double(j)) + 4.0 * (-2.0 + kRampH * double(k)));
  });
}

// Ray parameter where the ray meets the plane g·p + b = iso (long double; +inf when parallel
// or behind the origin).
double planeT(const Ray& r, const Vec3d& g, double b, double iso) {
  const long double den = (long double)g.x * r.dir.x + (long double)g.y * r.dir.y + (long double)g.z * r.dir.z;
  const long double num =
      (long double)iso - b - ((long double)g.x * r.org.x + (long double)g.y * r.org.y + (long double)g.z * r.org.z);
  if (den == 0) return num == 0 ? 0.0 : kInf;
  const long double t = num / den;
  return t >= 0 ? double(t) : kInf;
}

// World-space span [t0, t1] of the ray inside the volume box (closed); t0 = +inf on a miss.
void boxSpan(const Ray& r, const VolumeInfo& info, double& t0, double& t1) {
  t0 = 0.0;
  t1 = kInf;
  const Vec3d sp = info.spacing();
  for (int a = 0; a < 3; ++a) {
    const double lo = info.origin[a], hi = info.origin[a] + sp[a] * double(info.dims[a] - 1);
    if (r.dir[a] == 0.0) {
      if (r.org[a] < lo || r.org[a] > hi) t0 = kInf;
      continue;
    }
    double ta = (lo - r.org[a]) / r.dir[a], tb = (hi - r.org[a]) / r.dir[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  if (!(t0 <= t1)) t0 = t1 = kInf;
}

// The trilinear interpolant of the voxels at a world point (clamped into the volume).
double interpolantAt(const Volume& v, const Vec3d& p) {
  const VolumeInfo& info = v.info();
  const Vec3d sp = info.spacing();
  int64_t c[3];
  double l[3];
  for (int a = 0; a < 3; ++a) {
    const double x = (p[a] - info.origin[a]) / sp[a];
    c[a] = std::clamp<int64_t>(int64_t(std::floor(x)), 0, std::max<int64_t>(info.dims[a] - 2, 0));
    l[a] = std::clamp(x - double(c[a]), 0.0, 1.0);
  }
  double acc = 0.0;
  for (int corner = 0; corner < 8; ++corner) {
    const int dx = corner & 1, dy = (corner >> 1) & 1, dz = (corner >> 2) & 1;
    const double w = (dx ? l[0] : 1 - l[0]) * (dy ? l[1] : 1 - l[1]) * (dz ? l[2] : 1 - l[2]);
    if (w == 0.0) continue;
    acc += w * double(v.at(0, std::min(c[0] + dx, info.dims.x - 1), std::min(c[1] + dy, info.dims.y - 1),
                           std::min(c[2] + dz, info.dims.z - 1)));
  }
  return acc;
}

// Range of the voxels of every cell that contains (or touches, within 1e-6 index units) the
// world point p: where any hit at p must have found the iso-value.
void cellRangeAround(const Volume& v, const Vec3d& p, double& mn, double& mx) {
  const VolumeInfo& info = v.info();
  const Vec3d sp = info.spacing();
  int64_t lo[3], hi[3];
  for (int a = 0; a < 3; ++a) {
    const double x = (p[a] - info.origin[a]) / sp[a];
    lo[a] = std::clamp<int64_t>(int64_t(std::floor(x - 1e-6)), 0, info.dims[a] - 1);
    hi[a] = std::clamp<int64_t>(int64_t(std::ceil(x + 1e-6)), 0, info.dims[a] - 1);
  }
  mn = kInf;
  mx = -kInf;
  for (int64_t k = lo[2]; k <= hi[2]; ++k)
    for (int64_t j = lo[1]; j <= hi[1]; ++j)
      for (int64_t i = lo[0]; i <= hi[0]; ++i) {
        mn = std::min(mn, double(v.at(0, i, j, k)));
        mx = std::max(mx, double(v.at(0, i, j, k)));
      }
}

// A hit of method m at world point p on the iso-surface: marmitt and cardano solve for the
// root (the interpolant equals iso to tol); neubauer's three interpolation steps only promise
// a point in a cell whose range holds iso.
void expectOnSurface(const Volume& v, IsoMethod m, const Vec3d& p, double iso, double tol, const std::string& what) {
  if (m == IsoMethod::kNeubauer) {
    double mn, mx;
    cellRangeAround(v, p, mn, mx);
    EXPECT_TRUE(iso >= mn && iso <= mx) << what << ": neubauer hit in a cell of range [" << mn << ", " << mx << "]";
  } else {
    EXPECT_NEAR(interpolantAt(v, p), iso, tol) << what;
  }
}

Ray makeRay(const Vec3d& org, const Vec3d& dir) { return {org, brickray::normalize(dir)}; }

// ---------------------------------------------------------------------------------------------
// Tracing and checking

IsoHit traceOne(BrickSource& source, double iso, const Config& c, const Ray& ray) {
  TracerOptions opt;
  opt.method = c.method;
  opt.useHierarchy = c.hierarchy;
  opt.computeNormals = true;
  auto tracer = IsoTracer::create(source, 0, {iso}, opt);
  EXPECT_TRUE(tracer.ok()) << tracer.error().toString();
  if (!tracer.ok()) return {};
  RenderStats st;
  return tracer->trace(ray, st);
}

// Defined output for any ray: t finite, not behind the origin, inside the box span; a unit,
// finite normal facing the ray.
void expectSane(const IsoHit& h, const Ray& ray, const VolumeInfo& info) {
  if (!h.hit) return;
  double t0, t1;
  boxSpan(ray, info, t0, t1);
  EXPECT_TRUE(std::isfinite(h.t)) << "hit with t = " << h.t;
  EXPECT_GE(h.t, 0.0) << "hit behind the ray origin";
  const double slack = 1e-9 * std::max(1.0, std::fabs(t1)) + 1e-9 * length(info.spacing());
  EXPECT_TRUE(std::isfinite(t0)) << "hit on a ray that misses the volume box";
  if (std::isfinite(t0)) {
    EXPECT_GE(h.t, t0 - slack) << "hit before the volume box";
    EXPECT_LE(h.t, t1 + slack) << "hit after the volume box";
  }
  EXPECT_TRUE(std::isfinite(h.normal.x) && std::isfinite(h.normal.y) && std::isfinite(h.normal.z))
      << "normal (" << h.normal.x << ", " << h.normal.y << ", " << h.normal.z << ")";
  EXPECT_NEAR(length(h.normal), 1.0, 1e-6);
  EXPECT_LE(dot(h.normal, ray.dir), 1e-12) << "normal does not face the ray";
}

std::string describe(const Ray& r) {
  char buf[256];
  std::snprintf(buf, sizeof buf, "ray org (%.17g, %.17g, %.17g) dir (%.17g, %.17g, %.17g)", r.org.x, r.org.y, r.org.z,
                r.dir.x, r.dir.y, r.dir.z);
  return buf;
}

// Every config hits at tWant (within tol world units).
void expectHitAt(TestVolume& v, double iso, const Ray& ray, double tWant, double tol) {
  double t0, t1;
  boxSpan(ray, v.info(), t0, t1);
  ASSERT_TRUE(tWant >= t0 && tWant <= t1) << "test setup: expected hit t = " << tWant << " outside the box span [" << t0
                                          << ", " << t1 << "] of " << describe(ray);
  for (const Config& c : kConfigs) {
    SCOPED_TRACE(name(c) + ", " + describe(ray));
    const IsoHit h = traceOne(*v.source, iso, c, ray);
    expectSane(h, ray, v.info());
    EXPECT_TRUE(h.hit) << "expected a hit at t = " << tWant;
    if (h.hit) {
      EXPECT_NEAR(h.t, tWant, tol);
    }
  }
}

void expectMiss(TestVolume& v, double iso, const Ray& ray) {
  for (const Config& c : kConfigs) {
    SCOPED_TRACE(name(c) + ", " + describe(ray));
    const IsoHit h = traceOne(*v.source, iso, c, ray);
    expectSane(h, ray, v.info());
    EXPECT_FALSE(h.hit) << "expected a miss, got a hit at t = " << h.t;
  }
}

// A hit is optional (e.g. a surface that only touches the ray); where there is one it is at
// tWant within tol.
void expectMissOrHitAt(TestVolume& v, double iso, const Ray& ray, double tWant, double tol,
                       const std::vector<IsoMethod>& mustHit = {}) {
  for (const Config& c : kConfigs) {
    SCOPED_TRACE(name(c) + ", " + describe(ray));
    const IsoHit h = traceOne(*v.source, iso, c, ray);
    expectSane(h, ray, v.info());
    if (std::find(mustHit.begin(), mustHit.end(), c.method) != mustHit.end()) {
      EXPECT_TRUE(h.hit);
    }
    if (h.hit) {
      EXPECT_NEAR(h.t, tWant, tol);
    }
  }
}

Scene isoScene(const CameraDesc& cam, int w, int h, double iso, IsoMethod m, bool shading = true) {
  Scene s;
  s.camera = cam;
  s.width = w;
  s.height = h;
  s.mode = brickray::RenderMode::kIso;
  s.iso = {{iso, {0.8f, 0.6f, 0.4f}}};
  s.isoMethod = m;
  s.shading = shading;
  s.background[0] = 0.1f;
  s.background[1] = 0.2f;
  s.background[2] = 0.3f;
  s.background[3] = 0.0f;
  return s;
}

FrameResult render(const Scene& s, BrickSource& source, int tile = 16, bool hierarchy = true) {
  FrameOptions opt;
  opt.tileSize = tile;
  opt.useHierarchy = hierarchy;
  auto r = brickray::render::renderFrame(s, source, opt);
  EXPECT_TRUE(r.ok()) << r.error().toString();
  if (!r.ok()) return {};
  return std::move(r).value();
}

// No NaN/Inf in any colour channel; depth +inf on background pixels, finite and inside the
// pixel ray's box span on hits. Returns the number of hit pixels.
int expectImageSane(const FrameResult& fr, const Scene& s, const VolumeInfo& info) {
  const Image& img = fr.image;
  EXPECT_EQ(img.width, s.width);
  EXPECT_EQ(img.height, s.height);
  if (img.width != s.width || img.height != s.height) return 0;
  auto cam = Camera::create(s.camera, s.width, s.height);
  EXPECT_TRUE(cam.ok());
  int hits = 0, bad = 0;
  for (int y = 0; y < s.height; ++y)
    for (int x = 0; x < s.width; ++x) {
      const float* px = img.pixel(x, y);
      const float d = img.depthAt(x, y);
      bool ok = true;
      for (int c = 0; c < 4; ++c) ok &= std::isfinite(px[c]) && px[c] >= 0.0f;
      ok &= !std::isnan(d);
      if (std::isfinite(d)) {
        ++hits;
        const Ray ray = cam->generateRay(x, y);
        double t0, t1;
        boxSpan(ray, info, t0, t1);
        const double slack = 1e-6 * std::max(1.0, t1) + 1e-9 * length(info.spacing());
        ok &= std::isfinite(t0) && d >= t0 - slack && d <= t1 + slack && px[3] == 1.0f;
      } else {
        ok &= d > 0.0f;  // +inf
        for (int c = 0; c < 4; ++c) ok &= px[c] == s.background[c];
      }
      if (!ok && ++bad <= 5)
        ADD_FAILURE() << "pixel (" << x << ", " << y << "): rgba " << px[0] << " " << px[1] << " " << px[2] << " "
                      << px[3] << ", depth " << d;
    }
  EXPECT_EQ(bad, 0) << bad << " bad pixels";
  EXPECT_EQ(fr.stats.raysCast, int64_t(s.width) * s.height);
  return hits;
}

bool sameImage(const Image& a, const Image& b) {
  if (a.width != b.width || a.height != b.height) return false;
  for (size_t i = 0; i < a.rgba.size(); ++i)
    if (std::memcmp(&a.rgba[i], &b.rgba[i], sizeof(float)) != 0) return false;
  for (size_t i = 0; i < a.depth.size(); ++i)
    if (std::memcmp(&a.depth[i], &b.depth[i], sizeof(float)) != 0) return false;
  return true;
}

uint64_t xorshift(uint64_t& s) {
  s ^= s << 13;
  s ^= s >> 7;
  s ^= s << 17;
  return s;
}
double uniform(uint64_t& s) { return double(xorshift(s) >> 11) * (1.0 / 9007199254740992.0); }
Vec3d randomDirection(uint64_t& s) {
  for (;;) {
    const Vec3d v{2 * uniform(s) - 1, 2 * uniform(s) - 1, 2 * uniform(s) - 1};
    const double l = length(v);
    if (l > 0.1 && l <= 1.0) return v / l;
  }
}

// ---------------------------------------------------------------------------------------------
// Ray directions

TEST(Stability, DirectionComponentsExactlyZero) {
  TestVolume v = rampVolume();
  const double iso = 0.625, tol = kCellTol * kRampH;
  // Axis-aligned rays, both senses, from outside the box; the other two coordinates generic.
  const Vec3d p{0.3, -0.2, 0.1};  // a point of the box; the plane is crossed where the moving axis solves it
  for (int a = 0; a < 3; ++a)
    for (double sense : {1.0, -1.0}) {
      Vec3d org = p, dir{0, 0, 0};
      org[a] = -3.0 * sense;
      dir[a] = sense;
      const Ray ray{org, dir};
      const double t = planeT(ray, kRampGrad, 0.0, iso);
      ASSERT_TRUE(std::isfinite(t));
      expectHitAt(v, iso, ray, t, tol);
    }
  // One zero component: rays in the planes x = 0.3, y = −0.2, z = 0.1 (not voxel planes).
  for (int zero = 0; zero < 3; ++zero) {
    Vec3d dir{0.48, 0.6, 0.64};
    dir[zero] = 0.0;
    Vec3d org = p - brickray::normalize(dir) * 4.0;
    const Ray ray = makeRay(org, dir);
    const double t = planeT(ray, kRampGrad, 0.0, iso);
    ASSERT_TRUE(std::isfinite(t));
    expectHitAt(v, iso, ray, t, tol);
  }
  // Negative zero components behave as zero.
  const Ray negZero{{-3.0, 0.3, -0.2}, {1.0, -0.0, -0.0}};
  expectHitAt(v, iso, negZero, planeT(negZero, kRampGrad, 0.0, iso), tol);
  // A zero component with the origin outside the slab of that axis: the ray never enters.
  expectMiss(v, iso, Ray{{-3.0, 2.5, 0.0}, {1.0, 0.0, 0.0}});
  expectMiss(v, iso, Ray{{-3.0, 0.0, -2.0000001}, {1.0, 0.0, 0.0}});
}

TEST(Stability, DirectionComponentsTiny1e30) {
  // A 1e-30 component moves the ray by 1e-30·t: nothing over the volume. The hit is where the
  // plane is crossed (the analytic t includes the tiny components; they change it by ~1e-30).
  TestVolume v = rampVolume();
  const double iso = 0.625, tol = kCellTol * kRampH;
  for (double tiny : {1e-30, -1e-30}) {
    for (int a = 0; a < 3; ++a) {
      Vec3d org{0.3, -0.2, 0.1}, dir{tiny, tiny, tiny};
      org[a] = -3.0;
      dir[a] = 1.0;
      const Ray ray{org, dir};
      expectHitAt(v, iso, ray, planeT(ray, kRampGrad, 0.0, iso), tol);
    }
    // Oblique in one plane with a tiny third component.
    const Ray oblique = makeRay({-3.0, -2.9, 0.1}, {0.6, 0.8, tiny});
    expectHitAt(v, iso, oblique, planeT(oblique, kRampGrad, 0.0, iso), tol);
    // Origin exactly on an interior voxel plane (y index 8) and on the outer face (y = −2):
    // the tiny component may push the ray to either side, the plane is the same there.
    for (double y : {0.0, -2.0, 2.0}) {
      const Ray onPlane{{-3.0, y, 0.1 - 0.45 * y}, {1.0, tiny, 0.0}};  // z keeps the crossing inside
      const double t = planeT(onPlane, kRampGrad, 0.0, iso);
      const bool leaves = (y == -2.0 && tiny < 0) || (y == 2.0 && tiny > 0);
      if (leaves)  // heading out through the face by 1e-30·t: touching it counts as either
        expectMissOrHitAt(v, iso, onPlane, t, tol);
      else
        expectHitAt(v, iso, onPlane, t, tol);
    }
  }
}

TEST(Stability, DirectionComponentsDenormal) {
  TestVolume v = rampVolume();
  const double iso = 0.625, tol = kCellTol * kRampH;
  const double denormMin = std::numeric_limits<double>::denorm_min();
  for (double tiny : {denormMin, -denormMin, 1e-310, -1e-310, 2.2e-308 /* smallest normal */}) {
    SCOPED_TRACE("component " + std::to_string(tiny));
    for (int a = 0; a < 3; ++a) {
      Vec3d org{0.3, -0.2, 0.1}, dir{tiny, tiny, tiny};
      org[a] = -3.0;
      dir[a] = 1.0;
      const Ray ray{org, dir};
      expectHitAt(v, iso, ray, planeT(ray, kRampGrad, 0.0, iso), tol);
    }
    const Ray onPlane{{-3.0, 0.0, 0.1}, {1.0, tiny, 0.0}};
    expectHitAt(v, iso, onPlane, planeT(onPlane, kRampGrad, 0.0, iso), tol);
    // All three components tiny but one dominant: normalisation keeps the direction.
    const Ray allTiny = makeRay({0.3, -0.2, -3.0}, {tiny, tiny, 1.0});
    expectHitAt(v, iso, allTiny, planeT(allTiny, kRampGrad, 0.0, iso), tol);
  }
}

// ---------------------------------------------------------------------------------------------
// Rays on the grid's own geometry

TEST(Stability, RaysAlongCellFaces) {
  // Rays lying in a voxel plane: interior planes (index 11; index 8 is also a macrocell
  // boundary of the min/max grid) and the outer faces of the volume (index 0 and 16), which
  // belong to the closed box the interpolant is defined on.
  TestVolume v = rampVolume();
  const double iso = 0.625, tol = kCellTol * kRampH;
  for (int axis = 0; axis < 3; ++axis)
    for (double c : {0.75, 0.0, -2.0, 2.0}) {
      Vec3d dir{0.6, 0.48, 0.64};
      dir[axis] = 0.0;
      Vec3d target{0.3, -0.2, 0.1};
      target[axis] = c;
      // Move the other two coordinates so the plane is crossed inside the box.
      const int u = (axis + 1) % 3;
      target[u] = 0.0;
      target[u] = (iso - dot(kRampGrad, target)) / kRampGrad[u];
      if (std::fabs(target[u]) > 1.9) continue;
      const Ray ray = makeRay(target - brickray::normalize(dir) * 5.0, dir);
      const double t = planeT(ray, kRampGrad, 0.0, iso);
      ASSERT_NEAR(t, 5.0, 1e-9);
      ASSERT_EQ(ray.org[axis], c);  // the ray lies exactly in the plane
      expectHitAt(v, iso, ray, t, tol);
    }
}

TEST(Stability, RaysAlongCellEdges) {
  // Axis-aligned rays through voxel lines: interior edges, macrocell edges and the box's own
  // edges, where four (or one) cells meet.
  TestVolume v = rampVolume();
  const double iso = 0.625, tol = kCellTol * kRampH;
  const double lines[][2] = {{0.75, -0.5}, {0.0, 0.0}, {-2.0, -2.0}, {2.0, 2.0}, {-2.0, 2.0}, {0.0, -2.0}};
  for (int axis = 0; axis < 3; ++axis)
    for (const auto& l : lines)
      for (double sense : {1.0, -1.0}) {
        Vec3d org, dir{0, 0, 0};
        org[(axis + 1) % 3] = l[0];
        org[(axis + 2) % 3] = l[1];
        org[axis] = -3.0 * sense;
        dir[axis] = sense;
        const Ray ray{org, dir};
        double t0, t1;
        boxSpan(ray, v.info(), t0, t1);
        const double t = planeT(ray, kRampGrad, 0.0, iso);
        if (!(t >= t0 && t <= t1)) {
          expectMiss(v, iso, ray);
          continue;
        }
        expectHitAt(v, iso, ray, t, tol);
      }
}

TEST(Stability, RaysThroughVoxelCorners) {
  // Diagonal rays through voxel positions: every crossing is a corner where 8 cells meet, the
  // DDA sees three equal crossing parameters at once.
  TestVolume v = rampVolume();
  const double tol = kCellTol * kRampH;
  const Vec3d dirs[] = {{1, 1, 1}, {1, -1, 1}, {-1, 1, 1}, {1, 2, 0}, {2, 1, 1}, {-1, -1, -1}};
  for (const Vec3d& d : dirs) {
    const Vec3d through{0.25, -0.5, 0.0};  // a voxel position
    const Ray ray = makeRay(through - d * 3.0, d);
    // f = −0.75 at `through`; 1.0 and −2.5 are reached exactly at the next voxel of the
    // (1,1,1) and (−1,−1,−1) diagonals, a root on an 8-cell corner.
    for (double iso : {0.625, 1.0, -2.5}) {
      double t0, t1;
      boxSpan(ray, v.info(), t0, t1);
      const double t = planeT(ray, kRampGrad, 0.0, iso);
      if (!(t >= t0 && t <= t1)) {
        expectMiss(v, iso, ray);
        continue;
      }
      expectHitAt(v, iso, ray, t, tol);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Cameras

TEST(Stability, CameraInsideVolume) {
  // Ramp: from an eye inside the volume the value rises along rays with g·dir > 0; those hit
  // the plane in front (t from the eye), the others must miss (nothing behind the eye counts).
  TestVolume v = rampVolume();
  const double iso = 0.625, tol = kCellTol * kRampH;
  const Vec3d eye{0.1, -0.3, 0.2};  // f(eye) = 0.3 < iso
  uint64_t rng = 12345;
  for (int i = 0; i < 60; ++i) {
    const Ray ray{eye, randomDirection(rng)};
    double t0, t1;
    boxSpan(ray, v.info(), t0, t1);
    ASSERT_EQ(t0, 0.0);
    const double t = planeT(ray, kRampGrad, 0.0, iso);
    if (std::isfinite(t) && std::fabs(t - t1) < 1e-6) continue;  // plane meets the box face there
    if (t < t1)
      expectHitAt(v, iso, ray, t, tol);
    else
      expectMiss(v, iso, ray);
  }
  // The same through renderFrame: every pixel's depth is the analytic one (float depth).
  CameraDesc cam;
  cam.eye = eye;
  cam.lookAt = {1.0, 0.4, 0.9};
  cam.up = {0, 0, 1};
  cam.fovy = 100.0;
  for (IsoMethod m : kMethods) {
    SCOPED_TRACE(brickray::isoMethodName(m));
    const Scene s = isoScene(cam, 40, 30, iso, m);
    const FrameResult fr = render(s, *v.source);
    EXPECT_GT(expectImageSane(fr, s, v.info()), 0);
    auto c = Camera::create(cam, 40, 30);
    int bad = 0;
    for (int y = 0; y < 30; ++y)
      for (int x = 0; x < 40; ++x) {
        const Ray ray = c->generateRay(x, y);
        double t0, t1;
        boxSpan(ray, v.info(), t0, t1);
        double t = planeT(ray, kRampGrad, 0.0, iso);
        if (std::isfinite(t) && std::fabs(t - t1) < 1e-6) continue;
        if (!(t <= t1)) t = kInf;
        const float d = fr.image.depthAt(x, y);
        const bool ok = std::isfinite(t) ? std::fabs(double(d) - t) <= tol + 1e-6 * t : !std::isfinite(d);
        if (!ok && ++bad <= 3) ADD_FAILURE() << "pixel (" << x << ", " << y << "): depth " << d << ", want " << t;
      }
    EXPECT_EQ(bad, 0);
  }

  // Sphere distance field seen from its centre: every ray hits at about the radius. The
  // interpolant of a convex field is >= the field, so the interpolated sphere lies inside the
  // true one, by at most (h²/8)·Σ|∂²f/∂x_i²| <= 3h²/(8r) near the surface; h²/r bounds it.
  const Vec3d centre{0.01, 0.02, -0.03};
  const double r = 0.5, h = 2.0 / 32.0;
  TestVolume sphere = fromVolume(brickray::sampleOnUnitCube(brickray::sphereDistanceField(centre), 33));
  for (int i = 0; i < 40; ++i) {
    const Ray ray{centre, randomDirection(rng)};
    for (const Config& c : kConfigs) {
      SCOPED_TRACE(name(c) + ", " + describe(ray));
      const IsoHit hit = traceOne(*sphere.source, r, c, ray);
      expectSane(hit, ray, sphere.info());
      ASSERT_TRUE(hit.hit);
      EXPECT_LE(hit.t, r + 1e-6);
      EXPECT_GE(hit.t, r - h * h / r);
    }
  }
}

TEST(Stability, CameraFarAway1e6Diameters) {
  // The eye 1e6 volume diameters away. Expected depth: the analytic plane (long double).
  // Tolerance: kCellTol cell plus 1e-12·t. The ray parameter itself is only known to
  // ε·t ≈ 1.1e-16 · 7e6 ≈ 8e-10 world units, and the renderer's index-space setup (origin
  // minus volume origin, entry point o + d·t0) works with numbers of size ~3e7 index units,
  // each rounding costing ~4e-9 index units; 1e-12·t ≈ 7e-6 world units leaves room for a few
  // thousand such roundings and still catches any loss of a cell (2.5e-1 world units).
  TestVolume v = rampVolume();
  const double iso = 0.625;
  const double diameter = std::sqrt(3.0) * 4.0;
  uint64_t rng = 777;
  for (int i = 0; i < 12; ++i) {
    const Vec3d away = randomDirection(rng);
    const Vec3d eye = away * (1e6 * diameter);
    // Aim at a point of the plane inside the box.
    Vec3d target{0.3 * uniform(rng) - 0.15, 0.5 * uniform(rng) - 0.25, 0.0};
    target.z = (iso - target.x - 2 * target.y) / 4.0;
    const Ray ray = makeRay(eye, target - eye);
    const double t = planeT(ray, kRampGrad, 0.0, iso);
    ASSERT_TRUE(std::isfinite(t));
    expectHitAt(v, iso, ray, t, kCellTol * kRampH + 1e-12 * t);
  }

  // Sphere: aimed at the centre, the hit is near distance − r (interpolation bound as in
  // CameraInsideVolume); aimed 2 radii off the centre, a miss.
  const Vec3d centre{0.01, 0.02, -0.03};
  const double r = 0.5, h = 2.0 / 32.0;
  TestVolume sphere = fromVolume(brickray::sampleOnUnitCube(brickray::sphereDistanceField(centre), 33));
  for (int i = 0; i < 6; ++i) {
    const Vec3d eye = centre + randomDirection(rng) * (1e6 * 2.0 * std::sqrt(3.0));
    const Ray ray = makeRay(eye, centre - eye);
    const double dist = length(centre - eye);
    for (const Config& c : kConfigs) {
      SCOPED_TRACE(name(c) + ", " + describe(ray));
      const IsoHit hit = traceOne(*sphere.source, r, c, ray);
      expectSane(hit, ray, sphere.info());
      ASSERT_TRUE(hit.hit);
      EXPECT_GE(hit.t, dist - r - 1e-12 * dist - 1e-6);
      EXPECT_LE(hit.t, dist - r + h * h / r + 1e-12 * dist);
    }
    // Offset by 0.9 of the box half-width sideways: passes outside the sphere (distance > r),
    // where the interpolant (>= the field > r) cannot reach the iso-value.
    const Vec3d side = brickray::normalize(cross(centre - eye, Vec3d{0.3, 0.9, 0.1}));
    const Ray off = makeRay(eye, centre + side * 0.8 - eye);
    for (const Config& c : kConfigs) {
      SCOPED_TRACE(name(c) + ", " + describe(off));
      const IsoHit hit = traceOne(*sphere.source, r, c, off);
      expectSane(hit, off, sphere.info());
      EXPECT_FALSE(hit.hit);
    }
  }

  // renderFrame from that far: a narrow field of view sees the whole volume.
  CameraDesc cam;
  cam.eye = Vec3d{0.6, -0.48, 0.64} * (1e6 * diameter);
  cam.lookAt = {0, 0, 0};
  cam.up = {0, 0, 1};
  cam.fovy = 2.0 * std::atan(0.6e-6) * 180.0 / M_PI;
  for (IsoMethod m : kMethods) {
    SCOPED_TRACE(brickray::isoMethodName(m));
    const Scene s = isoScene(cam, 32, 32, iso, m);
    const FrameResult fr = render(s, *v.source);
    EXPECT_GT(expectImageSane(fr, s, v.info()), 100);
    auto camera = Camera::create(cam, 32, 32);
    int bad = 0;
    for (int y = 0; y < 32; ++y)
      for (int x = 0; x < 32; ++x) {
        const float d = fr.image.depthAt(x, y);
        if (!std::isfinite(d)) continue;
        const double t = planeT(camera->generateRay(x, y), kRampGrad, 0.0, iso);
        // float depth: relative 6e-8 of ~7e6 world units
        if (!(std::fabs(double(d) - t) <= 1e-6 * t) && ++bad <= 3)
          ADD_FAILURE() << "pixel (" << x << ", " << y << "): depth " << d << ", want " << t;
      }
    EXPECT_EQ(bad, 0);
  }
}

// ---------------------------------------------------------------------------------------------
// Iso-values at the edge of the data

TEST(Stability, IsoAtDataMinimum) {
  // Ramp: the minimum −14 is the single voxel (0, 0, 0), a corner of the box. The diagonal ray
  // through it may hit exactly there (t = √3) or miss; rays elsewhere see values above the
  // minimum everywhere and must miss.
  TestVolume v = rampVolume();
  const double iso = -14.0;
  const Ray corner = makeRay({-3, -3, -3}, {1, 1, 1});
  expectMissOrHitAt(v, iso, corner, std::sqrt(3.0), kCellTol * kRampH);
  expectMiss(v, iso, makeRay({-3, -3, -2.9}, {1, 1, 1}));
  expectMiss(v, iso, makeRay({-3, 0.1, 0.2}, {1, 0, 0}));

  // A plateau at the minimum: f = max(x, −1) on the ramp's grid. iso = −1 = the data minimum
  // on every voxel with x <= −1; a ray entering that region hits at its entry.
  TestVolume plateau = makeVolume({17, 17, 17}, {-2, -2, -2}, {kRampH, kRampH, kRampH},
                                  [](int64_t i, int64_t, int64_t) { return float(std::max(-2.0 + 0.25 * i, -1.0)); });
  const Ray intoPlateau{{-3.0, 0.3, -0.2}, {1, 0, 0}};  // enters the box at x = −2, t = 1
  expectHitAt(plateau, -1.0, intoPlateau, 1.0, kCellTol * kRampH);
  const Ray fromHigh{{3.0, 0.3, -0.2}, {-1, 0, 0}};  // value falls to −1 at x = −1, t = 4
  expectHitAt(plateau, -1.0, fromHigh, 4.0, kCellTol * kRampH);

  // Marschner–Lobb with iso = its voxel minimum, through renderFrame: defined output, and
  // every hit lies on the iso-surface of the interpolant.
  TestVolume ml = fromVolume(brickray::sampleOnUnitCube(brickray::marschnerLobbField(), 41));
  const auto& vox = ml.volume->step(0);
  const float mn = *std::min_element(vox.begin(), vox.end()), mx = *std::max_element(vox.begin(), vox.end());
  CameraDesc cam;
  cam.eye = {2.6, -1.9, 2.2};
  cam.lookAt = {0, 0, 0};
  cam.up = {0, 0, 1};
  cam.fovy = 40;
  auto camera = Camera::create(cam, 48, 48);
  for (IsoMethod m : kMethods) {
    SCOPED_TRACE(brickray::isoMethodName(m));
    const Scene s = isoScene(cam, 48, 48, double(mn), m);
    const FrameResult fr = render(s, *ml.source);
    expectImageSane(fr, s, ml.info());
    for (int y = 0; y < 48; ++y)
      for (int x = 0; x < 48; ++x) {
        const float d = fr.image.depthAt(x, y);
        if (!std::isfinite(d)) continue;
        const Ray ray = camera->generateRay(x, y);
        expectOnSurface(*ml.volume, m, ray.org + ray.dir * double(d), double(mn), 1e-4 * double(mx - mn),
                        "pixel (" + std::to_string(x) + ", " + std::to_string(y) + ")");
      }
  }
}

TEST(Stability, IsoAtDataMaximumSingleVoxel) {
  // Zeros with one voxel of 1 at (5, 6, 7); iso = 1 is reached only at that voxel. Rays
  // through it may hit there or miss; rays 0.3 cell away must miss; a full image shows no hit
  // anywhere but at the voxel.
  const Vec3l peak{5, 6, 7};
  TestVolume v = makeVolume({12, 12, 12}, {0, 0, 0}, {1, 1, 1}, [&](int64_t i, int64_t j, int64_t k) {
    return (i == peak.x && j == peak.y && k == peak.z) ? 1.0f : 0.0f;
  });
  const Vec3d p{5, 6, 7};
  const double tol = kCellTol;
  for (const Vec3d& d : {Vec3d{1, 0, 0}, Vec3d{0, -1, 0}, Vec3d{0, 0, 1}, Vec3d{1, 1, 1}, Vec3d{1, -2, 0.5}}) {
    const Ray through = makeRay(p - brickray::normalize(d) * 20.0, d);
    expectMissOrHitAt(v, 1.0, through, 20.0, tol);
    const Ray beside = makeRay(p + Vec3d{0.0, 0.3, 0.3} - brickray::normalize(d) * 20.0, d);
    if (d.y == 0 && d.z == 0) {
      expectMiss(v, 1.0, beside);
    } else {
      const Ray beside2 = makeRay(p + Vec3d{0.3, 0.0, 0.0} - brickray::normalize(d) * 20.0, d);
      expectMiss(v, 1.0, beside2);
    }
  }
  CameraDesc cam;
  cam.eye = {-8, 18, 20};
  cam.lookAt = {5, 6, 7};
  cam.up = {0, 0, 1};
  cam.fovy = 50;
  auto camera = Camera::create(cam, 41, 41);  // odd: the centre pixel's ray goes through the voxel
  for (IsoMethod m : kMethods) {
    SCOPED_TRACE(brickray::isoMethodName(m));
    const Scene s = isoScene(cam, 41, 41, 1.0, m);
    const FrameResult fr = render(s, *v.source);
    expectImageSane(fr, s, v.info());
    for (int y = 0; y < 41; ++y)
      for (int x = 0; x < 41; ++x) {
        const float d = fr.image.depthAt(x, y);
        if (!std::isfinite(d)) continue;
        const Ray ray = camera->generateRay(x, y);
        EXPECT_LE(length(ray.org + ray.dir * double(d) - p), 1e-2) << "pixel (" << x << ", " << y << ") hit away "
                                                                   << "from the only voxel with value 1";
      }
  }
}

TEST(Stability, IsoExactlyAVoxelValue) {
  // Integer ramp f = i + 2j + 4k on a unit grid (voxel values exact); iso 20 is the value of
  // many voxels, e.g. (2, 3, 3). Rays through such a voxel hit exactly there; the surface
  // passes through voxels, edges and faces alike.
  TestVolume v = makeVolume({17, 17, 17}, {0, 0, 0}, {1, 1, 1},
                            [](int64_t i, int64_t j, int64_t k) { return float(i + 2 * j + 4 * k); });
  const double iso = 20.0, tol = kCellTol;
  const Vec3d voxel{2, 3, 3};
  for (const Vec3d& d : {Vec3d{1, 0, 0}, Vec3d{0, 1, 0}, Vec3d{0, 0, -1}, Vec3d{1, 1, 1}, Vec3d{-1, 1, 1},
                         Vec3d{0.3, 0.5, 0.81}, Vec3d{1, 2, 0}}) {
    const Ray ray = makeRay(voxel - brickray::normalize(d) * 3.0, d);
    double t0, t1;
    boxSpan(ray, v.info(), t0, t1);
    const double t = planeT(ray, {1, 2, 4}, 0.0, iso);
    ASSERT_NEAR(t, 3.0, 1e-12);
    if (t0 > t) continue;  // the voxel is reached before the box is entered: no such ray
    expectHitAt(v, iso, ray, t, tol);
  }
  // Marschner–Lobb with iso = the value of a voxel near the surface, through renderFrame.
  TestVolume ml = fromVolume(brickray::sampleOnUnitCube(brickray::marschnerLobbField(), 41));
  const float iv = ml.volume->at(0, 20, 20, 20);
  CameraDesc cam;
  cam.eye = {2.6, -1.9, 2.2};
  cam.lookAt = {0, 0, 0};
  cam.up = {0, 0, 1};
  cam.fovy = 40;
  auto camera = Camera::create(cam, 48, 48);
  for (IsoMethod m : kMethods) {
    SCOPED_TRACE(brickray::isoMethodName(m));
    const Scene s = isoScene(cam, 48, 48, double(iv), m);
    const FrameResult fr = render(s, *ml.source);
    EXPECT_GT(expectImageSane(fr, s, ml.info()), 0);
    for (int y = 0; y < 48; ++y)
      for (int x = 0; x < 48; ++x) {
        const float d = fr.image.depthAt(x, y);
        if (!std::isfinite(d)) continue;
        const Ray ray = camera->generateRay(x, y);
        // float depth (6e-8 relative of ~3.5) times a gradient of at most ~10 per world unit
        expectOnSurface(*ml.volume, m, ray.org + ray.dir * double(d), double(iv), 1e-4,
                        "pixel (" + std::to_string(x) + ", " + std::to_string(y) + ")");
      }
  }
}

// ---------------------------------------------------------------------------------------------
// Degenerate cubics

TEST(Stability, ConstantCellsDegenerateCubic) {
  // Constant volume equal to the iso-value: the whole box is the surface, every ray that enters
  // hits at its entry. All cubic coefficients are zero.
  TestVolume c = makeVolume({9, 9, 9}, {0, 0, 0}, {1, 1, 1}, [](int64_t, int64_t, int64_t) { return 0.5f; });
  uint64_t rng = 99;
  for (int i = 0; i < 10; ++i) {
    const Vec3d d = randomDirection(rng);
    const Ray ray = makeRay(Vec3d{4, 4, 4} - d * 10.0, d);
    double t0, t1;
    boxSpan(ray, c.info(), t0, t1);
    ASSERT_TRUE(std::isfinite(t0));
    expectHitAt(c, 0.5, ray, t0, kCellTol);
    expectMiss(c, 0.25, ray);
  }
  // Axis-aligned, and from inside (the hit is at the eye, t = 0).
  expectHitAt(c, 0.5, Ray{{-2.0, 4.5, 3.25}, {1, 0, 0}}, 2.0, kCellTol);
  expectHitAt(c, 0.5, Ray{{4.5, 3.5, 2.5}, brickray::normalize(Vec3d{0.2, 0.3, 0.9})}, 0.0, kCellTol);

  CameraDesc cam;
  cam.eye = {-6, 15, 12};
  cam.lookAt = {4, 4, 4};
  cam.up = {0, 0, 1};
  cam.fovy = 45;
  auto camera = Camera::create(cam, 24, 24);
  for (IsoMethod m : kMethods) {
    SCOPED_TRACE(brickray::isoMethodName(m));
    const Scene s = isoScene(cam, 24, 24, 0.5, m);
    const FrameResult fr = render(s, *c.source);
    expectImageSane(fr, s, c.info());
    int bad = 0;
    for (int y = 0; y < 24; ++y)
      for (int x = 0; x < 24; ++x) {
        double t0, t1;
        const Ray ray = camera->generateRay(x, y);
        boxSpan(ray, c.info(), t0, t1);
        const float d = fr.image.depthAt(x, y);
        const bool ok = std::isfinite(t0) ? std::fabs(double(d) - t0) <= kCellTol : !std::isfinite(d);
        if (!ok && ++bad <= 3) ADD_FAILURE() << "pixel (" << x << ", " << y << "): depth " << d << ", entry " << t0;
      }
    EXPECT_EQ(bad, 0);
  }

  // f = x: along rays perpendicular to x the cubic is the constant f − iso. A ray in the plane
  // x = iso lies in the surface (hit at entry); one beside it never meets it.
  TestVolume ramp = makeVolume({9, 9, 9}, {0, 0, 0}, {1, 1, 1}, [](int64_t i, int64_t, int64_t) { return float(i); });
  for (double x : {3.0, 3.5}) {  // on a voxel plane and between two
    const Ray inSurface = makeRay({x, -2.0, 1.0}, {0, 0.6, 0.8});
    double t0, t1;
    boxSpan(inSurface, ramp.info(), t0, t1);
    expectHitAt(ramp, x, inSurface, t0, kCellTol);
    expectMiss(ramp, x + 0.25, inSurface);
  }
}

TEST(Stability, TangentRaysDoubleRoots) {
  // f = x·y is bilinear: its interpolant on a unit grid is x·y exactly (voxel values i·j are
  // exact). Along the ray (x, 3 − x, 2.5), direction (1, −1, 0)/√2, f = x(3 − x) peaks at 2.25
  // at x = 1.5: iso 2.25 is a double root (tangent), a little below it two close roots, a
  // little above it none.
  TestVolume v =
      makeVolume({9, 9, 9}, {0, 0, 0}, {1, 1, 1}, [](int64_t i, int64_t j, int64_t) { return float(i * j); });
  const Ray ray = makeRay({0.0, 3.0, 2.5}, {1, -1, 0});
  const double tTangent = 1.5 * std::sqrt(2.0);
  // Near a double root a value error ε moves the root by √ε (here f'' = −2 in x): float
  // evaluation (ε ≈ 2.25·6e-8) gives ≈ 4e-4 in x, 5e-4 along the ray; 2e-3 cell allows that.
  expectMissOrHitAt(v, 2.25, ray, tTangent, 2e-3);
  // iso 2.25 − 1/1024: roots at x = 1.5 ± 1/32, well separated (slope 1/16): the first one.
  const double below = 2.25 - 1.0 / 1024.0;
  expectMissOrHitAt(v, below, ray, (1.5 - 1.0 / 32.0) * std::sqrt(2.0), kCellTol,
                    {IsoMethod::kMarmitt, IsoMethod::kCardano});
  // Above the peak there is no root at all.
  expectMiss(v, 2.25 + 1.0 / 1024.0, ray);

  // Sphere distance field: rays tangent to the true sphere. The interpolated sphere lies inside
  // the true one, so a tangent ray may touch it (only near the tangent point: a chord of depth
  // δ <= 3h²/(8r) has half-length √(2rδ) <= h·√(3/4) < h) or miss it. Rays passing 1e-3
  // outside the true sphere must miss: there the interpolant >= the field > r.
  const Vec3d centre{0.01, 0.02, -0.03};
  const double r = 0.5, h = 2.0 / 32.0;
  TestVolume s = fromVolume(brickray::sampleOnUnitCube(brickray::sphereDistanceField(centre), 33));
  uint64_t rng = 4242;
  for (int i = 0; i < 20; ++i) {
    const Vec3d d = randomDirection(rng);
    Vec3d n = cross(d, randomDirection(rng));
    n = n / length(n);
    const Vec3d tangentPoint = centre + n * r;
    const Ray tangent{tangentPoint - d * 3.0, d};
    expectMissOrHitAt(s, r, tangent, 3.0, h);
    const Ray outside{centre + n * (r + 1e-3) - d * 3.0, d};
    expectMiss(s, r, outside);
  }
}

// ---------------------------------------------------------------------------------------------
// Non-finite data

TEST(Stability, NonFiniteVoxelsNaNAndInf) {
  // Ramp f = x + 0.3y + 0.2z on 33³ (spacing 1), iso 10, seen along −x. NaN, +Inf and −Inf
  // voxels (interleaved) are placed in three boxes: behind the surface, in front of it, and
  // across it. A cell with a non-finite corner is never intersected (renderer contract), so:
  // no NaN/Inf anywhere in the output; a pixel whose ray up to its clean hit stays clear of the
  // cells touching the bad voxels renders bit for bit as on the clean volume; any other hit lies
  // on the clean surface, outside those cells.
  auto field = [](int64_t i, int64_t j, int64_t k) { return float(double(i) + 0.3 * double(j) + 0.2 * double(k)); };
  TestVolume clean = makeVolume({33, 33, 33}, {0, 0, 0}, {1, 1, 1}, field);
  struct Box {
    Vec3l lo, hi;  // inclusive voxel range
  };
  const Box boxes[] = {{{1, 8, 8}, {3, 24, 24}},      // behind the surface (x ≈ 10 − 0.3y − 0.2z ≈ 2.5 .. 7)
                       {{20, 10, 10}, {24, 20, 20}},  // in front
                       {{2, 12, 12}, {6, 18, 18}}};   // across it
  const float bad[3] = {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(),
                        -std::numeric_limits<float>::infinity()};
  CameraDesc cam;
  cam.eye = {60, 16.3, 15.7};
  cam.lookAt = {0, 16.1, 16.2};
  cam.up = {0, 0, 1};
  cam.fovy = 40;
  auto camera = Camera::create(cam, 48, 48);
  const double iso = 10.0;
  for (const Box& b : boxes) {
    TestVolume dirty = makeVolume({33, 33, 33}, {0, 0, 0}, {1, 1, 1}, [&](int64_t i, int64_t j, int64_t k) {
      const bool in = i >= b.lo.x && i <= b.hi.x && j >= b.lo.y && j <= b.hi.y && k >= b.lo.z && k <= b.hi.z;
      return in ? bad[(i + j + k) % 3] : field(i, j, k);
    });
    // Cells touching a bad voxel fill the voxel box grown by one cell.
    const Vec3d lo{double(b.lo.x) - 1, double(b.lo.y) - 1, double(b.lo.z) - 1};
    const Vec3d hi{double(b.hi.x) + 1, double(b.hi.y) + 1, double(b.hi.z) + 1};
    auto segmentTouches = [&](const Ray& r, double tEnd) {
      double t0 = 0, t1 = tEnd;
      for (int a = 0; a < 3; ++a) {
        if (r.dir[a] == 0) {
          if (r.org[a] < lo[a] - 1e-6 || r.org[a] > hi[a] + 1e-6) return false;
          continue;
        }
        double ta = (lo[a] - 1e-6 - r.org[a]) / r.dir[a], tb = (hi[a] + 1e-6 - r.org[a]) / r.dir[a];
        if (ta > tb) std::swap(ta, tb);
        t0 = std::max(t0, ta);
        t1 = std::min(t1, tb);
      }
      return t0 <= t1;
    };
    for (IsoMethod m : kMethods) {
      SCOPED_TRACE(std::string(brickray::isoMethodName(m)) + ", bad box x " + std::to_string(b.lo.x) + ".." +
                   std::to_string(b.hi.x));
      const Scene s = isoScene(cam, 48, 48, iso, m);
      const FrameResult ref = render(s, *clean.source);
      const FrameResult fr = render(s, *dirty.source);
      expectImageSane(fr, s, dirty.info());
      int far = 0, near = 0, mismatches = 0;
      for (int y = 0; y < 48; ++y)
        for (int x = 0; x < 48; ++x) {
          const Ray ray = camera->generateRay(x, y);
          const float dRef = ref.image.depthAt(x, y), d = fr.image.depthAt(x, y);
          const double tEnd = std::isfinite(dRef) ? double(dRef) + 1e-3 : 1e9;
          if (!segmentTouches(ray, tEnd)) {
            ++far;
            const bool same = std::memcmp(ref.image.pixel(x, y), fr.image.pixel(x, y), 4 * sizeof(float)) == 0 &&
                              std::memcmp(&dRef, &d, sizeof(float)) == 0;
            if (!same && ++mismatches <= 3)
              ADD_FAILURE() << "pixel (" << x << ", " << y << ") away from the non-finite voxels differs: depth " << d
                            << " vs clean " << dRef;
          } else {
            ++near;
            // Unchanged from the clean volume is fine; anything else must be a real hit.
            if (std::memcmp(&dRef, &d, sizeof(float)) == 0 || !std::isfinite(d)) continue;
            const Vec3d p = ray.org + ray.dir * double(d);
            expectOnSurface(*clean.volume, m, p, iso, 1e-3,
                            "pixel (" + std::to_string(x) + ", " + std::to_string(y) + ")");
            const bool inside = p.x > lo.x + 1e-3 && p.x < hi.x - 1e-3 && p.y > lo.y + 1e-3 && p.y < hi.y - 1e-3 &&
                                p.z > lo.z + 1e-3 && p.z < hi.z - 1e-3;
            EXPECT_FALSE(inside) << "pixel (" << x << ", " << y << ") hit inside a cell with a non-finite corner";
          }
        }
      EXPECT_EQ(mismatches, 0);
      EXPECT_GT(far, 100);
      if (&b != &boxes[0]) {
        EXPECT_GT(near, 10) << "the bad box should lie on some rays";
      }
    }
  }

  // A volume of nothing but NaN and ±Inf: nothing to hit, nothing undefined.
  TestVolume allBad = makeVolume({20, 20, 20}, {0, 0, 0}, {1, 1, 1},
                                 [&](int64_t i, int64_t j, int64_t k) { return bad[(i + j + k) % 3]; });
  CameraDesc c2;
  c2.eye = {40, 30, 25};
  c2.lookAt = {10, 10, 10};
  c2.up = {0, 0, 1};
  for (IsoMethod m : kMethods) {
    const Scene s = isoScene(c2, 20, 20, 1.0, m);
    EXPECT_EQ(expectImageSane(render(s, *allBad.source), s, allBad.info()), 0);
    EXPECT_EQ(expectImageSane(render(s, *allBad.source, 16, false), s, allBad.info()), 0);
  }
  // Non-finite iso-values are refused with an error, not rendered.
  for (double iso2 : {std::nan(""), kInf, -kInf}) {
    const Scene s = isoScene(cam, 8, 8, iso2, IsoMethod::kMarmitt);
    EXPECT_FALSE(brickray::render::renderFrame(s, *clean.source, FrameOptions{}).ok());
    EXPECT_FALSE(IsoTracer::create(*clean.source, 0, {iso2}, TracerOptions{}).ok());
  }
}

// ---------------------------------------------------------------------------------------------
// Tiny and anisotropic volumes

TEST(Stability, DimensionOfOneVoxel) {
  // No cell at all: every ray misses, through trace and renderFrame, with and without the
  // hierarchy.
  for (const Vec3l& dims : {Vec3l{1, 8, 8}, Vec3l{8, 1, 8}, Vec3l{8, 8, 1}, Vec3l{1, 1, 1}, Vec3l{1, 1, 9}}) {
    SCOPED_TRACE("dims " + std::to_string(dims.x) + "x" + std::to_string(dims.y) + "x" + std::to_string(dims.z));
    TestVolume v =
        makeVolume(dims, {0, 0, 0}, {1, 1, 1}, [](int64_t i, int64_t j, int64_t k) { return float(i + j + k); });
    for (const Ray& ray : {makeRay({-5, 0.0, 0.0}, {1, 0, 0}), makeRay({-5, 3.5, 3.5}, {1, 0, 0}),
                           makeRay({-5, -4, -3}, {1, 0.8, 0.7}), makeRay({0, 0, -5}, {0, 0, 1})})
      expectMiss(v, 2.0, ray);
    CameraDesc cam;
    cam.eye = {12, 10, 9};
    cam.lookAt = {0.5, 3, 3};
    cam.up = {0, 0, 1};
    for (IsoMethod m : kMethods) {
      const Scene s = isoScene(cam, 16, 16, 2.0, m);
      EXPECT_EQ(expectImageSane(render(s, *v.source), s, v.info()), 0);
      EXPECT_EQ(expectImageSane(render(s, *v.source, 16, false), s, v.info()), 0);
    }
  }
}

TEST(Stability, DimensionOfTwoVoxels) {
  // One cell (and slabs one cell thick): f = x + 2y + 4z, iso 3.5, exact plane.
  for (const Vec3l& dims : {Vec3l{2, 2, 2}, Vec3l{2, 5, 3}, Vec3l{4, 2, 9}, Vec3l{9, 9, 2}}) {
    SCOPED_TRACE("dims " + std::to_string(dims.x) + "x" + std::to_string(dims.y) + "x" + std::to_string(dims.z));
    TestVolume v = makeVolume(dims, {0, 0, 0}, {1, 1, 1},
                              [](int64_t i, int64_t j, int64_t k) { return float(i + 2 * j + 4 * k); });
    const double iso = 3.5;
    const Ray rays[] = {makeRay({-1, 0.5, 0.5}, {1, 0, 0}), makeRay({0.25, 0.25, -1}, {0, 0, 1}),
                        makeRay({-1, -1, -1}, {1, 1, 1}), makeRay({2, -1, 0.3}, {-0.4, 1, 0.2}),
                        makeRay({0.1, 0.2, 5}, {0.05, 0.1, -1})};
    for (const Ray& ray : rays) {
      double t0, t1;
      boxSpan(ray, v.info(), t0, t1);
      const double t = planeT(ray, {1, 2, 4}, 0.0, iso);
      if (!std::isfinite(t0) || !(t >= t0 && t <= t1)) {
        expectMiss(v, iso, ray);
        continue;
      }
      expectHitAt(v, iso, ray, t, kCellTol);
    }
    CameraDesc cam;
    cam.eye = {-2.5, -3, 4};
    cam.lookAt = {0.5, 0.5, 0.5};
    cam.up = {0, 0, 1};
    cam.fovy = 50;
    auto camera = Camera::create(cam, 20, 20);
    for (IsoMethod m : kMethods) {
      SCOPED_TRACE(brickray::isoMethodName(m));
      const Scene s = isoScene(cam, 20, 20, iso, m);
      const FrameResult fr = render(s, *v.source);
      expectImageSane(fr, s, v.info());
      int bad = 0;
      for (int y = 0; y < 20; ++y)
        for (int x = 0; x < 20; ++x) {
          const Ray ray = camera->generateRay(x, y);
          double t0, t1;
          boxSpan(ray, v.info(), t0, t1);
          const double t = planeT(ray, {1, 2, 4}, 0.0, iso);
          if (std::isfinite(t0) && (std::fabs(t - t0) < 1e-6 || std::fabs(t - t1) < 1e-6)) continue;  // at a face
          const bool want = std::isfinite(t0) && t >= t0 && t <= t1;
          const float d = fr.image.depthAt(x, y);
          const bool ok = want ? std::fabs(double(d) - t) <= kCellTol : !std::isfinite(d);
          if (!ok && ++bad <= 3) ADD_FAILURE() << "pixel (" << x << ", " << y << "): depth " << d << " want " << t;
        }
      EXPECT_EQ(bad, 0);
    }
  }
}

TEST(Stability, AnisotropicSpacing) {
  // Spacing (1e-3, 1, 1e3): a needle 0.016 x 16 x 16000 world units. The ramp is linear in the
  // index: f = 0.3 i + 0.5 j + 0.2 k, so in world f = 300 x + 0.5 y + 2e-4 z; iso 4 (exact).
  // Tolerance: kCellTol of the cell *along the ray*, i.e. Δt · max_a |d_a / s_a| <= kCellTol,
  // since a world-unit tolerance means nothing across a factor 1e6 between axes.
  for (const Vec3d& spacing : {Vec3d{1e-3, 1, 1e3}, Vec3d{1e3, 1e-3, 1}}) {
    SCOPED_TRACE("spacing " + std::to_string(spacing.x) + " " + std::to_string(spacing.y) + " " +
                 std::to_string(spacing.z));
    TestVolume v = makeVolume({17, 17, 17}, {0, 0, 0}, spacing, [](int64_t i, int64_t j, int64_t k) {
      return float(0.3 * double(i) + 0.5 * double(j) + 0.2 * double(k));
    });
    const Vec3d g{0.3 / spacing.x, 0.5 / spacing.y, 0.2 / spacing.z};
    const double iso = 4.0;
    uint64_t rng = 31337;
    int tested = 0;
    for (int i = 0; i < 200 && tested < 40; ++i) {
      // A direction generic in index space, mapped to world.
      const Vec3d di = randomDirection(rng);
      const Vec3d target{8 * spacing.x * (0.5 + uniform(rng)), 8 * spacing.y * (0.5 + uniform(rng)),
                         8 * spacing.z * (0.5 + uniform(rng))};
      const Ray ray = makeRay(target - Vec3d{di.x * spacing.x, di.y * spacing.y, di.z * spacing.z} * 30.0,
                              Vec3d{di.x * spacing.x, di.y * spacing.y, di.z * spacing.z});
      double t0, t1;
      boxSpan(ray, v.info(), t0, t1);
      const double t = planeT(ray, g, 0.0, iso);
      if (!std::isfinite(t0)) continue;
      const double perCell = std::max(
          {std::fabs(ray.dir.x / spacing.x), std::fabs(ray.dir.y / spacing.y), std::fabs(ray.dir.z / spacing.z)});
      const double tol = kCellTol / perCell;
      if (std::fabs(t - t0) < tol || std::fabs(t - t1) < tol) continue;  // plane at a box face
      ++tested;
      if (t >= t0 && t <= t1)
        expectHitAt(v, iso, ray, t, tol);
      else
        expectMiss(v, iso, ray);
    }
    EXPECT_GE(tested, 30);
    // Axis-aligned rays along each axis.
    for (int a = 0; a < 3; ++a) {
      Vec3d org{8.3 * spacing.x, 7.6 * spacing.y, 8.1 * spacing.z}, dir{0, 0, 0};
      org[a] = -spacing[a];
      dir[a] = 1.0;
      const Ray ray{org, dir};
      const double t = planeT(ray, g, 0.0, iso);
      double t0, t1;
      boxSpan(ray, v.info(), t0, t1);
      if (t >= t0 && t <= t1)
        expectHitAt(v, iso, ray, t, kCellTol * spacing[a]);
      else
        expectMiss(v, iso, ray);
    }
    // renderFrame: defined output.
    CameraDesc cam;
    cam.eye = Vec3d{-20 * spacing.x, -25 * spacing.y, 30 * spacing.z};
    cam.lookAt = Vec3d{8 * spacing.x, 8 * spacing.y, 8 * spacing.z};
    cam.up = {0.3, 0.2, 1};
    cam.fovy = 60;
    for (IsoMethod m : kMethods) {
      const Scene s = isoScene(cam, 24, 24, iso, m);
      expectImageSane(render(s, *v.source), s, v.info());
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Image sizes

CameraDesc mlCamera() {
  CameraDesc cam;
  cam.eye = {2.6, -1.9, 2.2};
  cam.lookAt = {0.05, -0.02, 0.0};
  cam.up = {0, 0, 1};
  cam.fovy = 32;
  return cam;
}

TEST(Stability, ImageOneByOne) {
  TestVolume ml = fromVolume(brickray::sampleOnUnitCube(brickray::marschnerLobbField(), 41));
  const CameraDesc cam = mlCamera();
  auto camera = Camera::create(cam, 1, 1);
  ASSERT_TRUE(camera.ok());
  const Ray ray = camera->generateRay(0, 0);
  for (IsoMethod m : kMethods) {
    SCOPED_TRACE(brickray::isoMethodName(m));
    const Scene s = isoScene(cam, 1, 1, 0.5, m);
    TracerOptions opt;
    opt.method = m;
    auto tracer = IsoTracer::create(*ml.source, 0, {0.5}, opt);
    ASSERT_TRUE(tracer.ok());
    RenderStats st;
    const IsoHit h = tracer->trace(ray, st);
    ASSERT_TRUE(h.hit) << "the centre ray should hit the Marschner–Lobb surface";
    for (int tile : {1, 16, 64}) {
      const FrameResult fr = render(s, *ml.source, tile);
      EXPECT_EQ(expectImageSane(fr, s, ml.info()), 1);
      EXPECT_EQ(fr.image.depthAt(0, 0), float(h.t)) << "tile " << tile;
    }
  }
}

TEST(Stability, ImageSizesNotMultipleOfTile) {
  // 37x23 (both prime) with tile 16: ragged tiles on two borders. Bit-equal to tile 1 and 8
  // (and 7, 64), and every depth equals a direct trace of the pixel's ray.
  TestVolume ml = fromVolume(brickray::sampleOnUnitCube(brickray::marschnerLobbField(), 41));
  const CameraDesc cam = mlCamera();
  auto camera = Camera::create(cam, 37, 23);
  for (IsoMethod m : kMethods) {
    SCOPED_TRACE(brickray::isoMethodName(m));
    const Scene s = isoScene(cam, 37, 23, 0.5, m);
    const FrameResult base = render(s, *ml.source, 16);
    EXPECT_GT(expectImageSane(base, s, ml.info()), 100);
    for (int tile : {1, 7, 8, 64}) {
      const FrameResult other = render(s, *ml.source, tile);
      EXPECT_TRUE(sameImage(base.image, other.image)) << "tile " << tile << " differs from tile 16";
      EXPECT_EQ(other.stats.raysCast, 37 * 23);
    }
    TracerOptions opt;
    opt.method = m;
    auto tracer = IsoTracer::create(*ml.source, 0, {0.5}, opt);
    ASSERT_TRUE(tracer.ok());
    int bad = 0;
    for (int y = 0; y < 23; ++y)
      for (int x = 0; x < 37; ++x) {
        RenderStats st;
        const IsoHit h = tracer->trace(camera->generateRay(x, y), st);
        const float want = h.hit ? float(h.t) : std::numeric_limits<float>::infinity();
        if (base.image.depthAt(x, y) != want && ++bad <= 3)
          ADD_FAILURE() << "pixel (" << x << ", " << y << "): depth " << base.image.depthAt(x, y) << " vs trace "
                        << want;
      }
    EXPECT_EQ(bad, 0);
  }
  // Other awkward sizes: a single row, a single column, 17x1 with tile 16.
  for (auto [w, h] : {std::pair<int, int>{1, 23}, {37, 1}, {17, 1}, {16, 17}}) {
    const Scene s = isoScene(cam, w, h, 0.5, IsoMethod::kMarmitt);
    const FrameResult a = render(s, *ml.source, 16), b = render(s, *ml.source, 1);
    expectImageSane(a, s, ml.info());
    EXPECT_TRUE(sameImage(a.image, b.image)) << w << "x" << h;
  }
}

}  // namespace

// Accuracy of the three iso-surface methods against an independent reference.
//
// "The exact hit" is the first root along the ray of the trilinear interpolant of the sampled
// volume. The reference below finds it without any renderer code: the ray is clipped to the
// volume box and cut at every integer plane of the index grid, so each piece lies in one
// cell; a piece whose corner range excludes the iso-value is skipped (the interpolant stays
// inside the corner range); the rest is marched in steps of at most 1/64 cell along every
// axis, evaluating the interpolant from the voxel array in long double, and the first sign
// change is bisected to the limit of long double precision. Where the field has an exact
// surface (a plane, a sphere, the trilinear-exact x·y·z + x) the reference is checked
// against it too.
//
// Metric: |t_method − t_ref| / cellWidth, cellWidth the voxel spacing (isotropic here).
// marmitt and cardano must be within 1e-4 cell on at least 99.9% of the rays the reference
// hits. neubauer is a fixed procedure (three interpolation steps) whose accuracy is a property
// of the method: its share within 1e-4 cell, its misses and its hits more than a cell off are
// held to the figures measured today (kNeubauer below), within a stated margin either way.

#include <gtest/gtest.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "common/camera.h"
#include "common/procedural.h"
#include "common/scene.h"
#include "common/volume.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/iso_intersect.h"
#include "worker/render/renderer.h"

namespace {

using brickray::Camera;
using brickray::CameraDesc;
using brickray::IsoMethod;
using brickray::ProceduralField;
using brickray::Ray;
using brickray::Vec3d;
using brickray::Vec3l;
using brickray::Volume;
using brickray::render::InMemoryBrickSource;
using brickray::render::IsoHit;
using brickray::render::IsoTracer;
using brickray::render::RenderStats;
using brickray::render::TracerOptions;

using Real = long double;
constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr IsoMethod kMethods[3] = {IsoMethod::kMarmitt, IsoMethod::kNeubauer, IsoMethod::kCardano};
constexpr double kWithin = 1e-4;  // cell widths: the accuracy bar for marmitt and cardano
constexpr double kPassFraction = 0.999;

// ---------------------------------------------------------------------------------------------
// Independent reference

// A ray in the index space of a volume; t stays the world parameter.
struct IndexRay {
  Real o[3];
  Real d[3];
};

class Reference {
 public:
  explicit Reference(const Volume& volume) : volume_(volume) {
    const auto& info = volume.info();
    for (int a = 0; a < 3; ++a) {
      dims_[a] = info.dims[a];
      origin_[a] = info.origin[a];
      spacing_[a] = info.axes.m[a][a];
    }
  }

  IndexRay toIndex(const Ray& ray) const {
    IndexRay r;
    for (int a = 0; a < 3; ++a) {
      r.o[a] = (Real(ray.org[a]) - Real(origin_[a])) / Real(spacing_[a]);
      r.d[a] = Real(ray.dir[a]) / Real(spacing_[a]);
    }
    return r;
  }

  // The piece boundaries of the ray inside the volume box: entry, exit and every crossing of
  // an integer plane, ascending. Empty when the ray misses the box.
  std::vector<Real> breakpoints(const IndexRay& r) const {
    Real t0 = 0, t1 = std::numeric_limits<Real>::infinity();
    for (int a = 0; a < 3; ++a) {
      const Real hi = Real(dims_[a] - 1);
      if (r.d[a] == 0) {
        if (!(r.o[a] >= 0 && r.o[a] <= hi)) return {};
        continue;
      }
      Real ta = (0 - r.o[a]) / r.d[a], tb = (hi - r.o[a]) / r.d[a];
      if (ta > tb) std::swap(ta, tb);
      t0 = std::max(t0, ta);
      t1 = std::min(t1, tb);
    }
    if (!(t0 < t1) || !std::isfinite(double(t1))) return {};
    std::vector<Real> bp{t0, t1};
    for (int a = 0; a < 3; ++a) {
      if (r.d[a] == 0) continue;
      const Real pa = r.o[a] + r.d[a] * t0, pb = r.o[a] + r.d[a] * t1;
      const int64_t k0 = int64_t(std::ceil(double(std::min(pa, pb))));
      const int64_t k1 = int64_t(std::floor(double(std::max(pa, pb))));
      for (int64_t k = k0; k <= k1; ++k) {
        const Real t = (Real(k) - r.o[a]) / r.d[a];
        if (t > t0 && t < t1) bp.push_back(t);
      }
    }
    std::sort(bp.begin(), bp.end());
    return bp;
  }

  // The cell holding the index-space point p (clamped into the grid of cells).
  void cellAt(const IndexRay& r, Real t, int64_t c[3]) const {
    for (int a = 0; a < 3; ++a) {
      const Real p = r.o[a] + r.d[a] * t;
      c[a] = std::clamp<int64_t>(int64_t(std::floor(double(p))), 0, dims_[a] - 2);
    }
  }

  float voxel(int64_t i, int64_t j, int64_t k) const { return volume_.at(0, i, j, k); }

  // The trilinear interpolant of cell c at the index-space point of ray parameter t, straight
  // from the eight voxels, in long double.
  Real interpolant(const IndexRay& r, Real t, const int64_t c[3]) const {
    Real l[3];
    for (int a = 0; a < 3; ++a) l[a] = r.o[a] + r.d[a] * t - Real(c[a]);
    Real acc = 0;
    for (int corner = 0; corner < 8; ++corner) {
      const int dx = corner & 1, dy = (corner >> 1) & 1, dz = (corner >> 2) & 1;
      const Real w = (dx ? l[0] : 1 - l[0]) * (dy ? l[1] : 1 - l[1]) * (dz ? l[2] : 1 - l[2]);
      acc += w * Real(voxel(c[0] + dx, c[1] + dy, c[2] + dz));
    }
    return acc;
  }

  // True when the corner range of cell c strictly excludes iso: no root in that cell.
  bool excludes(const int64_t c[3], Real iso) const {
    Real mn = std::numeric_limits<Real>::infinity(), mx = -mn;
    for (int corner = 0; corner < 8; ++corner) {
      const Real v = voxel(c[0] + (corner & 1), c[1] + ((corner >> 1) & 1), c[2] + ((corner >> 2) & 1));
      mn = std::min(mn, v);
      mx = std::max(mx, v);
    }
    return iso < mn || iso > mx;
  }

  // Smallest t of the ray with g(t) = 0 on the pieces bp, g evaluated per cell. skip(cell)
  // may rule a whole piece out.
  template <class G, class Skip>
  bool firstRoot(const IndexRay& r, const std::vector<Real>& bp, G&& g, Skip&& skip, Real& tHit) const {
    if (bp.size() < 2) return false;
    int64_t c[3];
    cellAt(r, 0.5L * (bp[0] + bp[1]), c);
    Real tPrev = bp[0], gPrev = g(tPrev, c);
    if (gPrev == 0) {
      tHit = tPrev;
      return true;
    }
    for (size_t i = 0; i + 1 < bp.size(); ++i) {
      const Real ta = bp[i], tb = bp[i + 1];
      if (!(tb > ta)) continue;
      cellAt(r, 0.5L * (ta + tb), c);
      if (skip(c)) {
        tPrev = tb;
        gPrev = g(tb, c);
        continue;
      }
      Real motion = 0;
      for (int a = 0; a < 3; ++a) motion = std::max(motion, std::fabs(r.d[a]) * (tb - ta));
      const int n = std::max(1, int(std::ceil(double(64 * motion))));
      for (int k = 1; k <= n; ++k) {
        const Real t = k == n ? tb : ta + (tb - ta) * Real(k) / Real(n);
        const Real gt = g(t, c);
        if (gt == 0) {
          tHit = t;
          return true;
        }
        if ((gt < 0) != (gPrev < 0)) {
          Real lo = tPrev, hi = t, glo = gPrev;
          for (int it = 0; it < 200; ++it) {
            const Real mid = 0.5L * (lo + hi);
            if (mid == lo || mid == hi) break;
            const Real gm = g(mid, c);
            if (gm == 0) {
              lo = hi = mid;
              break;
            }
            if ((gm < 0) == (glo < 0)) {
              lo = mid;
              glo = gm;
            } else {
              hi = mid;
            }
          }
          tHit = 0.5L * (lo + hi);
          return true;
        }
        tPrev = t;
        gPrev = gt;
      }
    }
    return false;
  }

  // The first root of (interpolant − iso) along the ray; +inf on a miss.
  double firstHit(const Ray& ray, float iso) const {
    const IndexRay r = toIndex(ray);
    const std::vector<Real> bp = breakpoints(r);
    const Real isoL = Real(iso);
    Real t;
    const bool hit = firstRoot(
        r, bp, [&](Real tt, const int64_t c[3]) { return interpolant(r, tt, c) - isoL; },
        [&](const int64_t c[3]) { return excludes(c, isoL); }, t);
    return hit ? double(t) : kInf;
  }

  // The first root of an analytic field (world coordinates) minus iso inside the volume box,
  // marched at the same resolution; +inf on a miss.
  double firstFieldHit(const Ray& ray, const std::function<Real(const Real*)>& field, Real iso) const {
    const IndexRay r = toIndex(ray);
    const std::vector<Real> bp = breakpoints(r);
    Real t;
    const bool hit = firstRoot(
        r, bp,
        [&](Real tt, const int64_t*) {
          Real p[3];
          for (int a = 0; a < 3; ++a) p[a] = Real(ray.org[a]) + Real(ray.dir[a]) * tt;
          return field(p) - iso;
        },
        [](const int64_t*) { return false; }, t);
    return hit ? double(t) : kInf;
  }

  // World-space box of the volume: ray parameters of entry and exit ([+inf, +inf] on a miss).
  void boxSpan(const Ray& ray, double& t0, double& t1) const {
    const std::vector<Real> bp = breakpoints(toIndex(ray));
    t0 = bp.empty() ? kInf : double(bp.front());
    t1 = bp.empty() ? kInf : double(bp.back());
  }

 private:
  const Volume& volume_;
  int64_t dims_[3];
  double origin_[3];
  double spacing_[3];
};

// ---------------------------------------------------------------------------------------------
// Rays, traces and statistics

std::vector<Ray> cameraRays(const CameraDesc& desc, int w, int h) {
  auto cam = Camera::create(desc, w, h);
  EXPECT_TRUE(cam.ok()) << cam.error().toString();
  std::vector<Ray> rays;
  rays.reserve(size_t(w) * size_t(h));
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) rays.push_back(cam->generateRay(x, y));
  return rays;
}

// Depth (+inf on a miss) of every ray with one method, traced directly (double t, no float
// depth buffer in between).
std::vector<double> traceAll(InMemoryBrickSource& source, float iso, IsoMethod method, const std::vector<Ray>& rays) {
  TracerOptions opt;
  opt.method = method;
  opt.computeNormals = false;
  auto tracer = IsoTracer::create(source, 0, {double(iso)}, opt);
  EXPECT_TRUE(tracer.ok()) << tracer.error().toString();
  std::vector<double> t(rays.size(), kInf);
  if (!tracer.ok()) return t;
  const IsoTracer& tr = *tracer;
  tbb::parallel_for(size_t(0), rays.size(), [&](size_t i) {
    RenderStats st;
    const IsoHit h = tr.trace(rays[i], st);
    t[i] = h.hit ? h.t : kInf;
  });
  return t;
}

std::vector<double> referenceAll(const Reference& ref, float iso, const std::vector<Ray>& rays) {
  std::vector<double> t(rays.size(), kInf);
  tbb::parallel_for(size_t(0), rays.size(), [&](size_t i) { t[i] = ref.firstHit(rays[i], iso); });
  return t;
}

struct ErrorStats {
  std::string label;
  int64_t rays = 0;
  int64_t refHits = 0;
  int64_t hits = 0;
  int64_t within = 0;      // both hit, |Δt| <= kWithin cells
  int64_t missed = 0;      // reference hits, method misses
  int64_t falseHits = 0;   // method hits, reference misses
  int64_t beyondCell = 0;  // both hit, |Δt| > 1 cell
  double median = 0, p99 = 0, p999 = 0, max = 0;

  double withinFraction() const { return refHits ? double(within) / double(refHits) : 1.0; }
};

ErrorStats compare(const std::string& label, const std::vector<double>& got, const std::vector<double>& want,
                   double cellWidth) {
  ErrorStats s;
  s.label = label;
  s.rays = int64_t(got.size());
  std::vector<double> err;
  for (size_t i = 0; i < got.size(); ++i) {
    const bool gh = std::isfinite(got[i]), wh = std::isfinite(want[i]);
    s.hits += gh;
    s.refHits += wh;
    if (wh && !gh) ++s.missed;
    if (gh && !wh) ++s.falseHits;
    if (gh && wh) {
      const double e = std::fabs(got[i] - want[i]) / cellWidth;
      err.push_back(e);
      s.within += e <= kWithin;
      s.beyondCell += e > 1.0;
    }
  }
  if (!err.empty()) {
    std::sort(err.begin(), err.end());
    auto q = [&](double f) { return err[std::min(err.size() - 1, size_t(f * double(err.size() - 1) + 0.5))]; };
    s.median = q(0.5);
    s.p99 = q(0.99);
    s.p999 = q(0.999);
    s.max = err.back();
  }
  return s;
}

void printTable(const std::string& title, const std::vector<ErrorStats>& rows) {
  std::printf("\n[accuracy] %s (errors in cell widths; 'within' = |dt| <= %.0e cell among reference hits)\n",
              title.c_str(), kWithin);
  std::printf("  %-26s %7s %7s %7s %9s %10s %10s %10s %10s %7s %6s %6s\n", "method vs reference", "rays", "refHits",
              "hits", "within%", "median", "p99", "p99.9", "max", "missed", "false", ">1cell");
  for (const ErrorStats& s : rows)
    std::printf("  %-26s %7lld %7lld %7lld %9.4f %10.3e %10.3e %10.3e %10.3e %7lld %6lld %6lld\n", s.label.c_str(),
                (long long)s.rays, (long long)s.refHits, (long long)s.hits, 100.0 * s.withinFraction(), s.median, s.p99,
                s.p999, s.max, (long long)s.missed, (long long)s.falseHits, (long long)s.beyondCell);
  std::fflush(stdout);
}

void record(const std::string& rawPrefix, const ErrorStats& s) {
  std::string prefix = rawPrefix;  // property names become XML attribute names: no spaces
  std::replace(prefix.begin(), prefix.end(), ' ', '_');
  ::testing::Test::RecordProperty(prefix + "_within_pct", std::to_string(100.0 * s.withinFraction()));
  ::testing::Test::RecordProperty(prefix + "_p99", std::to_string(s.p99));
  ::testing::Test::RecordProperty(prefix + "_max", std::to_string(s.max));
  ::testing::Test::RecordProperty(prefix + "_missed", int(s.missed));
  ::testing::Test::RecordProperty(prefix + "_false_hits", int(s.falseHits));
}

// ---------------------------------------------------------------------------------------------
// Neubauer, calibrated
//
// What neubauer gives on each field of this file, measured on 2026-12-16 (GCC 12 -O3 Release
// and -march=native -ffp-contract=fast, AMD EPYC: the same figures). A change to the method or
// to the cells it is handed moves these by far more than the margins: the mutant doing one
// interpolation step instead of three drops ml41 from 73% to 28% within 1e-4 cell and ml256 from
// 94% to 55% (scripts/mutate.py). The margins leave room for what a compiler or a CPU's libm
// legitimately changes (a few rays whose root sits within rounding of a cell face or of the
// 1e-4 bar): the share within may move by kNeubauerWithinMargin percentage points (ml41: ±210
// of 20978 rays), a count by kNeubauerCountMargin of itself plus kNeubauerCountSlack rays.
// Beyond them either way, the method changed: re-measure (the printed tables) and update.
struct NeubauerFigures {
  const char* field;
  double withinPct;    // share of reference hits within kWithin cell
  int64_t missed;      // reference hits, neubauer misses
  int64_t beyondCell;  // both hit, more than a cell apart
};
constexpr NeubauerFigures kNeubauer[] = {
    {"ramp", 100.0, 0, 0},         {"ramp_plane", 100.0, 0, 0}, {"xyz", 99.3424, 5, 0},
    {"sphere", 99.8018, 0, 0},     {"ml41", 73.0384, 36, 439},  {"ml256", 94.4592, 1, 4},
};
constexpr double kNeubauerWithinMargin = 1.0;  // percentage points
constexpr double kNeubauerCountMargin = 0.2;
constexpr int64_t kNeubauerCountSlack = 3;

void expectCountNear(int64_t got, int64_t want, const std::string& what) {
  const double slack = kNeubauerCountMargin * double(want) + double(kNeubauerCountSlack);
  EXPECT_LE(std::fabs(double(got - want)), slack)
      << what << ": " << got << ", calibrated " << want << " ± " << slack << " (see kNeubauer)";
}

void checkNeubauer(const std::string& field, const ErrorStats& s) {
  // Neubauer needs a sign change between a segment's ends, so each hit it reports brackets a
  // real crossing the reference also sees.
  EXPECT_EQ(s.falseHits, 0) << field << " / " << s.label << ": hits where the reference has none";
  const NeubauerFigures* cal = nullptr;
  for (const NeubauerFigures& f : kNeubauer)
    if (field == f.field) cal = &f;
  ASSERT_NE(cal, nullptr) << "no neubauer calibration for field " << field;
  EXPECT_NEAR(100.0 * s.withinFraction(), cal->withinPct, kNeubauerWithinMargin)
      << field << " / neubauer: share of reference hits within " << kWithin << " cell (calibrated, see kNeubauer)";
  expectCountNear(s.missed, cal->missed, field + " / neubauer missed");
  expectCountNear(s.beyondCell, cal->beyondCell, field + " / neubauer more than a cell off");
}

// The assertions every field shares: marmitt and cardano within 1e-4 cell on >= 99.9% of the
// reference's hits and hardly any hit the reference does not have; neubauer as calibrated.
void checkMethods(const std::string& field, const std::vector<ErrorStats>& rows) {
  for (const ErrorStats& s : rows) {
    record(field + "_" + s.label, s);
    if (s.label.rfind("neubauer", 0) == 0) {
      checkNeubauer(field, s);
      continue;
    }
    EXPECT_GE(s.withinFraction(), kPassFraction)
        << field << " / " << s.label << ": only " << s.within << " of " << s.refHits << " reference hits within "
        << kWithin << " cell (missed " << s.missed << ", median " << s.median << ", p99 " << s.p99 << ", max " << s.max
        << " cells)";
    EXPECT_LE(double(s.falseHits), (1.0 - kPassFraction) * double(s.rays))
        << field << " / " << s.label << ": " << s.falseHits << " hits where the reference has none";
  }
}

std::shared_ptr<Volume> share(Volume v) { return std::make_shared<Volume>(std::move(v)); }

// All three methods on one field against the interpolant reference.
std::vector<ErrorStats> methodsAgainst(InMemoryBrickSource& source, float iso, const std::vector<Ray>& rays,
                                       const std::vector<double>& ref, double cellWidth, const std::string& suffix,
                                       std::vector<std::vector<double>>* depths = nullptr) {
  std::vector<ErrorStats> rows;
  for (IsoMethod m : kMethods) {
    std::vector<double> t = traceAll(source, iso, m, rays);
    rows.push_back(compare(std::string(brickray::isoMethodName(m)) + suffix, t, ref, cellWidth));
    if (depths) depths->push_back(std::move(t));
  }
  return rows;
}

// The first root in [0, len] of a s³ + b s² + c s + d, by a fine sign-change scan and
// bisection in long double; -1 when there is none.
long double firstPolyRoot(long double a, long double b, long double c, long double d, long double len) {
  auto f = [&](long double s) { return ((a * s + b) * s + c) * s + d; };
  const int n = 4096;
  long double sPrev = 0, fPrev = f(0);
  if (fPrev == 0) return 0;
  for (int k = 1; k <= n; ++k) {
    const long double s = len * k / n, fs = f(s);
    if (fs == 0) return s;
    if ((fs < 0) != (fPrev < 0)) {
      long double lo = sPrev, hi = s;
      for (int it = 0; it < 200 && lo < hi; ++it) {
        const long double mid = 0.5L * (lo + hi);
        if (mid == lo || mid == hi) break;
        if ((f(mid) < 0) == (fPrev < 0))
          lo = mid;
        else
          hi = mid;
      }
      return 0.5L * (lo + hi);
    }
    sPrev = s;
    fPrev = fs;
  }
  return -1;
}

// ---------------------------------------------------------------------------------------------
// Tests

// The oblique ramp shared by the plane tests: a box that is not a cube, seen by a 200x200
// orthographic grid of rays. The trilinear interpolant of a linear field is the field itself,
// so the analytic plane is a second, exact reference.
struct RampCase {
  Vec3d a{0.37, -0.52, 0.77};
  double b = 0.1;
  float iso = 0.125f;
  double h = 0.05;
  std::shared_ptr<Volume> volume;
  std::unique_ptr<InMemoryBrickSource> source;
  std::vector<Ray> rays;
  std::vector<double> tRef;    // interpolant reference
  std::vector<double> tPlane;  // analytic plane a·p + b = iso inside the volume box

  RampCase() {
    volume = share(brickray::sampleField(brickray::linearRampField(a, b), {45, 41, 37}, {-1.1, -1.0, -0.9}, {h, h, h}));
    source = std::make_unique<InMemoryBrickSource>(volume);
    CameraDesc cam;
    cam.type = CameraDesc::Type::kOrthographic;
    cam.eye = {2.2, 1.3, -2.7};
    cam.lookAt = {0.01, 0.02, -0.03};
    cam.up = {0.1, 1.0, 0.2};
    cam.height = 2.0;
    rays = cameraRays(cam, 200, 200);
    const Reference ref(*volume);
    tRef = referenceAll(ref, iso, rays);
    tPlane.assign(rays.size(), kInf);
    for (size_t i = 0; i < rays.size(); ++i) {
      const double den = brickray::dot(a, rays[i].dir);
      if (den == 0.0) continue;
      const double t = (double(iso) - b - brickray::dot(a, rays[i].org)) / den;
      double t0, t1;
      ref.boxSpan(rays[i], t0, t1);
      if (t >= t0 && t <= t1) tPlane[i] = t;
    }
  }
};

TEST(Accuracy, LinearRampAgainstInterpolantAndPlane) {
  RampCase rc;
  std::vector<ErrorStats> rows = methodsAgainst(*rc.source, rc.iso, rc.rays, rc.tRef, rc.h, "");
  std::vector<ErrorStats> planeRows = methodsAgainst(*rc.source, rc.iso, rc.rays, rc.tPlane, rc.h, " vs plane");
  const ErrorStats refVsPlane = compare("reference vs plane", rc.tRef, rc.tPlane, rc.h);
  std::vector<ErrorStats> all = rows;
  all.insert(all.end(), planeRows.begin(), planeRows.end());
  all.push_back(refVsPlane);
  printTable("linear ramp 45x41x37, iso 0.125, 200x200 orthographic", all);

  ASSERT_GT(refVsPlane.refHits, 10000) << "the camera should see the plane on most rays";
  // The reference itself: float samples of the plane round by ~6e-8 relative, far below
  // 1e-5 cell; hits and misses agree except where the plane meets the box boundary.
  EXPECT_LE(refVsPlane.max, 1e-5) << "reference disagrees with the analytic plane";
  EXPECT_LE(refVsPlane.missed + refVsPlane.falseHits, 2);
  checkMethods("ramp", rows);
  checkMethods("ramp_plane", planeRows);
}

TEST(Accuracy, NeubauerExactOnLinearField) {
  // Neubauer's documented weakness is losing an even number of crossings inside one cell.
  // On a linear field the cubic along the ray is linear (up to float rounding of its
  // coefficients), there is at most one crossing per cell, and the first linear
  // interpolation step already lands on the root: any error here is a defect of the
  // implementation, not of the method.
  RampCase rc;
  const ErrorStats s =
      compare("neubauer", traceAll(*rc.source, rc.iso, IsoMethod::kNeubauer, rc.rays), rc.tPlane, rc.h);
  printTable("neubauer on the linear ramp (against the analytic plane)", {s});
  record("ramp_neubauer_sanity", s);
  ASSERT_GT(s.refHits, 10000);
  EXPECT_EQ(s.missed, 0);
  EXPECT_EQ(s.falseHits, 0);
  EXPECT_GE(s.withinFraction(), kPassFraction)
      << "neubauer within " << kWithin << " cell on only " << s.within << " of " << s.refHits
      << " rays of a linear field (p99 " << s.p99 << ", max " << s.max << " cells)";

  // One such cell of this ramp, alone (float coefficients {a, b, c, d − iso}, len in world
  // units): the first interpolation lands exactly on the root (f = 0); the bracket then ends
  // an ulp off and the result falls back to the bracket's midpoint, half a segment away.
  const float coef[4] = {0.0f, 2.16061358e-06f, 0.518945336f, -0.0300776064f};
  const float len = 0.0689672679f;
  const long double want = firstPolyRoot(coef[0], coef[1], coef[2], coef[3], len);
  float sHit = -1;
  ASSERT_TRUE(brickray::render::intersectNeubauer(coef, len, sHit));
  EXPECT_NEAR(double(sHit), double(want), 1e-4 * double(len))
      << "intersectNeubauer({0, 2.16061358e-06, 0.518945336, -0.0300776064}, len 0.0689672679)";
}

TEST(Accuracy, TrilinearExactFieldAgainstInterpolantAndField) {
  // f = x·y·z + x is reproduced exactly by trilinear interpolation, and it is a true cubic
  // along oblique rays: the analytic field root is an exact reference for the cubic solvers.
  const ProceduralField field{"xyz+x", [](const Vec3d& p) { return p.x * p.y * p.z + p.x; }};
  const float iso = 0.25f;
  auto vol = share(brickray::sampleOnUnitCube(field, 33));
  const double h = 2.0 / 32.0;
  InMemoryBrickSource source(vol);
  const Reference ref(*vol);

  CameraDesc cam;
  cam.eye = {2.4, 2.0, -1.7};
  cam.lookAt = {0.02, -0.01, 0.03};
  cam.up = {0.0, 1.0, 0.3};
  cam.fovy = 36.0;
  const std::vector<Ray> rays = cameraRays(cam, 160, 160);

  const std::vector<double> tRef = referenceAll(ref, iso, rays);
  std::vector<double> tField(rays.size(), kInf);
  tbb::parallel_for(size_t(0), rays.size(), [&](size_t i) {
    tField[i] = ref.firstFieldHit(
        rays[i], [](const Real* p) { return p[0] * p[1] * p[2] + p[0]; }, Real(iso));
  });

  std::vector<ErrorStats> rows = methodsAgainst(source, iso, rays, tRef, h, "");
  const ErrorStats refVsField = compare("reference vs field", tRef, tField, h);
  std::vector<ErrorStats> all = rows;
  all.push_back(refVsField);
  printTable("x*y*z + x on 33^3, iso 0.25, 160x160 perspective", all);

  ASSERT_GT(refVsField.refHits, 5000);
  // Only the float rounding of the samples separates the two (relative 6e-8 of values <= 2).
  EXPECT_LE(refVsField.p999, 1e-4) << "reference disagrees with the analytic trilinear field";
  checkMethods("xyz", rows);
}

TEST(Accuracy, SphereDistanceFieldAgainstInterpolant) {
  const Vec3d centre{0.031, -0.047, 0.019};
  const float iso = 0.625f;  // exact in float: the renderer and the reference see the same value
  auto vol = share(brickray::sampleOnUnitCube(brickray::sphereDistanceField(centre), 41));
  const double h = 0.05;
  InMemoryBrickSource source(vol);
  const Reference ref(*vol);

  CameraDesc cam;
  cam.eye = {-2.1, 2.7, 1.6};
  cam.lookAt = {0.0, 0.0, 0.0};
  cam.up = {0.0, 0.0, 1.0};
  cam.fovy = 22.0;
  const std::vector<Ray> rays = cameraRays(cam, 160, 160);

  const std::vector<double> tRef = referenceAll(ref, iso, rays);
  // The true sphere, for the interpolation error of the sampled field (printed only: it is
  // a property of trilinear reconstruction, not of the methods).
  std::vector<double> tSphere(rays.size(), kInf);
  for (size_t i = 0; i < rays.size(); ++i) {
    const Vec3d oc = rays[i].org - centre;
    const double bb = brickray::dot(oc, rays[i].dir), cc = brickray::dot(oc, oc) - double(iso) * double(iso);
    const double disc = bb * bb - cc;
    if (disc >= 0.0) tSphere[i] = -bb - std::sqrt(disc);
  }

  std::vector<std::vector<double>> depths;
  std::vector<ErrorStats> rows = methodsAgainst(source, iso, rays, tRef, h, "", &depths);
  const ErrorStats refVsSphere = compare("reference vs true sphere", tRef, tSphere, h);
  const ErrorStats cardanoVsSphere = compare("cardano vs true sphere", depths[2], tSphere, h);
  std::vector<ErrorStats> all = rows;
  all.push_back(refVsSphere);
  all.push_back(cardanoVsSphere);
  printTable("sphere distance r=0.625 on 41^3, 160x160 perspective", all);

  ASSERT_GT(refVsSphere.refHits, 5000);
  // Trilinear error of |p − c| is at most (h²/8)·Σ|∂²f/∂x_i²| <= 3h²/(8r) ≈ 0.03 cell at
  // normal incidence; the median must sit well inside a cell or the reference is misplaced.
  EXPECT_LT(refVsSphere.median, 0.1);
  checkMethods("sphere", rows);
}

// The Marschner–Lobb view shared by the 41³ and 256³ tests.
CameraDesc mlCamera() {
  CameraDesc cam;
  cam.eye = {2.6, -1.9, 2.2};
  cam.lookAt = {0.0, 0.0, 0.0};
  cam.up = {0.0, 0.0, 1.0};
  cam.fovy = 32.0;
  return cam;
}

TEST(Accuracy, MarschnerLobb41AgainstInterpolant) {
  const float iso = 0.5f;
  auto vol = share(brickray::sampleOnUnitCube(brickray::marschnerLobbField(), 41));
  const double h = 0.05;
  InMemoryBrickSource source(vol);
  const Reference ref(*vol);

  const std::vector<Ray> rays = cameraRays(mlCamera(), 200, 200);

  const std::vector<double> tRef = referenceAll(ref, iso, rays);
  std::vector<std::vector<double>> depths;
  std::vector<ErrorStats> rows = methodsAgainst(source, iso, rays, tRef, h, "", &depths);
  printTable("Marschner-Lobb 41^3, iso 0.5, 200x200 perspective", rows);

  ASSERT_GT(rows[0].refHits, 10000);
  checkMethods("ml41", rows);
}

// Rays where cardano hits and the method misses or hits more than one cell away; and the
// converse (the method hits where cardano does not). Where the two disagree (beyond
// kWithin), the interpolant reference says which one is right.
struct MissCount {
  int64_t cardanoHits = 0;
  int64_t missed = 0;
  int64_t offByCell = 0;
  int64_t extra = 0;
  int64_t disagree = 0;      // hit/miss differs or |Δt| > kWithin cell
  int64_t methodRight = 0;   // ... of which the method matches the reference (within kWithin)
  int64_t cardanoRight = 0;  // ... of which cardano matches the reference
  int64_t total() const { return missed + offByCell; }
};

bool sameHit(double a, double b, double h) {
  if (!std::isfinite(a) || !std::isfinite(b)) return std::isfinite(a) == std::isfinite(b);
  return std::fabs(a - b) <= kWithin * h;
}

MissCount missesAgainstCardano(const std::vector<double>& t, const std::vector<double>& cardano,
                               const std::vector<Ray>& rays, const Reference& ref, float iso, double h) {
  MissCount m;
  std::vector<size_t> disagreeing;
  for (size_t i = 0; i < t.size(); ++i) {
    const bool ch = std::isfinite(cardano[i]), mh = std::isfinite(t[i]);
    m.cardanoHits += ch;
    if (ch && !mh) ++m.missed;
    if (ch && mh && std::fabs(t[i] - cardano[i]) > h) ++m.offByCell;
    if (mh && !ch) ++m.extra;
    if (!sameHit(t[i], cardano[i], h)) disagreeing.push_back(i);
  }
  m.disagree = int64_t(disagreeing.size());
  std::vector<double> tRef(disagreeing.size());
  tbb::parallel_for(size_t(0), disagreeing.size(),
                    [&](size_t k) { tRef[k] = ref.firstHit(rays[disagreeing[k]], iso); });
  for (size_t k = 0; k < disagreeing.size(); ++k) {
    m.methodRight += sameHit(t[disagreeing[k]], tRef[k], h);
    m.cardanoRight += sameHit(cardano[disagreeing[k]], tRef[k], h);
  }
  return m;
}

void reportMisses(const std::string& field, int64_t rays, const MissCount& marmitt, const MissCount& neubauer) {
  std::printf(
      "\n[accuracy] missed hits against cardano, %s (%lld rays, cardano hits %lld; 'missed' = cardano hits, "
      "method misses; '>1cell' = both hit, |dt| > 1 cell; 'extra' = method hits, cardano misses; "
      "'disagree' = differ by > %.0e cell, arbitrated by the interpolant reference)\n",
      field.c_str(), (long long)rays, (long long)marmitt.cardanoHits, kWithin);
  std::printf("  %-10s %8s %8s %8s %10s %8s %9s %13s %13s\n", "method", "missed", ">1cell", "total", "% of hits",
              "extra", "disagree", "method right", "cardano right");
  for (auto [name, m] : {std::pair<const char*, MissCount>{"marmitt", marmitt}, {"neubauer", neubauer}})
    std::printf("  %-10s %8lld %8lld %8lld %10.4f %8lld %9lld %13lld %13lld\n", name, (long long)m.missed,
                (long long)m.offByCell, (long long)m.total(),
                m.cardanoHits ? 100.0 * double(m.total()) / double(m.cardanoHits) : 0.0, (long long)m.extra,
                (long long)m.disagree, (long long)m.methodRight, (long long)m.cardanoRight);
  std::fflush(stdout);
  ::testing::Test::RecordProperty(field + "_marmitt_missed", int(marmitt.total()));
  ::testing::Test::RecordProperty(field + "_neubauer_missed", int(neubauer.total()));
  ::testing::Test::RecordProperty(field + "_cardano_hits", int(marmitt.cardanoHits));
}

// Neubauer against cardano on the views of the missed-hit tests, measured with kNeubauer.
struct NeubauerMisses {
  const char* field;
  int64_t missed, offByCell;
};
constexpr NeubauerMisses kNeubauerMisses[] = {{"ml41", 71, 648}, {"ml256", 2, 24}};

void checkMisses(const std::string& field, const MissCount& marmitt, const MissCount& neubauer) {
  ASSERT_GT(marmitt.cardanoHits, 0);
  EXPECT_LE(double(marmitt.total()), (1.0 - kPassFraction) * double(marmitt.cardanoHits))
      << field << ": marmitt misses " << marmitt.missed << " and is off by more than a cell on " << marmitt.offByCell
      << " of " << marmitt.cardanoHits << " cardano hits";
  EXPECT_LE(double(marmitt.extra), (1.0 - kPassFraction) * double(marmitt.cardanoHits))
      << field << ": marmitt hits " << marmitt.extra << " rays cardano misses";
  // Neubauer skips cells whose ends have the same sign, so it can only lose hits relative to
  // marmitt, which splits each cell at the cubic's extrema.
  EXPECT_GE(neubauer.total(), marmitt.total()) << field;
  EXPECT_EQ(neubauer.extra, 0) << field << ": neubauer hits where cardano has no root";
  EXPECT_EQ(neubauer.cardanoRight, neubauer.disagree) << field << ": where they disagree, cardano is right";
  const NeubauerMisses* cal = nullptr;
  for (const NeubauerMisses& m : kNeubauerMisses)
    if (field == m.field) cal = &m;
  ASSERT_NE(cal, nullptr) << "no neubauer miss calibration for " << field;
  expectCountNear(neubauer.missed, cal->missed, field + " / neubauer missed against cardano");
  expectCountNear(neubauer.offByCell, cal->offByCell, field + " / neubauer more than a cell from cardano");
}

TEST(Accuracy, MissedHitsMarschnerLobb41) {
  const float iso = 0.5f;
  auto vol = share(brickray::sampleOnUnitCube(brickray::marschnerLobbField(), 41));
  InMemoryBrickSource source(vol);
  const Reference ref(*vol);
  // A second view, so these rays are not the ones of MarschnerLobb41AgainstInterpolant.
  CameraDesc cam;
  cam.eye = {-1.7, 2.9, 1.4};
  cam.lookAt = {0.0, 0.0, -0.1};
  cam.up = {0.0, 0.0, 1.0};
  cam.fovy = 36.0;
  const std::vector<Ray> rays = cameraRays(cam, 256, 256);
  const std::vector<double> c = traceAll(source, iso, IsoMethod::kCardano, rays);
  const MissCount mm = missesAgainstCardano(traceAll(source, iso, IsoMethod::kMarmitt, rays), c, rays, ref, iso, 0.05);
  const MissCount mn = missesAgainstCardano(traceAll(source, iso, IsoMethod::kNeubauer, rays), c, rays, ref, iso, 0.05);
  reportMisses("ml41", int64_t(rays.size()), mm, mn);
  checkMisses("ml41", mm, mn);
}

TEST(Accuracy, MarschnerLobb256MissedHitsAndAccuracy) {
  const float iso = 0.5f;
  auto vol = share(brickray::sampleOnUnitCube(brickray::marschnerLobbField(), 256));
  const double h = 2.0 / 255.0;
  InMemoryBrickSource source(vol);
  const Reference ref(*vol);
  const std::vector<Ray> rays = cameraRays(mlCamera(), 256, 256);
  std::vector<std::vector<double>> t;
  for (IsoMethod m : kMethods) t.push_back(traceAll(source, iso, m, rays));
  const MissCount mm = missesAgainstCardano(t[0], t[2], rays, ref, iso, h);
  const MissCount mn = missesAgainstCardano(t[1], t[2], rays, ref, iso, h);
  reportMisses("ml256", int64_t(rays.size()), mm, mn);
  checkMisses("ml256", mm, mn);

  // The interpolant reference on every 2nd ray of every 2nd row (16384 rays) keeps the
  // marching cost bounded at 255 cells per axis.
  std::vector<Ray> sub;
  std::vector<std::vector<double>> tSub(3);
  for (int y = 0; y < 256; y += 2)
    for (int x = 0; x < 256; x += 2) {
      const size_t i = size_t(y) * 256 + size_t(x);
      sub.push_back(rays[i]);
      for (int m = 0; m < 3; ++m) tSub[size_t(m)].push_back(t[size_t(m)][i]);
    }
  const std::vector<double> tRef = referenceAll(ref, iso, sub);
  std::vector<ErrorStats> rows;
  for (int m = 0; m < 3; ++m) rows.push_back(compare(brickray::isoMethodName(kMethods[m]), tSub[size_t(m)], tRef, h));
  printTable("Marschner-Lobb 256^3, iso 0.5, 128x128 subset of a 256x256 perspective grid", rows);
  ASSERT_GT(rows[0].refHits, 4000);
  checkMethods("ml256", rows);
}

// ---------------------------------------------------------------------------------------------
// The cubic solvers on their own

// Whether a solver's answer for a s³ + b s² + c s + d on [0, len] matches the first root
// `want` (-1: none) to tol·len.
bool solverRight(bool hit, double s, long double want, double len, double tol, double& err) {
  if (want < 0) {
    err = hit ? 1.0 : 0.0;
    return !hit;
  }
  err = hit ? std::fabs(double(s - want)) / len : 1.0;
  return hit && err <= tol;
}

TEST(Accuracy, CardanoNearQuadraticCubics) {
  // Along a ray nearly parallel to a cell face, or through nearly bilinear data, the cell's
  // cubic has a tiny leading coefficient: one root far outside the cell, and inside it either
  // two real roots or a complex pair. These come from Marschner–Lobb cells (41³ and 256³)
  // where cardano lost or merged the two roots inside the cell, or (the last) reported two
  // roots where the cubic has none ({a, b, c, d − iso}, len in world units).
  struct Case {
    double coef[4];
    double len;
  };
  const Case known[] = {
      {{8.3258273886152102e-05, -39.571573984816212, 0.4987032410205493, -0.0013924223539338865}, 0.0268576},
      {{-4.2495936011097933e-05, 29.070409299872203, -0.75639206672135939, 0.00455740885721867}, 0.0553547},
      {{2.7345511188015618e-12, -0.72970919767690745, -1.9941107344089231, 0.0096898523119638424}, 0.0105503},
      {{6.2046358232877656e-14, -45.292978388291075, 2.5774771466369324, -0.064093578670750662}, 0.0393493},
  };
  for (const Case& k : known) {
    const long double want = firstPolyRoot(k.coef[0], k.coef[1], k.coef[2], k.coef[3], k.len);
    double s = -1, err;
    const bool hit = brickray::render::intersectCardano(k.coef, k.len, s);
    EXPECT_TRUE(solverRight(hit, s, want, k.len, 1e-9, err))
        << "intersectCardano({" << k.coef[0] << ", " << k.coef[1] << ", " << k.coef[2] << ", " << k.coef[3] << "}, len "
        << k.len << "): hit " << hit << " s " << s << "; the first root is "
        << (want < 0 ? std::string("none") : std::to_string(double(want)));
  }

  // A sweep over f(s) = k·q(s)·(1 − s/r3), r3 far outside the cell (|r3| = len·10^2 ..
  // len·10^18: down to a leading coefficient that is rounding noise), q either
  // (s − r1)(s − r2) with r1 < r2 in the cell and well apart (>= 0.1 len, so the roots are
  // well conditioned), or (s − m)² + w² with w >= 0.05 len (no root at all). Cardano (double)
  // must find r1 to 1e-9 of the cell, or report nothing; marmitt (float coefficients, the
  // first root of those as truth) to 1e-4 of the cell.
  uint64_t state = 0x9e3779b97f4a7c15ull;
  auto uniform = [&state]() {
    state ^= state << 13;
    state ^= state >> 7;
    state ^= state << 17;
    return double(state >> 11) * (1.0 / 9007199254740992.0);
  };
  int cardanoBad[2] = {0, 0}, marmittBad[2] = {0, 0}, cases[2] = {0, 0};
  double worstCardano = 0, worstMarmitt = 0;
  for (int i = 0; i < 20000; ++i) {
    const int complexPair = i % 2;
    const double len = std::pow(10.0, -3.0 + 3.0 * uniform());
    const double r3 = (uniform() < 0.5 ? -1.0 : 1.0) * len * std::pow(10.0, 2.0 + 16.0 * uniform());
    const double k = (uniform() < 0.5 ? -1.0 : 1.0) * std::pow(10.0, -2.0 + 4.0 * uniform()) / (len * len);
    // q(s) = s² + q1 s + q0; k q(s)(1 − s/r3) = k(−s³/r3 + (1 − q1/r3) s² + (q1 − q0/r3) s + q0)
    double q1, q0;
    if (complexPair) {
      const double m = len * (0.1 + 0.8 * uniform()), w = len * (0.05 + 0.45 * uniform());
      q1 = -2.0 * m;
      q0 = m * m + w * w;
    } else {
      const double r1 = len * (0.05 + 0.4 * uniform());
      const double r2 = r1 + len * (0.1 + 0.45 * uniform());
      q1 = -(r1 + r2);
      q0 = r1 * r2;
    }
    const double coef[4] = {-k / r3, k * (1.0 - q1 / r3), k * (q1 - q0 / r3), k * q0};
    ++cases[complexPair];
    const long double want = firstPolyRoot(coef[0], coef[1], coef[2], coef[3], len);
    double s = -1, err;
    const bool hit = brickray::render::intersectCardano(coef, len, s);
    cardanoBad[complexPair] += !solverRight(hit, s, want, len, 1e-9, err);
    worstCardano = std::max(worstCardano, err);

    const float cf[4] = {float(coef[0]), float(coef[1]), float(coef[2]), float(coef[3])};
    const long double wantF = firstPolyRoot(cf[0], cf[1], cf[2], cf[3], float(len));
    float sf = -1;
    const bool hitF = brickray::render::intersectMarmitt(cf, float(len), float(1e-5 * len), sf);
    marmittBad[complexPair] += !solverRight(hitF, double(sf), wantF, len, 1e-4, err);
    worstMarmitt = std::max(worstMarmitt, err);
  }
  std::printf(
      "\n[accuracy] near-quadratic cubics: cardano wrong (> 1e-9 cell, lost or false root) on %d of %d with two "
      "roots in the cell and %d of %d with none, worst %.3e cell; marmitt wrong (> 1e-4 cell) on %d and %d, worst "
      "%.3e cell\n",
      cardanoBad[0], cases[0], cardanoBad[1], cases[1], worstCardano, marmittBad[0], marmittBad[1], worstMarmitt);
  RecordProperty("cubic_sweep_cardano_bad", cardanoBad[0] + cardanoBad[1]);
  RecordProperty("cubic_sweep_marmitt_bad", marmittBad[0] + marmittBad[1]);
  EXPECT_EQ(cardanoBad[0], 0) << "two roots in the cell; worst cardano error " << worstCardano << " of the cell";
  EXPECT_EQ(cardanoBad[1], 0) << "no root in the cell";
  EXPECT_EQ(marmittBad[0] + marmittBad[1], 0) << "worst marmitt error " << worstMarmitt << " of the cell";
}

TEST(Accuracy, CardanoMatchesInterpolantOnKnownRays) {
  // Rays of the Marschner–Lobb views above on which cardano (the reference method of the
  // accuracy study) hit several cells behind the interpolant's first root; marmitt found it.
  struct KnownRay {
    int n;
    Vec3d dir;
  };
  const Vec3d eye{2.6, -1.9, 2.2};
  const KnownRay known[] = {
      {41, {-0.68803667776815025, 0.5574236593539964, -0.46463361268656256}},
      {41, {-0.58672434463547096, 0.39561246851633297, -0.70657293902787577}},
      {256, {-0.48259922409525136, 0.56592837827117959, -0.66844824748817622}},
  };
  for (const KnownRay& k : known) {
    auto vol = share(brickray::sampleOnUnitCube(brickray::marschnerLobbField(), k.n));
    InMemoryBrickSource source(vol);
    const Reference ref(*vol);
    const double h = 2.0 / double(k.n - 1);
    const Ray ray{eye, k.dir};
    const double want = ref.firstHit(ray, 0.5f);
    ASSERT_TRUE(std::isfinite(want));
    for (IsoMethod m : {IsoMethod::kMarmitt, IsoMethod::kCardano}) {
      const double got = traceAll(source, 0.5f, m, {ray})[0];
      EXPECT_NEAR(got, want, kWithin * h) << brickray::isoMethodName(m) << " on ML " << k.n << "^3, ray from "
                                          << "(2.6, -1.9, 2.2) along (" << k.dir.x << ", " << k.dir.y << ", " << k.dir.z
                                          << "): " << (got - want) / h << " cells off";
    }
  }
}

}  // namespace

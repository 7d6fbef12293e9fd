// The volume modes against closed forms and against themselves: slab transmittance (dvr,
// xray) and its convergence in the step, MIP exactness on real data, early ray termination,
// skipping on/off, tiles and threads, transparent iso layers and slices in depth order.
#include <gtest/gtest.h>
#include <tbb/task_arena.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <memory>
#include <vector>

#include "common/importer.h"
#include "common/procedural.h"
#include "tests/support/test_support.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/renderer.h"
#include "worker/render/volume_tracer.h"

namespace {

using namespace brickray;
using render::VolumeMode;

// 64³ voxels, spacing 1: value 1 for z in [a, b], 0 elsewhere. The interpolant ramps over the
// cells next to the slab, so the closed forms integrate those ramps too.
constexpr int kA = 20, kB = 39;
std::shared_ptr<const Volume> slabVolume() {
  VolumeInfo info;
  info.dims = {64, 64, 64};
  info.sourceType = VoxelType::kFloat32;
  std::vector<float> v(size_t(64 * 64 * 64), 0.0f);
  for (int z = kA; z <= kB; ++z)
    for (int i = 0; i < 64 * 64; ++i) v[size_t(z * 64 * 64 + i)] = 1.0f;
  return std::make_shared<const Volume>(info, std::vector<std::vector<float>>{std::move(v)});
}

// Rays crossing the slab obliquely from above, spread over the volume's middle.
std::vector<Ray> slabRays() {
  std::vector<Ray> rays;
  for (int i = 0; i < 8; ++i)
    for (int j = 0; j < 8; ++j) {
      Vec3d d{0.2 + 0.013 * i, 0.1 - 0.011 * j, -1.0};
      rays.push_back({{20.0 + 1.37 * i, 24.0 + 1.91 * j, 70.0}, d / length(d)});
    }
  return rays;
}

struct SlabErrors {
  std::vector<double> steps, rms;
};

// RMS error of the transmittance against the closed form, per step (1, 1/2, …, 1/16).
template <class Closed>
SlabErrors slabConvergence(VolumeMode mode, std::shared_ptr<const TransferFunction> tf, double muScale,
                           Closed&& closedForm) {
  render::InMemoryBrickSource src(slabVolume());
  SlabErrors out;
  for (int e = 0; e <= 4; ++e) {
    render::VolumeTracerOptions o;
    o.mode = mode;
    o.step = std::ldexp(1.0, -e);
    o.earlyTermination = false;
    o.muScale = muScale;
    auto tr = render::VolumeTracer::create(src, 0, o, tf);
    EXPECT_TRUE(tr.ok()) << tr.error().toString();
    double sum = 0.0;
    const auto rays = slabRays();
    for (const Ray& r : rays) {
      render::RenderStats st;
      render::RayAccumulator acc;
      const auto rc = tr->prepare(r, 0.5);
      EXPECT_TRUE(rc.inside);
      tr->integrate(rc, 0.0, std::numeric_limits<double>::infinity(), acc, st);
      const double T = mode == VolumeMode::kXray ? std::exp(-acc.optical) : double(acc.transmittance);
      const double err = T - closedForm(-r.dir.z);
      sum += err * err;
    }
    out.steps.push_back(o.step);
    out.rms.push_back(std::sqrt(sum / double(rays.size())));
  }
  return out;
}

void expectConverges(const char* what, const SlabErrors& e) {
  for (size_t i = 0; i < e.steps.size(); ++i) {
    std::printf("%s: step 1/%-2g  rms error %.3e", what, 1.0 / e.steps[i], e.rms[i]);
    if (i > 0) std::printf("  order %.2f", std::log2(e.rms[i - 1] / e.rms[i]));
    std::printf("\n");
    EXPECT_LT(e.rms[i], 1e-3) << what << " step " << e.steps[i];
    if (i > 0) {
      EXPECT_LT(e.rms[i], e.rms[i - 1]) << what << ": the error must shrink with the step";
    }
  }
}

TEST(VolumeModes, XraySlabMatchesExpMinusMuL) {
  const double mu = 0.06;  // per unit value and world unit
  // ∫μ dz over the slab and its two ramps = μ·(b − a + 1); along the ray divided by |dir.z|.
  auto closed = [&](double cz) { return std::exp(-mu * double(kB - kA + 1) / cz); };
  expectConverges("xray slab", slabConvergence(VolumeMode::kXray, nullptr, mu, closed));
}

TEST(VolumeModes, DvrSlabMatchesExpMinusSigmaL) {
  // Opacity per voxel α(v) = α1·v: extinction σ(v) = −ln(1 − α1·v) per world unit (spacing 1).
  const double a1 = 0.05;
  auto tf = TransferFunction::create({{0.0, {1, 1, 1}}}, {{0.0, 0.0f}, {1.0, float(a1)}}, "tf");
  ASSERT_TRUE(tf.ok());
  const double interior = -std::log(1.0 - a1) * double(kB - kA);
  const double ramp = ((1.0 - a1) * std::log(1.0 - a1) + a1) / a1;  // ∫₀¹ −ln(1 − α1·v) dv
  auto closed = [&](double cz) { return std::exp(-(interior + 2.0 * ramp) / cz); };
  expectConverges("dvr slab", slabConvergence(VolumeMode::kDvr, std::make_shared<const TransferFunction>(*tf), 0.0, closed));
}

// Orthographic view down −z with one pixel per voxel column, rays through voxel centres.
Scene columnScene(const VolumeInfo& info, const std::string& mode) {
  Scene s;
  s.mode = test::modeNamed(mode);
  const Vec3d sp = info.spacing();
  const double w = double(info.dims.x - 1) * sp.x, h = double(info.dims.y - 1) * sp.y;
  s.camera.type = CameraDesc::Type::kOrthographic;
  s.camera.eye = info.origin + Vec3d(w / 2, h / 2, double(info.dims.z) * sp.z + 10.0);
  s.camera.lookAt = info.origin + Vec3d(w / 2, h / 2, 0.0);
  s.camera.up = {0, 1, 0};
  s.width = int(info.dims.x);
  s.height = int(info.dims.y);
  s.camera.height = double(info.dims.y) * sp.y;
  return s;
}

void expectColumnExtremum(const std::string& file, const std::string& mode) {
  auto vol = loadVolume(test::dataPath(file), {});
  ASSERT_TRUE(vol.ok()) << vol.error().toString();
  const VolumeInfo info = vol->info();
  ASSERT_TRUE(info.axisAligned());
  auto shared = std::make_shared<const Volume>(std::move(vol).value());
  render::InMemoryBrickSource src(shared);
  Scene s = columnScene(info, mode);
  s.mip.exact = true;
  auto r = render::renderFrame(s, src, {});
  ASSERT_TRUE(r.ok()) << r.error().toString();
  ASSERT_EQ(r->image.value.size(), r->image.pixelCount());
  int64_t wrong = 0;
  for (int64_t j = 0; j < info.dims.y; ++j)
    for (int64_t i = 0; i < info.dims.x; ++i) {
      float m = shared->at(0, i, j, 0);
      for (int64_t k = 1; k < info.dims.z; ++k)
        m = mode == "mip" ? std::max(m, shared->at(0, i, j, k)) : std::min(m, shared->at(0, i, j, k));
      // Pixel row py looks at voxel row j = H − 1 − py (image rows go down, +y goes up).
      const float got = r->image.value[size_t((info.dims.y - 1 - j) * info.dims.x + i)];
      if (got != m && ++wrong <= 5) ADD_FAILURE() << file << " " << mode << " column (" << i << ", " << j << "): " << got << " != " << m;
    }
  EXPECT_EQ(wrong, 0) << file << " " << mode;
}

TEST(VolumeModes, ExactMipEqualsTheColumnMaximumOfRealData) {
  BRICKRAY_REQUIRE_DATA();
  expectColumnExtremum("fuel/fuel_64x64x64_uint8.nhdr", "mip");
  expectColumnExtremum("headsq_ct/quarter.nhdr", "mip");  // int16, anisotropic spacing
  expectColumnExtremum("fuel/fuel_64x64x64_uint8.nhdr", "minip");
}

// A real volume when there is one, else the built-in Marschner–Lobb one (for the equality
// tests, which hold for any data).
std::shared_ptr<const Volume> realOrProcedural(const std::string& file) {
  if (!test::dataDir().empty()) {
    auto v = loadVolume(test::dataPath(file), {});
    if (v.ok()) return std::make_shared<const Volume>(std::move(v).value());
    ADD_FAILURE() << v.error().toString();
  }
  return std::make_shared<const Volume>(sampleOnUnitCube(marschnerLobbField(), 41));
}

Scene perspectiveOf(const VolumeInfo& info, const std::string& mode, int size = 96) {
  return test::perspectiveView(info, mode, size);
}

// An opacity ramp over the upper part of the volume's range (the lower part transparent, so
// skipping has something to skip).
TransferFunctionDesc rampTf(const render::BrickSource& src) {
  double a, b;
  src.valueRange(a, b);
  TransferFunctionDesc d;
  d.given = true;
  d.colormap = "viridis";
  d.opacity = {{a + 0.3 * (b - a), 0.0f}, {a + 0.6 * (b - a), 0.3f}, {b, 0.8f}};
  return d;
}

Image render1(const Scene& s, render::BrickSource& src, bool hierarchy, int tile = 16, int threads = 2,
              bool ert = true) {
  render::FrameOptions o;
  o.useHierarchy = hierarchy;
  o.tileSize = tile;
  o.earlyTermination = ert;
  tbb::task_arena arena(threads);
  Result<render::FrameResult> r = Error{};
  arena.execute([&] { r = render::renderFrame(s, src, o); });
  EXPECT_TRUE(r.ok()) << r.error().toString();
  return r.ok() ? r->image : Image();
}

void expectSameImage(const Image& a, const Image& b, const std::string& what) {
  ASSERT_EQ(a.rgba.size(), b.rgba.size()) << what;
  int64_t diff = 0;
  for (size_t i = 0; i < a.rgba.size(); ++i) diff += std::memcmp(&a.rgba[i], &b.rgba[i], sizeof(float)) != 0;
  for (size_t i = 0; i < a.depth.size(); ++i) diff += std::memcmp(&a.depth[i], &b.depth[i], sizeof(float)) != 0;
  ASSERT_EQ(a.value.size(), b.value.size()) << what;
  for (size_t i = 0; i < a.value.size(); ++i) diff += std::memcmp(&a.value[i], &b.value[i], sizeof(float)) != 0;
  EXPECT_EQ(diff, 0) << what << ": channel values differ";
}

struct ModeCase {
  std::string file, mode;
  bool exact = false, shading = false, jitter = false;
  double step = 0.5;  // from 1 on the samples find their cells themselves (no cell DDA)
};

TEST(VolumeModes, SkippingTilesAndThreadsDoNotChangePixels) {
  const std::vector<ModeCase> cases = {
      {"fuel/fuel_64x64x64_uint8.nhdr", "dvr"},
      {"hydrogen/hydrogen_64x64x64_float32.nhdr", "dvr", false, true, true},
      {"fuel/fuel_64x64x64_uint8.nhdr", "mip"},
      {"fuel/fuel_64x64x64_uint8.nhdr", "mip", true},
      {"headsq_ct/quarter.nhdr", "minip"},
      {"headsq_ct/quarter.nhdr", "xray"},
      {"asl_mpld_4d/mpld_asl.nii.gz", "dvr"},
      {"fuel/fuel_64x64x64_uint8.nhdr", "dvr", false, false, true, 1.0},
      {"headsq_ct/quarter.nhdr", "xray", false, false, false, 2.0},
      {"fuel/fuel_64x64x64_uint8.nhdr", "mip", false, false, false, 1.5},
  };
  for (const ModeCase& c : cases) {
    auto vol = realOrProcedural(c.file);
    render::InMemoryBrickSource src(vol);
    Scene s = perspectiveOf(vol->info(), c.mode);
    s.transferFunction = rampTf(src);
    s.mip.exact = c.exact;
    s.shading = c.shading;
    s.dvr.jitter = c.jitter;
    s.dvr.step = s.mip.step = s.xray.step = c.step;
    double a, b;
    src.valueRange(a, b);
    s.xray.muScale = 2.0 / ((b - a) * double(vol->info().dims.z));
    s.xray.valueOffset = a + 0.2 * (b - a);
    const std::string what = c.file + " " + c.mode + (c.exact ? " exact" : "") + " step " + std::to_string(c.step);
    const Image ref = render1(s, src, false, 16, 1);
    render::RenderStats skipped;
    expectSameImage(ref, render1(s, src, true, 16, 2), what + ", skipping on vs off");
    expectSameImage(ref, render1(s, src, true, 7, 1), what + ", tile 7, 1 thread");
    expectSameImage(ref, render1(s, src, true, 64, 2), what + ", tile 64, 2 threads");
    // Skipping really skips: fewer samples with it than without.
    render::FrameOptions on, off;
    off.useHierarchy = false;
    auto ron = render::renderFrame(s, src, on), roff = render::renderFrame(s, src, off);
    ASSERT_TRUE(ron.ok() && roff.ok());
    EXPECT_LT(ron->stats.samplesTaken + ron->stats.cellsVisited, roff->stats.samplesTaken + roff->stats.cellsVisited)
        << what;
    // Whole leaves skipped: true of every real volume here; the 41³ stand-in without the data
    // folder is too busy at leaf level for some modes (its cells still get skipped, above).
    if (!test::dataDir().empty()) {
      EXPECT_GT(ron->stats.nodesSkipped, 0) << what;
    }
  }
}

TEST(VolumeModes, EarlyTerminationErrorShrinksTowardsOneAndOneIsOff) {
  auto vol = realOrProcedural("fuel/fuel_64x64x64_uint8.nhdr");
  render::InMemoryBrickSource src(vol);
  Scene s = perspectiveOf(vol->info(), "dvr");
  s.transferFunction = rampTf(src);
  const Image off = render1(s, src, true, 16, 2, /*ert=*/false);
  s.dvr.ertThreshold = 1.0;
  expectSameImage(off, render1(s, src, true), "ERT off vs threshold 1");
  double previous = std::numeric_limits<double>::infinity();
  for (double th : {0.3, 0.6, 0.8, 0.9, 0.95, 0.99, 0.999}) {
    s.dvr.ertThreshold = th;
    const Image img = render1(s, src, true);
    double sum = 0.0;
    for (size_t i = 0; i < img.rgba.size(); ++i) sum += double(img.rgba[i] - off.rgba[i]) * (img.rgba[i] - off.rgba[i]);
    const double rms = std::sqrt(sum / double(img.rgba.size()));
    std::printf("ert %.3f: rms error %.3e against no termination\n", th, rms);
    EXPECT_LE(rms, previous) << "threshold " << th;
    previous = rms;
  }
  EXPECT_GT(previous, 0.0);
}

// Two concentric spheres (a distance field), orthographic from +z.
struct Spheres {
  std::shared_ptr<const Volume> vol = std::make_shared<const Volume>(sampleOnUnitCube(sphereDistanceField({0, 0, 0}), 49));  // a voxel at the centre
  Scene scene() const {
    Scene s = test::orthographicView({0, 0, 3}, {0, 0, 0}, 2.0, 41);
    s.shading = false;
    s.background[0] = s.background[1] = s.background[2] = 0.0f;
    return s;
  }
};

TEST(VolumeModes, TransparentIsoSurfacesCompositeFrontToBack) {
  Spheres sp;
  render::InMemoryBrickSource src(sp.vol);
  Scene s = sp.scene();
  s.iso = {{0.8, {1.0f, 0.0f, 0.0f}, 0.4f}, {0.4, {0.0f, 0.0f, 1.0f}, 1.0f}};
  const Image img = render1(s, src, true);
  // Centre ray: outer sphere (red, 0.4) in front of the opaque inner one (blue).
  const float* c = img.pixel(20, 20);
  EXPECT_NEAR(c[0], 0.4f, 1e-6);
  EXPECT_NEAR(c[2], 0.6f, 1e-6);
  EXPECT_NEAR(c[3], 1.0f, 1e-6);
  EXPECT_NEAR(img.depthAt(20, 20), 2.2, 2e-3);  // depth: the first layer
  // Both transparent: the outer sphere is crossed twice, the inner twice, then the (fully
  // transparent) background.
  s.iso[1].opacity = 0.5f;
  s.background[3] = 0.0f;
  const float* d = render1(s, src, true).pixel(20, 20);
  const float T1 = 0.6f, T2 = 0.5f;
  // red 0.4, blue T1·0.5, blue T1·T2·0.5, red T1·T2·T2·0.4; alpha 1 − T1²·T2²
  const float alpha = 1.0f - T1 * T1 * T2 * T2;
  EXPECT_NEAR(d[3], alpha, 1e-5);
  EXPECT_NEAR(d[0] * d[3], 0.4f + T1 * T2 * T2 * 0.4f, 1e-5);
  EXPECT_NEAR(d[2] * d[3], T1 * 0.5f + T1 * T2 * 0.5f, 1e-5);
}

TEST(VolumeModes, SliceAndIsoInDepthOrder) {
  Spheres sp;
  render::InMemoryBrickSource src(sp.vol);
  Scene s = sp.scene();
  s.iso = {{0.8, {1.0f, 0.0f, 0.0f}, 0.5f}};
  // Grayscale over [0, 2] (the distance field's range within the cube is about [0, 1.73]).
  s.transferFunction.given = true;
  s.transferFunction.colormap = "grayscale";
  s.transferFunction.hasRange = true;
  s.transferFunction.rangeLo = 0.0;
  s.transferFunction.rangeHi = 2.0;
  SliceDesc z0;
  z0.point = {0, 0, 0};
  z0.normal = {0, 0, 1};
  s.slices = {z0};
  const Image behind = render1(s, src, true);
  // Centre: the sphere's front (t = 2.2, alpha 0.5) over the slice at z = 0 (t = 3), value 0
  // there (black), opaque: the sphere's back at t = 3.8 is hidden.
  const float* c = behind.pixel(20, 20);
  EXPECT_NEAR(c[0], 0.5f, 1e-5);
  EXPECT_NEAR(c[3], 1.0f, 1e-6);
  EXPECT_NEAR(behind.depthAt(20, 20), 2.2, 2e-3);
  // A slice at z = 0.9 lies in front of the sphere: it covers it, grey at the distance 0.9.
  s.slices[0].point = {0, 0, 0.9};
  const Image front = render1(s, src, true);
  const float* f = front.pixel(20, 20);
  EXPECT_NEAR(f[0], 0.45f, 2e-3);
  EXPECT_NEAR(f[1], 0.45f, 2e-3);
  EXPECT_NEAR(front.depthAt(20, 20), 2.1, 1e-6);
  // The same slice alone (mode slice) and with dvr: it is there in every mode.
  s.mode = RenderMode::kSlice;
  EXPECT_NEAR(render1(s, src, true).pixel(20, 20)[0], 0.45f, 2e-3);
}

TEST(VolumeModes, ValueChannelCarriesTheRawResult) {
  Spheres sp;
  render::InMemoryBrickSource src(sp.vol);
  Scene s = sp.scene();
  s.mode = RenderMode::kMip;
  s.mip.exact = true;
  const Image mip = render1(s, src, true);
  ASSERT_EQ(mip.value.size(), mip.pixelCount());
  // The centre column's largest distance is at the cube's faces z = ±1: 1 (within interpolation).
  EXPECT_NEAR(mip.value[size_t(20 * 41 + 20)], 1.0f, 1e-3);
  s.mode = RenderMode::kMinIp;
  EXPECT_EQ(render1(s, src, true).value[size_t(20 * 41 + 20)], 0.0f);  // the centre voxel
  s.mode = RenderMode::kXray;
  s.xray.muScale = 1.0;
  const Image x = render1(s, src, true);
  // ∫ |z| dz over [−1, 1] = 1 along the centre ray (the sampled interpolant: close).
  EXPECT_NEAR(x.value[size_t(20 * 41 + 20)], 1.0f, 5e-3);
  EXPECT_NEAR(x.pixel(20, 20)[0], std::exp(-x.value[size_t(20 * 41 + 20)]), 1e-6);
  s.mode = RenderMode::kDvr;
  EXPECT_TRUE(render1(s, src, true).value.empty()) << "dvr has no value channel";
}

}  // namespace

namespace {

// Between frames only what changed is derived again: a camera move reuses the transfer
// function (and its max-opacity table) and the value selector; a new transfer function
// rebuilds both; pure mip never builds the max-opacity table, and its selector (finite leaves)
// does not depend on the transfer function.
TEST(VolumeModes, CachedAcrossFramesAndOnlyWhatTheModeNeeds) {
  auto vol = realOrProcedural("fuel/fuel_64x64x64_uint8.nhdr");
  render::InMemoryBrickSource src(vol);
  render::RenderCache cache;
  render::FrameOptions o;
  o.cache = &cache;
  Scene s = perspectiveOf(vol->info(), "dvr", 32);
  s.transferFunction = rampTf(src);
  ASSERT_TRUE(render::renderFrame(s, src, o).ok());
  auto first = cache.currentTransferFunction();
  ASSERT_TRUE(first);
  // dvr classifies, and skips, through its own table (DvrClassifier): the transfer function's
  // range-maximum table is not needed either.
  EXPECT_FALSE(first->hasRangeMaxTable());
  s.camera.eye = s.camera.eye * 1.1;
  ASSERT_TRUE(render::renderFrame(s, src, o).ok());
  EXPECT_EQ(cache.transferFunctionsBuilt(), 1);
  EXPECT_EQ(cache.selectorsBuilt(), 1);
  EXPECT_EQ(cache.currentTransferFunction(), first);
  s.transferFunction.opacity.back().alpha = 0.5f;
  ASSERT_TRUE(render::renderFrame(s, src, o).ok());
  EXPECT_EQ(cache.transferFunctionsBuilt(), 2);
  EXPECT_EQ(cache.selectorsBuilt(), 2);

  render::RenderCache mipCache;
  o.cache = &mipCache;
  s.mode = RenderMode::kMip;
  ASSERT_TRUE(render::renderFrame(s, src, o).ok());
  ASSERT_TRUE(mipCache.currentTransferFunction());
  EXPECT_FALSE(mipCache.currentTransferFunction()->hasRangeMaxTable()) << "mip colours only";
  EXPECT_EQ(mipCache.selectorsBuilt(), 1) << "mip's selector: the leaves with a finite value";
  s.transferFunction.opacity.back().alpha = 0.25f;
  ASSERT_TRUE(render::renderFrame(s, src, o).ok());
  EXPECT_EQ(mipCache.selectorsBuilt(), 1) << "mip's selector does not depend on the transfer function";
}

}  // namespace

namespace {

// A slice in a dvr scene is a layer at its depth: an opaque slice in front of the slab hides
// it; one behind shows through it, attenuated by the slab's transmittance; for xray the
// slice behind is lit through the volume behind it (nothing there) and absorbed in front.
TEST(VolumeModes, SliceInDvrAndXrayInDepthOrder) {
  render::InMemoryBrickSource src(slabVolume());
  Scene s = test::orthographicView({31.5, 31.5, 100}, {31.5, 31.5, 0}, 10.0, 4);
  s.mode = RenderMode::kDvr;
  s.background[0] = s.background[1] = s.background[2] = s.background[3] = 0.0f;
  s.transferFunction.given = true;
  s.transferFunction.colors = {{0.0, {1.0f, 0.0f, 0.0f}}};  // red
  s.transferFunction.opacity = {{0.0, 0.0f}, {1.0, 0.05f}};
  const Image dvr = render1(s, src, true);
  const float* d = dvr.pixel(1, 1);
  const float A = d[3];
  ASSERT_GT(A, 0.3f);
  ASSERT_LT(A, 0.9f);
  // The slice's colour: the transfer function at the slice's value (0 outside the slab: red).
  SliceDesc behind;
  behind.axis = 2;
  behind.index = 5.0;  // below the slab (z 20..39), seen through it
  s.slices = {behind};
  const float* b = render1(s, src, true).pixel(1, 1);
  EXPECT_NEAR(b[3], 1.0f, 1e-6);
  EXPECT_NEAR(b[0], d[0] * A + (1.0f - A) * 1.0f, 1e-5);  // premultiplied dvr, then the slice
  SliceDesc front = behind;
  front.index = 50.0;  // above the slab: covers it
  s.slices = {front};
  const Image f = render1(s, src, true);
  EXPECT_NEAR(f.pixel(1, 1)[0], 1.0f, 1e-6);
  EXPECT_NEAR(f.pixel(1, 1)[3], 1.0f, 1e-6);
  EXPECT_NEAR(f.depthAt(1, 1), 50.0f, 1e-4);  // the slice is the first layer
  // xray: the slice behind the slab, opacity 0.5, lit by the backlight and absorbed by the slab.
  s.mode = RenderMode::kXray;
  s.xray.muScale = 0.05;
  s.slices.clear();
  const Image x0 = render1(s, src, true);
  const float T = x0.pixel(1, 1)[0];
  behind.opacity = 0.5f;
  s.slices = {behind};
  const float* xs = render1(s, src, true).pixel(1, 1);
  // T·(0.5·red + 0.5·white backlight): red channel T, green T/2.
  EXPECT_NEAR(xs[0], T, 1e-5);
  EXPECT_NEAR(xs[1], 0.5f * T, 1e-5);
}

}  // namespace

// Numerical stability of the volume modes (dvr, mip, minip, xray, slices): degenerate rays,
// cameras inside the volume, non-finite voxels, thin volumes, extreme spacings and steps,
// extreme early-termination thresholds. Every case checks: no crash, no NaN or Inf in any
// colour, alpha in [0, 1], the same pixels (colour, depth, value) with skipping on and off, and the answer where it
// is known exactly.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "common/procedural.h"
#include "common/scene.h"
#include "common/volume.h"
#include "tests/support/test_support.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/renderer.h"

namespace {

using namespace brickray;

const char* kModes[] = {"dvr", "mip", "minip", "xray"};

std::shared_ptr<const Volume> volumeOf(const Vec3l& dims, const Vec3d& spacing, const std::function<float(int64_t, int64_t, int64_t)>& f) {
  return test::volumeOf(dims, {0, 0, 0}, spacing, f);
}

Scene sceneFor(const std::string& mode, const Vec3d& eye, const Vec3d& lookAt, int size = 24) {
  Scene s;
  s.mode = test::modeNamed(mode);
  s.camera.eye = eye;
  s.camera.lookAt = lookAt;
  s.camera.up = {0, 0, 1};
  s.camera.fovy = 50;
  s.width = s.height = size;
  s.transferFunction.given = true;
  s.transferFunction.colormap = "viridis";
  s.transferFunction.opacity = {{0.2, 0.0f}, {0.6, 0.4f}, {1.0, 0.9f}};
  s.xray.muScale = 0.5;
  return s;
}

Image render(const Scene& s, render::BrickSource& src, bool skipping) {
  render::FrameOptions o;
  o.useHierarchy = skipping;
  auto r = render::renderFrame(s, src, o);
  EXPECT_TRUE(r.ok()) << r.error().toString();
  return r.ok() ? r->image : Image();
}

// No NaN/Inf colour, alpha in [0, 1], skipping on == off bit for bit in every channel (colour,
// depth, value); returns the image.
Image checked(const Scene& s, render::BrickSource& src, const std::string& what) {
  const Image on = render(s, src, true), off = render(s, src, false);
  for (size_t i = 0; i < on.rgba.size(); ++i) {
    EXPECT_TRUE(std::isfinite(on.rgba[i])) << what << ": channel " << i;
    if (i % 4 == 3) {
      EXPECT_TRUE(on.rgba[i] >= 0.0f && on.rgba[i] <= 1.0f) << what;
    }
  }
  test::expectSameImage(on, off, what + ": skipping on against off");
  return on;
}

// A smooth blob in [0, 1] on 20³ voxels of spacing 1.
std::shared_ptr<const Volume> blob() {
  return volumeOf({20, 20, 20}, {1, 1, 1}, [](int64_t x, int64_t y, int64_t z) {
    const double r2 = (x - 9.5) * (x - 9.5) + (y - 9.5) * (y - 9.5) + (z - 9.5) * (z - 9.5);
    return float(std::exp(-r2 / 30.0));
  });
}

TEST(VolumeStability, CameraInsideTheVolume) {
  auto vol = blob();
  render::InMemoryBrickSource src(vol);
  for (const char* m : kModes) checked(sceneFor(m, {9.5, 9.0, 9.7}, {19, 19, 19}), src, std::string(m) + " inside");
}

TEST(VolumeStability, AxisAlignedRaysAndRaysOnVoxelPlanes) {
  auto vol = blob();
  render::InMemoryBrickSource src(vol);
  for (const char* m : kModes) {
    Scene s = sceneFor(m, {9.0, 9.0, 40.0}, {9.0, 9.0, 0.0});
    s.camera.up = {0, 1, 0};
    s.camera.type = CameraDesc::Type::kOrthographic;
    s.camera.height = 19.0;  // with 20 pixels: rays through voxel centres and on cell faces
    s.width = s.height = 20;
    checked(s, src, std::string(m) + " axis-aligned");
    // Along the volume's faces (x = 0 and x = 19 planes) and beyond them.
    s.camera.height = 38.0;
    checked(s, src, std::string(m) + " faces");
  }
}

TEST(VolumeStability, NonFiniteVoxels) {
  auto vol = volumeOf({12, 12, 12}, {1, 1, 1}, [](int64_t x, int64_t y, int64_t z) {
    if (x == 5 && y == 5) return std::numeric_limits<float>::quiet_NaN();
    if (x == 7 && z == 3) return std::numeric_limits<float>::infinity();
    if (y == 8 && z == 8) return -std::numeric_limits<float>::infinity();
    return float(x + y + z) / 33.0f;
  });
  render::InMemoryBrickSource src(vol);
  for (const char* m : kModes) {
    const Image img = checked(sceneFor(m, {30, -20, 25}, {5.5, 5.5, 5.5}), src, std::string(m) + " non-finite");
    for (float v : img.value) EXPECT_FALSE(std::isinf(v)) << m << ": non-finite voxels never reach the value";
  }
}

TEST(VolumeStability, VolumesOneAndTwoVoxelsThick) {
  for (int64_t n : {1, 2}) {
    auto vol = volumeOf({8, 8, n}, {1, 1, 1}, [](int64_t x, int64_t, int64_t) { return float(x) / 7.0f; });
    render::InMemoryBrickSource src(vol);
    for (const char* m : kModes) {
      Scene s = sceneFor(m, {3.5, -20, 10}, {3.5, 3.5, 0.5 * double(n - 1)});
      const Image img = checked(s, src, std::string(m) + " thickness " + std::to_string(n));
      if (n == 1) {  // no cell: every pixel is the background (xray: the white backlight)
        const float expect = std::string(m) == "xray" ? 1.0f : s.background[0];
        for (size_t i = 0; i < img.pixelCount(); ++i) EXPECT_EQ(img.rgba[i * 4], expect) << m;
      }
    }
  }
}

TEST(VolumeStability, ExtremeSpacingScalesTheWorldNotTheImage) {
  // The same voxels at spacing 1e-3 and 1e3 with the camera scaled alike: opacity refers to
  // one voxel's length and μ to world units (scaled by 1/spacing here), so images agree.
  auto a = volumeOf({16, 16, 16}, {1e-3, 1e-3, 1e-3}, [](int64_t x, int64_t y, int64_t z) { return float((x * y + z) % 7) / 6.0f; });
  auto b = volumeOf({16, 16, 16}, {1e3, 1e3, 1e3}, [](int64_t x, int64_t y, int64_t z) { return float((x * y + z) % 7) / 6.0f; });
  render::InMemoryBrickSource sa(a), sb(b);
  for (const char* m : kModes) {
    Scene s1 = sceneFor(m, Vec3d(40, -30, 35) * 1e-3, Vec3d(7.5, 7.5, 7.5) * 1e-3);
    Scene s2 = sceneFor(m, Vec3d(40, -30, 35) * 1e3, Vec3d(7.5, 7.5, 7.5) * 1e3);
    s1.xray.muScale = 0.2 / 1e-3;
    s2.xray.muScale = 0.2 / 1e3;
    const Image i1 = checked(s1, sa, std::string(m) + " spacing 1e-3"), i2 = checked(s2, sb, std::string(m) + " spacing 1e3");
    double maxDiff = 0.0;
    for (size_t i = 0; i < i1.rgba.size(); ++i) maxDiff = std::max(maxDiff, double(std::abs(i1.rgba[i] - i2.rgba[i])));
    EXPECT_LT(maxDiff, 1e-3) << m << ": the image depends on the unit of length";
  }
}

TEST(VolumeStability, ExtremeStepsAndThresholds) {
  auto vol = blob();
  render::InMemoryBrickSource src(vol);
  for (double step : {1.0 / 1024.0, 64.0}) {
    Scene s = sceneFor("dvr", {40, -30, 35}, {9.5, 9.5, 9.5}, 12);
    s.dvr.step = s.mip.step = s.xray.step = step;
    for (const char* m : kModes) {
      s.mode = test::modeNamed(m);
      checked(s, src, std::string(m) + " step " + std::to_string(step));
    }
  }
  // A threshold just above 0 stops at the first contributing sample: its opacity alone.
  Scene s = sceneFor("dvr", {9.5, 9.5, 40}, {9.5, 9.5, 0}, 5);
  s.camera.up = {0, 1, 0};
  s.dvr.ertThreshold = 1e-9;
  s.background[3] = 0.0f;
  const Image img = checked(s, src, "ert 1e-9");
  const float a = img.pixel(2, 2)[3];
  EXPECT_GT(a, 0.0f);
  EXPECT_LT(a, 0.05f) << "one sample's opacity (0.5-voxel step of a TF that starts at 0)";
}

}  // namespace

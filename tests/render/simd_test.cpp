// The render core's SIMD paths (worker/render/sample_kernels.h) against their references: every
// Highway target this CPU runs (AVX-512, AVX2, SSE4, scalar, as compiled and supported) renders
// the same pixels bit for bit, for every brick voxel type; and the packet path (lanes are rays)
// gives every pixel the bits of its ray traced alone.
#include <gtest/gtest.h>

#include <hwy/targets.h>

#include <cmath>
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

// A 47x41x38 blob over a ramp, of the given source type (the in-memory source keeps integer
// types narrow): uint8 0..250, uint16 up to 60000, int16 −20000..20000, float32 fractional.
std::shared_ptr<const Volume> blobOf(VoxelType type) {
  VolumeInfo info;
  info.dims = {47, 41, 38};
  info.sourceType = type;
  info.axes = Mat3d::diagonal({1.0, 1.1, 0.9});
  std::vector<float> v(size_t(info.dims.x * info.dims.y * info.dims.z));
  size_t i = 0;
  for (int64_t z = 0; z < info.dims.z; ++z)
    for (int64_t y = 0; y < info.dims.y; ++y)
      for (int64_t x = 0; x < info.dims.x; ++x) {
        const double r2 = (x - 23.0) * (x - 23.0) + (y - 19.5) * (y - 19.5) + (z - 18.2) * (z - 18.2);
        // A blob over a ramp along x: every mode (minip too) sees values change across the image.
        const double f = 0.1 + 0.012 * double(x) + 0.6 * std::exp(-r2 / 150.0) + 0.15 * std::sin(0.7 * x) * std::cos(0.5 * y);
        switch (type) {
          case VoxelType::kUInt8: v[i++] = float(std::round(std::clamp(f, 0.0, 1.0) * 250.0)); break;
          case VoxelType::kUInt16: v[i++] = float(std::round(std::clamp(f, 0.0, 1.0) * 60000.0)); break;
          case VoxelType::kInt16: v[i++] = float(std::round(std::clamp(f, -1.0, 1.0) * 20000.0)); break;
          default: v[i++] = float(f); break;
        }
      }
  return std::make_shared<const Volume>(info, std::vector<std::vector<float>>{std::move(v)});
}

Scene sceneFor(const VolumeInfo& info, RenderMode mode, double lo, double hi) {
  Scene s = test::perspectiveView(info, mode, 64);
  s.shading = false;
  s.transferFunction.given = true;
  s.transferFunction.colormap = "viridis";
  s.transferFunction.opacity = {{lo + 0.2 * (hi - lo), 0.0f}, {lo + 0.6 * (hi - lo), 0.3f}, {hi, 0.8f}};
  s.xray.muScale = 2.0 / ((hi - lo) * double(info.dims.z));
  return s;
}

Image render(const Scene& s, render::BrickSource& src, bool packets = true, int tile = 16) {
  render::FrameOptions o;
  o.packets = packets;
  o.tileSize = tile;
  auto f = render::renderFrame(s, src, o);
  EXPECT_TRUE(f.ok()) << f.error().toString();
  return f ? f->image : Image();
}

TEST(Simd, EveryTargetRendersTheSamePixels) {
  const std::vector<int64_t> targets = hwy::SupportedAndGeneratedTargets();
  ASSERT_FALSE(targets.empty());
  std::string names;
  for (int64_t t : targets) names += std::string(hwy::TargetName(t)) + " ";
  std::printf("targets: %s\n", names.c_str());
  for (VoxelType type : {VoxelType::kUInt8, VoxelType::kUInt16, VoxelType::kInt16, VoxelType::kFloat32}) {
    auto vol = blobOf(type);
    render::InMemoryBrickSource src(vol, 16);
    double lo, hi;
    src.valueRange(lo, hi);
    for (RenderMode mode : {RenderMode::kDvr, RenderMode::kMip, RenderMode::kXray}) {
      const Scene s = sceneFor(vol->info(), mode, lo, hi);
      hwy::SetSupportedTargetsForTest(0);
      const Image best = render(s, src);
      test::expectNonTrivial(best, std::string(renderModeName(mode)) + " " + voxelTypeName(type));
      for (int64_t t : targets) {
        hwy::SetSupportedTargetsForTest(t);
        test::expectSameImage(render(s, src), best,
                              std::string(renderModeName(mode)) + " " + voxelTypeName(type) + " on " + hwy::TargetName(t));
      }
    }
  }
  hwy::SetSupportedTargetsForTest(0);
}

TEST(Simd, PacketsGiveEveryPixelTheBitsOfItsRayAlone) {
  for (VoxelType type : {VoxelType::kUInt8, VoxelType::kFloat32}) {
    auto vol = blobOf(type);
    render::InMemoryBrickSource src(vol, 16);
    double lo, hi;
    src.valueRange(lo, hi);
    Scene s = sceneFor(vol->info(), RenderMode::kDvr, lo, hi);
    for (bool jitter : {false, true})
      for (double ert : {0.99, 0.5, 1.0})
        for (double step : {0.5, 0.3}) {  // 0.3: the raw opacity, corrected per sample with exp2/log2
          s.dvr.jitter = jitter;
          s.dvr.ertThreshold = ert;
          s.dvr.step = step;
          const std::string what = std::string(voxelTypeName(type)) + " jitter " + std::to_string(jitter) + " ert " +
                                   std::to_string(ert) + " step " + std::to_string(step);
          const Image alone = render(s, src, false);
          test::expectNonTrivial(alone, what);
          test::expectSameImage(render(s, src, true), alone, what + ": packets");
          test::expectSameImage(render(s, src, true, 7), alone, what + ": packets in 7-pixel tiles");
        }
  }
}

// mip, minip and xray stream rays through the lanes too (their own kernels): every pixel, its
// value channel (the extremum, ∫μ) and its depth are the bits of its ray alone.
TEST(Simd, MipAndXrayPacketsGiveEveryPixelTheBitsOfItsRayAlone) {
  for (VoxelType type : {VoxelType::kUInt8, VoxelType::kInt16, VoxelType::kFloat32}) {
    auto vol = blobOf(type);
    render::InMemoryBrickSource src(vol, 16);
    double lo, hi;
    src.valueRange(lo, hi);
    for (RenderMode mode : {RenderMode::kMip, RenderMode::kMinIp, RenderMode::kXray})
      for (double step : {0.5, 0.3, 1.5}) {
        Scene s = sceneFor(vol->info(), mode, lo, hi);
        s.mip.step = s.xray.step = step;
        const std::string what = std::string(renderModeName(mode)) + " " + voxelTypeName(type) + " step " +
                                 std::to_string(step);
        const Image alone = render(s, src, false);
        test::expectNonTrivial(alone, what);
        test::expectSameImage(render(s, src, true), alone, what + ": packets");
        test::expectSameImage(render(s, src, true, 7), alone, what + ": packets in 7-pixel tiles");
      }
  }
}

}  // namespace

namespace {

// The kernels against the one-sample loop (the formulas they vectorise), every mode and type.
TEST(Simd, KernelsEqualTheOneSampleLoop) {
  for (VoxelType type : {VoxelType::kUInt8, VoxelType::kUInt16, VoxelType::kInt16, VoxelType::kFloat32}) {
    auto vol = blobOf(type);
    render::InMemoryBrickSource src(vol, 16);
    double lo, hi;
    src.valueRange(lo, hi);
    for (RenderMode mode : {RenderMode::kDvr, RenderMode::kMip, RenderMode::kMinIp, RenderMode::kXray}) {
      Scene s = sceneFor(vol->info(), mode, lo, hi);
      for (double step : {0.5, 0.25, 1.0, 0.3}) {
        s.dvr.step = s.mip.step = s.xray.step = step;
        render::FrameOptions o;
        o.kernels = false;
        auto ref = render::renderFrame(s, src, o);
        ASSERT_TRUE(ref.ok());
        const std::string what =
            std::string(renderModeName(mode)) + " " + voxelTypeName(type) + " step " + std::to_string(step);
        test::expectNonTrivial(ref->image, what);
        test::expectSameImage(render(s, src), ref->image, what + ": kernels");
      }
    }
  }
}

}  // namespace

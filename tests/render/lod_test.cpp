// Levels of detail (render.lod, worker/render/lod.h) on multiresolution stores written by
// ingest: "full" on a pyramid is the single-level store's render bit for bit in every mode;
// "auto" reads coarser levels for distant rays and gives the same pixels whatever the tile
// size and thread count; "level" reads one level; the plan's level boundaries follow the
// documented pixel-footprint rule; a corrupt chunk of a coarse level is named.
#include <gtest/gtest.h>
#include <tbb/task_arena.h>

#include <cmath>
#include <filesystem>
#include <map>
#include <memory>

#include "common/camera.h"
#include "common/procedural.h"
#include "dataserver/ingest.h"
#include "tests/support/test_support.h"
#include "worker/render/lod.h"
#include "worker/render/renderer.h"
#include "worker/render/store_brick_source.h"

namespace {

using namespace brickray;
namespace fs = std::filesystem;

// The Marschner–Lobb field at 96³ (uint8 and float32), ingested as a single-level array and
// as a pyramid (auto: 96 → 48 → 24 → 12 with 16³ bricks), once per test process.
struct Stores {
  std::string flat, pyramid;
  VolumeInfo info;
  double lo = 0.0, hi = 1.0;
};

const Stores& stores(VoxelType type) {
  static std::map<VoxelType, Stores> made;
  auto it = made.find(type);
  if (it != made.end()) return it->second;
  Stores s;
  const std::string name = std::string("ml_") + voxelTypeName(type);
  auto src = ingest::proceduralSource("marschner-lobb", 96, type);
  EXPECT_TRUE(src.ok()) << src.error().toString();
  s.info = (*src)->info();
  ingest::Options o;
  o.brick = 16;
  s.flat = test::tempDir() + "/" + name + "_flat.zarr";
  EXPECT_TRUE(ingest::ingest({src->get()}, s.flat, o).ok());
  auto src2 = ingest::proceduralSource("marschner-lobb", 96, type);
  o.levels = 0;
  s.pyramid = test::tempDir() + "/" + name + "_pyramid.zarr";
  auto sum = ingest::ingest({src2->get()}, s.pyramid, o);
  EXPECT_TRUE(sum.ok()) << sum.error().toString();
  if (sum.ok()) EXPECT_EQ(sum->levels, 4);
  auto opened = render::StoreBrickSource::open(s.flat);
  EXPECT_TRUE(opened.ok());
  if (opened.ok()) (*opened)->valueRange(s.lo, s.hi);
  return made.emplace(type, s).first->second;
}

// A view of the volume from `distance` volume diagonals away (far views use coarse levels).
Scene view(const Stores& st, const std::string& mode, double distance, int size = 64) {
  Scene s = test::perspectiveView(st.info, mode, size);
  const Vec3d c = s.camera.lookAt;
  s.camera.eye = c + (s.camera.eye - c) * distance;
  s.camera.fovy /= distance;  // the volume keeps its size on screen
  s.shading = mode == "iso";
  s.iso = {{st.lo + 0.5 * (st.hi - st.lo), {0.9f, 0.8f, 0.7f}}};
  s.transferFunction.given = true;
  s.transferFunction.colormap = "viridis";
  s.transferFunction.opacity = {{st.lo + 0.3 * (st.hi - st.lo), 0.0f}, {st.hi, 0.5f}};
  s.xray.muScale = 1.0 / ((st.hi - st.lo) * double(st.info.dims.z));
  return s;
}

render::FrameResult renderOn(const std::string& store, const Scene& scene, int tile = 32) {
  auto src = render::StoreBrickSource::open(store);
  EXPECT_TRUE(src.ok()) << src.error().toString();
  render::FrameOptions fo;
  fo.tileSize = tile;
  auto r = render::renderFrame(scene, **src, fo);
  EXPECT_TRUE(r.ok()) << r.error().toString();
  EXPECT_TRUE((*src)->error().ok()) << (*src)->error().error().toString();
  return std::move(r).value();
}

int levelsSampled(const render::RenderStats& s) {
  int n = 0;
  for (int k = 0; k < render::RenderStats::kLevels; ++k) n += (s.levelSamples[k] > 0 || s.levelHits[k] > 0) ? 1 : 0;
  return n;
}

TEST(Lod, FullOnAPyramidIsTheSingleLevelRenderBitForBit) {
  for (VoxelType type : {VoxelType::kUInt8, VoxelType::kFloat32}) {
    const Stores& st = stores(type);
    for (const char* mode : {"iso", "dvr", "mip", "xray"}) {
      for (double distance : {1.0, 6.0}) {
        Scene s = view(st, mode, distance);
        const render::FrameResult flat = renderOn(st.flat, s);
        s.lod.mode = LodMode::kFull;
        const render::FrameResult full = renderOn(st.pyramid, s);
        const std::string what = std::string(voxelTypeName(type)) + " " + mode + " at " + std::to_string(distance);
        test::expectNonTrivial(flat.image, what, 0.02);
        test::expectSameImage(full.image, flat.image, what);
        EXPECT_EQ(full.stats.samplesTaken, flat.stats.samplesTaken) << what;
      }
    }
  }
}

TEST(Lod, AutoReadsCoarseLevelsFarAwayAndIsTheSameForAnyTileSizeAndThreadCount) {
  const Stores& st = stores(VoxelType::kUInt8);
  for (const char* mode : {"iso", "dvr", "mip", "xray"}) {
    // 6 diagonals away at 64 px a pixel covers ~2.5 voxels: levels 1 and 2 serve most rays.
    const Scene s = view(st, mode, 6.0);
    const render::FrameResult a = renderOn(st.pyramid, s, 32);
    test::expectNonTrivial(a.image, std::string("auto ") + mode, 0.02);
    EXPECT_GE(a.levels, 4) << mode;
    EXPECT_GE(levelsSampled(a.stats), 1) << mode;
    EXPECT_EQ(a.stats.levelSamples[0] + a.stats.levelHits[0] > 0 && levelsSampled(a.stats) == 1, false)
        << mode << ": the far view read level 0 only\n" << render::levelShares(a.stats, a.levels, "  ");
    const render::FrameResult b = renderOn(st.pyramid, s, 7);
    test::expectSameImage(b.image, a.image, std::string(mode) + ": tiles of 7 vs 32");
    tbb::task_arena one(1);
    render::FrameResult c;
    one.execute([&] { c = renderOn(st.pyramid, s, 16); });
    test::expectSameImage(c.image, a.image, std::string(mode) + ": one thread vs the default");
    // Fewer level-0 bricks than the full render reads (the point of levels).
    Scene full = s;
    full.lod.mode = LodMode::kFull;
    const render::FrameResult f = renderOn(st.pyramid, full, 32);
    EXPECT_LT(a.stats.levelBricks[0], f.stats.levelBricks[0]) << mode;
  }
}

TEST(Lod, LevelModeReadsOnlyThatLevelAndClampsToTheCoarsest) {
  const Stores& st = stores(VoxelType::kFloat32);
  for (const char* mode : {"iso", "dvr"}) {
    Scene s = view(st, mode, 1.0);
    s.lod.mode = LodMode::kLevel;
    s.lod.level = 1;
    const render::FrameResult r = renderOn(st.pyramid, s);
    test::expectNonTrivial(r.image, std::string(mode) + " at level 1", 0.02);
    for (int k = 0; k < render::RenderStats::kLevels; ++k) {
      if (k == 1) continue;
      EXPECT_EQ(r.stats.levelSamples[k], 0) << mode << " level " << k;
      EXPECT_EQ(r.stats.levelHits[k], 0) << mode << " level " << k;
      EXPECT_EQ(r.stats.levelBricks[k], 0) << mode << " level " << k;
    }
    EXPECT_GT(r.stats.levelBricks[1], 0) << mode;
    s.lod.level = 99;
    const render::FrameResult coarsest = renderOn(st.pyramid, s);
    EXPECT_GT(coarsest.stats.levelBricks[3], 0) << mode;
  }
}

TEST(Lod, ThePlanStartsEachLevelWhereItsVoxelMatchesThePixelFootprint) {
  const Stores& st = stores(VoxelType::kUInt8);
  auto src = render::StoreBrickSource::open(st.pyramid);
  ASSERT_TRUE(src.ok());
  ASSERT_EQ((*src)->levelCount(), 4);
  for (double footprint : {0.5, 1.0, 2.0}) {
    Scene s = view(st, "dvr", 3.0, 100);
    s.lod.mode = LodMode::kAuto;
    s.lod.footprint = footprint;
    auto cam = Camera::create(s.camera, s.width, s.height);
    ASSERT_TRUE(cam.ok());
    const render::LodPlan plan = render::LodPlan::make(s, **src, *cam);
    ASSERT_FALSE(plan.uniform());
    const double pixel = 2.0 * std::tan(s.camera.fovy * M_PI / 360.0) / double(s.height);
    EXPECT_EQ(plan.start(0), 0.0);
    for (int k = 1; k < 4; ++k) {
      const Vec3d sp = (*src)->level(k).info().spacing();
      const double v = std::max({sp.x, sp.y, sp.z});
      EXPECT_NEAR(plan.start(k), v / (std::sqrt(2.0) * footprint * pixel), 1e-9 * plan.start(k)) << k;
      EXPECT_GT(plan.start(k), plan.start(k - 1)) << k;
    }
    // Spans of a ray are front to back, contiguous, of non-decreasing level, used levels only.
    render::LevelSpan spans[render::LodPlan::kMaxLevels];
    const int n = plan.spans(0.0, 1e9, spans);
    ASSERT_GE(n, 1);
    for (int i = 0; i < n; ++i) {
      EXPECT_TRUE(plan.used(spans[i].level));
      if (i > 0) {
        EXPECT_GT(spans[i].level, spans[i - 1].level);
        EXPECT_EQ(spans[i].t0, spans[i - 1].t1);
      }
    }
  }
  // Full and orthographic views are uniform.
  Scene s = view(st, "dvr", 3.0);
  s.lod.mode = LodMode::kFull;
  auto cam = Camera::create(s.camera, s.width, s.height);
  ASSERT_TRUE(cam.ok());
  const render::LodPlan full = render::LodPlan::make(s, **src, *cam);
  EXPECT_TRUE(full.uniform());
  EXPECT_EQ(full.uniformLevel(), 0);
}

TEST(Lod, ACorruptChunkInACoarseLevelIsNamed) {
  const Stores& st = stores(VoxelType::kUInt8);
  const std::string store = test::tempDir() + "/corrupt_pyramid.zarr";
  fs::copy(st.pyramid, store, fs::copy_options::recursive);
  const std::string chunk = store + "/1/c/0/0/0/0";
  ASSERT_TRUE(fs::exists(chunk));
  fs::resize_file(chunk, fs::file_size(chunk) / 2);
  Scene s = view(st, "xray", 1.0);
  s.lod.mode = LodMode::kLevel;
  s.lod.level = 1;
  auto src = render::StoreBrickSource::open(store);
  ASSERT_TRUE(src.ok());
  auto r = render::renderFrame(s, **src, {});
  const std::string message = r.ok() ? ((*src)->error().ok() ? "" : (*src)->error().error().message) : r.error().message;
  ASSERT_FALSE(message.empty()) << "a truncated chunk of level 1 must be reported";
  EXPECT_NE(message.find("corrupt_pyramid.zarr/1: chunk c/0/0/0/0"), std::string::npos) << message;
}

}  // namespace

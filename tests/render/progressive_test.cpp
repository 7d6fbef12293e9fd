// Progressive frames in the render core (render.lod.wait resident, worker/render/resident.h):
// over a source where only some bricks are resident, a frame's first pass waits for none of the
// others (it asks for them instead) and renders the pixels that missed one on coarser levels;
// rendering the tiles that had such rays again, waiting, gives the exact frame bit for bit, and
// nothing the first pass read in place of a missing brick outlives it (value selectors kept in
// a RenderCache across frames included). The source below is a test double of the node's
// cache, below the render core's boundary: a store whose bricks are "resident" by a rule.
#include <gtest/gtest.h>

#include <cstring>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <tuple>

#include "common/procedural.h"
#include "dataserver/ingest.h"
#include "tests/support/test_support.h"
#include "worker/render/renderer.h"
#include "worker/render/store_brick_source.h"

namespace {

using namespace brickray;

// One level of a store, seen as a cache in which brick b of level k is resident when
// resident(k, b) says so: with residentOnly on, any other brick is served as zeros, marked
// missed and remembered (what requestMissing() is asked for), as DataServerBrickSource does.
class PartlyResident final : public render::BrickSource {
 public:
  using Rule = std::function<bool(int level, const Vec3l& brick)>;
  struct Shared {
    Rule resident;
    std::mutex mutex;
    std::set<std::tuple<int, int64_t, int64_t, int64_t>> missed, requested;
    int requests = 0;
  };

  PartlyResident(render::BrickSource& inner, int level, std::shared_ptr<Shared> shared)
      : inner_(inner), level_(level), shared_(std::move(shared)) {
    const int64_t e = inner.brickCells() + 1;
    zeros_.assign(size_t(e * e * e) * 4 + 64, 0);
    if (level == 0)
      for (int k = 1; k < inner.levelCount(); ++k)
        levels_.push_back(std::make_unique<PartlyResident>(inner.level(k), k, shared_));
  }

  const VolumeInfo& info() const override { return inner_.info(); }
  int64_t brickCells() const override { return inner_.brickCells(); }
  BrickType brickType() const override { return inner_.brickType(); }
  render::BrickView brick(int64_t t, const Vec3l& b) override {
    if (render::residentOnly.on && !shared_->resident(level_, b)) {
      render::residentOnly.missed = true;
      {
        std::lock_guard<std::mutex> lock(shared_->mutex);
        shared_->missed.insert({level_, b.x, b.y, b.z});
      }
      const int64_t B = inner_.brickCells(), E = B + 1;
      render::BrickView v;
      v.voxels = zeros_.data();
      v.strideY = E;
      v.strideZ = E * E;
      v.firstVoxel = {b.x * B, b.y * B, b.z * B};
      return v;
    }
    return inner_.brick(t, b);
  }
  const MinMaxGrid& grid(int64_t t) override { return inner_.grid(t); }
  void valueRange(double& lo, double& hi) const override { inner_.valueRange(lo, hi); }
  double gridBuildSeconds() const override { return inner_.gridBuildSeconds(); }
  int gridsBuilt() const override { return inner_.gridsBuilt(); }
  int levelCount() const override { return inner_.levelCount(); }
  BrickSource& level(int k) override { return k == 0 ? *this : *levels_[size_t(k - 1)]; }
  void requestMissing() override {
    std::lock_guard<std::mutex> lock(shared_->mutex);
    ++shared_->requests;
    shared_->requested.insert(shared_->missed.begin(), shared_->missed.end());
    shared_->missed.clear();
  }

 private:
  render::BrickSource& inner_;
  int level_;
  std::shared_ptr<Shared> shared_;
  std::vector<uint8_t> zeros_;
  std::vector<std::unique_ptr<PartlyResident>> levels_;
};

// The Marschner–Lobb field at 96³ as a pyramid (96 → 48 → 24 → 12, 16³ bricks), once.
const std::string& pyramid() {
  static const std::string store = [] {
    auto src = ingest::proceduralSource("marschner-lobb", 96, VoxelType::kUInt8);
    EXPECT_TRUE(src.ok()) << src.error().toString();
    ingest::Options o;
    o.brick = 16;
    o.levels = 0;
    const std::string path = test::tempDir() + "/progressive_ml.zarr";
    auto sum = ingest::ingest({src->get()}, path, o);
    EXPECT_TRUE(sum.ok()) << sum.error().toString();
    return path;
  }();
  return store;
}

// A view from 4 diagonals away at 96 px: levels 1 and 2 serve most rays, 0 the nearest.
Scene view(const render::BrickSource& s, const std::string& mode, LodWait wait) {
  Scene sc = test::perspectiveView(s.info(), mode, 96);
  const Vec3d c = sc.camera.lookAt;
  sc.camera.eye = c + (sc.camera.eye - c) * 4.0;
  sc.camera.fovy /= 4.0;
  double lo, hi;
  s.valueRange(lo, hi);
  sc.shading = mode == "iso";
  sc.iso = {{lo + 0.5 * (hi - lo), {0.9f, 0.8f, 0.7f}}};
  sc.transferFunction.given = true;
  sc.transferFunction.colormap = "viridis";
  sc.transferFunction.opacity = {{lo + 0.3 * (hi - lo), 0.0f}, {hi, 0.5f}};
  sc.xray.muScale = 1.0 / ((hi - lo) * double(s.info().dims.z));
  sc.lod.mode = LodMode::kAuto;
  sc.lod.wait = wait;
  return sc;
}

render::FrameResult render(const Scene& scene, render::BrickSource& source, render::RenderCache* cache = nullptr) {
  render::FrameOptions fo;
  fo.tileSize = 16;
  fo.cache = cache;
  auto r = render::renderFrame(scene, source, fo);
  EXPECT_TRUE(r.ok()) << r.error().toString();
  return std::move(r).value();
}

TEST(Progressive, TheFirstPassFallsBackWhereBricksAreMissingAndTheExactPassGivesTheExactFrame) {
  auto store = render::StoreBrickSource::open(pyramid());
  ASSERT_TRUE(store.ok()) << store.error().toString();
  ASSERT_EQ((*store)->levelCount(), 4);
  for (const char* mode : {"dvr", "iso", "mip", "xray"}) {
    const render::FrameResult exact = render(view(**store, mode, LodWait::kExact), **store);
    test::expectNonTrivial(exact.image, std::string("the exact ") + mode + " frame", 0.02);
    ASSERT_GT(exact.stats.levelBricks[1] + exact.stats.levelBricks[2], 0) << mode;
    EXPECT_FALSE(exact.progressive);
    // Only the two coarsest levels are resident, and half of level 2's bricks.
    auto shared = std::make_shared<PartlyResident::Shared>();
    shared->resident = [](int k, const Vec3l& b) { return k == 3 || (k == 2 && (b.x + b.y + b.z) % 2 == 0); };
    PartlyResident partly(**store, 0, shared);
    const Scene scene = view(partly, mode, LodWait::kResident);
    auto fr = render::FrameRenderer::create(scene, partly, {});
    ASSERT_TRUE(fr.ok()) << fr.error().toString();
    ASSERT_TRUE(fr->progressive());
    Image first = fr->makeImage();
    render::RenderStats st;
    std::vector<int> coarse;
    for (int tile = 0; tile < fr->tileCount(); ++tile) {
      const int64_t before = st.raysCoarsened;
      fr->renderTile(tile, first, st);
      if (st.raysCoarsened > before) coarse.push_back(tile);
    }
    EXPECT_GT(st.raysCoarsened, 0) << mode;
    EXPECT_LT(st.raysCoarsened, st.raysCast) << mode;
    EXPECT_FALSE(coarse.empty()) << mode;
    EXPECT_GT(shared->requests, 0) << mode << ": each tile asks for what it missed";
    ASSERT_FALSE(shared->requested.empty()) << mode;
    for (const auto& [k, x, y, z] : shared->requested)
      EXPECT_FALSE(shared->resident(k, {x, y, z})) << mode << ": asked for a resident brick of level " << k;
    // The first pass differs from the exact frame (it is coarser where bricks were missing) …
    bool differs = std::memcmp(first.rgba.data(), exact.image.rgba.data(), first.rgba.size() * sizeof(float)) != 0;
    EXPECT_TRUE(differs) << mode;
    // … and the exact pass of its coarse tiles makes it the exact frame, bit for bit.
    for (int tile : coarse) {
      render::RenderStats again;
      fr->renderTile(tile, first, again, true);
      EXPECT_EQ(again.raysCoarsened, 0);
    }
    test::expectSameImage(first, exact.image, std::string(mode) + ": first pass + exact pass");
    // renderFrame does both passes and reports the first.
    auto shared2 = std::make_shared<PartlyResident::Shared>();
    shared2->resident = shared->resident;
    PartlyResident partly2(**store, 0, shared2);
    const render::FrameResult both = render(scene, partly2);
    EXPECT_TRUE(both.progressive);
    EXPECT_LT(both.firstPassCompleteness, 1.0) << mode;
    EXPECT_GT(both.exactPassRays, 0) << mode;
    test::expectSameImage(both.image, exact.image, std::string(mode) + ": renderFrame, resident");
  }
}

TEST(Progressive, EverythingResidentIsTheExactFrameInOnePass) {
  auto store = render::StoreBrickSource::open(pyramid());
  ASSERT_TRUE(store.ok()) << store.error().toString();
  auto shared = std::make_shared<PartlyResident::Shared>();
  shared->resident = [](int, const Vec3l&) { return true; };
  PartlyResident partly(**store, 0, shared);
  for (const char* mode : {"dvr", "iso"}) {
    const render::FrameResult exact = render(view(**store, mode, LodWait::kExact), **store);
    const render::FrameResult r = render(view(partly, mode, LodWait::kResident), partly);
    EXPECT_EQ(r.stats.raysCoarsened, 0) << mode;
    EXPECT_EQ(r.firstPassCompleteness, 1.0) << mode;
    EXPECT_EQ(r.exactPassRays, 0) << mode;
    EXPECT_TRUE(shared->requested.empty()) << mode;
    test::expectSameImage(r.image, exact.image, std::string(mode) + ": all resident");
  }
}

// What a first pass read in place of a missing brick must not be kept: the value selector's cell
// bits are computed lazily from bricks, and a selector lives on in the RenderCache.
TEST(Progressive, AMissingBrickLeavesNothingBehindForLaterFrames) {
  auto store = render::StoreBrickSource::open(pyramid());
  ASSERT_TRUE(store.ok()) << store.error().toString();
  for (const char* mode : {"dvr", "iso"}) {
    const render::FrameResult exact = render(view(**store, mode, LodWait::kExact), **store);
    auto shared = std::make_shared<PartlyResident::Shared>();
    bool allResident = false;
    shared->resident = [&allResident](int k, const Vec3l&) { return allResident || k == 3; };
    PartlyResident partly(**store, 0, shared);
    render::RenderCache cache;
    const Scene scene = view(partly, mode, LodWait::kResident);
    auto fr = render::FrameRenderer::create(scene, partly, render::FrameOptions{16, true, &cache});
    ASSERT_TRUE(fr.ok()) << fr.error().toString();
    Image first = fr->makeImage();
    render::RenderStats st;
    for (int tile = 0; tile < fr->tileCount(); ++tile) fr->renderTile(tile, first, st);
    EXPECT_GT(st.raysCoarsened, 0) << mode;
    // The bricks arrive; the next frame (same cache, same selectors) has nothing to fall back on.
    allResident = true;
    const render::FrameResult next = render(scene, partly, &cache);
    EXPECT_EQ(next.stats.raysCoarsened, 0) << mode;
    test::expectSameImage(next.image, exact.image, std::string(mode) + ": the frame after the bricks arrived");
  }
}

}  // namespace

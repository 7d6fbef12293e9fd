// Frame equality: pixels do not depend on tile size, thread count or tile order, and the
// hierarchy-accelerated walk gives the same pixels as a walk over every cell.
#include <gtest/gtest.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cstring>
#include <memory>
#include <numeric>
#include <random>

#include "common/camera.h"
#include "common/importer.h"
#include "common/procedural.h"
#include "tests/support/test_support.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/renderer.h"

namespace {

using namespace brickray;
using render::FrameOptions;
using render::InMemoryBrickSource;

Scene makeScene(const VolumeInfo& info, double iso, IsoMethod method, int w, int h) {
  Scene s;
  const Vec3d lo = info.indexToWorld({0, 0, 0});
  const Vec3d hi = info.indexToWorld(Vec3d(info.dims - Vec3l(1, 1, 1)));
  const Vec3d centre = (lo + hi) * 0.5;
  const double diag = length(hi - lo);
  s.camera.eye = centre + Vec3d(0.9, -0.55, 0.7) * (diag * 1.1);
  s.camera.lookAt = centre;
  s.camera.up = {0, 0, 1};
  s.camera.fovy = 35;
  s.width = w;
  s.height = h;
  s.iso = {{iso, {0.9f, 0.85f, 0.7f}}};
  s.isoMethod = method;
  return s;
}

bool bitEqual(const Image& a, const Image& b) {
  return a.width == b.width && a.height == b.height &&
         std::memcmp(a.rgba.data(), b.rgba.data(), a.rgba.size() * sizeof(float)) == 0 &&
         std::memcmp(a.depth.data(), b.depth.data(), a.depth.size() * sizeof(float)) == 0;
}

int64_t countHits(const Image& img) {
  return std::count_if(img.depth.begin(), img.depth.end(), [](float d) { return std::isfinite(d); });
}

Image render(const Scene& scene, InMemoryBrickSource& src, int tile, int threads, bool hierarchy = true) {
  FrameOptions opt;
  opt.tileSize = tile;
  opt.useHierarchy = hierarchy;
  tbb::task_arena arena(threads);
  Image out;
  arena.execute([&] {
    auto r = render::renderFrame(scene, src, opt);
    EXPECT_TRUE(r.ok()) << (r.ok() ? "" : r.error().toString());
    if (r.ok()) out = std::move(r->image);
  });
  return out;
}

std::shared_ptr<const Volume> mlVolume(int n) {
  return std::make_shared<const Volume>(sampleOnUnitCube(marschnerLobbField(), n));
}

class EqualityTest : public ::testing::TestWithParam<IsoMethod> {};

TEST_P(EqualityTest, TileSizeAndThreadCountDoNotChangePixels) {
  auto vol = mlVolume(64);
  InMemoryBrickSource src(vol);
  const Scene scene = makeScene(vol->info(), 0.5, GetParam(), 160, 120);
  const Image ref = render(scene, src, 16, 1);
  ASSERT_GT(countHits(ref), 1000);
  for (int tile : {8, 16, 64})
    for (int threads : {1, 2}) EXPECT_TRUE(bitEqual(ref, render(scene, src, tile, threads))) << "tile " << tile << " threads " << threads;
}

TEST_P(EqualityTest, TileOrderDoesNotChangePixels) {
  auto vol = mlVolume(48);
  InMemoryBrickSource src(vol);
  const Scene scene = makeScene(vol->info(), 0.5, GetParam(), 96, 80);
  const Image ref = render(scene, src, 16, 1);
  FrameOptions opt;
  opt.tileSize = 16;
  auto fr = render::FrameRenderer::create(scene, src, opt);
  ASSERT_TRUE(fr.ok());
  std::vector<int> order(size_t(fr->tileCount()));
  std::iota(order.begin(), order.end(), 0);
  std::mt19937 rng(7);
  for (int trial = 0; trial < 3; ++trial) {
    std::shuffle(order.begin(), order.end(), rng);
    Image img(scene.width, scene.height);
    render::RenderStats st;
    for (int t : order) fr->renderTile(t, img, st);
    EXPECT_TRUE(bitEqual(ref, img)) << "shuffled order trial " << trial;
  }
}

TEST_P(EqualityTest, HierarchyEqualsBruteForceOnMarschnerLobb) {
  auto vol = mlVolume(41);
  InMemoryBrickSource src(vol);
  for (double iso : {0.5, 0.25, 0.8}) {
    const Scene scene = makeScene(vol->info(), iso, GetParam(), 128, 96);
    const Image fast = render(scene, src, 16, 2, true);
    const Image brute = render(scene, src, 16, 2, false);
    EXPECT_GT(countHits(brute), 100) << "iso " << iso;
    EXPECT_TRUE(bitEqual(fast, brute)) << "iso " << iso;
  }
}

TEST_P(EqualityTest, HierarchyEqualsBruteForceOnEmbryo) {
  BRICKRAY_REQUIRE_DATA();
  auto vol = loadVolume(test::dataPath("embryo/embryo_256x256x256_uint8.nhdr"));
  ASSERT_TRUE(vol.ok()) << vol.error().toString();
  auto shared = std::make_shared<const Volume>(std::move(vol).value());
  InMemoryBrickSource src(shared);
  const Scene scene = makeScene(shared->info(), 40.0, GetParam(), 96, 96);
  const Image fast = render(scene, src, 16, 2, true);
  const Image brute = render(scene, src, 16, 2, false);
  EXPECT_GT(countHits(brute), 1000);
  EXPECT_TRUE(bitEqual(fast, brute));
}

INSTANTIATE_TEST_SUITE_P(Methods, EqualityTest,
                         ::testing::Values(IsoMethod::kMarmitt, IsoMethod::kNeubauer, IsoMethod::kCardano),
                         [](const auto& info) { return std::string(isoMethodName(info.param)); });

TEST(EqualityTest, HierarchySkipsWorkButNotHits) {
  auto vol = mlVolume(64);
  InMemoryBrickSource src(vol);
  Scene scene = makeScene(vol->info(), 0.5, IsoMethod::kMarmitt, 64, 64);
  FrameOptions on, off;
  off.useHierarchy = false;
  auto a = render::renderFrame(scene, src, on);
  auto b = render::renderFrame(scene, src, off);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->stats.raysHit, b->stats.raysHit);
  EXPECT_GT(a->stats.nodesSkipped, 0);
  EXPECT_LT(a->stats.cellsVisited, b->stats.cellsVisited);
  EXPECT_EQ(b->stats.nodesVisited, 0);
}

// The per-pixel start bounds never exceed the first hit of the brute-force walk, and a pixel
// they cull has no hit; checked for perspective, orthographic and a camera inside the volume.
TEST(EqualityTest, StartBoundsAreConservative) {
  auto vol = mlVolume(41);
  InMemoryBrickSource src(vol);
  std::vector<Scene> scenes;
  scenes.push_back(makeScene(vol->info(), 0.5, IsoMethod::kMarmitt, 96, 72));
  Scene ortho = scenes.back();
  ortho.camera.type = CameraDesc::Type::kOrthographic;
  ortho.camera.height = 2.5;
  scenes.push_back(ortho);
  Scene inside = scenes.back();
  inside.camera.type = CameraDesc::Type::kPerspective;
  inside.camera.eye = {0.1, -0.2, 0.3};
  inside.camera.lookAt = {1, 1, -1};
  inside.camera.fovy = 100;
  scenes.push_back(inside);
  for (size_t i = 0; i < scenes.size(); ++i) {
    const Scene& s = scenes[i];
    auto tracer = render::IsoTracer::create(src, 0, {0.5}, {});
    auto cam = Camera::create(s.camera, s.width, s.height);
    ASSERT_TRUE(tracer.ok() && cam.ok());
    ASSERT_TRUE(tracer->volumeInView(*cam));
    const std::vector<float> bounds = tracer->startBounds(*cam);
    const Image brute = render(s, src, 16, 2, false);
    int culled = 0, hits = 0;
    for (int y = 0; y < s.height; ++y)
      for (int x = 0; x < s.width; ++x) {
        const float b = bounds[size_t(y * s.width + x)];
        const float d = brute.depthAt(x, y);
        if (std::isinf(b)) ++culled;
        if (std::isfinite(d)) {
          ++hits;
          ASSERT_LE(b, d) << "scene " << i << " pixel " << x << "," << y;
        }
      }
    EXPECT_GT(hits, 100) << "scene " << i;
    if (i < 2) {
      EXPECT_GT(culled, 0) << "scene " << i;  // views from outside cull some pixels
    }
    EXPECT_TRUE(bitEqual(render(s, src, 16, 2, true), brute)) << "scene " << i;
  }
}

// Rays along voxel-column edges of a rotated volume: their index-space direction has
// components of ~1e-16 along the face they lie in, where floor(o + d·t) and the crossing
// parameters can disagree about the cell (found by a fuzz review; the walks now start cells
// from the crossings). One orthographic ray per column edge, 45 rotations.
TEST(EqualityTest, HierarchyEqualsBruteForceAlongEdgesOfAnObliqueVolume) {
  int compared = 0;
  for (int deg = 1; deg <= 89; deg += 2) {
    const double th = deg * M_PI / 180.0;
    VolumeInfo info;
    info.dims = {17, 17, 33};
    // Rotation by th about (1, 2, 3)/√14 (Rodrigues).
    const double n[3] = {1 / std::sqrt(14.0), 2 / std::sqrt(14.0), 3 / std::sqrt(14.0)};
    const double c = std::cos(th), s = std::sin(th);
    for (int r = 0; r < 3; ++r)
      for (int q = 0; q < 3; ++q)
        info.axes.m[r][q] = (r == q ? c : 0) + (1 - c) * n[r] * n[q] +
                            s * (r == q ? 0 : ((r + 1) % 3 == q ? -n[3 - r - q] : n[3 - r - q]));
    std::vector<float> v(size_t(17 * 17 * 33));
    for (int k = 0; k < 33; ++k)
      for (int j = 0; j < 17; ++j)
        for (int i = 0; i < 17; ++i)
          v[size_t(i + 17 * (j + 17 * k))] = float(std::sqrt((i - 7.3) * (i - 7.3) + (j - 8.6) * (j - 8.6) + (k - 20.2) * (k - 20.2)));
    auto vol = std::make_shared<const Volume>(info, std::vector<std::vector<float>>{v});
    InMemoryBrickSource src(vol);
    Scene sc;
    sc.width = 9;
    sc.height = 9;
    sc.iso = {{10.5, {0.9f, 0.9f, 0.9f}}};
    sc.camera.type = CameraDesc::Type::kOrthographic;
    sc.camera.eye = info.indexToWorld({8, 8, -5});
    sc.camera.lookAt = sc.camera.eye + info.axes.column(2);
    sc.camera.up = info.axes.column(1);
    sc.camera.height = 9.0;  // pixel centres one voxel apart
    const Image brute = render(sc, src, 16, 1, false);
    ASSERT_GT(countHits(brute), 20) << deg << " degrees";
    EXPECT_TRUE(bitEqual(render(sc, src, 16, 1, true), brute)) << deg << " degrees";
    ++compared;
  }
  EXPECT_EQ(compared, 45);
}

TEST(EqualityTest, GridIsBuiltOnlyWhenARayNeedsIt) {
  auto vol = mlVolume(32);
  InMemoryBrickSource src(vol);
  Scene scene = makeScene(vol->info(), 0.5, IsoMethod::kMarmitt, 16, 16);
  scene.camera.lookAt = scene.camera.eye + (scene.camera.eye - scene.camera.lookAt);  // look away
  ASSERT_TRUE(render::renderFrame(scene, src, {}).ok());
  EXPECT_EQ(src.gridsBuilt(), 0);
  FrameOptions off;
  off.useHierarchy = false;
  ASSERT_TRUE(render::renderFrame(makeScene(vol->info(), 0.5, IsoMethod::kMarmitt, 16, 16), src, off).ok());
  EXPECT_EQ(src.gridsBuilt(), 0);
  ASSERT_TRUE(render::renderFrame(makeScene(vol->info(), 0.5, IsoMethod::kMarmitt, 16, 16), src, {}).ok());
  EXPECT_EQ(src.gridsBuilt(), 1);
}

}  // namespace

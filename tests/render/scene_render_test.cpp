// Scene-level behaviour of the renderer: several iso-values with their own colours, flat
// colour (no gradients) without shading, per-time-step grids, and bad scene values.
#include <gtest/gtest.h>

#include <cmath>
#include <memory>

#include "common/procedural.h"
#include "tests/support/test_support.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/renderer.h"

namespace {

using namespace brickray;

// Two concentric spheres of a distance field, seen from outside along −z, orthographic.
struct Spheres {
  std::shared_ptr<const Volume> vol =
      std::make_shared<const Volume>(sampleOnUnitCube(sphereDistanceField({0, 0, 0}), 48));
  Scene scene() const {
    Scene s = test::orthographicView({0, 0, 3}, {0, 0, 0}, 2.0, 41);
    s.iso = {{0.8, {1.0f, 0.0f, 0.0f}}, {0.4, {0.0f, 0.0f, 1.0f}}};
    return s;
  }
};

TEST(SceneRender, SeveralIsoValuesEachWithItsColourFirstHitWins) {
  Spheres sp;
  render::InMemoryBrickSource src(sp.vol);
  Scene s = sp.scene();
  s.shading = false;
  auto r = render::renderFrame(s, src, {});
  ASSERT_TRUE(r.ok()) << r.error().toString();
  const Image& img = r->image;
  // Centre pixel: the outer sphere (r = 0.8) is hit first, at t = 3 − 0.8, in its colour.
  const float* c = img.pixel(20, 20);
  EXPECT_EQ(c[0], 1.0f);
  EXPECT_EQ(c[2], 0.0f);
  EXPECT_NEAR(img.depthAt(20, 20), 2.2, 2e-3);
  // With the outer value dropped, the inner sphere (blue) shows at t = 3 − 0.4.
  s.iso = {{0.4, {0.0f, 0.0f, 1.0f}}};
  auto inner = render::renderFrame(s, src, {});
  ASSERT_TRUE(inner.ok());
  EXPECT_EQ(inner->image.pixel(20, 20)[2], 1.0f);
  EXPECT_NEAR(inner->image.depthAt(20, 20), 2.6, 2e-3);
  // A corner pixel misses both: background, depth +inf.
  EXPECT_TRUE(std::isinf(img.depthAt(0, 0)));
  EXPECT_EQ(img.pixel(0, 0)[3], s.background[3]);
}

TEST(SceneRender, WithoutShadingHitsAreFlatColour) {
  Spheres sp;
  render::InMemoryBrickSource src(sp.vol);
  Scene s = sp.scene();
  s.shading = false;
  auto flat = render::renderFrame(s, src, {});
  ASSERT_TRUE(flat.ok());
  int hits = 0;
  for (int y = 0; y < s.height; ++y)
    for (int x = 0; x < s.width; ++x) {
      if (!std::isfinite(flat->image.depthAt(x, y))) continue;
      ++hits;
      const float* p = flat->image.pixel(x, y);
      EXPECT_EQ(p[0], 1.0f);
      EXPECT_EQ(p[1], 0.0f);
      EXPECT_EQ(p[2], 0.0f);
    }
  EXPECT_GT(hits, 500);
  // Shading changes colours (a headlight dims the rim) but not the depths.
  s.shading = true;
  auto lit = render::renderFrame(s, src, {});
  ASSERT_TRUE(lit.ok());
  EXPECT_EQ(flat->image.depth, lit->image.depth);
  EXPECT_LT(lit->image.pixel(20, 4)[0], lit->image.pixel(20, 20)[0]);
}

TEST(SceneRender, EachTimeStepGetsItsOwnGridOnlyWhenShown) {
  // Two time steps: a sphere of radius 0.5 and one of 0.9 (distance field minus offset).
  Volume a = sampleOnUnitCube(sphereDistanceField({0, 0, 0}), 32);
  std::vector<std::vector<float>> steps{a.step(0), a.step(0)};
  for (float& v : steps[1]) v -= 0.4f;
  VolumeInfo info = a.info();
  info.timesteps = 2;
  auto vol = std::make_shared<const Volume>(info, steps);
  render::InMemoryBrickSource src(vol);
  Spheres sp;
  Scene s = sp.scene();
  s.iso = {{0.5, {1, 1, 1}}};
  s.timestep = 1;
  auto r = render::renderFrame(s, src, {});
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(src.gridsBuilt(), 1);  // step 0 is not shown: no grid for it
  EXPECT_NEAR(r->image.depthAt(20, 20), 3.0 - 0.9, 3e-3);
  s.timestep = 2;
  auto bad = render::renderFrame(s, src, {});
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.error().message.find("volume.timestep"), std::string::npos) << bad.error().message;
}

TEST(SceneRender, BadValuesAreErrorsNotCrashes) {
  Spheres sp;
  render::InMemoryBrickSource src(sp.vol);
  Scene s = sp.scene();
  s.iso = {{std::nan(""), {1, 1, 1}}};
  auto r = render::renderFrame(s, src, {});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error().message.find("render.iso.values[0]"), std::string::npos) << r.error().message;
  s.iso.assign(17, {0.5, {1, 1, 1}});
  EXPECT_FALSE(render::renderFrame(s, src, {}).ok());
  s = sp.scene();
  render::FrameOptions opt;
  opt.tileSize = 0;
  EXPECT_FALSE(render::renderFrame(s, src, opt).ok());
}

}  // namespace

#include "common/camera.h"

#include <gtest/gtest.h>

#include <cmath>

namespace brickray {
namespace {

// DESIGN.md's formulas, written out independently of camera.cpp.
struct Frame {
  Vec3d f, r, u;
};

Frame frameOf(const CameraDesc& d) {
  const Vec3d fwd = d.lookAt - d.eye;
  const Vec3d f = fwd / std::sqrt(fwd.x * fwd.x + fwd.y * fwd.y + fwd.z * fwd.z);
  const Vec3d rr{f.y * d.up.z - f.z * d.up.y, f.z * d.up.x - f.x * d.up.z, f.x * d.up.y - f.y * d.up.x};
  const Vec3d r = rr / std::sqrt(rr.x * rr.x + rr.y * rr.y + rr.z * rr.z);
  const Vec3d u{r.y * f.z - r.z * f.y, r.z * f.x - r.x * f.z, r.x * f.y - r.y * f.x};
  return {f, r, u};
}

Ray expectedPerspective(const CameraDesc& d, int W, int H, int px, int py) {
  const Frame fr = frameOf(d);
  const double t = std::tan(d.fovy * M_PI / 180.0 / 2.0);
  const double a = (2.0 * (px + 0.5) / W - 1.0) * t * (double(W) / H);
  const double b = (1.0 - 2.0 * (py + 0.5) / H) * t;
  const Vec3d v = fr.f + fr.r * a + fr.u * b;
  return {d.eye, v / std::sqrt(v.x * v.x + v.y * v.y + v.z * v.z)};
}

Ray expectedOrthographic(const CameraDesc& d, int W, int H, int px, int py) {
  const Frame fr = frameOf(d);
  const double a = (2.0 * (px + 0.5) / W - 1.0) * (d.height / 2.0) * (double(W) / H);
  const double b = (1.0 - 2.0 * (py + 0.5) / H) * (d.height / 2.0);
  return {d.eye + fr.r * a + fr.u * b, fr.f};
}

void expectNear(const Vec3d& got, const Vec3d& want, double tol, const char* what) {
  EXPECT_NEAR(got.x, want.x, tol) << what;
  EXPECT_NEAR(got.y, want.y, tol) << what;
  EXPECT_NEAR(got.z, want.z, tol) << what;
}

CameraDesc obliqueDesc(CameraDesc::Type type) {
  CameraDesc d;
  d.type = type;
  d.eye = {3.0, -2.0, 7.5};
  d.lookAt = {0.5, 1.0, -1.0};
  d.up = {0.2, 0.9, 0.3};  // not orthogonal to the view: the frame must re-orthogonalise
  d.fovy = 37.0;
  d.height = 4.25;
  return d;
}

TEST(CameraTest, PerspectiveMatchesDesignFormula) {
  const CameraDesc d = obliqueDesc(CameraDesc::Type::kPerspective);
  const int W = 31, H = 17;
  auto cam = Camera::create(d, W, H);
  ASSERT_TRUE(cam.ok()) << cam.error().toString();
  for (int py = 0; py < H; py += 4)
    for (int px = 0; px < W; px += 5) {
      const Ray got = cam->generateRay(px, py);
      const Ray want = expectedPerspective(d, W, H, px, py);
      expectNear(got.org, want.org, 0.0, "org");
      expectNear(got.dir, want.dir, 1e-14, "dir");
      EXPECT_NEAR(length(got.dir), 1.0, 1e-14);
    }
}

TEST(CameraTest, OrthographicMatchesDesignFormula) {
  const CameraDesc d = obliqueDesc(CameraDesc::Type::kOrthographic);
  const int W = 20, H = 33;
  auto cam = Camera::create(d, W, H);
  ASSERT_TRUE(cam.ok()) << cam.error().toString();
  const Frame fr = frameOf(d);
  for (int py = 0; py < H; py += 3)
    for (int px = 0; px < W; px += 3) {
      const Ray got = cam->generateRay(px, py);
      const Ray want = expectedOrthographic(d, W, H, px, py);
      expectNear(got.org, want.org, 1e-13, "org");
      expectNear(got.dir, want.dir, 1e-15, "dir");
      EXPECT_NEAR(length(got.dir), 1.0, 1e-14);
      // The origin lies on the image plane through eye.
      EXPECT_NEAR(dot(got.org - d.eye, fr.f), 0.0, 1e-13);
    }
}

TEST(CameraTest, CentrePixelOfOddImageLooksAlongForward) {
  for (auto type : {CameraDesc::Type::kPerspective, CameraDesc::Type::kOrthographic}) {
    const CameraDesc d = obliqueDesc(type);
    auto cam = Camera::create(d, 41, 23);
    ASSERT_TRUE(cam.ok());
    const Ray r = cam->generateRay(20, 11);
    const Frame fr = frameOf(d);
    expectNear(r.dir, fr.f, 1e-15, "centre dir");
    expectNear(r.org, d.eye, 1e-14, "centre org");
  }
}

TEST(CameraTest, TopLeftIsUpAndLeft) {
  CameraDesc d;  // eye (0,0,5) looking at the origin, up +y: right is +x
  auto cam = Camera::create(d, 8, 8);
  ASSERT_TRUE(cam.ok());
  const Ray r = cam->generateRay(0, 0);
  EXPECT_LT(r.dir.x, 0.0);
  EXPECT_GT(r.dir.y, 0.0);
  EXPECT_LT(r.dir.z, 0.0);
  expectNear(cam->right(), {1, 0, 0}, 1e-15, "right");
  expectNear(cam->upVector(), {0, 1, 0}, 1e-15, "up");
  expectNear(cam->forward(), {0, 0, -1}, 1e-15, "forward");
}

TEST(CameraTest, PerspectiveEdgeRayHasHalfFovAngle) {
  CameraDesc d;
  d.fovy = 60.0;
  // 1 x 2 image: the pixel centres are at +-1/2 of the half height, so build one tall enough
  // that the top row's centre is close to the edge: H = 1000, py = 0 -> (1 - 1/1000) tan(30).
  auto cam = Camera::create(d, 1, 1000);
  ASSERT_TRUE(cam.ok());
  const Ray r = cam->generateRay(0, 0);
  const double tanAngle = r.dir.y / -r.dir.z;
  EXPECT_NEAR(tanAngle, (1.0 - 1.0 / 1000.0) * std::tan(M_PI / 6.0), 1e-12);
}

TEST(CameraTest, ErrorsOnDegenerateInput) {
  CameraDesc d;
  d.lookAt = d.eye;
  auto same = Camera::create(d, 4, 4);
  ASSERT_FALSE(same.ok());
  EXPECT_NE(same.error().message.find("camera.lookAt"), std::string::npos);

  d = CameraDesc{};
  d.up = {0, 0, -3};  // parallel to the view direction
  auto parallel = Camera::create(d, 4, 4);
  ASSERT_FALSE(parallel.ok());
  EXPECT_NE(parallel.error().message.find("camera.up"), std::string::npos);

  d = CameraDesc{};
  d.up = {0, 0, 0};
  EXPECT_FALSE(Camera::create(d, 4, 4).ok());

  for (double fovy : {0.0, -10.0, 180.0, 200.0, std::nan("")}) {
    d = CameraDesc{};
    d.fovy = fovy;
    auto bad = Camera::create(d, 4, 4);
    ASSERT_FALSE(bad.ok()) << fovy;
    EXPECT_NE(bad.error().message.find("camera.fovy"), std::string::npos);
  }

  for (double h : {0.0, -1.0, std::nan("")}) {
    d = CameraDesc{};
    d.type = CameraDesc::Type::kOrthographic;
    d.height = h;
    auto bad = Camera::create(d, 4, 4);
    ASSERT_FALSE(bad.ok()) << h;
    EXPECT_NE(bad.error().message.find("camera.height"), std::string::npos);
  }

  EXPECT_FALSE(Camera::create(CameraDesc{}, 0, 4).ok());
  EXPECT_FALSE(Camera::create(CameraDesc{}, 4, 0).ok());
}

TEST(CameraTest, FovyIgnoredByOrthographicAndHeightByPerspective) {
  CameraDesc d;
  d.type = CameraDesc::Type::kOrthographic;
  d.fovy = -5.0;  // irrelevant to an orthographic camera
  EXPECT_TRUE(Camera::create(d, 4, 4).ok());
  d = CameraDesc{};
  d.height = -5.0;
  EXPECT_TRUE(Camera::create(d, 4, 4).ok());
}

}  // namespace
}  // namespace brickray

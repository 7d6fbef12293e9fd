// Surfaces with volumes (worker/render/surfaces.h) and iso-surface extraction
// (worker/render/extract.h): meshes read by Assimp from PLY and OBJ, opaque meshes ending every
// volume mode's integration at their depth, transparent ones composited in depth order, the
// device built only for scenes with surfaces and rebuilt only when the meshes change,
// bit-identity across tiles and threads, and the extracted mesh against the ray-cast
// iso-surface of the same value.
#include <gtest/gtest.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <vector>

#include "common/mesh.h"
#include "common/scene.h"
#include "tests/support/test_support.h"
#include "worker/render/cell_access.h"
#include "worker/render/extract.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/renderer.h"
#include "worker/render/surfaces.h"

namespace {

using namespace brickray;

constexpr double kInf = std::numeric_limits<double>::infinity();

// A quad in the plane z = zq covering x, y in [−10, 70] (the test volumes' 48³ or 64³ box).
SurfaceDesc quadAt(double zq, Vec3f color, float opacity) {
  SurfaceDesc s;
  s.vertices = {-10, -10, float(zq), 70, -10, float(zq), 70, 70, float(zq), -10, 70, float(zq)};
  s.triangles = {0, 1, 2, 0, 2, 3};
  s.color = color;
  s.opacity = opacity;
  return s;
}

// Looking down −z from z = 100 onto the box, orthographic: a ray's t is 100 − z.
Scene topView(RenderMode mode, int size = 32) {
  Scene s = test::orthographicView({24.0, 24.0, 100.0}, {24.0, 24.0, 0.0}, 30.0, size);
  s.mode = mode;
  return s;
}

// value(i, j, k) = k on 48³: the field rises with z.
std::shared_ptr<Volume> rampZ() {
  return test::volumeOf({48, 48, 48}, {0, 0, 0}, {1, 1, 1}, [](int64_t, int64_t, int64_t k) { return float(k); });
}

// R − |p − c| on 48³, c the box centre: the sphere of radius R is its 0 iso-surface.
std::shared_ptr<Volume> sphereField(double radius) {
  return test::volumeOf({48, 48, 48}, {0, 0, 0}, {1, 1, 1}, [radius](int64_t i, int64_t j, int64_t k) {
    const double x = double(i) - 23.5, y = double(j) - 23.5, z = double(k) - 23.5;
    return float(radius - std::sqrt(x * x + y * y + z * z));
  });
}

render::FrameResult render(const Scene& s, render::BrickSource& src, int tile = 16, int threads = 2, bool packets = true) {
  render::FrameOptions o;
  o.tileSize = tile;
  o.packets = packets;
  tbb::task_arena arena(threads);
  Result<render::FrameResult> r = Error{};
  arena.execute([&] { r = render::renderFrame(s, src, o); });
  EXPECT_TRUE(r.ok()) << (r.ok() ? "" : r.error().message);
  return r.ok() ? std::move(r).value() : render::FrameResult{};
}

void writeText(const std::string& path, const std::string& text) {
  std::ofstream(path, std::ios::binary) << text;
}

// Each triangle's three corner positions, in file order: what any reader must give back.
std::vector<float> cornerPositions(const TriangleMesh& m) {
  std::vector<float> out;
  for (uint32_t i : m.indices)
    for (int k = 0; k < 3; ++k) out.push_back(m.positions[size_t(i) * 3 + size_t(k)]);
  return out;
}

TEST(MeshIo, BinaryPlyWrittenHereReadsBackThroughAssimp) {
  TriangleMesh m;
  m.positions = {0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0.5f};
  m.normals = {0, 0, 1, 0, 0, 1, 0, 0, 1, 0, 0.6f, 0.8f};
  m.indices = {0, 1, 2, 0, 2, 3};
  const std::string path = test::tempDir() + "/quad.ply";
  ASSERT_TRUE(writePly(path, m, "a test quad").ok());
  auto r = readMesh(path, "quad.ply");
  ASSERT_TRUE(r.ok()) << r.error().message;
  EXPECT_EQ(r->triangleCount(), 2u);
  EXPECT_EQ(cornerPositions(*r), cornerPositions(m));
  ASSERT_EQ(r->normals.size(), r->positions.size());
  // The normal of the last vertex, wherever the reader put it.
  bool found = false;
  for (size_t v = 0; v < r->vertexCount(); ++v)
    if (r->positions[v * 3 + 2] == 0.5f)
      found = std::abs(r->normals[v * 3 + 1] - 0.6f) < 1e-6f && std::abs(r->normals[v * 3 + 2] - 0.8f) < 1e-6f;
  EXPECT_TRUE(found);
}

TEST(MeshIo, AsciiPlyAndObjWithAQuadAreTriangulated) {
  const std::string dir = test::tempDir();
  writeText(dir + "/q.ply",
            "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n2 0 0\n2 2 0\n0 2 0\n4 0 1 2 3\n");
  writeText(dir + "/q.obj", "# a quad and a line\nv 0 0 0\nv 2 0 0\nv 2 2 0\nv 0 2 0\nf 1 2 3 4\nl 1 3\n");
  for (const char* name : {"q.ply", "q.obj"}) {
    auto r = readMesh(dir + "/" + name, name);
    ASSERT_TRUE(r.ok()) << name << ": " << r.error().message;
    EXPECT_EQ(r->triangleCount(), 2u) << name;
    double area = 0;
    for (size_t t = 0; t < r->triangleCount(); ++t) {
      const float* a = &r->positions[size_t(r->indices[t * 3]) * 3];
      const float* b = &r->positions[size_t(r->indices[t * 3 + 1]) * 3];
      const float* c = &r->positions[size_t(r->indices[t * 3 + 2]) * 3];
      area += 0.5 * std::abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]));
    }
    EXPECT_DOUBLE_EQ(area, 4.0) << name;
  }
}

TEST(MeshIo, BadFilesAreErrorsNamingTheLabelNotThePath) {
  const std::string dir = test::tempDir();
  auto missing = readMesh(dir + "/nothing.ply", "surfaces[0] 'nothing.ply'");
  ASSERT_FALSE(missing.ok());
  EXPECT_NE(missing.error().message.find("nothing.ply"), std::string::npos);
  EXPECT_EQ(missing.error().message.find(dir), std::string::npos) << missing.error().message;
  writeText(dir + "/junk.ply", "ply\nthis is not a ply header\n");
  auto junk = readMesh(dir + "/junk.ply", "junk.ply");
  ASSERT_FALSE(junk.ok());
  EXPECT_EQ(junk.error().message.find(dir), std::string::npos) << junk.error().message;
  auto stl = readMesh(dir + "/x.stl", "x.stl");
  ASSERT_FALSE(stl.ok());
  EXPECT_NE(stl.error().message.find("PLY or OBJ"), std::string::npos);
  writeText(dir + "/lines.obj", "v 0 0 0\nv 1 0 0\nl 1 2\n");
  auto lines = readMesh(dir + "/lines.obj", "lines.obj");
  ASSERT_FALSE(lines.ok());
}

TEST(SceneSurfaces, KeysAndErrorsNameTheirPath) {
  const std::string base = R"({"volume": {"path": "procedural:sphere"}, "camera": {"eye": [0,0,5], "lookAt": [0,0,0]}, "render": {"mode": "iso", "iso": {"values": [0.5]}}, "surfaces": )";
  auto ok = parseScene(base + R"([{"path": "m.ply", "color": [1, 0, 0], "opacity": 0.5,
      "transform": [2,0,0,1, 0,2,0,0, 0,0,2,0, 0,0,0,1]}, {"vertices": [[0,0,0],[1,0,0],[0,1,0]], "triangles": [[0,1,2]]}]})",
                       "/data/scenes");
  ASSERT_TRUE(ok.ok()) << ok.error().message;
  ASSERT_EQ(ok->surfaces.size(), 2u);
  EXPECT_EQ(ok->surfaces[0].path, "/data/scenes/m.ply");
  EXPECT_TRUE(ok->surfaces[0].hasTransform);
  EXPECT_EQ(ok->surfaces[0].transform[3], 1.0);
  EXPECT_EQ(ok->surfaces[1].triangles, (std::vector<uint32_t>{0, 1, 2}));
  EXPECT_EQ(ok->surfaces[1].opacity, 1.0f);
  struct Bad {
    const char* json;
    const char* message;
  } bad[] = {
      {R"([{"path": "m.stl"}])", "surfaces[0].path: 'm.stl' is not a PLY or OBJ file"},
      {R"([{"path": "m.ply", "vertices": [[0,0,0]]}])", "surfaces[0]: give one of path, vertices and triangles, points, or curves"},
      {R"([{"vertices": [[0,0,0],[1,0,0],[0,1,0]], "triangles": [[0,1,3]]}])", "surfaces[0].triangles[0][2]: must be in [0, 2]"},
      {R"([{"vertices": [[0,0,0],[1,0,0],[0,1,0]]}])", "missing required key 'surfaces[0].triangles'"},
      {R"([{"path": "m.ply", "transform": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,1,1]}])", "surfaces[0].transform: must be affine"},
      {R"([{"path": "m.ply", "transform": [1,0,0,0, 0,1,0,0, 0,0,0,0, 0,0,0,1]}])", "surfaces[0].transform: must be invertible"},
      {R"([{"path": "m.ply", "colour": [1,0,0]}])", "unknown key 'surfaces[0].colour'"},
      {R"([{"path": "m.ply", "opacity": 2}])", "surfaces[0].opacity: must be in [0, 1]"},
  };
  for (const Bad& b : bad) {
    auto r = parseScene(base + b.json + "}", "");
    ASSERT_FALSE(r.ok()) << b.json;
    EXPECT_NE(r.error().message.find(b.message), std::string::npos) << r.error().message;
  }
}

// The device and BVH are made only for a scene with surfaces, once per mesh set: camera moves,
// colours and opacities reuse it; another transform builds again. (One test process per test:
// the library is the process's.)
TEST(Surfaces, TheDeviceIsBuiltOnlyForSurfacesAndOncePerMeshSet) {
  auto vol = rampZ();
  render::InMemoryBrickSource src(vol);
  render::SurfaceLibrary& lib = render::SurfaceLibrary::instance();
  Scene s = topView(RenderMode::kIso);
  s.iso = {IsoSurfaceDesc{20.0}};
  render(s, src);
  EXPECT_FALSE(lib.deviceCreated()) << "a volume-only scene made an Embree device";
  s.surfaces = {quadAt(30.0, {1, 0, 0}, 1.0f)};
  const auto first = render(s, src);
  EXPECT_TRUE(lib.deviceCreated());
  EXPECT_EQ(lib.builds(), 1);
  EXPECT_NE(first.surfaces.find("embree: 1 surface(s), 2 triangles"), std::string::npos) << first.surfaces;
  s.camera.eye.x += 3.0;
  s.surfaces[0].color = {0, 1, 0};
  s.surfaces[0].opacity = 0.5f;
  render(s, src);
  EXPECT_EQ(lib.builds(), 1) << "a camera move or a colour change rebuilt the BVH";
  s.surfaces[0].hasTransform = true;
  s.surfaces[0].transform[11] = 1.0;  // z + 1
  render(s, src);
  EXPECT_EQ(lib.builds(), 2);
  // Two sessions' mesh sets in turn (the set before the transform, this one): both are kept.
  Scene other = s;
  other.surfaces[0].hasTransform = false;
  for (int i = 0; i < 3; ++i) {
    render(other, src);
    render(s, src);
  }
  EXPECT_EQ(lib.builds(), 2) << "switching between two mesh sets rebuilt them";
}

// An opaque quad ends every mode's ray at its depth: in front it is the pixel (shaded by the
// headlight, Z its depth), in the middle of the volume only what lies in front of it counts.
TEST(Surfaces, AnOpaqueSurfaceEndsEveryModeAtItsDepth) {
  auto vol = rampZ();
  render::InMemoryBrickSource src(vol);
  const Vec3f red{0.8f, 0.1f, 0.1f};
  const Vec3f shaded = render::shade(red, {0, 0, 1}, {0, 0, -1});
  for (const char* mode : {"iso", "dvr", "mip", "minip", "xray"}) {
    Scene s = topView(test::modeNamed(mode));
    s.iso = {IsoSurfaceDesc{20.0}};
    s.transferFunction.given = true;
    s.transferFunction.colormap = "viridis";
    s.transferFunction.opacity = {{0.0, 0.5f}, {47.0, 0.5f}};
    s.xray.muScale = 0.05;
    s.surfaces = {quadAt(60.0, red, 1.0f)};  // above the volume: in front of everything
    const auto r = render(s, src);
    const float* p = r.image.pixel(16, 16);
    EXPECT_FLOAT_EQ(p[0], shaded.x) << mode;
    EXPECT_FLOAT_EQ(p[1], shaded.y) << mode;
    EXPECT_FLOAT_EQ(p[3], 1.0f) << mode;
    EXPECT_FLOAT_EQ(r.image.depthAt(16, 16), 40.0f) << mode;  // t = 100 − 60
  }
  // Iso: the surface at z = 20 lies behind a quad at z = 30 (seen from above), the one at
  // z = 40 in front of it.
  for (double iso : {20.0, 40.0}) {
    Scene s = topView(RenderMode::kIso);
    s.iso = {IsoSurfaceDesc{iso}};
    s.surfaces = {quadAt(30.0, red, 1.0f)};
    const auto r = render(s, src);
    EXPECT_NEAR(r.image.depthAt(16, 16), iso < 30 ? 70.0 : 100.0 - iso, 1e-4) << iso;
  }
  // MIP of z seen from above: the maximum of what lies in front of z = 30.
  {
    Scene s = topView(RenderMode::kMinIp);
    s.transferFunction.given = true;
    s.transferFunction.colormap = "viridis";
    const auto without = render(s, src);
    s.surfaces = {quadAt(30.0, red, 1.0f)};
    const auto with = render(s, src);
    EXPECT_NEAR(without.image.value[16 * 32 + 16], 0.0, 0.5);
    EXPECT_NEAR(with.image.value[16 * 32 + 16], 30.0, 0.5) << "minip looked behind the surface";
  }
  // X-ray: ∫μ stops at the surface: μ = 0.05·z from z = 47 down to 30 against down to 0.
  {
    Scene s = topView(RenderMode::kXray);
    s.xray.muScale = 0.05;
    const auto without = render(s, src);
    s.surfaces = {quadAt(30.0, red, 1.0f)};
    const auto with = render(s, src);
    const double full = 0.05 * (47.0 * 47.0) / 2.0, front = 0.05 * (47.0 * 47.0 - 30.0 * 30.0) / 2.0;
    EXPECT_NEAR(without.image.value[16 * 32 + 16], full, 0.01 * full);
    EXPECT_NEAR(with.image.value[16 * 32 + 16], front, 0.01 * front);
  }
}

// Transparent surfaces are layers composited front to back with each other and the volume;
// Z is the nearest opaque hit. Outside the quads the frame is the frame without them, bit for bit.
TEST(Surfaces, TransparentSurfacesAreLayersInDepthOrder) {
  auto vol = rampZ();
  render::InMemoryBrickSource src(vol);
  const Vec3f a{0.9f, 0.2f, 0.1f}, b{0.1f, 0.8f, 0.2f}, c{0.2f, 0.3f, 0.9f};
  Scene s = topView(RenderMode::kIso);
  s.iso = {IsoSurfaceDesc{1000.0}};  // no iso hit: the layers alone
  // Given out of order: the layers sort by depth.
  s.surfaces = {quadAt(30.0, c, 1.0f), quadAt(50.0, a, 0.5f), quadAt(40.0, b, 0.25f)};
  const auto r = render(s, src);
  const Vec3d n{0, 0, 1}, dir{0, 0, -1};
  render::RayAccumulator acc;
  acc.composite(render::shade(a, n, dir), 0.5f);
  acc.composite(render::shade(b, n, dir), 0.25f);
  acc.composite(render::shade(c, n, dir), 1.0f);
  const float* p = r.image.pixel(10, 20);
  EXPECT_FLOAT_EQ(p[0], acc.color.x);
  EXPECT_FLOAT_EQ(p[1], acc.color.y);
  EXPECT_FLOAT_EQ(p[2], acc.color.z);
  EXPECT_FLOAT_EQ(r.image.depthAt(10, 20), 70.0f) << "Z is the opaque quad's, not the transparent ones'";

  // DVR with a transparent quad that covers half the image: the other half is the frame
  // without surfaces, bit for bit; the covered half differs.
  Scene d = topView(RenderMode::kDvr);
  d.transferFunction.given = true;
  d.transferFunction.colormap = "viridis";
  d.transferFunction.opacity = {{0.0, 0.02f}, {47.0, 0.1f}};
  const auto plain = render(d, src);
  SurfaceDesc half = quadAt(35.0, b, 0.4f);
  half.vertices = {-10, -10, 35, 24, -10, 35, 24, 70, 35, -10, 70, 35};  // x < 24
  d.surfaces = {half};
  const auto layered = render(d, src);
  int same = 0, differ = 0;
  for (int y = 0; y < 32; ++y)
    for (int x = 0; x < 32; ++x) {
      const bool covered = x < 15;  // pixel centres x < 24 − 0.5·30/32·…: well inside
      const bool uncovered = x > 17;
      const bool eq = std::equal(plain.image.pixel(x, y), plain.image.pixel(x, y) + 4, layered.image.pixel(x, y));
      if (uncovered) same += eq;
      if (covered) differ += !eq;
      if (uncovered) EXPECT_TRUE(eq) << x << "," << y;
    }
  EXPECT_GT(same, 0);
  EXPECT_EQ(differ, 15 * 32);
}

// The same pixels for any tile size and thread count, and after the BVH is built again.
TEST(Surfaces, BitIdenticalAcrossTilesThreadsAndRebuilds) {
  auto vol = sphereField(14.0);
  render::InMemoryBrickSource src(vol);
  auto mesh = render::extractIsoSurface(src, 0, 4.0);
  ASSERT_TRUE(mesh.ok()) << mesh.error().message;
  const std::string path = test::tempDir() + "/inner.ply";
  ASSERT_TRUE(writePly(path, *mesh).ok());
  for (const char* mode : {"iso", "dvr"}) {
    Scene s = test::perspectiveView(vol->info(), mode, 48);
    s.iso = {IsoSurfaceDesc{0.0, {0.9f, 0.9f, 0.9f}, 0.5f}};
    s.transferFunction.given = true;
    s.transferFunction.colormap = "viridis";
    s.transferFunction.opacity = {{-20.0, 0.0f}, {0.0, 0.3f}, {14.0, 0.3f}};
    SurfaceDesc inner;
    inner.path = path;
    inner.color = {0.9f, 0.4f, 0.2f};
    SurfaceDesc veil = quadAt(23.5, {0.2f, 0.4f, 0.9f}, 0.3f);
    s.surfaces = {inner, veil};
    const auto a = render(s, src, 16, 2);
    test::expectNonTrivial(a.image, mode);
    const auto b = render(s, src, 5, 1);
    test::expectSameImage(b.image, a.image, std::string(mode) + ": tile 5, one thread");
    // Enough other mesh sets in between that this one is dropped (the library keeps 4): the
    // same one again is a new build of the same input.
    const int builds = render::SurfaceLibrary::instance().builds();
    for (int k = 0; k < 4; ++k) {
      Scene other = s;
      other.surfaces = {quadAt(20.0 + k, {0.2f, 0.4f, 0.9f}, 0.3f)};
      render(other, src);
    }
    const auto c = render(s, src, 64, 2);
    EXPECT_EQ(render::SurfaceLibrary::instance().builds(), builds + 5);
    test::expectSameImage(c.image, a.image, std::string(mode) + ": BVH built again");
  }
}

// Spheres (points with radii) and round curves (polylines): Embree's own primitives, at their
// analytic depths; a transparent sphere is two layers (its near and far side).
TEST(Surfaces, SpheresAndRoundCurvesAreSurfacesToo) {
  auto parsed = parseScene(R"({"volume": {"path": "procedural:sphere"}, "camera": {"eye": [0,0,5], "lookAt": [0,0,0]},
      "render": {"mode": "iso", "iso": {"values": [0.5]}},
      "surfaces": [{"points": [[0,0,0], [1,0,0,0.25]], "radius": 0.5}, {"curves": [[[0,0,0],[1,0,0],[1,1,0]]], "radius": 0.1}]})",
                           "");
  ASSERT_TRUE(parsed.ok()) << parsed.error().message;
  EXPECT_EQ(parsed->surfaces[0].kind, SurfaceDesc::Kind::kSpheres);
  EXPECT_EQ(parsed->surfaces[0].points, (std::vector<float>{0, 0, 0, 0.5f, 1, 0, 0, 0.25f}));
  EXPECT_EQ(parsed->surfaces[1].segments, (std::vector<uint32_t>{0, 1}));
  EXPECT_EQ(parsed->surfaces[1].segmentFlags, (std::vector<uint8_t>{2, 1}));  // the joint has one cap
  auto noRadius = parseScene(R"({"volume": {"path": "procedural:sphere"}, "camera": {"eye": [0,0,5], "lookAt": [0,0,0]},
      "render": {"mode": "iso", "iso": {"values": [0.5]}}, "surfaces": [{"points": [[0,0,0]]}]})", "");
  ASSERT_FALSE(noRadius.ok());
  EXPECT_NE(noRadius.error().message.find("surfaces[0].points[0]: no radius"), std::string::npos) << noRadius.error().message;

  auto vol = rampZ();
  render::InMemoryBrickSource src(vol);
  Scene sc = topView(RenderMode::kIso, 33);  // pixel 16 looks down the middle, x = y = 24
  sc.iso = {IsoSurfaceDesc{1000.0}};
  SurfaceDesc ball;
  ball.kind = SurfaceDesc::Kind::kSpheres;
  ball.points = {24, 24, 30, 5};
  ball.color = {0.8f, 0.3f, 0.2f};
  SurfaceDesc line;
  line.kind = SurfaceDesc::Kind::kCurves;
  line.points = {-10, 20, 40, 1.5f, 70, 20, 40, 1.5f};
  line.segments = {0};
  line.segmentFlags = {0};
  sc.surfaces = {ball, line};
  const auto r = render(sc, src);
  EXPECT_NEAR(r.image.depthAt(16, 16), 100.0 - 35.0, 1e-3) << "the sphere's top";
  const Vec3f top = render::shade(ball.color, {0, 0, 1}, {0, 0, -1});
  EXPECT_NEAR(r.image.pixel(16, 16)[0], top.x, 1e-4);
  // The curve along x at y = 20 (pixel row 16 + 4·33/30 ≈ 20.4), z = 40, radius 1.5: its top at 41.5.
  const int row = 16 + int(std::lround(4.0 * 33.0 / 30.0));
  EXPECT_NEAR(r.image.depthAt(3, row), 100.0 - 40.0 - std::sqrt(1.5 * 1.5 - std::pow((16.0 - row + 0.0) * 30.0 / 33.0 + 4.0, 2)),
              0.05);
  // Transparent: the near and the far side of the sphere, both facing the ray.
  sc.surfaces = {ball};
  sc.surfaces[0].opacity = 0.5f;
  const auto t = render(sc, src);
  EXPECT_NEAR(t.image.pixel(16, 16)[0], 0.5f * top.x + 0.25f * top.x, 1e-4);
  EXPECT_TRUE(std::isinf(t.image.depthAt(16, 16))) << "transparent layers set no depth";
}

// Opaque surfaces alone keep DVR's SIMD stream (each ray up to its hit, then the surface):
// the same pixels as one ray at a time, for any tile size.
TEST(Surfaces, OpaqueSurfacesKeepTheDvrPacketsWithTheSamePixels) {
  auto vol = sphereField(14.0);
  render::InMemoryBrickSource src(vol);
  auto mesh = render::extractIsoSurface(src, 0, 6.0);
  ASSERT_TRUE(mesh.ok()) << mesh.error().message;
  Scene s = test::perspectiveView(vol->info(), RenderMode::kDvr, 64);
  s.shading = false;
  s.transferFunction.given = true;
  s.transferFunction.colormap = "viridis";
  s.transferFunction.opacity = {{-20.0, 0.0f}, {0.0, 0.05f}, {14.0, 0.2f}};
  SurfaceDesc core;
  core.vertices = mesh->positions;
  core.triangles = mesh->indices;
  core.color = {0.9f, 0.4f, 0.2f};
  s.surfaces = {core, quadAt(10.0, {0.3f, 0.3f, 0.8f}, 1.0f)};
  const auto stream = render(s, src, 16, 2, true);
  test::expectNonTrivial(stream.image, "dvr with opaque surfaces");
  const auto single = render(s, src, 16, 2, false);
  test::expectSameImage(stream.image, single.image, "packets against one ray at a time");
  const auto tiled = render(s, src, 7, 1, true);
  test::expectSameImage(tiled.image, single.image, "tile 7, one thread");
}

// The extracted mesh: vertices on the trilinear surface, closed and consistently wound, its
// normals facing lower values; rendered with Embree its depths match the ray-cast iso-surface
// within the mesh's own interpolation error (a triangle is the chord of a curved cell patch).
TEST(Extract, TheMeshIsTheRayCastIsoSurfaceWithinItsInterpolationError) {
  const double radius = 15.0;
  auto vol = sphereField(radius);
  render::InMemoryBrickSource src(vol);
  render::ExtractStats st;
  auto mesh = render::extractIsoSurface(src, 0, 0.0, &st);
  ASSERT_TRUE(mesh.ok()) << mesh.error().message;
  EXPECT_GT(mesh->triangleCount(), 2000u);
  EXPECT_LT(st.leavesVisited, st.leavesTotal);
  // On the surface: the trilinear field at each vertex (on a cell edge) is the value.
  const Volume& v = *vol;
  double worstValue = 0;
  for (size_t i = 0; i < mesh->vertexCount(); ++i) {
    const float* p = &mesh->positions[i * 3];
    const int64_t x = int64_t(std::floor(p[0])), y = int64_t(std::floor(p[1])), z = int64_t(std::floor(p[2]));
    const double fx = p[0] - double(x), fy = p[1] - double(y), fz = p[2] - double(z);
    auto at = [&](int64_t a, int64_t b, int64_t c) { return double(v.at(0, std::min<int64_t>(a, 47), std::min<int64_t>(b, 47), std::min<int64_t>(c, 47))); };
    double f = 0;
    for (int c = 0; c < 8; ++c)
      f += at(x + (c & 1), y + (c >> 1 & 1), z + (c >> 2 & 1)) * ((c & 1) ? fx : 1 - fx) * ((c & 2) ? fy : 1 - fy) *
           ((c & 4) ? fz : 1 - fz);
    worstValue = std::max(worstValue, std::abs(f));
  }
  EXPECT_LT(worstValue, 1e-5);
  // Closed and oriented: every directed edge once, its reverse once.
  std::map<std::pair<uint32_t, uint32_t>, int> directed;
  for (size_t t = 0; t < mesh->triangleCount(); ++t)
    for (int k = 0; k < 3; ++k) ++directed[{mesh->indices[t * 3 + size_t(k)], mesh->indices[t * 3 + size_t(k + 1) % 3]}];
  int bad = 0;
  for (const auto& [e, n] : directed) bad += n != 1 || directed.count({e.second, e.first}) != 1;
  EXPECT_EQ(bad, 0) << "edges not shared by exactly two consistently wound triangles";
  // Winding and normals agree, and both point outward (to lower values: away from the centre).
  int agree = 0, outward = 0;
  for (size_t t = 0; t < mesh->triangleCount(); ++t) {
    const float* a = &mesh->positions[size_t(mesh->indices[t * 3]) * 3];
    const float* b = &mesh->positions[size_t(mesh->indices[t * 3 + 1]) * 3];
    const float* c = &mesh->positions[size_t(mesh->indices[t * 3 + 2]) * 3];
    const Vec3d e1{b[0] - a[0], b[1] - a[1], b[2] - a[2]}, e2{c[0] - a[0], c[1] - a[1], c[2] - a[2]};
    const Vec3d ng = cross(e1, e2);
    const float* n = &mesh->normals[size_t(mesh->indices[t * 3]) * 3];
    agree += dot(ng, Vec3d{n[0], n[1], n[2]}) > 0.0;
    outward += dot(ng, Vec3d{a[0] - 23.5, a[1] - 23.5, a[2] - 23.5}) > 0.0;
  }
  EXPECT_GE(agree, int(mesh->triangleCount() * 99 / 100));
  EXPECT_EQ(outward, int(mesh->triangleCount()));

  // Depths: the ray-cast surface (cardano) against the mesh through Embree, same views.
  const std::string path = test::tempDir() + "/sphere.ply";
  ASSERT_TRUE(writePly(path, *mesh).ok());
  std::vector<double> diff;
  int onlyOne = 0, both = 0;
  for (int view = 0; view < 3; ++view) {
    Scene s = test::perspectiveView(vol->info(), RenderMode::kIso, 96);
    s.camera = orbitCamera(s.camera, view, 7);
    s.isoMethod = IsoMethod::kCardano;
    s.iso = {IsoSurfaceDesc{0.0}};
    const auto cast = render(s, src);
    s.iso = {IsoSurfaceDesc{1000.0}};
    SurfaceDesc m;
    m.path = path;
    s.surfaces = {m};
    const auto meshed = render(s, src);
    for (int i = 0; i < 96 * 96; ++i) {
      const float za = cast.image.depth[size_t(i)], zb = meshed.image.depth[size_t(i)];
      if (std::isfinite(za) && std::isfinite(zb)) {
        diff.push_back(std::abs(double(za) - double(zb)));
        ++both;
      } else if (std::isfinite(za) != std::isfinite(zb)) {
        ++onlyOne;
      }
    }
  }
  ASSERT_GT(both, 3000);
  std::sort(diff.begin(), diff.end());
  const double median = diff[diff.size() / 2], p99 = diff[diff.size() * 99 / 100], worst = diff.back();
  // A chord across a cell of a sphere of radius R (cells) lies at most about d²/(8R) inside
  // it, d ≤ √3 the cell's diagonal; seen obliquely a depth difference is that over the cosine.
  const double chord = 3.0 / (8.0 * radius);
  std::printf("extract vs ray-cast depth (cells): median %.2e, p99 %.2e, max %.2e; chord bound %.3f; "
              "%d of %d pixels hit by one only\n", median, p99, worst, chord, onlyOne, both + onlyOne);
  EXPECT_LT(median, chord);
  EXPECT_LT(p99, 4 * chord);
  EXPECT_LT(onlyOne, (both + onlyOne) / 100) << "silhouettes differ by more than 1% of the hit pixels";
}

}  // namespace

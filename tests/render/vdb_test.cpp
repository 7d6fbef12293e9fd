// OpenVDB grids read in place (worker/render/vdb_brick_source.h): the same volume, grid and
// frames as the store ingest densifies from the same file, bit for bit, on the real VDB files
// (a fog volume and two level sets), and voxel memory that follows the bricks rays read, not
// the grid's box.
#include <gtest/gtest.h>
#include <openvdb/openvdb.h>
#include <tbb/task_arena.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <string>

#include "common/image_io.h"
#include "common/vdb_volume.h"
#include "dataserver/ingest.h"
#include "dataserver/vdb_source.h"
#include "tests/support/process.h"
#include "tests/support/test_support.h"
#include "worker/render/open_source.h"
#include "worker/render/renderer.h"
#include "worker/render/store_brick_source.h"
#include "worker/render/vdb_brick_source.h"

namespace {

using namespace brickray;

render::FrameResult renderOn(const Scene& s, render::BrickSource& src) {
  tbb::task_arena arena(2);
  Result<render::FrameResult> r = Error{};
  arena.execute([&] { r = render::renderFrame(s, src, {}); });
  EXPECT_TRUE(r.ok()) << (r.ok() ? "" : r.error().message);
  return r.ok() ? std::move(r).value() : render::FrameResult{};
}

// Scenes over a volume's value range: an iso-surface at `iso`, DVR with a ramp over the
// range, MIP through a colour map.
std::vector<std::pair<std::string, Scene>> scenesOf(const VolumeInfo& info, double lo, double hi, double iso) {
  std::vector<std::pair<std::string, Scene>> out;
  Scene s = test::perspectiveView(info, RenderMode::kIso, 64);
  s.iso = {IsoSurfaceDesc{iso}};
  out.emplace_back("iso", s);
  s.isoMethod = IsoMethod::kCardano;
  out.emplace_back("iso cardano", s);
  Scene d = test::perspectiveView(info, RenderMode::kDvr, 64);
  d.transferFunction.given = true;
  d.transferFunction.colormap = "viridis";
  d.transferFunction.opacity = {{lo, 0.0f}, {lo + 0.25 * (hi - lo), 0.05f}, {hi, 0.5f}};
  out.emplace_back("dvr", d);
  Scene m = test::perspectiveView(info, RenderMode::kMip, 64);
  m.transferFunction.given = true;
  m.transferFunction.colormap = "viridis";
  out.emplace_back("mip", m);
  return out;
}

class VdbInPlace : public ::testing::TestWithParam<const char*> {};

bool levelSetFile(const std::string& name) { return name.find("levelset") != std::string::npos; }

TEST_P(VdbInPlace, RendersAsItsDensifiedStoreBitForBit) {
  BRICKRAY_REQUIRE_DATA();
  const std::string path = test::dataPath(GetParam());
  auto slabs = ingest::vdbSource(path);
  ASSERT_TRUE(slabs.ok()) << slabs.error().toString();
  const std::string store = test::tempDir() + "/vdb.zarr";
  ingest::Options o;
  o.brick = 32;
  o.levels = 1;
  auto sum = ingest::ingest({slabs->get()}, store, o);
  ASSERT_TRUE(sum.ok()) << sum.error().toString();
  // Ingest keeps the sparsity: chunks of background only are left out (the smoke's box is
  // mostly empty; a level set's narrow band crosses each of its chunks).
  std::printf("%s: %lld chunks written, %lld of background left out\n", GetParam(), (long long)sum->chunks,
              (long long)sum->chunksLeftOut);
  if (!levelSetFile(GetParam())) EXPECT_GT(sum->chunksLeftOut, 0);
  auto dense = render::StoreBrickSource::open(store);
  ASSERT_TRUE(dense.ok()) << dense.error().toString();
  auto sparse = render::VdbBrickSource::open(path);
  ASSERT_TRUE(sparse.ok()) << sparse.error().toString();
  const VolumeInfo& a = (*sparse)->info();
  const VolumeInfo& b = (*dense)->info();
  EXPECT_EQ(a.dims, b.dims);
  EXPECT_EQ(a.origin, b.origin);
  for (int c = 0; c < 3; ++c) EXPECT_EQ(a.axes.column(c), b.axes.column(c));
  double lo, hi, dlo, dhi;
  (*sparse)->valueRange(lo, hi);
  (*dense)->valueRange(dlo, dhi);
  EXPECT_EQ(lo, dlo);
  EXPECT_EQ(hi, dhi);
  EXPECT_EQ((*sparse)->grid(0).serialize(), (*dense)->grid(0).serialize()) << "the min/max grids differ";
  // Level sets: the zero crossing; the fog: a tenth of its range.
  const bool levelSet = levelSetFile(GetParam());
  const double iso = levelSet ? 0.0 : lo + 0.5 * (hi - lo);
  for (auto& [name, scene] : scenesOf(a, lo, hi, iso)) {
    const auto want = renderOn(scene, **dense);
    const auto got = renderOn(scene, **sparse);
    // The smoke's density is a few hundred voxels in a 128x64x64 box: a small image.
    if (levelSet) test::expectNonTrivial(want.image, name + " of the store", 0.02, 4);
    else test::expectNonTrivial(want.image, name + " of the store", 0.001, 2);
    test::expectSameImage(got.image, want.image, std::string(GetParam()) + " " + name + ": in place against the store");
  }
  const double denseBytes = double(a.voxelsPerStep()) * 4.0;
  std::printf("%s: %lldx%lldx%lld box, %lld active voxels, tree %.2f MiB; in place held %.2f MiB of voxels "
              "(%lld bricks, %lld of them uniform rows) against %.2f MiB dense float\n",
              GetParam(), (long long)a.dims.x, (long long)a.dims.y, (long long)a.dims.z,
              (long long)(*sparse)->volume().activeVoxels(), double((*sparse)->volume().treeBytes()) / 1048576.0,
              double((*sparse)->bytesHeld()) / 1048576.0, (long long)(*sparse)->bricksMade(),
              (long long)(*sparse)->uniformBricks(), denseBytes / 1048576.0);
}

// volume.grid names the grid of a file; an unknown one is an error listing the grids.
TEST(VdbInPlaceScene, VolumeGridPicksTheGridByName) {
  BRICKRAY_REQUIRE_DATA();
  const std::string path = test::dataPath("vdb_smoke/smoke.vdb");
  auto scene = parseScene(R"({"volume": {"path": ")" + path + R"(", "grid": "density"}, "camera": {"eye": [300, 0, 0], "lookAt": [0, 0, 32]}, "render": {"mode": "mip"}})", "");
  ASSERT_TRUE(scene.ok()) << scene.error().toString();
  EXPECT_EQ(scene->import.grid, "density");
  auto src = render::openBrickSource(*scene);
  ASSERT_TRUE(src.ok()) << src.error().toString();
  EXPECT_EQ((*src)->info().dims, Vec3l(128, 64, 64));
  scene->import.grid = "temperature";
  auto missing = render::openBrickSource(*scene);
  ASSERT_FALSE(missing.ok());
  EXPECT_NE(missing.error().message.find("no grid named 'temperature' (grids: density"), std::string::npos)
      << missing.error().message;
}

INSTANTIATE_TEST_SUITE_P(RealFiles, VdbInPlace,
                         ::testing::Values("vdb_smoke/smoke.vdb", "vdb_levelset/sphere.vdb", "vdb_levelset/res.vdb"));

// Two balls of radius 24 voxels, `apart` voxels apart along the diagonal, in a .vdb file.
std::string writeBalls(int apart, const std::string& name) {
  openvdb::initialize();
  auto grid = openvdb::FloatGrid::create(0.0f);
  grid->setName("density");
  auto acc = grid->getAccessor();
  for (int c = 0; c < 2; ++c)
    for (int z = -24; z <= 24; ++z)
      for (int y = -24; y <= 24; ++y)
        for (int x = -24; x <= 24; ++x)
          if (x * x + y * y + z * z <= 24 * 24) acc.setValue(openvdb::Coord(x + apart * c, y + apart * c, z + apart * c), 1.0f);
  const std::string path = test::tempDir() + "/" + name;
  openvdb::io::File(path).write({grid});
  return path;
}

// DVR of the balls at 96²: transparent up to 0.05, so the background's empty space is
// skipped (a ramp starting at the background value would make every leaf's quantised range
// visible).
Scene ballsScene(const VolumeInfo& info) {
  Scene s = test::perspectiveView(info, RenderMode::kDvr, 96);
  s.transferFunction.given = true;
  s.transferFunction.colormap = "viridis";
  s.transferFunction.opacity = {{0.0, 0.0f}, {0.05, 0.0f}, {1.0, 0.8f}};
  return s;
}

// A box no dense copy could hold here: 2097³ voxels (34 GiB as float) around two balls.
// In place it opens without reading the box (the grid's leaves away from the balls are the
// background) and a frame holds a few MiB of voxels.
TEST(VdbInPlace, AHugeSparseBoxOpensAndRendersWithoutItsDenseCopy) {
  const std::string path = writeBalls(2048, "far_balls.vdb");
  auto src = render::VdbBrickSource::open(path);
  ASSERT_TRUE(src.ok()) << src.error().toString();
  const VolumeInfo& info = (*src)->info();
  EXPECT_EQ(info.dims, Vec3l(2097, 2097, 2097));
  const Scene s = ballsScene(info);
  const auto f = renderOn(s, **src);
  int shown = 0;
  for (int i = 0; i < 96 * 96; ++i) shown += std::isfinite(f.image.depth[size_t(i)]);
  EXPECT_LT(f.stats.samplesTaken, 200000) << "rays sampled the empty box";
  EXPECT_GT(shown, 0) << "the balls are not in the frame";
  const double denseBytes = double(info.voxelsPerStep()) * 4.0;
  std::printf("far balls: %lld active voxels in a %lld^3 box (%.1f GiB dense float); opened in %.0f ms "
              "(%lld of %lld grid leaves read), held %.3f MiB of voxels (%lld bricks, %lld uniform), "
              "grid %.1f MiB, tree %.2f MiB, frame %.0f ms\n",
              (long long)(*src)->volume().activeVoxels(), (long long)info.dims.x, denseBytes / 1073741824.0,
              (*src)->gridBuildSeconds() * 1e3, (long long)(*src)->exactLeaves(),
              (long long)(*src)->grid(0).levelDims(0).x * (*src)->grid(0).levelDims(0).y * (*src)->grid(0).levelDims(0).z,
              double((*src)->bytesHeld()) / 1048576.0, (long long)(*src)->bricksMade(),
              (long long)(*src)->uniformBricks(), double((*src)->grid(0).bytes()) / 1048576.0,
              double((*src)->volume().treeBytes()) / 1048576.0, f.renderSeconds * 1e3);
  EXPECT_LT(double((*src)->bytesHeld()), 1e-3 * denseBytes);
  EXPECT_LT((*src)->exactLeaves(), 1200);  // the leaves around two balls of 49³ voxels (529 here)
  // The grid's leaves are blocked: a tenth of the 2 bytes per leaf a dense leaf level takes.
  const Vec3l& leaves = (*src)->grid(0).levelDims(0);
  EXPECT_LT(double((*src)->grid(0).bytes()), 0.1 * 2.0 * double(leaves.x * leaves.y * leaves.z));
}

// Memory follows the active voxels, not the box: the same two balls (115 554 active voxels) in
// a 433³ box and in a 4097³ box (256 GiB as dense float), each rendered in place by a
// `brickray render` process (dvr and iso, 128², a view through the whole box's diagonal),
// measured as the process's peak resident memory. What may grow with the box is what stays
// dense over it, 1/512 of its leaves: about 20 MiB at 4097³, against the 256 MiB a dense leaf
// level alone (2 bytes per 8³ cells) would hold, and the 2.2 GiB this took before the grid's
// leaves, the selector's distances and cell bits and the brick table were blocked.
TEST(VdbInPlace, MemoryFollowsTheActiveVoxelsNotTheBox) {
  const std::string boxes[2] = {writeBalls(384, "near_balls.vdb"), writeBalls(4048, "far4096_balls.vdb")};
  for (const char* mode : {"dvr", "iso"}) {
    long peak[2] = {0, 0};
    for (int i = 0; i < 2; ++i) {
      const std::string name = std::string(mode) + (i ? "_far" : "_near");
      const std::string scene = test::tempDir() + "/" + name + ".json";
      std::string render = std::string(mode) == "dvr"
                               ? R"("render": {"mode": "dvr"}, "transferFunction": {"colormap": "viridis", "opacity": [[0, 0], [0.05, 0], [1, 0.8]]})"
                               : R"("render": {"mode": "iso", "iso": {"values": [0.5]}})";
      std::FILE* f = std::fopen(scene.c_str(), "w");
      ASSERT_NE(f, nullptr);
      std::fprintf(f,
                   R"({"volume": {"path": "%s"}, "image": {"width": 128, "height": 128},
                       "camera": {"type": "perspective", "eye": [-130, -100, -75], "lookAt": [0, 0, 0], "up": [0, 0, 1], "fovy": 35},
                       %s})",
                   boxes[i].c_str(), render.c_str());
      std::fclose(f);
      const std::string png = test::tempDir() + "/" + name + ".png";
      test::Process p(test::binaryPath("brickray"), {"render", scene, "-o", png, "--stats"},
                      test::tempDir() + "/" + name + ".log");
      ASSERT_EQ(p.wait(std::chrono::seconds(300)), 0) << p.output();
      EXPECT_NE(p.output().find(i ? "4097x4097x4097" : "433x433x433"), std::string::npos) << p.output();
      peak[i] = p.peakResidentKiB();
      auto image = readImage(png);
      ASSERT_TRUE(image.ok()) << image.error().toString();
      test::expectNonTrivial(*image, name, 0.05, 4);
    }
    std::printf("%s in place, peak resident memory: %.1f MiB in the 433^3 box, %.1f MiB in the 4097^3 box (+%.1f MiB)\n",
                mode, peak[0] / 1024.0, peak[1] / 1024.0, (peak[1] - peak[0]) / 1024.0);
    ASSERT_GT(peak[0], 0);
    EXPECT_LT(peak[1] - peak[0], 64L * 1024) << mode << ": memory grew with the box";
  }
}

// A sparse grid in a large box: two balls of radius 24 voxels, 384 voxels apart. Rendering it in place holds
// the bricks the rays read, a small share of the dense box.
TEST(VdbInPlace, SparseGridHoldsTheBricksRaysReadNotTheBox) {
  const std::string path = writeBalls(384, "balls.vdb");
  auto src = render::VdbBrickSource::open(path);
  ASSERT_TRUE(src.ok()) << src.error().toString();
  const VolumeInfo& info = (*src)->info();
  EXPECT_EQ(info.dims, Vec3l(433, 433, 433));
  const Scene s = ballsScene(info);
  const auto f = renderOn(s, **src);
  test::expectNonTrivial(f.image, "the balls", 0.005, 4);  // two balls far off: a small image
  const double denseBytes = double(info.voxelsPerStep()) * 4.0;
  std::printf("sparse balls: %lld active voxels in a %lld^3 box (%.1f MiB dense float); in place held %.3f MiB "
              "(%lld bricks, %lld uniform), tree %.3f MiB, grid %.3f MiB\n",
              (long long)(*src)->volume().activeVoxels(), (long long)info.dims.x, denseBytes / 1048576.0,
              double((*src)->bytesHeld()) / 1048576.0, (long long)(*src)->bricksMade(), (long long)(*src)->uniformBricks(),
              double((*src)->volume().treeBytes()) / 1048576.0, double((*src)->grid(0).bytes()) / 1048576.0);
  EXPECT_LT(double((*src)->bytesHeld()), 0.01 * denseBytes);

  // Its store: only the chunks the balls touch are written; the frame is the same.
  auto slabs = ingest::vdbSource(path);
  ASSERT_TRUE(slabs.ok()) << slabs.error().toString();
  const std::string store = test::tempDir() + "/balls.zarr";
  ingest::Options o;
  o.brick = 32;
  auto sum = ingest::ingest({slabs->get()}, store, o);
  ASSERT_TRUE(sum.ok()) << sum.error().toString();
  const int64_t all = 14 * 14 * 14;  // 433 voxels: 14 chunks of 32 per axis
  std::printf("balls store: %lld of %lld chunks written, %.3f MB\n", (long long)sum->chunks, (long long)all,
              double(sum->bytesOut) / 1e6);
  EXPECT_EQ(sum->chunks + sum->chunksLeftOut, all);
  EXPECT_LE(sum->chunks, 32);
  auto dense = render::StoreBrickSource::open(store);
  ASSERT_TRUE(dense.ok()) << dense.error().toString();
  test::expectSameImage(f.image, renderOn(s, **dense).image, "the balls in place against their sparse store");
}

}  // namespace

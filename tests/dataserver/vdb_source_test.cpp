// OpenVDB input: grids written here with OpenVDB (a sparse level set, a double fog grid)
// ingest densified over their active box, inactive voxels at the background value, placed by
// the transform; the grid is chosen by name; errors name the file and the grids.
#include "dataserver/vdb_source.h"

#include <gtest/gtest.h>
#include <openvdb/openvdb.h>
#include <openvdb/tools/LevelSetSphere.h>

#include <cstring>

#include "common/zarr_store.h"
#include "tests/support/test_support.h"

namespace brickray::ingest {
namespace {

TEST(VdbSourceTest, LevelSetAndFogGridsIngestDensified) {
  openvdb::initialize();
  const std::string dir = test::tempDir();
  auto ls = openvdb::tools::createLevelSetSphere<openvdb::FloatGrid>(1.0f, openvdb::Vec3f(0.5f, 0.f, 0.f), 0.1f, 3.0f);
  ls->setName("surface");
  auto fog = openvdb::DoubleGrid::create(0.0);
  fog->setName("density");
  fog->setTransform(openvdb::math::Transform::createLinearTransform(0.5));
  for (int z = 2; z < 9; ++z)
    for (int y = -3; y < 4; ++y)
      for (int x = 0; x < 5; ++x) fog->tree().setValue(openvdb::Coord(x, y, z), 0.01 * (x + 10 * y + 100 * z));
  openvdb::io::File(dir + "/grids.vdb").write({ls, fog});

  auto src = vdbSource(dir + "/grids.vdb");  // the first float/double grid: the level set
  ASSERT_TRUE(src.ok()) << src.error().toString();
  const openvdb::CoordBBox box = ls->evalActiveVoxelBoundingBox();
  EXPECT_EQ((*src)->info().dims, Vec3l(box.dim().x(), box.dim().y(), box.dim().z()));
  EXPECT_EQ((*src)->info().sourceType, VoxelType::kFloat32);
  EXPECT_NEAR((*src)->info().spacing().x, 0.1, 1e-8);  // the grid's voxel size is a float
  Options o;
  o.brick = 16;
  ASSERT_TRUE(ingest({src->get()}, dir + "/ls.zarr", o).ok());
  auto r = zarr::ArrayReader::open(dir + "/ls.zarr");
  ASSERT_TRUE(r.ok());
  auto acc = ls->getConstAccessor();
  int64_t wrong = 0, inside = 0;
  const Vec3l d = (*src)->info().dims;
  std::vector<float> slab(size_t(d.x * d.y * d.z));
  ASSERT_TRUE(zarr::readSlices(*r, 0, 0, d.z, slab.data()).ok());
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        const float want = acc.getValue(box.min().offsetBy(int(x), int(y), int(z)));
        wrong += slab[size_t(x + d.x * (y + d.y * z))] != want;
        inside += want < 0;
      }
  EXPECT_EQ(wrong, 0);
  EXPECT_GT(inside, 0) << "the interior's inactive tiles read as -background";

  auto dens = vdbSource(dir + "/grids.vdb", "density");
  ASSERT_TRUE(dens.ok()) << dens.error().toString();
  EXPECT_EQ((*dens)->info().sourceType, VoxelType::kFloat64);
  EXPECT_EQ((*dens)->info().dims, Vec3l(5, 7, 7));
  EXPECT_EQ((*dens)->info().origin, Vec3d(0.0, -1.5, 1.0));  // index (0, -3, 2) at 0.5 per voxel
  std::vector<double> s((size_t(5 * 7 * 7)));
  ASSERT_TRUE((*dens)->readSlices(0, 0, 7, s.data()).ok());
  EXPECT_DOUBLE_EQ(s[0], 0.01 * (0 - 30 + 200));

  auto missing = vdbSource(dir + "/grids.vdb", "temperature");
  ASSERT_FALSE(missing.ok());
  EXPECT_NE(missing.error().message.find("surface"), std::string::npos) << missing.error().message;
  EXPECT_NE(missing.error().message.find("density"), std::string::npos) << missing.error().message;
  auto notVdb = vdbSource(dir + "/nothing.vdb");
  ASSERT_FALSE(notVdb.ok());
  EXPECT_NE(notVdb.error().message.find("nothing.vdb"), std::string::npos);
}

TEST(VdbSourceTest, RealVdbFilesIngest) {
  BRICKRAY_REQUIRE_DATA();
  for (const char* f : {"vdb_levelset/res.vdb", "vdb_levelset/sphere.vdb", "vdb_smoke/smoke.vdb"}) {
    auto src = vdbSource(test::dataPath(f));
    ASSERT_TRUE(src.ok()) << src.error().toString();
    Options o;
    o.brick = 32;
    auto sum = ingest({src->get()}, test::tempDir() + "/real.zarr", o);
    ASSERT_TRUE(sum.ok()) << f << ": " << sum.error().toString();
    EXPECT_GT(sum->chunks, 0);
  }
}

}  // namespace
}  // namespace brickray::ingest

// Rendering from a Zarr store (StoreBrickSource) gives the pixels rendering the volume in
// memory gives, bit for bit, in every mode and for bricks of 8 to 64; sidecar grids and grids
// computed from the chunks agree; a corrupt chunk is reported, not hidden.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <memory>

#include "common/importer.h"
#include "common/procedural.h"
#include "dataserver/ingest.h"
#include "tests/support/test_support.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/renderer.h"
#include "worker/render/store_brick_source.h"

namespace {

using namespace brickray;
namespace fs = std::filesystem;

Scene viewOf(const VolumeInfo& info, const std::string& mode) {
  Scene s = test::perspectiveView(info, mode, 48);
  s.shading = mode == "iso";
  return s;
}

void compareAllModes(std::shared_ptr<const Volume> vol, int64_t brick, const std::string& name) {
  auto src = ingest::volumeSource(vol);
  ingest::Options o;
  o.brick = brick;
  const std::string store = test::tempDir() + "/" + name + "_" + std::to_string(brick) + ".zarr";
  ASSERT_TRUE(ingest::ingest({src.get()}, store, o).ok());
  auto opened = render::StoreBrickSource::open(store);
  ASSERT_TRUE(opened.ok()) << opened.error().toString();
  render::StoreBrickSource& fromStore = **opened;
  render::InMemoryBrickSource inMemory(vol);
  double lo, hi, slo, shi;
  inMemory.valueRange(lo, hi);
  fromStore.valueRange(slo, shi);
  EXPECT_EQ(lo, slo);
  EXPECT_EQ(hi, shi);
  for (const char* mode : {"iso", "dvr", "mip", "xray"}) {
    Scene s = viewOf(vol->info(), mode);
    s.iso = {{lo + 0.4 * (hi - lo), {0.9f, 0.8f, 0.7f}}};
    s.transferFunction.given = true;
    s.transferFunction.colormap = "viridis";
    s.transferFunction.opacity = {{lo + 0.2 * (hi - lo), 0.0f}, {hi, 0.6f}};
    s.xray.muScale = 1.0 / ((hi - lo) * double(vol->info().dims.z));
    auto a = render::renderFrame(s, inMemory, {});
    auto b = render::renderFrame(s, fromStore, {});
    ASSERT_TRUE(a.ok() && b.ok());
    const std::string what = name + " brick " + std::to_string(brick) + " " + mode;
    // Fuel's jet covers ~3-5% of this 48² view (63 pixels at the iso-value): 2% is still a
    // picture, a blank frame has none.
    test::expectNonTrivial(a->image, what + " in memory", 0.02);
    test::expectSameImage(b->image, a->image, what);
  }
  EXPECT_TRUE(fromStore.error().ok());
  EXPECT_EQ(fromStore.gridsBuilt(), 0) << "the ingested sidecar grid is used";
  // Four frames, each brick assembled from up to 8 chunks: still every chunk decoded once.
  const Vec3l& d = vol->info().dims;
  const int64_t chunks = ((d.x + brick - 1) / brick) * ((d.y + brick - 1) / brick) * ((d.z + brick - 1) / brick);
  EXPECT_GT(fromStore.chunksDecoded(), 0);
  EXPECT_LE(fromStore.chunksDecoded(), chunks);
  // Without the sidecar the grid is computed from the chunks: the same frame.
  fs::remove_all(store + "/minmax");
  auto again = render::StoreBrickSource::open(store);
  ASSERT_TRUE(again.ok());
  Scene s = viewOf(vol->info(), "iso");
  s.iso = {{lo + 0.4 * (hi - lo), {0.9f, 0.8f, 0.7f}}};
  auto a = render::renderFrame(s, inMemory, {});
  auto b = render::renderFrame(s, **again, {});
  ASSERT_TRUE(a.ok() && b.ok());
  test::expectSameImage(b->image, a->image, name + " without sidecar");
  EXPECT_EQ((*again)->gridsBuilt(), 1);
}

TEST(StoreSource, SamePixelsAsInMemoryForEveryModeAndBrickSize) {
  auto ml = std::make_shared<const Volume>(sampleOnUnitCube(marschnerLobbField(), 37));
  for (int64_t brick : {8, 16, 64}) compareAllModes(ml, brick, "ml");
  if (!test::dataDir().empty()) {
    for (const char* f : {"fuel/fuel_64x64x64_uint8.nhdr", "headsq_ct/quarter.nhdr"}) {
      auto v = loadVolume(test::dataPath(f), {});
      ASSERT_TRUE(v.ok());
      compareAllModes(std::make_shared<const Volume>(std::move(v).value()), 32, fs::path(f).stem().string());
    }
  }
}

TEST(StoreSource, CorruptChunkIsReportedAndOddChunksRefused) {
  auto vol = std::make_shared<const Volume>(sampleOnUnitCube(sphereDistanceField({0, 0, 0}), 24));
  auto src = ingest::volumeSource(vol);
  ingest::Options o;
  o.brick = 8;
  const std::string store = test::tempDir() + "/corrupt.zarr";
  ASSERT_TRUE(ingest::ingest({src.get()}, store, o).ok());
  std::ofstream(store + "/c/0/1/1/1", std::ios::binary | std::ios::trunc) << "garbage";
  auto s = render::StoreBrickSource::open(store);
  ASSERT_TRUE(s.ok());
  Scene scene = viewOf(vol->info(), "iso");
  scene.iso = {{0.5, {1, 1, 1}}};
  ASSERT_TRUE(render::renderFrame(scene, **s, {}).ok());
  const Status err = (*s)->error();
  ASSERT_FALSE(err.ok());
  EXPECT_NE(err.error().message.find("c/0/1/1/1"), std::string::npos) << err.error().message;
  // Chunks that are not cubic powers of two cannot be bricks.
  zarr::ArrayMeta m;
  m.shape = {1, 10, 10, 10};
  m.chunkShape = {1, 10, 10, 10};
  const std::string oddPath = test::tempDir() + "/odd.zarr";
  auto w = zarr::ArrayWriter::create(oddPath, m);
  ASSERT_TRUE(w.ok());
  ASSERT_TRUE(w->finish().ok());
  auto odd = render::StoreBrickSource::open(oddPath);
  ASSERT_FALSE(odd.ok());
  EXPECT_NE(odd.error().message.find("power-of-two"), std::string::npos) << odd.error().message;
}

}  // namespace

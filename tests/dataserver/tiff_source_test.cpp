// TIFF input: a multi-page TIFF and a folder of slices, written here with OpenImageIO, ingest
// into stores that read back voxel for voxel; mismatched pages and multi-channel pages are
// named. (Own translation unit: OIIO's headers.)
#include "dataserver/tiff_source.h"

#include <OpenImageIO/imageio.h>
#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <vector>

#include "common/zarr_store.h"
#include "tests/support/test_support.h"

namespace brickray::ingest {
namespace {

namespace fs = std::filesystem;

constexpr int W = 21, H = 13, D = 10;
uint16_t voxel(int x, int y, int z) { return uint16_t(x * 7 + y * 131 + z * 1009); }

std::vector<uint16_t> page(int z) {
  std::vector<uint16_t> p(size_t(W * H));
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) p[size_t(x + W * y)] = voxel(x, y, z);
  return p;
}

void writeMultiPage(const std::string& path) {
  auto out = OIIO::ImageOutput::create(path);
  ASSERT_TRUE(out);
  std::vector<OIIO::ImageSpec> specs(D, OIIO::ImageSpec(W, H, 1, OIIO::TypeDesc::UINT16));
  ASSERT_TRUE(out->open(path, int(specs.size()), specs.data())) << out->geterror();
  for (int z = 0; z < D; ++z) {
    if (z > 0) {
      ASSERT_TRUE(out->open(path, specs[size_t(z)], OIIO::ImageOutput::AppendSubimage)) << out->geterror();
    }
    const auto p = page(z);
    ASSERT_TRUE(out->write_image(OIIO::TypeDesc::UINT16, p.data())) << out->geterror();
  }
  out->close();
}

void writeSlice(const std::string& path, int z, int channels = 1, int width = W) {
  auto out = OIIO::ImageOutput::create(path);
  ASSERT_TRUE(out);
  OIIO::ImageSpec spec(width, H, channels, OIIO::TypeDesc::UINT16);
  ASSERT_TRUE(out->open(path, spec)) << out->geterror();
  std::vector<uint16_t> p(size_t(width * H * channels));
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < width; ++x)
      for (int c = 0; c < channels; ++c) p[size_t((x + width * y) * channels + c)] = voxel(x, y, z);
  ASSERT_TRUE(out->write_image(OIIO::TypeDesc::UINT16, p.data()));
  out->close();
}

void expectStore(const std::string& store) {
  auto r = zarr::ArrayReader::open(store);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  ASSERT_EQ(r->meta().shape, (std::vector<int64_t>{1, D, H, W}));
  ASSERT_EQ(r->meta().dataType, VoxelType::kUInt16);
  auto c = r->readChunk({0, 0, 0, 0});  // brick 32: one chunk holds everything
  ASSERT_TRUE(c.ok());
  int64_t wrong = 0;
  for (int z = 0; z < D; ++z)
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        uint16_t v;
        std::memcpy(&v, c->data() + 2 * size_t(x + 32 * (y + 32 * z)), 2);
        wrong += v != voxel(x, y, z);
      }
  EXPECT_EQ(wrong, 0);
}

TEST(TiffSourceTest, MultiPageAndFolderOfSlicesIngest) {
  const std::string dir = test::tempDir();
  writeMultiPage(dir + "/stack.tif");
  fs::create_directories(dir + "/slices");
  for (int z = 0; z < D; ++z) {
    char name[64];
    std::snprintf(name, sizeof name, "/slices/s%03d.tif", z);
    writeSlice(dir + name, z);
  }
  Options o;
  o.brick = 32;
  for (const std::string& in : {dir + "/stack.tif", dir + "/slices"}) {
    auto src = tiffSource(in);
    ASSERT_TRUE(src.ok()) << src.error().toString();
    EXPECT_EQ((*src)->info().dims, Vec3l(W, H, D));
    const std::string store = dir + "/" + fs::path(in).stem().string() + ".zarr";
    ASSERT_TRUE(ingest({src->get()}, store, o).ok());
    expectStore(store);
  }
}

TEST(TiffSourceTest, BadSlicesAreNamed) {
  const std::string dir = test::tempDir();
  fs::create_directories(dir + "/mixed");
  writeSlice(dir + "/mixed/a.tif", 0);
  writeSlice(dir + "/mixed/b.tif", 1, 1, W + 1);
  auto mixed = tiffSource(dir + "/mixed");
  ASSERT_FALSE(mixed.ok());
  EXPECT_NE(mixed.error().message.find("b.tif"), std::string::npos) << mixed.error().message;
  writeSlice(dir + "/rgb.tif", 0, 3);
  auto rgb = tiffSource(dir + "/rgb.tif");
  ASSERT_FALSE(rgb.ok());
  EXPECT_NE(rgb.error().message.find("3 channels"), std::string::npos) << rgb.error().message;
  EXPECT_EQ(tiffSource(dir + "/none.tif").error().code, ErrorCode::kNotFound);
  fs::create_directories(dir + "/empty");
  EXPECT_FALSE(tiffSource(dir + "/empty").ok());
}

}  // namespace
}  // namespace brickray::ingest

// The multi-level min/max grid: conservative ranges, exact bounds for uint8 data, level
// layout and the memory budget (≤ 0.5% of uint8 voxel bytes).
#include "common/minmax_grid.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "common/importer.h"
#include "tests/support/test_support.h"

namespace {

using brickray::MinMaxGrid;
using brickray::Vec3l;

std::vector<float> randomVolume(const Vec3l& d, bool integers, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-50.0f, 300.0f);
  std::vector<float> v(size_t(d.x * d.y * d.z));
  for (auto& x : v) x = integers ? float(int(u(rng)) & 0xff) : u(rng);
  return v;
}

// True range of the cells covered by node n at a level, over finite voxel values.
std::pair<float, float> bruteRange(const std::vector<float>& v, const Vec3l& d, const MinMaxGrid& g, int level,
                                   const Vec3l& n) {
  float lo = std::numeric_limits<float>::infinity(), hi = -lo;
  // Voxels from the node's first cell to the far corner of its last cell.
  for (int64_t z = g.nodeBoundary(level, 2, n.z); z <= g.nodeBoundary(level, 2, n.z + 1); ++z)
    for (int64_t y = g.nodeBoundary(level, 1, n.y); y <= g.nodeBoundary(level, 1, n.y + 1); ++y)
      for (int64_t x = g.nodeBoundary(level, 0, n.x); x <= g.nodeBoundary(level, 0, n.x + 1); ++x) {
        const float f = v[size_t(x + d.x * (y + d.y * z))];
        if (std::isfinite(f)) {
          lo = std::min(lo, f);
          hi = std::max(hi, f);
        }
      }
  return {lo, hi};
}

void expectConservative(const std::vector<float>& v, const Vec3l& d, bool exact) {
  const MinMaxGrid g = MinMaxGrid::build(v.data(), d);
  ASSERT_GT(g.levelCount(), 0);
  for (int l = 0; l < g.levelCount(); ++l) {
    const Vec3l& ld = g.levelDims(l);
    for (int64_t z = 0; z < ld.z; ++z)
      for (int64_t y = 0; y < ld.y; ++y)
        for (int64_t x = 0; x < ld.x; ++x) {
          const auto [lo, hi] = bruteRange(v, d, g, l, {x, y, z});
          if (lo > hi) continue;  // no finite value
          ASSERT_LE(g.nodeMin(l, {x, y, z}), lo) << "level " << l;
          ASSERT_GE(g.nodeMax(l, {x, y, z}), hi) << "level " << l;
          if (exact && l == 0) {
            ASSERT_EQ(g.nodeMin(l, {x, y, z}), lo);
            ASSERT_EQ(g.nodeMax(l, {x, y, z}), hi);
          }
        }
  }
  const Vec3l& top = g.levelDims(g.levelCount() - 1);
  EXPECT_EQ(top, Vec3l(1, 1, 1));
}

TEST(MinMaxGridTest, RangesAreConservativeForFloatData) { expectConservative(randomVolume({37, 20, 29}, false, 1), {37, 20, 29}, false); }

TEST(MinMaxGridTest, Uint8RangesAreExactAtTheLeaves) {
  // Integer data spanning 0..255 quantises without loss.
  std::vector<float> v = randomVolume({33, 41, 18}, true, 2);
  v[0] = 0.0f;
  v[1] = 255.0f;
  expectConservative(v, {33, 41, 18}, true);
}

TEST(MinMaxGridTest, NonFiniteValuesAreIgnored) {
  const Vec3l d{20, 20, 20};
  std::vector<float> v = randomVolume(d, false, 3);
  v[5] = std::numeric_limits<float>::quiet_NaN();
  v[400] = std::numeric_limits<float>::infinity();
  v[4000] = -std::numeric_limits<float>::infinity();
  expectConservative(v, d, false);
  const MinMaxGrid g = MinMaxGrid::build(v.data(), d);
  EXPECT_TRUE(std::isfinite(g.valueMin()) && std::isfinite(g.valueMax()));
  EXPECT_GE(g.valueMin(), -50.0f);
  EXPECT_LE(g.valueMax(), 300.0f);
}

TEST(MinMaxGridTest, LevelLayout) {
  std::vector<float> v(size_t(256) * 256 * 256, 0.0f);
  const MinMaxGrid g = MinMaxGrid::build(v.data(), {256, 256, 256});
  ASSERT_EQ(g.levelCount(), 3);
  EXPECT_EQ(g.levelDims(0), Vec3l(31, 31, 31));  // 255 cells: 30 leaves of 8, the last of 15
  EXPECT_EQ(g.nodeBoundary(0, 0, 30), 240);
  EXPECT_EQ(g.nodeBoundary(0, 0, 31), 255);
  EXPECT_EQ(g.levelDims(1), Vec3l(4, 4, 4));
  EXPECT_EQ(g.nodeBoundary(1, 1, 3), 192);
  EXPECT_EQ(g.nodeBoundary(1, 1, 4), 255);
  EXPECT_EQ(g.levelDims(2), Vec3l(1, 1, 1));
  EXPECT_EQ(g.nodeCells(0), 8);
  EXPECT_EQ(g.nodeCells(1), 64);

  std::vector<float> one(10, 1.0f);
  EXPECT_EQ(MinMaxGrid::build(one.data(), {10, 1, 1}).levelCount(), 0);  // no cell
  std::vector<float> seven(7 * 7 * 7, 1.0f);  // 6 cells: one leaf of 6
  const MinMaxGrid g7 = MinMaxGrid::build(seven.data(), {7, 7, 7});
  EXPECT_EQ(g7.levelDims(0), Vec3l(1, 1, 1));
  EXPECT_EQ(g7.nodeBoundary(0, 2, 1), 6);
  std::vector<float> two(8, 1.0f);
  const MinMaxGrid g2 = MinMaxGrid::build(two.data(), {2, 2, 2});
  EXPECT_EQ(g2.levelCount(), 1);
  EXPECT_EQ(g2.levelDims(0), Vec3l(1, 1, 1));
}

TEST(MinMaxGridTest, SizeStaysWithinHalfAPercentOfUint8Voxels) {
  for (const Vec3l d : {Vec3l{41, 41, 41}, Vec3l{64, 64, 64}, Vec3l{66, 66, 66}, Vec3l{64, 64, 93}, Vec3l{256, 256, 256},
                        Vec3l{124, 160, 140}, Vec3l{512, 300, 77}}) {
    std::vector<float> v(size_t(d.x * d.y * d.z), 0.0f);
    const MinMaxGrid g = MinMaxGrid::build(v.data(), d);
    const double share = double(g.bytes()) / double(d.x * d.y * d.z);
    EXPECT_LE(share, 0.005) << d.x << "x" << d.y << "x" << d.z << ": " << g.bytes() << " bytes";
    std::printf("grid %lldx%lldx%lld: %zu bytes = %.3f%% of uint8 voxel bytes\n", (long long)d.x, (long long)d.y,
                (long long)d.z, g.bytes(), 100 * share);
  }
}

TEST(MinMaxGridTest, RealVolumesStayWithinBudget) {
  BRICKRAY_REQUIRE_DATA();
  for (const char* f : {"embryo/embryo_256x256x256_uint8.nhdr", "fuel/fuel_64x64x64_uint8.nhdr",
                        "nucleon/nucleon_41x41x41_uint8.nhdr", "neghip/neghip_66x66x66_uint8.nhdr"}) {
    auto vol = brickray::loadVolume(brickray::test::dataPath(f));
    ASSERT_TRUE(vol.ok()) << vol.error().toString();
    const MinMaxGrid g = MinMaxGrid::build(vol->step(0).data(), vol->info().dims);
    EXPECT_LE(double(g.bytes()), 0.005 * double(vol->info().sourceBytesPerStep())) << f;
    expectConservative(vol->step(0), vol->info().dims, true);
  }
}

}  // namespace

// Float data whose global range has integer ends ([0, 1]) still needs the fine quantisation
// step: a leaf of small values must not be widened to the whole range (a regression: the
// integer step 1 was chosen from the range's ends alone).
TEST(MinMaxGridTest, FloatDataWithIntegerRangeEndsKeepsTightLeaves) {
  const Vec3l dims{17, 17, 17};
  std::vector<float> v(size_t(dims.x * dims.y * dims.z), 0.01f);
  v[0] = 0.0f;
  v.back() = 1.0f;  // the last leaf holds the 1
  const MinMaxGrid g = MinMaxGrid::build(v.data(), dims);
  ASSERT_EQ(g.levelDims(0), Vec3l(2, 2, 2));
  EXPECT_LE(g.nodeMax(0, {0, 0, 0}), 0.02f);
  EXPECT_GE(g.nodeMax(0, {0, 0, 0}), 0.01f);
  EXPECT_GE(g.nodeMax(0, {1, 1, 1}), 1.0f);
}

// The streaming builder (ingest, index) gives the grid build() gives, bit for bit, whatever
// the slab sizes and order; serialize/deserialize round-trip it and refuse damage.
TEST(MinMaxGridTest, StreamingBuilderEqualsBuildAndSerializes) {
  for (const Vec3l dims : {Vec3l{17, 9, 33}, Vec3l{66, 40, 23}, Vec3l{8, 8, 8}, Vec3l{3, 70, 2}}) {
    std::vector<float> v(size_t(dims.x * dims.y * dims.z));
    for (size_t i = 0; i < v.size(); ++i) v[i] = float((i * 2654435761u) % 1000) * 0.37f - 50.0f;
    v[v.size() / 3] = std::numeric_limits<float>::quiet_NaN();
    const MinMaxGrid ref = MinMaxGrid::build(v.data(), dims);
    const int64_t plane = dims.x * dims.y;
    for (int64_t slab : {int64_t(1), int64_t(5), int64_t(16), dims.z}) {
      MinMaxGrid::Builder b(dims);
      // Slabs back to front: the order does not matter.
      for (int64_t z0 = ((dims.z - 1) / slab) * slab; z0 >= 0; z0 -= slab)
        b.addSlices(z0, std::min(slab, dims.z - z0), v.data() + z0 * plane);
      const MinMaxGrid g = b.finish();
      EXPECT_EQ(g.serialize(), ref.serialize()) << dims.x << "x" << dims.y << "x" << dims.z << " slab " << slab;
    }
    const auto bytes = ref.serialize();
    auto back = MinMaxGrid::deserialize(bytes, "g.bin");
    ASSERT_TRUE(back.ok()) << back.error().toString();
    EXPECT_EQ(back->serialize(), bytes);
    EXPECT_EQ(back->levelCount(), ref.levelCount());
    EXPECT_EQ(back->hasNonFinite(), true);
    auto cut = bytes;
    cut.resize(cut.size() - 3);
    auto bad = MinMaxGrid::deserialize(cut, "g.bin");
    ASSERT_FALSE(bad.ok());
    EXPECT_NE(bad.error().message.find("g.bin"), std::string::npos);
    auto magic = bytes;
    magic[0] = 'X';
    EXPECT_FALSE(MinMaxGrid::deserialize(magic, "g.bin").ok());
  }
}

// A sidecar carries the CRC-32C of its bytes: every single-bit flip, tried exhaustively, is
// DATA_LOSS naming the file (a flipped range would have skipped the wrong space). Version 1
// sidecars (older stores, no checksum) still read.
TEST(MinMaxGridTest, EverySingleBitFlipInASerializedGridIsDataLoss) {
  const Vec3l dims{17, 9, 12};
  std::vector<float> v(size_t(dims.x * dims.y * dims.z));
  for (size_t i = 0; i < v.size(); ++i) v[i] = float((i * 2654435761u) % 1000) * 0.37f;
  const auto bytes = MinMaxGrid::build(v.data(), dims).serialize();
  ASSERT_EQ(std::string(bytes.begin(), bytes.begin() + 8), "BRGRID02");
  for (size_t bit = 0; bit < bytes.size() * 8; ++bit) {
    auto flipped = bytes;
    flipped[bit / 8] ^= uint8_t(1u << (bit % 8));
    auto g = MinMaxGrid::deserialize(flipped, "minmax/t0.grid");
    ASSERT_FALSE(g.ok()) << "bit " << bit << " flipped, read without an error";
    EXPECT_EQ(g.error().code, brickray::ErrorCode::kDataLoss);
    EXPECT_NE(g.error().message.find("minmax/t0.grid"), std::string::npos) << g.error().message;
  }
  std::vector<uint8_t> v1(bytes.begin(), bytes.end() - 4);
  v1[7] = '1';
  auto old = MinMaxGrid::deserialize(v1, "old.grid");
  ASSERT_TRUE(old.ok()) << old.error().toString();
  EXPECT_EQ(old->serialize(), bytes);
}

// A sparse build (every leaf the background, then the leaves holding data set one by one, as
// the in-place VDB source builds it) is the dense build of the same voxels, bit for bit, also
// when the background is -0 and the data hold +0 (min/max keep the first of equal values, and
// the two builds merge in different orders: a zero bound is +0 either way).
TEST(MinMaxGridTest, ASparseBuildIsTheDenseBuildEvenWithSignedZeros) {
  const Vec3l dims{150, 77, 90};
  for (float background : {-0.0f, 0.0f, 2.5f}) {
    std::vector<float> v(size_t(dims.x * dims.y * dims.z), background);
    std::mt19937 rng(9);
    std::vector<Vec3l> spots;
    for (int i = 0; i < 40; ++i) spots.push_back({int64_t(rng() % 150), int64_t(rng() % 77), int64_t(rng() % 90)});
    for (size_t i = 0; i < spots.size(); ++i)
      v[size_t(spots[i].x + dims.x * (spots[i].y + dims.y * spots[i].z))] = i % 3 == 0 ? 0.0f : float(i) * 0.25f;
    const MinMaxGrid dense = MinMaxGrid::build(v.data(), dims);
    MinMaxGrid::Builder b(dims);
    MinMaxGrid::LeafRange bg;
    bg.add(background);
    b.setAll(bg);
    for (const Vec3l& p : spots) {
      int64_t l0[3], l1[3];
      for (int a = 0; a < 3; ++a) b.leavesMeeting(a, p[a], p[a], l0[a], l1[a]);
      for (int64_t z = l0[2]; z <= l1[2]; ++z)
        for (int64_t y = l0[1]; y <= l1[1]; ++y)
          for (int64_t x = l0[0]; x <= l1[0]; ++x) {
            Vec3l first, last;
            b.leafVoxels({x, y, z}, first, last);
            MinMaxGrid::LeafRange r;
            for (int64_t k = first.z; k <= last.z; ++k)
              for (int64_t j = first.y; j <= last.y; ++j)
                for (int64_t i = first.x; i <= last.x; ++i) r.add(v[size_t(i + dims.x * (j + dims.y * k))]);
            b.setLeaf({x, y, z}, r);
          }
    }
    const MinMaxGrid sparse = b.finish();
    EXPECT_EQ(sparse.serialize(), dense.serialize()) << "background " << background;
    if (dense.valueMin() == 0.0f) {
      EXPECT_FALSE(std::signbit(dense.valueMin()));
    }
    EXPECT_LT(sparse.leafCodes().ownedBlocks(), sparse.leafCodes().blockCount());
  }
}

// BlockedArray (common/blocked_array.h): every element reads back as a plain array's would, on
// shapes with partial edge blocks; blocks of one value hold no storage of their own (so a huge
// sparse array is small), copies are independent, and an edge block whose elements inside the
// array are equal is uniform.
#include <gtest/gtest.h>

#include <random>
#include <vector>

#include "common/blocked_array.h"

namespace {

using namespace brickray;

TEST(BlockedArray, ReadsBackEveryElementOfAPlainArray) {
  std::mt19937 rng(3);
  for (const Vec3l& d : {Vec3l{1, 1, 1}, Vec3l{5, 9, 3}, Vec3l{8, 8, 8}, Vec3l{17, 8, 23}, Vec3l{33, 2, 16}}) {
    std::vector<uint16_t> plain(size_t(d.x * d.y * d.z), 7);
    // Random values in some blocks, a constant elsewhere.
    std::bernoulli_distribution varied(0.4);
    const Vec3l bd{(d.x + 7) / 8, (d.y + 7) / 8, (d.z + 7) / 8};
    std::vector<uint8_t> blockVaried(size_t(bd.x * bd.y * bd.z));
    for (auto& v : blockVaried) v = varied(rng);
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x)
          if (blockVaried[size_t(x / 8 + bd.x * (y / 8 + bd.y * (z / 8)))])
            plain[size_t(x + d.x * (y + d.y * z))] = uint16_t(rng() % 5);
    BlockedArray<uint16_t> a(d, 0);
    a.fillBlocks([&](const Vec3l& bc, uint16_t* out) {
      for (int64_t i = 0; i < BlockedArray<uint16_t>::kElements; ++i) out[i] = 999;  // beyond the edge: ignored
      for (int64_t z = bc.z * 8; z < std::min(bc.z * 8 + 8, d.z); ++z)
        for (int64_t y = bc.y * 8; y < std::min(bc.y * 8 + 8, d.y); ++y)
          for (int64_t x = bc.x * 8; x < std::min(bc.x * 8 + 8, d.x); ++x)
            out[BlockedArray<uint16_t>::inner(x, y, z)] = plain[size_t(x + d.x * (y + d.y * z))];
    });
    const BlockedArray<uint16_t> copy = a;
    a = BlockedArray<uint16_t>(d, 1);  // the copy keeps its own blocks
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          ASSERT_EQ(copy(x, y, z), plain[size_t(x + d.x * (y + d.y * z))]) << x << "," << y << "," << z;
          ASSERT_EQ(a(x, y, z), 1);
        }
    for (int64_t b = 0; b < copy.blockCount(); ++b) {
      const Vec3l bc = copy.blockCoord(b), e = copy.blockExtent(bc);
      bool same = true;
      const uint16_t first = plain[size_t(bc.x * 8 + d.x * (bc.y * 8 + d.y * bc.z * 8))];
      for (int64_t z = 0; z < e.z; ++z)
        for (int64_t y = 0; y < e.y; ++y)
          for (int64_t x = 0; x < e.x; ++x) {
            const uint16_t v = plain[size_t((bc.x * 8 + x) + d.x * ((bc.y * 8 + y) + d.y * (bc.z * 8 + z)))];
            same = same && v == first;
            ASSERT_EQ(copy.inBlock(b, x, y, z), v);
          }
      EXPECT_EQ(copy.uniform(b), same) << "block " << b;
      if (same) EXPECT_EQ(copy.uniformValue(b), first);
    }
  }
}

TEST(BlockedArray, AHugeSparseArrayHoldsItsVariedBlocksOnly) {
  const Vec3l d{512, 512, 512};  // 134 M elements: 268 MB as a plain uint16 array
  BlockedArray<uint16_t> a(d, 255);
  for (const Vec3l& bc : {Vec3l{0, 0, 0}, Vec3l{63, 63, 63}, Vec3l{10, 20, 30}}) {
    uint16_t v[BlockedArray<uint16_t>::kElements];
    for (int i = 0; i < BlockedArray<uint16_t>::kElements; ++i) v[i] = uint16_t(i);
    a.setBlock(a.blockIndex(bc), v);
  }
  EXPECT_EQ(a.ownedBlocks(), 3);
  EXPECT_LT(a.bytes(), size_t(8) << 20);
  EXPECT_EQ(a(511, 511, 511), uint16_t(511));
  EXPECT_EQ(a(80 + 3, 160 + 1, 240), uint16_t(3 + 8));
  EXPECT_EQ(a(300, 1, 2), 255);
}

}  // namespace

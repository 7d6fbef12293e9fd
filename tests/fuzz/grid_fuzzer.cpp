// The min/max grid's binary form (a store's minmax/ sidecar, and GetGrid replies from a
// DataServer to its workers): MinMaxGrid::deserialize, then every node's range read back (what
// the render core's traversal does) and the grid written again, which must give the same bytes.
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <vector>

#include "common/minmax_grid.h"
#include "tests/fuzz/fuzz_support.h"

using namespace brickray;

namespace {

constexpr int64_t kMaxNodesVisited = 1 << 16;

void writeSeeds() {
  if (!fuzz::wantSeeds()) return;
  // A 19x10x33 ramp with a NaN: three levels along z, remainders along every axis.
  const Vec3l dims{19, 10, 33};
  std::vector<float> v(size_t(dims.x * dims.y * dims.z));
  for (size_t i = 0; i < v.size(); ++i) v[i] = float(i % 251) * 0.5f;
  v[17] = std::numeric_limits<float>::quiet_NaN();
  const std::vector<uint8_t> v2 = MinMaxGrid::build(v.data(), dims).serialize();
  fuzz::writeSeed("grid_v2", v2);
  // Version 1: the same without the checksum.
  std::vector<uint8_t> v1(v2.begin(), v2.end() - 4);
  v1[7] = '1';
  fuzz::writeSeed("grid_v1", v1);
  const std::vector<float> one(8, 3.0f);
  fuzz::writeSeed("grid_2x2x2", MinMaxGrid::build(one.data(), {2, 2, 2}).serialize());
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  writeSeeds();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::vector<uint8_t> bytes(data, data + size);
  auto grid = MinMaxGrid::deserialize(bytes, "fuzz");
  fuzz::note("deserialize", grid);
  if (!grid) return 0;
  int64_t visited = 0;
  for (int level = 0; level < grid->levelCount(); ++level) {
    const Vec3l& d = grid->levelDims(level);
    for (int64_t z = 0; z < d.z && visited < kMaxNodesVisited; ++z)
      for (int64_t y = 0; y < d.y && visited < kMaxNodesVisited; ++y)
        for (int64_t x = 0; x < d.x && visited < kMaxNodesVisited; ++x, ++visited) {
          const float values[2] = {grid->valueMin(), grid->valueMax()};
          (void)grid->nodeMin(level, {x, y, z});
          (void)grid->nodeMax(level, {x, y, z});
          (void)grid->mayContainAny(level, {x, y, z}, values, 2);
          (void)grid->nodeFirstCell(level, {x, y, z});
          (void)grid->nodeEndCell(level, {x, y, z});
        }
  }
  (void)grid->bytes();
  (void)grid->nodeCount();
  if (size >= 8 && std::memcmp(data, "BRGRID02", 8) == 0)
    fuzz::check(grid->serialize() == bytes, "a version 2 grid serializes to the bytes it was read from");
  return 0;
}

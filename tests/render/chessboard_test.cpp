// The leaf distances the value selector leaps with (chessboardDistance, dda.h): against a
// brute-force L∞ distance to the nearest flagged node, capped at 255, on random grids of
// several shapes (flat, thin, cubic; sparse and dense; none flagged).
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdlib>
#include <random>

#include "worker/render/dda.h"

namespace {

using namespace brickray;

std::vector<uint8_t> bruteForce(const std::vector<uint8_t>& f, const Vec3l& d) {
  std::vector<uint8_t> out(f.size(), 255);
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        int64_t best = 255;
        for (int64_t qz = 0; qz < d.z; ++qz)
          for (int64_t qy = 0; qy < d.y; ++qy)
            for (int64_t qx = 0; qx < d.x; ++qx)
              if (f[size_t(qx + d.x * (qy + d.y * qz))])
                best = std::min(best, std::max({std::abs(qx - x), std::abs(qy - y), std::abs(qz - z)}));
        out[size_t(x + d.x * (y + d.y * z))] = uint8_t(best);
      }
  return out;
}

TEST(ChessboardDistance, EqualsTheBruteForceDistanceOnRandomGrids) {
  std::mt19937 rng(11);
  for (const Vec3l& d : {Vec3l{1, 1, 1}, Vec3l{7, 1, 1}, Vec3l{1, 9, 3}, Vec3l{13, 11, 9}, Vec3l{20, 3, 17}}) {
    for (double density : {0.0, 0.01, 0.1, 0.6}) {
      std::bernoulli_distribution flag(density);
      std::vector<uint8_t> f(size_t(d.x * d.y * d.z));
      for (auto& v : f) v = flag(rng) ? 1 : 0;
      EXPECT_EQ(render::chessboardDistance(f, d), bruteForce(f, d))
          << d.x << "x" << d.y << "x" << d.z << " at density " << density;
    }
  }
}

}  // namespace

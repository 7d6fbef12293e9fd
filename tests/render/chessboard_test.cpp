// The distances the value selector leaps with: chessboardDistance (dda.h, its level-1 node
// distances) against a brute-force L∞ distance to the nearest flagged node, capped at 255, on
// random grids of several shapes (flat, thin, cubic; sparse and dense; none flagged); and the
// selector's leaf distances and far leaps against brute force.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdlib>
#include <random>

#include "common/volume.h"
#include "worker/render/dda.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/value_selector.h"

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

// The value selector's two-level distances (value_selector.h): leaf distances exact up to
// kLeafCap, and beyond it farLeap, whose cube must hold no active leaf. On volumes whose chosen
// leaves hold a 1 at their centre (no voxel shared with a neighbour), sparse in a wide box
// (most level-1 nodes far from any active leaf) and dense.
namespace selector_distances {

std::vector<Vec3l> chosen(const Vec3l& leaves, double density, std::mt19937& rng) {
  std::bernoulli_distribution flag(density);
  std::vector<Vec3l> out;
  for (int64_t z = 0; z < leaves.z; ++z)
    for (int64_t y = 0; y < leaves.y; ++y)
      for (int64_t x = 0; x < leaves.x; ++x)
        if (flag(rng)) out.push_back({x, y, z});
  return out;
}

void check(const Vec3l& leaves, const std::vector<Vec3l>& on, bool expectFarLeaps) {
  VolumeInfo info;
  info.dims = {leaves.x * 8 + 1, leaves.y * 8 + 1, leaves.z * 8 + 1};
  std::vector<float> v(size_t(info.voxelsPerStep()), 0.0f);
  for (const Vec3l& l : on) v[size_t((l.x * 8 + 4) + info.dims.x * ((l.y * 8 + 4) + info.dims.y * (l.z * 8 + 4)))] = 1.0f;
  auto vol = std::make_shared<Volume>(info, std::vector<std::vector<float>>{std::move(v)});
  render::InMemoryBrickSource src(vol, 32);
  auto sel = render::ValueSelector::build(
      src, 0, [](float, float hi) { return hi >= 0.5f; }, [](const render::CellCorners&) { return true; });
  ASSERT_EQ(sel->grid().levelDims(0), leaves);
  EXPECT_EQ(sel->activeLeaves(), int64_t(on.size()));
  int far = 0;
  for (int64_t z = 0; z < leaves.z; ++z)
    for (int64_t y = 0; y < leaves.y; ++y)
      for (int64_t x = 0; x < leaves.x; ++x) {
        const Vec3l l{x, y, z};
        int64_t best = 1 << 20;
        for (const Vec3l& q : on) best = std::min(best, std::max({std::abs(q.x - x), std::abs(q.y - y), std::abs(q.z - z)}));
        const int expected = int(std::min<int64_t>(best, render::ValueSelector::kLeafCap));
        ASSERT_EQ(int(sel->leafDistance(l)), expected) << "leaf " << x << "," << y << "," << z;
        if (expected == render::ValueSelector::kLeafCap) {
          const int k = sel->farLeap(l);
          ASSERT_GE(k, render::ValueSelector::kLeafCap);
          ASSERT_GE(best, int64_t(k)) << "farLeap " << k << " at leaf " << x << "," << y << "," << z
                                      << " leaps over an active leaf at distance " << best;
          far += k > render::ValueSelector::kLeafCap;
        }
      }
  if (expectFarLeaps) {
    EXPECT_GT(far, 0) << "no leaf leaps farther than the leaf cap";
  }
}

TEST(SelectorDistances, LeafDistancesAreExactUpToTheCapAndFarLeapsSkipNoActiveLeaf) {
  std::mt19937 rng(5);
  check({37, 21, 19}, chosen({37, 21, 19}, 0.0004, rng), true);  // sparse: far nodes
  check({37, 21, 19}, {}, false);                                  // nothing active
  check({19, 18, 17}, chosen({19, 18, 17}, 0.02, rng), false);
  check({12, 9, 11}, chosen({12, 9, 11}, 0.3, rng), false);        // dense
  check({1, 5, 3}, chosen({1, 5, 3}, 0.2, rng), false);             // a leaf wide
}

// The distances of a sparse selector are stored only around its active leaves.
TEST(SelectorDistances, ASparseSelectorHoldsBlocksAroundItsActiveLeavesOnly) {
  const Vec3l leaves{64, 64, 64};  // 8³ level-1 nodes
  check(leaves, {{3, 3, 3}}, true);
  VolumeInfo info;
  info.dims = {leaves.x * 8 + 1, leaves.y * 8 + 1, leaves.z * 8 + 1};
  std::vector<float> v(size_t(info.voxelsPerStep()), 0.0f);
  v[size_t(28 + info.dims.x * (28 + info.dims.y * 28))] = 1.0f;  // leaf (3,3,3), node (0,0,0)
  auto vol = std::make_shared<Volume>(info, std::vector<std::vector<float>>{std::move(v)});
  render::InMemoryBrickSource src(vol, 32);
  auto sel = render::ValueSelector::build(
      src, 0, [](float, float hi) { return hi >= 0.5f; }, [](const render::CellCorners&) { return true; });
  // The node of the active leaf and its 7 neighbours within the box hold leaf distances; the
  // other 504 nodes are shared blocks.
  EXPECT_LT(sel->bytes(), size_t(64 * 64 * 64) / 8) << "the selector is dense over the leaves";
  EXPECT_GT(sel->farLeap({60, 60, 60}), 40);
}

}  // namespace selector_distances

// Levels of detail along a ray (render.lod). A multiresolution source has levels 0 (full
// resolution) … L−1 (BrickSource::level), each with its own voxel size v_k (its largest
// spacing). With mode auto, the part of a ray at distance t uses the level whose voxel best
// matches the pixel footprint there, f(t)·footprint: level k where
// v_k ≤ √2·f(t)·footprint, the coarsest such (nearest in log₂ for doubling pyramids); a
// perspective camera's footprint grows with t (f(t) = t·2·tan(fovy/2)/height), an orthographic
// one's is constant. So a ray runs front to back through spans of non-decreasing level; the
// span boundaries t_k = v_k / (√2·footprint·2·tan(fovy/2)/height) depend on the scene and the
// store only, so every pixel is a pure function of scene, store and setting, whichever worker,
// tile or thread renders it. Mode full uses level 0 everywhere (today's render, bit for bit),
// mode level one level.
#pragma once

#include <functional>
#include <vector>

#include "common/camera.h"
#include "common/scene.h"
#include "worker/render/brick_source.h"

namespace brickray::render {

struct LevelSpan {
  double t0 = 0.0, t1 = 0.0;  // world t along the ray
  int level = 0;
};

class LodPlan {
 public:
  static constexpr int kMaxLevels = 16;

  // The plan for a frame: levels of the source, the scene's render.lod, the camera; only the
  // levels some ray through the volume's box can use are marked used().
  static LodPlan make(const Scene& scene, BrickSource& source, const Camera& camera);

  int levelCount() const { return int(voxel_.size()); }
  bool used(int level) const { return used_[size_t(level)]; }
  // One level for every ray (full, level, orthographic or single-level sources).
  bool uniform() const { return uniform_; }
  int uniformLevel() const { return uniformLevel_; }
  // The spans of [t0, t1) by level, front to back, of the used levels only (the others' spans
  // lie outside the volume's bounding sphere); returns how many (≤ kMaxLevels).
  int spans(double t0, double t1, LevelSpan* out) const;
  // Where level k starts (auto, perspective): level k serves [start(k), start(k + 1)).
  double start(int level) const { return start_[size_t(level)]; }
  // The mode's node test (the value selector's): whether a node of a level's grid may contribute.
  using NodeTest = std::function<bool(const MinMaxGrid& grid, int gridLevel, const Vec3l& node)>;
  using NodeTestFor = std::function<NodeTest(const MinMaxGrid& grid)>;  // the test on a level's grid
  // Drops (auto, perspective) each used level whose span holds no node of the level's own grid
  // that may contribute (tested at a grid level of at most 32³ nodes, each node bounded by a
  // sphere): rays would find nothing there, so the level's value selector and start bounds are
  // not built and the pixels are the same. When no level has such a node, the coarsest used
  // level stays (rays need one to walk). A pure function of scene, store and camera.
  void dropEmptyLevels(BrickSource& source, int64_t t, const Camera& camera, const NodeTestFor& testFor);

  // The plan with every span s levels coarser (at most the coarsest level): where progressive
  // frames render a ray whose bricks are not resident (render.lod.wait resident).
  LodPlan coarsened(int s) const;
  // One line for --stats.
  std::string describe() const;

 private:
  // Whether level k's span [start(k), start(k + 1)) meets distances [tNear, tFar].
  bool spanMeets(int k, double tNear, double tFar) const {
    return start_[size_t(k)] <= tFar && start_[size_t(k + 1)] > tNear;
  }

  std::vector<double> voxel_;  // per level: largest spacing
  std::vector<double> start_;  // per level (levelCount + 1 entries, the last +inf)
  std::vector<bool> used_;
  bool uniform_ = true;
  int uniformLevel_ = 0;
  LodMode mode_ = LodMode::kFull;
  double footprint_ = 1.0, pixelAngle_ = 0.0;
};

}  // namespace brickray::render

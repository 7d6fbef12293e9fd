// The iso-surface renderer: hierarchical traversal of the min/max grid, per-cell intersection,
// Blinn–Phong shading, and the multithreaded tile loop.
//
// Every pixel is a pure function of the scene and the volume: the result does not depend on
// tile size, thread count or tile order (tests check bit equality).
#pragma once

#include <memory>
#include <vector>

#include "common/camera.h"
#include "common/error.h"
#include "common/image.h"
#include "common/scene.h"
#include "worker/render/brick_source.h"
#include "worker/render/render_stats.h"

namespace brickray::render {

struct IsoHit {
  bool hit = false;
  double t = 0.0;       // world units along the normalised ray direction
  int surface = -1;     // index into the iso-values
  Vec3d normal{0, 0, 0};  // world space, unit, facing the ray (only when normals are requested)
};

struct TracerOptions {
  IsoMethod method = IsoMethod::kMarmitt;
  bool useHierarchy = true;  // false: walk every cell along the ray (the brute-force reference)
  bool computeNormals = true;
};

// Traces rays against the iso-surfaces of one time step. Immutable after construction and
// reentrant: one tracer serves all render threads of a frame.
class IsoTracer {
 public:
  static constexpr int kMaxSurfaces = 16;

  static Result<IsoTracer> create(BrickSource& source, int64_t timestep, const std::vector<double>& isoValues,
                                  const TracerOptions& options);

  IsoHit trace(const Ray& ray, RenderStats& stats) const;

 private:
  IsoTracer() = default;
  struct RayState;
  bool walkLevel(RayState& rs, int level, const Vec3l& node, double t0, double t1) const;
  bool walkCells(RayState& rs, const Vec3l& lo, const Vec3l& hi, double t0, double t1) const;
  bool visitCell(RayState& rs, const Vec3l& c, double t0, double t1) const;

  BrickSource* source_ = nullptr;
  int64_t timestep_ = 0;
  float iso_[kMaxSurfaces] = {};
  int isoCount_ = 0;
  TracerOptions options_;
  Vec3d origin_;
  Mat3d worldToIndex_;
  Mat3d normalMatrix_;  // (index→world)^-T: maps index-space gradients to world space
  Vec3l cellDims_{0, 0, 0};
  int64_t brickCells_ = 32;
  int brickShift_ = 5;
  double minCellT_ = 1.0;  // smallest cell edge in world units (refinement tolerance scale)
};

struct FrameOptions {
  int tileSize = 16;
  bool useHierarchy = true;
};

struct FrameResult {
  Image image;
  RenderStats stats;
  double renderSeconds = 0.0;
};

// Renders the scene's iso-surfaces into an image, tiles in parallel on the current oneTBB
// arena (the caller bounds the thread count with a tbb::task_arena).
Result<FrameResult> renderFrame(const Scene& scene, BrickSource& source, const FrameOptions& options);

}  // namespace brickray::render

// The iso-surface hit iterator: a ray's first crossing of one of a set of iso-values (up to
// 16) at or beyond a parameter, on top of the segment iterator. Its value selector marks the
// leaves whose range may contain an iso-value and, per cell, whether its corner range does;
// inside each active leaf the cells along the ray are walked (dda.h) and each candidate
// cell's cubic is solved by the scene's method (iso_intersect.h). Transparent surfaces ask
// again past each hit.
//
// Without the hierarchy (TracerOptions::useHierarchy = false) every cell along the ray is
// walked, in one cell walk over the whole volume: the brute-force reference, which gives the
// same hits bit for bit (tested).
#pragma once

#include <limits>
#include <memory>
#include <mutex>
#include <vector>

#include "common/camera.h"
#include "common/error.h"
#include "common/scene.h"
#include "worker/render/brick_source.h"
#include "worker/render/index_ray.h"
#include "worker/render/prefiltered.h"
#include "worker/render/render_stats.h"
#include "worker/render/segment_iterator.h"
#include "worker/render/value_selector.h"

namespace brickray::render {

struct IsoHit {
  bool hit = false;
  double t = 0.0;         // world units along the normalised ray direction
  int surface = -1;       // index into the iso-values
  Vec3d normal{0, 0, 0};  // world space, unit, facing the ray (only when normals are requested)
  bool entered = false;   // the ray met the volume's box in [tMin, tMax)
};

struct TracerOptions {
  IsoMethod method = IsoMethod::kMarmitt;
  bool useHierarchy = true;  // false: walk every cell along the ray (the brute-force reference)
  bool computeNormals = true;
  RenderCache* cache = nullptr;  // optional: reuse the value selector across frames
  double tolerance = 1e-5;       // marmitt's (and the tricubic search's) refinement tolerance, in cells
  FilterMode filter = FilterMode::kTrilinear;  // tricubic: bracketing + Newton on the B-spline
  GradientMode gradient = GradientMode::kCell;  // the normals at hits
  std::shared_ptr<const CoefficientVolume> coefficients;  // tricubic-prefiltered: the B-spline's
};

// Traces rays against the iso-surfaces of one time step. Immutable after construction (the
// selector is derived on the first ray that needs it) and reentrant: one tracer serves all
// render threads of a frame.
class IsoTracer {
 public:
  static constexpr int kMaxSurfaces = 16;

  static Result<IsoTracer> create(BrickSource& source, int64_t timestep, const std::vector<double>& isoValues,
                                  const TracerOptions& options);

  // The first hit with tMin <= t < tMax (tMin: a start bound, or just past the previous hit of
  // a transparent surface; +inf skips the ray; tMax: the end of a level-of-detail span).
  // countRay false: the ray is not counted in stats (a further span of a counted ray).
  IsoHit trace(const Ray& ray, RenderStats& stats, double tMin = 0.0,
               double tMax = std::numeric_limits<double>::infinity(), bool countRay = true) const;

  // Per pixel (row-major), a lower bound of the ray parameter of any hit: the least depth of
  // the active leaves whose projected box covers the pixel, +inf where none does (see
  // start_bounds.h). Derives the selector (and so builds the grid). Hierarchy only.
  std::vector<float> startBounds(const Camera& camera) const;
  // True when some pixel's ray of the camera can enter the volume's box.
  bool volumeInView(const Camera& camera) const;
  // The selector (derived on first use); null without the hierarchy.
  const ValueSelector* selector() const;

 private:
  IsoTracer() = default;
  struct Ray3;  // per-ray state (iso_tracer.cpp)
  template <class T>
  bool walkSegments(Ray3& rs, double s0, double s1) const;
  template <class T>
  bool walkLeaf(Ray3& rs, const LeafSegment& seg) const;
  template <class T>
  bool walkCells(Ray3& rs, const Vec3l& lo, const Vec3l& hi, double s0, double s1) const;
  template <class T>
  bool visitCell(Ray3& rs, const Vec3l& c, double s0, double s1, bool bitSet) const;
  // The tricubic B-spline's first crossing in a cell segment: sub-samples bracket a sign
  // change, safeguarded Newton refines it.
  bool visitCubic(Ray3& rs, const Vec3l& c, double s0, double s1) const;
  // The hit's world normal by options_.gradient (and the filter), facing the ray.
  Vec3d hitNormal(Ray3& rs, const Vec3d& dir) const;

  // The selector, derived once (on the first ray or start bounds that need it).
  struct Lazy {
    std::once_flag once;
    std::shared_ptr<const ValueSelector> selector;
  };
  std::shared_ptr<Lazy> lazy_;
  BrickSource* source_ = nullptr;
  BrickType brickType_ = BrickType::kFloat32;
  int64_t timestep_ = 0;
  float iso_[kMaxSurfaces] = {};
  int isoCount_ = 0;
  TracerOptions options_;
  VolumeSpace space_;
};

}  // namespace brickray::render

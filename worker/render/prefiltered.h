// The B-spline coefficients of one time step (render.filter "tricubic-prefiltered"): the
// voxels run through the cubic B-spline prefilter (filters.h: mirror boundary), so the
// tricubic B-spline over them interpolates the samples instead of smoothing them. The
// prefilter is a recursive filter along whole lines of the volume: the time step is read
// once, into memory (refused with a clear error when it does not fit), and kept by the
// frame options' RenderCache across frames. Non-finite voxels enter the prefilter as 0 (the
// recursive filter would carry a NaN along every line through it, to the whole volume).
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "common/error.h"
#include "common/minmax_grid.h"
#include "common/vec.h"
#include "worker/render/brick_source.h"

namespace brickray::render {

class RenderCache;

struct CoefficientVolume {
  Vec3l dims{0, 0, 0};
  std::vector<float> c;  // x fastest
  MinMaxGrid grid;       // of the coefficients (they overshoot the voxels' range)
  float operator()(int64_t i, int64_t j, int64_t k) const {
    return c[size_t(i + dims.x * (j + dims.y * k))];
  }
};

// The coefficients of time step t of source (from cache when it has them).
Result<std::shared_ptr<const CoefficientVolume>> prefilteredVolume(BrickSource& source, int64_t t, RenderCache* cache);

}  // namespace brickray::render

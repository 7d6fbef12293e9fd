#include "worker/render/prefiltered.h"

#include <cmath>

#include "common/memory.h"
#include "worker/render/cell_access.h"
#include "worker/render/filters.h"
#include "worker/render/value_selector.h"

namespace brickray::render {

Result<std::shared_ptr<const CoefficientVolume>> prefilteredVolume(BrickSource& source, int64_t t, RenderCache* cache) {
  auto build = [&]() -> Result<std::shared_ptr<const CoefficientVolume>> {
    const Vec3l d = source.info().dims;
    const long double bytes = (long double)d.x * (long double)d.y * (long double)d.z * sizeof(float);
    if (bytes > (long double)(uint64_t(1) << 46))
      return resourceExhausted("render.filter 'tricubic-prefiltered' prefilters the whole time step in memory; " +
                               std::to_string(d.x) + "x" + std::to_string(d.y) + "x" + std::to_string(d.z) +
                               " voxels are too many (use 'tricubic', which needs no prefilter)");
    if (Status st = checkAllocatable(uint64_t(bytes), "render.filter 'tricubic-prefiltered' (the time step's B-spline "
                                                      "coefficients; 'tricubic' needs none)");
        !st)
      return st.error();
    auto v = std::make_shared<CoefficientVolume>();
    v->dims = d;
    v->c.resize(size_t(d.x * d.y * d.z));
    VoxelReader voxels(source, t);
    size_t at = 0;
    for (int64_t k = 0; k < d.z; ++k)
      for (int64_t j = 0; j < d.y; ++j)
        for (int64_t i = 0; i < d.x; ++i) {
          const float x = voxels(i, j, k);
          v->c[at++] = std::isfinite(x) ? x : 0.0f;
        }
    bsplinePrefilterVolume(v->c.data(), d);
    v->grid = MinMaxGrid::build(v->c.data(), d);
    return std::shared_ptr<const CoefficientVolume>(std::move(v));
  };
  if (!cache) return build();
  return cache->coefficients(&source, t, build);
}

}  // namespace brickray::render

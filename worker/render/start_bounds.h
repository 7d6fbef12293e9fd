// Per-pixel start bounds: before a frame's rays, the boxes of the leaves a value selector
// marks active are projected onto the image, so a ray whose pixel no box covers is not
// traced, and elsewhere the walk starts at the least depth of the boxes over its pixel. The
// walks keep the volume-box entry as their origin, so every cell segment, hence every pixel,
// is the same as without bounds. Internal to worker/render.
#pragma once

#include <algorithm>
#include <cstdint>
#include <vector>

#include "common/camera.h"
#include "common/minmax_grid.h"
#include "common/volume.h"

namespace brickray::render {

class ValueSelector;

// Per pixel (row-major, camera.width() x camera.height()), a lower bound of the ray parameter
// at which the pixel's ray can meet a leaf the selector marks active: the least depth of the
// active leaves whose projected box covers the pixel, +inf where none does. Conservative by a
// pixel (rasterised in 4x4 blocks); grids of more than 2^15 leaves are projected in groups of
// 2³, 4³, … leaves.
std::vector<float> leafStartBounds(const Camera& camera, const VolumeInfo& info, const ValueSelector& sel);

// Bounds of several levels of detail: the least per pixel (empty `more`: nothing to add).
inline void keepLeastBounds(std::vector<float>& bounds, std::vector<float> more) {
  if (bounds.empty()) {
    bounds = std::move(more);
    return;
  }
  for (size_t i = 0; i < more.size(); ++i) bounds[i] = std::min(bounds[i], more[i]);
}

// True when some pixel's ray of the camera can enter the box of the volume's cells.
bool volumeInView(const Camera& camera, const VolumeInfo& info);

}  // namespace brickray::render

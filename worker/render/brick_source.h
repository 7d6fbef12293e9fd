// BrickSource: the only way the render core reads voxels (DESIGN.md).
//
// A volume's cells are grouped into bricks of B³ cells (B = brickCells(), a multiple of the
// min/max grid's leaf size 8, so a leaf macrocell never straddles two bricks). A brick view
// gives the (B+1)³ voxels its cells need (clamped at the volume's far faces), addressed with
// strides, so an in-memory volume serves views into its own array and a cache serves slots.
#pragma once

#include <cstdint>

#include "common/minmax_grid.h"
#include "common/volume.h"

namespace brickray::render {

// Voxel types a brick can hold. Values of other source types, or scaled values, are held as
// float32; integer types convert to float exactly, so every type yields the same pixels.
enum class BrickType : uint8_t { kUInt8, kUInt16, kInt16, kFloat32 };

struct BrickView {
  const void* voxels = nullptr;   // voxel firstVoxel of the brick, of the source's brickType()
  int64_t strideY = 0;            // elements between voxels (i, j, k) and (i, j+1, k)
  int64_t strideZ = 0;            // elements between voxels (i, j, k) and (i, j, k+1)
  Vec3l firstVoxel{0, 0, 0};      // global index of voxels[0]
};

class BrickSource {
 public:
  virtual ~BrickSource() = default;

  virtual const VolumeInfo& info() const = 0;
  virtual int64_t brickCells() const = 0;
  virtual BrickType brickType() const = 0;

  // The voxels of brick b of time step t. Thread-safe. The view stays valid for the lifetime
  // of the source (a cache-backed source keeps bricks pinned while a frame renders).
  virtual BrickView brick(int64_t t, const Vec3l& b) = 0;

  // The min/max grid of time step t, built (or loaded) on the first call. Thread-safe; later
  // calls are a cheap lookup.
  virtual const MinMaxGrid& grid(int64_t t) = 0;

  // The finite value range over all time steps (min > max when there is no finite value):
  // the default span of colour maps, the same for every time step.
  virtual void valueRange(double& lo, double& hi) const = 0;

  // Seconds spent building grids so far, and how many were built (for --stats).
  virtual double gridBuildSeconds() const = 0;
  virtual int gridsBuilt() const = 0;
};

}  // namespace brickray::render

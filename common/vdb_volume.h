// One float or double grid of an OpenVDB file, read in place: the box of its active voxels as
// a volume (voxel (i, j, k) of the box is VDB voxel bbox.min + (i, j, k), placed by the grid's
// linear transform), inactive voxels taking the grid's background value (a level set's outside
// distance, a fog volume's 0). The tree stays sparse: values are read from it on demand.
// Ingest (dataserver/vdb_source.h) and the in-place brick source (worker/render/
// vdb_brick_source.h) both read through this, so they see the same values.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "common/error.h"
#include "common/volume.h"

namespace brickray {

bool isVdbFileName(const std::string& path);

class VdbVolume {
 public:
  // The grid by name; default the first float grid in the file, else the first double grid.
  // Errors name the file as given.
  static Result<std::shared_ptr<const VdbVolume>> open(const std::string& path, const std::string& gridName = "");
  ~VdbVolume();

  const VolumeInfo& info() const { return info_; }  // sourceType float32 or float64
  const std::string& label() const { return label_; }  // "path:grid"
  float background() const { return background_; }
  double backgroundExact() const { return backgroundExact_; }  // in the grid's own type
  int64_t activeVoxels() const { return activeVoxels_; }
  int64_t leafNodes() const { return leafNodes_; }
  // The tree's memory (OpenVDB's memUsage): what the sparse grid costs in memory.
  uint64_t treeBytes() const { return treeBytes_; }

  // The values of box voxels [lo, lo + n) (x fastest), as float (double grids rounded to
  // float, as a float32 render of their store reads them). Thread-safe.
  void readFloat(const Vec3l& lo, const Vec3l& n, float* out) const;
  // Calls fn(first, last) (box voxels, inclusive, clipped to the box) for every leaf node and
  // every tile whose value is not the background: outside them every voxel is the background.
  void forEachNonBackground(const std::function<void(const Vec3l&, const Vec3l&)>& fn) const;
  // Slices [z0, z0 + n) of the box in the grid's own type (float or double), x fastest.
  void readSlices(int64_t z0, int64_t n, void* out) const;

 private:
  VdbVolume() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
  VolumeInfo info_;
  std::string label_;
  float background_ = 0.0f;
  double backgroundExact_ = 0.0;
  int64_t activeVoxels_ = 0, leafNodes_ = 0;
  uint64_t treeBytes_ = 0;
};

}  // namespace brickray

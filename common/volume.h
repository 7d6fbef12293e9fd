// Volume: an in-memory, possibly time-varying, scalar grid and its placement in world space.
//
// Conventions (DESIGN.md): voxel (i, j, k) sits at world position origin + M·(i, j, k), where the
// columns of M are the world-space steps along the i, j and k axes (for an axis-aligned grid
// M = diag(sx, sy, sz)). Values are point samples; storage order is x (i) fastest.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/vec.h"

namespace brickray {

enum class VoxelType : uint8_t { kUInt8, kInt8, kUInt16, kInt16, kUInt32, kInt32, kFloat32, kFloat64 };

size_t voxelTypeSize(VoxelType type);
const char* voxelTypeName(VoxelType type);  // "uint8", "int16", "float32", ...
// Parses the names voxelTypeName returns plus common aliases (uchar, short, float, double, ...).
Result<VoxelType> parseVoxelType(const std::string& name);

// Calls f with a value-initialised T of the C++ type that stores `type` (uint8_t, …, double):
// the one switch over voxel types, for code that converts or reads typed voxel data.
template <class F>
decltype(auto) dispatchVoxelType(VoxelType type, F&& f) {
  switch (type) {
    case VoxelType::kUInt8: return f(uint8_t{});
    case VoxelType::kInt8: return f(int8_t{});
    case VoxelType::kUInt16: return f(uint16_t{});
    case VoxelType::kInt16: return f(int16_t{});
    case VoxelType::kUInt32: return f(uint32_t{});
    case VoxelType::kInt32: return f(int32_t{});
    case VoxelType::kFloat32: return f(float{});
    case VoxelType::kFloat64: break;
  }
  return f(double{});
}

struct VolumeInfo {
  Vec3l dims{0, 0, 0};  // voxels along i, j, k
  int64_t timesteps = 1;
  Vec3d origin{0, 0, 0};
  Mat3d axes = Mat3d::diagonal({1, 1, 1});  // columns: world step per index along i, j, k
  VoxelType sourceType = VoxelType::kFloat32;  // the type in the file (values are held as float)
  std::string sourcePath;

  int64_t voxelsPerStep() const { return dims.x * dims.y * dims.z; }
  // Bytes of one time step in the source type: the reference for memory budgets.
  int64_t sourceBytesPerStep() const { return voxelsPerStep() * int64_t(voxelTypeSize(sourceType)); }
  Vec3d spacing() const { return {length(axes.column(0)), length(axes.column(1)), length(axes.column(2))}; }
  bool axisAligned() const { return axes.isDiagonal(); }
  Vec3d indexToWorld(const Vec3d& ijk) const { return origin + axes * ijk; }
  // World positions of the 8 corners of the index-space box [lo, hi], corner c taking hi on
  // axis a when bit a of c is set.
  void indexBoxCorners(const Vec3d& lo, const Vec3d& hi, Vec3d corners[8]) const {
    for (int c = 0; c < 8; ++c)
      corners[c] = indexToWorld({c & 1 ? hi.x : lo.x, c & 2 ? hi.y : lo.y, c & 4 ? hi.z : lo.z});
  }
};

// The voxels are held as float after any value scaling the format defines (e.g. NIfTI
// scl_slope/scl_inter). Non-finite values (NaN, ±Inf) are kept as they are in the file.
class Volume {
 public:
  Volume() = default;
  Volume(VolumeInfo info, std::vector<std::vector<float>> steps);

  const VolumeInfo& info() const { return info_; }
  VolumeInfo& mutableInfo() { return info_; }
  const std::vector<float>& step(int64_t t) const { return steps_[size_t(t)]; }
  std::vector<float>& mutableStep(int64_t t) { return steps_[size_t(t)]; }

  float at(int64_t t, int64_t i, int64_t j, int64_t k) const {
    return steps_[size_t(t)][size_t(i + info_.dims.x * (j + info_.dims.y * k))];
  }

  // Checks that dims are positive, each step holds dims product values, timesteps match.
  Status validate() const;

 private:
  VolumeInfo info_;
  std::vector<std::vector<float>> steps_;
};

}  // namespace brickray

#include "common/volume.h"

#include <algorithm>
#include <cctype>

namespace brickray {

size_t voxelTypeSize(VoxelType type) {
  switch (type) {
    case VoxelType::kUInt8:
    case VoxelType::kInt8: return 1;
    case VoxelType::kUInt16:
    case VoxelType::kInt16: return 2;
    case VoxelType::kUInt32:
    case VoxelType::kInt32:
    case VoxelType::kFloat32: return 4;
    case VoxelType::kFloat64: return 8;
  }
  return 0;
}

const char* voxelTypeName(VoxelType type) {
  switch (type) {
    case VoxelType::kUInt8: return "uint8";
    case VoxelType::kInt8: return "int8";
    case VoxelType::kUInt16: return "uint16";
    case VoxelType::kInt16: return "int16";
    case VoxelType::kUInt32: return "uint32";
    case VoxelType::kInt32: return "int32";
    case VoxelType::kFloat32: return "float32";
    case VoxelType::kFloat64: return "float64";
  }
  return "unknown";
}

Result<VoxelType> parseVoxelType(const std::string& name) {
  std::string n = name;
  std::transform(n.begin(), n.end(), n.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  if (n == "uint8" || n == "uchar" || n == "u8") return VoxelType::kUInt8;
  if (n == "int8" || n == "char" || n == "i8") return VoxelType::kInt8;
  if (n == "uint16" || n == "ushort" || n == "u16") return VoxelType::kUInt16;
  if (n == "int16" || n == "short" || n == "i16") return VoxelType::kInt16;
  if (n == "uint32" || n == "uint" || n == "u32") return VoxelType::kUInt32;
  if (n == "int32" || n == "int" || n == "i32") return VoxelType::kInt32;
  if (n == "float32" || n == "float" || n == "f32") return VoxelType::kFloat32;
  if (n == "float64" || n == "double" || n == "f64") return VoxelType::kFloat64;
  return invalidArgument("unknown voxel type '" + name +
                         "' (expected uint8, int8, uint16, int16, uint32, int32, float32 or float64)");
}

Volume::Volume(VolumeInfo info, std::vector<std::vector<float>> steps)
    : info_(std::move(info)), steps_(std::move(steps)) {}

Status Volume::validate() const {
  const auto& d = info_.dims;
  if (d.x <= 0 || d.y <= 0 || d.z <= 0)
    return invalidArgument("volume dimensions must be positive, got " + std::to_string(d.x) + "x" +
                           std::to_string(d.y) + "x" + std::to_string(d.z));
  if (info_.timesteps < 1 || int64_t(steps_.size()) != info_.timesteps)
    return internalError("volume holds " + std::to_string(steps_.size()) + " time steps, info says " +
                         std::to_string(info_.timesteps));
  for (const auto& s : steps_)
    if (int64_t(s.size()) != info_.voxelsPerStep()) return internalError("volume time step has the wrong voxel count");
  if (info_.axes.determinant() == 0.0) return invalidArgument("volume axes are degenerate (zero determinant)");
  return okStatus();
}

}  // namespace brickray

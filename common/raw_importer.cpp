// Raw importer: headerless voxel files. The grid and voxel type come from the file name
// (name_XxYxZ_type.raw or name_XxYxZxT_type.raw, the Open SciVis convention) or from
// ImportOptions, which win field by field. The file size must match exactly: a raw file has
// no other way to tell us we guessed the layout wrong.
#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <new>
#include <optional>
#include <system_error>
#include <vector>

#include "common/byte_order.h"
#include "common/importer.h"

namespace brickray {

namespace {

// Parses a decimal count > 0; nullopt for anything else (sign, junk, overflow).
std::optional<int64_t> parseCount(const std::string& s) {
  if (s.empty() || s.size() > 18) return std::nullopt;
  int64_t v = 0;
  for (char c : s) {
    if (c < '0' || c > '9') return std::nullopt;
    v = v * 10 + (c - '0');
  }
  if (v <= 0) return std::nullopt;
  return v;
}

// What the file name says. dims/type are unset when the name does not follow the convention.
struct NameLayout {
  std::optional<Vec3l> dims;
  std::optional<int64_t> timesteps;
  std::optional<VoxelType> type;
  std::string typeToken;  // kept for the error message when the type is not recognised
  bool hasDimsToken = false;
};

NameLayout parseFileName(const std::string& path) {
  NameLayout out;
  std::string stem = std::filesystem::path(path).filename().string();
  if (endsWithIgnoringCase(stem, ".raw")) stem.resize(stem.size() - 4);
  // Split from the end: the name part may itself contain underscores.
  const size_t typeSep = stem.rfind('_');
  if (typeSep == std::string::npos || typeSep == 0) return out;
  const size_t dimsSep = stem.rfind('_', typeSep - 1);
  const std::string dimsToken = stem.substr(dimsSep == std::string::npos ? 0 : dimsSep + 1,
                                            typeSep - (dimsSep == std::string::npos ? 0 : dimsSep + 1));
  std::vector<int64_t> counts;
  size_t start = 0;
  while (true) {
    const size_t x = toLowerAscii(dimsToken).find('x', start);
    auto n = parseCount(dimsToken.substr(start, x == std::string::npos ? std::string::npos : x - start));
    if (!n) return out;
    counts.push_back(*n);
    if (x == std::string::npos) break;
    start = x + 1;
  }
  if (counts.size() != 3 && counts.size() != 4) return out;
  out.hasDimsToken = true;
  out.dims = Vec3l{counts[0], counts[1], counts[2]};
  if (counts.size() == 4) out.timesteps = counts[3];
  out.typeToken = stem.substr(typeSep + 1);
  if (auto t = parseVoxelType(out.typeToken); t.ok()) out.type = t.value();
  return out;
}

// a*b without overflow; nullopt when it would exceed int64.
std::optional<int64_t> checkedMul(int64_t a, int64_t b) {
  if (a < 0 || b < 0) return std::nullopt;
  if (a != 0 && b > std::numeric_limits<int64_t>::max() / a) return std::nullopt;
  return a * b;
}

template <class T>
void convertStep(const uint8_t* bytes, size_t count, bool swap, float* dst) {
  for (size_t i = 0; i < count; ++i) {
    uint8_t buf[sizeof(T)];
    std::memcpy(buf, bytes + i * sizeof(T), sizeof(T));
    if (swap) std::reverse(buf, buf + sizeof(T));
    T v;
    std::memcpy(&v, buf, sizeof(T));
    dst[i] = float(v);
  }
}

void convertAny(VoxelType type, const uint8_t* bytes, size_t count, bool swap, float* dst) {
  dispatchVoxelType(type, [&](auto tag) {
    using T = decltype(tag);
    convertStep<T>(bytes, count, swap && sizeof(T) > 1, dst);
  });
}

std::string dimsString(const Vec3l& d) {
  return std::to_string(d.x) + "x" + std::to_string(d.y) + "x" + std::to_string(d.z);
}

}  // namespace

Result<RawLayout> rawLayout(const std::string& path, const ImportOptions& options) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) return notFound("raw file '" + path + "' not found (or not a regular file)");

  // Layout: options win over the file name, field by field.
  const NameLayout fromName = parseFileName(path);
  const std::optional<Vec3l> dims = options.dims ? options.dims : fromName.dims;
  std::optional<VoxelType> type = options.type ? options.type : fromName.type;
  const int64_t timesteps = options.timesteps ? *options.timesteps : fromName.timesteps.value_or(1);
  const Vec3d spacing = options.spacing.value_or(Vec3d{1, 1, 1});

  if (!dims)
    return invalidArgument("cannot tell the grid of raw file '" + path +
                           "': name it name_XxYxZ_type.raw (e.g. head_256x256x128_uint16.raw, or "
                           "name_XxYxZxT_type.raw for T time steps) or give dims and type (volume.dims and volume.type in a scene, --dims and --type for brickray info)");
  if (!type) {
    if (fromName.hasDimsToken)
      return invalidArgument("raw file '" + path + "': unknown voxel type '" + fromName.typeToken +
                             "' in the file name (expected uint8, int8, uint16, int16, uint32, int32, float32 "
                             "or float64), or give the type (volume.type in a scene, --type for brickray info)");
    return invalidArgument("raw file '" + path +
                           "': voxel type unknown: name it name_XxYxZ_type.raw or give the type (volume.type in a scene, --type for brickray info)");
  }
  if (dims->x <= 0 || dims->y <= 0 || dims->z <= 0)
    return invalidArgument("raw file '" + path + "': dims must be positive, got " + dimsString(*dims));
  if (timesteps <= 0)
    return invalidArgument("raw file '" + path + "': timesteps must be positive, got " + std::to_string(timesteps));
  for (int a = 0; a < 3; ++a) {
    if (!std::isfinite(spacing[a]) || spacing[a] == 0.0)
      return invalidArgument("raw file '" + path + "': spacing must be finite and non-zero, got " +
                             std::to_string(spacing.x) + "," + std::to_string(spacing.y) + "," +
                             std::to_string(spacing.z));
  }

  // Exact size check before allocating anything: a wrong guess costs no memory.
  const int64_t typeSize = int64_t(voxelTypeSize(*type));
  std::optional<int64_t> voxels = checkedMul(dims->x, dims->y);
  if (voxels) voxels = checkedMul(*voxels, dims->z);
  std::optional<int64_t> stepBytes = voxels ? checkedMul(*voxels, typeSize) : std::nullopt;
  std::optional<int64_t> expected = stepBytes ? checkedMul(*stepBytes, timesteps) : std::nullopt;
  if (!expected)
    return invalidArgument("raw file '" + path + "': dims " + dimsString(*dims) + " x " + std::to_string(timesteps) +
                           " time steps overflow a 64-bit byte count");
  const uintmax_t actual = fs::file_size(path, ec);
  if (ec) return notFound("raw file '" + path + "': cannot read its size: " + ec.message());
  if (uintmax_t(*expected) != actual) {
    const std::string layout = dimsString(*dims) +
                               (timesteps > 1 ? " x " + std::to_string(timesteps) + " steps" : "") + " " +
                               voxelTypeName(*type);
    return invalidArgument("raw file '" + path + "' holds " + std::to_string(actual) + " bytes, but " + layout +
                           " needs exactly " + std::to_string(*expected) + " bytes" +
                           (uintmax_t(*expected) > actual ? " (truncated?)" : ""));
  }
RawLayout out;
out.info.dims = *dims;
out.info.timesteps = timesteps;
out.info.axes = Mat3d::diagonal(spacing);
out.info.sourceType = *type;
out.info.sourcePath = path;
out.bigEndian = options.bigEndian;
out.stepBytes = *stepBytes;
return out;
}

namespace {

class RawImporter final : public Importer {
 public:
  const char* name() const override { return "raw"; }

  bool canRead(const std::string& path) const override {
    return path.size() > 4 && endsWithIgnoringCase(path, ".raw");
  }

  Result<Volume> read(const std::string& path, const ImportOptions& options) const override {
    return guardedRead("raw", path, [&] { return readImpl(path, options); });
  }

 private:
  static Result<Volume> readImpl(const std::string& path, const ImportOptions& options) {
    auto layout = rawLayout(path, options);
    if (!layout) return layout.error();
    if (Status st = checkVolumeMemory(layout->info, "raw file '" + path + "'"); !st) return st.error();
    const VoxelType type = layout->info.sourceType;
    const int64_t timesteps = layout->info.timesteps;
    const int64_t voxels = layout->info.voxelsPerStep();
    std::FILE* f = std::fopen(path.c_str(), "rb");
    if (!f) return notFound("raw file '" + path + "': cannot open: " + std::strerror(errno));
    const bool swap = options.bigEndian != hostIsBigEndian();
    std::vector<uint8_t> buffer(static_cast<size_t>(layout->stepBytes));
    std::vector<std::vector<float>> steps;
    steps.reserve(size_t(timesteps));
    for (int64_t t = 0; t < timesteps; ++t) {
      const size_t got = std::fread(buffer.data(), 1, buffer.size(), f);
      if (got != buffer.size()) {
        std::fclose(f);
        // The size matched a moment ago, so the file changed under us or the disk failed.
        return dataLoss("raw file '" + path + "': time step " + std::to_string(t) + " is short: expected " +
                        std::to_string(buffer.size()) + " bytes, got " + std::to_string(got));
      }
      std::vector<float> values(static_cast<size_t>(voxels));
      convertAny(type, buffer.data(), values.size(), swap, values.data());
      steps.push_back(std::move(values));
    }
    std::fclose(f);

    Volume volume(layout->info, std::move(steps));
    if (Status s = volume.validate(); !s.ok())
      return Error{s.error().code, "raw file '" + path + "': " + s.error().message};
    return volume;
  }
};

}  // namespace

std::unique_ptr<Importer> makeRawImporter() { return std::make_unique<RawImporter>(); }

}  // namespace brickray

// NIfTI-1 importer (niftilib): single-file .nii and .nii.gz, 3D and 4D (dim[4] = time steps).
//
// niftilib parses the header (byte order, qform quaternion -> matrix, sform, scaling); we check
// the 348-byte header ourselves first, because niftilib reports problems only on stderr (we want
// the field in the Error) and trusts dim[] when sizing its allocation (a garbage header must
// cost no memory). We also read the voxels ourselves (zlib reads plain and gzip alike):
// niftilib 3.0.1's nifti_image_load zero-fills data missing from a short file, prints a warning
// and reports success, so a truncated .nii.gz would load as a silently zero-padded volume.
//
// Values: value = scl_slope * stored + scl_inter when scl_slope is finite and non-zero (the
// NIfTI-1 rule; slope 0 means "no scaling").
//
// Placement (world = the file's RAS+ mm space, as niftilib computes it): the sform when
// sform_code > 0, else the qform when qform_code > 0, else diag(pixdim) with origin 0 (the
// ANALYZE 7.5 "method 1"). The chosen 4x4 affine's upper-left 3x3 columns become the axes and
// its translation the origin. A chosen matrix that is degenerate (zero or non-finite
// determinant, seen in hand-made files) falls through to the next method rather than failing,
// so such a file still loads with a usable grid.
//
// NIfTI-2 (540-byte header) is recognised and refused with Unimplemented: niftilib's NIfTI-2
// library is not linked into brickray.
#include <nifti1_io.h>
#include <zlib.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <limits>
#include <mutex>
#include <new>
#include <optional>
#include <system_error>
#include <vector>

#include "common/importer.h"

namespace brickray {

namespace {

// niftilib keeps global options and static strings; one reader at a time keeps it simple.
std::mutex& niftiMutex() {
  static std::mutex m;
  return m;
}

struct NiftiDeleter {
  void operator()(nifti_image* nim) const { nifti_image_free(nim); }
};
using NiftiPtr = std::unique_ptr<nifti_image, NiftiDeleter>;



template <class T>
T byteSwapped(T v) {
  uint8_t b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  std::reverse(b, b + sizeof(T));
  std::memcpy(&v, b, sizeof(T));
  return v;
}

std::optional<VoxelType> voxelTypeOf(int datatype) {
  switch (datatype) {
    case DT_UINT8:
      return VoxelType::kUInt8;
    case DT_INT8:
      return VoxelType::kInt8;
    case DT_INT16:
      return VoxelType::kInt16;
    case DT_UINT16:
      return VoxelType::kUInt16;
    case DT_INT32:
      return VoxelType::kInt32;
    case DT_UINT32:
      return VoxelType::kUInt32;
    case DT_FLOAT32:
      return VoxelType::kFloat32;
    case DT_FLOAT64:
      return VoxelType::kFloat64;
    default:
      return std::nullopt;
  }
}

std::optional<int64_t> checkedMul(int64_t a, int64_t b) {
  if (a < 0 || b < 0) return std::nullopt;
  if (a != 0 && b > std::numeric_limits<int64_t>::max() / a) return std::nullopt;
  return a * b;
}

// The header fields we need before trusting niftilib, in host byte order.
struct HeaderCheck {
  int dim[8] = {};
  int datatype = 0;
};

// Reads and checks the raw header (plain or gzip: zlib reads both). Errors name the field.
Result<HeaderCheck> checkHeader(const std::string& path) {
  const std::string where = "NIfTI file '" + path + "': ";
  gzFile gz = gzopen(path.c_str(), "rb");
  if (!gz) return notFound(where + "cannot open");
  nifti_1_header hdr;
  std::memset(&hdr, 0, sizeof(hdr));
  const int got = gzread(gz, &hdr, sizeof(hdr));
  gzclose(gz);
  if (got < 0) return dataLoss(where + "cannot read the header (corrupt gzip stream?)");
  if (got >= 4) {
    const int32_t size = hdr.sizeof_hdr;
    if (size == 540 || byteSwapped(size) == 540)
      return unimplemented(where + "is NIfTI-2 (sizeof_hdr 540); only NIfTI-1 is supported");
  }
  if (size_t(got) < sizeof(hdr))
    return invalidArgument(where + "too short for a NIfTI-1 header: " + std::to_string(got) + " bytes, need " +
                           std::to_string(sizeof(hdr)));
  bool swap = false;
  if (hdr.sizeof_hdr != 348) {
    if (byteSwapped(hdr.sizeof_hdr) != 348)
      return invalidArgument(where + "sizeof_hdr is " + std::to_string(hdr.sizeof_hdr) +
                             ", expected 348: not a NIfTI-1 file");
    swap = true;
  }
  HeaderCheck out;
  for (int i = 0; i < 8; ++i) out.dim[i] = swap ? byteSwapped(hdr.dim[i]) : hdr.dim[i];
  out.datatype = swap ? byteSwapped(hdr.datatype) : hdr.datatype;
  if (out.dim[0] < 1 || out.dim[0] > 7)
    return invalidArgument(where + "dim[0] = " + std::to_string(out.dim[0]) + ", must be 1 to 7");
  for (int i = 1; i <= out.dim[0]; ++i)
    if (out.dim[i] <= 0)
      return invalidArgument(where + "dim[" + std::to_string(i) + "] = " + std::to_string(out.dim[i]) +
                             ", must be positive");
  for (int i = out.dim[0] + 1; i < 8; ++i) out.dim[i] = 1;
  if (int64_t(out.dim[5]) * out.dim[6] * out.dim[7] > 1)
    return unimplemented(where + "dim[5..7] = " + std::to_string(out.dim[5]) + "," + std::to_string(out.dim[6]) + "," +
                         std::to_string(out.dim[7]) + ": vector-valued (5D+) images are not supported");
  if (!voxelTypeOf(out.datatype))
    return unimplemented(where + "datatype " + std::to_string(out.datatype) + " (" +
                         nifti_datatype_string(out.datatype) +
                         ") is not supported (uint8, int8, int16, uint16, int32, uint32, float32, float64)");
  return out;
}

bool usableAffine(const mat44& m) {
  Mat3d a;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c)
      if (!std::isfinite(m.m[r][c])) return false;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) a.m[r][c] = m.m[r][c];
  return a.determinant() != 0.0;
}

void placeFromAffine(const mat44& m, VolumeInfo& info) {
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) info.axes.m[r][c] = m.m[r][c];
  info.origin = {m.m[0][3], m.m[1][3], m.m[2][3]};
}

template <class T>
void convert(const void* data, size_t first, size_t count, bool scale, double slope, double inter, float* dst) {
  const T* src = static_cast<const T*>(data) + first;
  if (scale) {
    for (size_t i = 0; i < count; ++i) dst[i] = float(slope * double(src[i]) + inter);
  } else {
    for (size_t i = 0; i < count; ++i) dst[i] = float(src[i]);
  }
}

void convertAny(VoxelType type, const void* data, size_t first, size_t count, bool scale, double slope, double inter,
                float* dst) {
  dispatchVoxelType(type, [&](auto tag) {
    using T = decltype(tag);
    convert<T>(data, first, count, scale, slope, inter, dst);
  });
}

class NiftiImporter final : public Importer {
 public:
  const char* name() const override { return "nifti"; }

  bool canRead(const std::string& path) const override {
    return endsWithIgnoringCase(path, ".nii") || endsWithIgnoringCase(path, ".nii.gz");
  }

  Result<Volume> read(const std::string& path,
                      const ImportOptions& /*options: the header says it all*/) const override {
    return guardedRead("NIfTI", path, [&] { return readImpl(path); });
  }

 private:
  static Result<Volume> readImpl(const std::string& path) {
    const std::string where = "NIfTI file '" + path + "': ";
    auto layout = niftiLayout(path);
    if (!layout) return layout.error();
    if (Status st = checkVolumeMemory(layout->info, "NIfTI file '" + path + "'"); !st) return st.error();
    NiftiSlabReader reader(*layout);
    const int64_t perStep = layout->info.voxelsPerStep();
    std::vector<std::vector<float>> steps(size_t(layout->info.timesteps));
    for (size_t t = 0; t < steps.size(); ++t) {
      steps[t].resize(size_t(perStep));
      if (auto st = reader.readFloats(int64_t(t), 0, layout->info.dims.z, steps[t].data()); !st) return st.error();
    }
    Volume volume(layout->info, std::move(steps));
    if (Status s = volume.validate(); !s.ok()) return Error{s.error().code, where + s.error().message};
    return volume;
  }
};

}  // namespace

Result<NiftiLayout> niftiLayout(const std::string& path) {
  namespace fs = std::filesystem;
  const std::string where = "NIfTI file '" + path + "': ";
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) return notFound("NIfTI file '" + path + "' not found (or not a regular file)");

  std::lock_guard<std::mutex> lock(niftiMutex());
  Result<HeaderCheck> check = checkHeader(path);
  if (!check.ok()) return check.error();
  const HeaderCheck& h = check.value();
  const VoxelType type = *voxelTypeOf(h.datatype);

  std::optional<int64_t> voxels = int64_t(h.dim[1]);
  for (int i = 2; i <= 3 && voxels; ++i) voxels = checkedMul(*voxels, h.dim[i]);
  std::optional<int64_t> total = voxels ? checkedMul(*voxels, h.dim[4]) : std::nullopt;
  std::optional<int64_t> bytes = total ? checkedMul(*total, int64_t(voxelTypeSize(type))) : std::nullopt;
  if (!bytes) return invalidArgument(where + "dim[] product overflows a 64-bit byte count");

  NiftiPtr nim(nifti_image_read(path.c_str(), 0));
  if (!nim) return invalidArgument(where + "niftilib could not parse the header (its reason is printed on stderr)");
  if (nim->nbyper != int(voxelTypeSize(type)) || int64_t(nim->nvox) != *total)
    return invalidArgument(where + "header is inconsistent (niftilib reads " + std::to_string(nim->nvox) +
                           " voxels of " + std::to_string(nim->nbyper) + " bytes)");

  NiftiLayout out;
  out.gzip = nifti_is_gzfile(path.c_str()) != 0;
  // Uncompressed: the size tells truncation before anything is allocated.
  if (!out.gzip) {
    const uintmax_t fileSize = fs::file_size(path, ec);
    const uintmax_t need = uintmax_t(nim->iname_offset) + uintmax_t(*bytes);
    if (ec || fileSize < need)
      return dataLoss(where + "truncated: header needs " + std::to_string(*bytes) + " data bytes from offset " +
                      std::to_string(nim->iname_offset) + " (" + std::to_string(need) +
                      " bytes in all), file holds " + std::to_string(fileSize));
  }
  VolumeInfo& info = out.info;
  info.dims = {h.dim[1], h.dim[2], h.dim[3]};
  info.timesteps = h.dim[4];
  info.sourceType = type;
  info.sourcePath = path;
  if (nim->sform_code > 0 && usableAffine(nim->sto_xyz)) {
    placeFromAffine(nim->sto_xyz, info);
  } else if (nim->qform_code > 0 && usableAffine(nim->qto_xyz)) {
    placeFromAffine(nim->qto_xyz, info);
  } else {
    auto step = [](float d) { return std::isfinite(d) && d != 0.0f ? double(d) : 1.0; };
    info.axes = Mat3d::diagonal({step(nim->dx), step(nim->dy), step(nim->dz)});
  }
  out.dataOffset = int64_t(nim->iname_offset);
  out.swap = nim->nbyper > 1 && nim->byteorder != nifti_short_order();
  out.slope = nim->scl_slope;
  out.inter = std::isfinite(nim->scl_inter) ? nim->scl_inter : 0.0;
  out.scaled = std::isfinite(out.slope) && out.slope != 0.0 && !(out.slope == 1.0 && out.inter == 0.0);
  return out;
}

NiftiSlabReader::NiftiSlabReader(NiftiLayout layout) : layout_(std::move(layout)) {}

NiftiSlabReader::~NiftiSlabReader() {
  if (gz_) gzclose(static_cast<gzFile>(gz_));
}

Status NiftiSlabReader::readStored(int64_t t, int64_t z0, int64_t n, void* out) {
  const std::string& path = layout_.info.sourcePath;
  const std::string where = "NIfTI file '" + path + "': ";
  const int64_t es = int64_t(voxelTypeSize(layout_.info.sourceType));
  const int64_t plane = layout_.info.dims.x * layout_.info.dims.y;
  const int64_t offset = layout_.dataOffset + (t * layout_.info.voxelsPerStep() + z0 * plane) * es;
  const int64_t bytes = n * plane * es;
  // zlib seeks forward by decoding and backward by rewinding: read slabs in order.
  if (!gz_) gz_ = gzopen(path.c_str(), "rb");
  if (!gz_) return notFound(where + "cannot open");
  gzFile gz = static_cast<gzFile>(gz_);
  if (gzseek(gz, z_off_t(offset), SEEK_SET) != z_off_t(offset))
    return dataLoss(where + "truncated: cannot reach the voxel data at offset " + std::to_string(offset));
  uint8_t* dst = static_cast<uint8_t*>(out);
  int64_t got = 0;
  while (got < bytes) {
    const int64_t want = std::min<int64_t>(int64_t(1) << 26, bytes - got);
    const int r = gzread(gz, dst + got, unsigned(want));
    if (r < 0) return dataLoss(where + "corrupt gzip stream in time step " + std::to_string(t));
    if (r == 0) break;
    got += r;
  }
  if (got < bytes)
    return dataLoss(where + "truncated: expected " + std::to_string(bytes) + " data bytes from offset " +
                    std::to_string(offset) + ", got " + std::to_string(got));
  if (layout_.swap) nifti_swap_Nbytes(size_t(n * plane), int(es), dst);
  return okStatus();
}

Status NiftiSlabReader::readFloats(int64_t t, int64_t z0, int64_t n, float* out) {
  const int64_t count = n * layout_.info.dims.x * layout_.info.dims.y;
  std::vector<uint8_t> raw(size_t(count) * voxelTypeSize(layout_.info.sourceType));
  if (auto st = readStored(t, z0, n, raw.data()); !st) return st;
  convertAny(layout_.info.sourceType, raw.data(), 0, size_t(count), layout_.scaled, layout_.slope, layout_.inter, out);
  return okStatus();
}

std::unique_ptr<Importer> makeNiftiImporter() { return std::make_unique<NiftiImporter>(); }

}  // namespace brickray

// Kept in its own translation unit: OIIO 2.4's headers clash with protobuf/gRPC (TOOLCHAIN.md).
#include "dataserver/tiff_source.h"

#include <OpenImageIO/imageio.h>

#include <algorithm>
#include <filesystem>
#include <vector>

namespace brickray::ingest {

namespace {

namespace fs = std::filesystem;

Result<VoxelType> voxelTypeOf(const OIIO::TypeDesc& t, const std::string& where) {
  switch (t.basetype) {
    case OIIO::TypeDesc::UINT8: return VoxelType::kUInt8;
    case OIIO::TypeDesc::INT8: return VoxelType::kInt8;
    case OIIO::TypeDesc::UINT16: return VoxelType::kUInt16;
    case OIIO::TypeDesc::INT16: return VoxelType::kInt16;
    case OIIO::TypeDesc::UINT32: return VoxelType::kUInt32;
    case OIIO::TypeDesc::INT32: return VoxelType::kInt32;
    case OIIO::TypeDesc::FLOAT: return VoxelType::kFloat32;
    case OIIO::TypeDesc::DOUBLE: return VoxelType::kFloat64;
    default: return invalidArgument(where + ": pixel type '" + std::string(t.c_str()) + "' is not supported");
  }
}

OIIO::TypeDesc oiioType(VoxelType t) {
  switch (t) {
    case VoxelType::kUInt8: return OIIO::TypeDesc::UINT8;
    case VoxelType::kInt8: return OIIO::TypeDesc::INT8;
    case VoxelType::kUInt16: return OIIO::TypeDesc::UINT16;
    case VoxelType::kInt16: return OIIO::TypeDesc::INT16;
    case VoxelType::kUInt32: return OIIO::TypeDesc::UINT32;
    case VoxelType::kInt32: return OIIO::TypeDesc::INT32;
    case VoxelType::kFloat32: return OIIO::TypeDesc::FLOAT;
    case VoxelType::kFloat64: return OIIO::TypeDesc::DOUBLE;
  }
  return OIIO::TypeDesc::UNKNOWN;
}

// One slice: a file and its subimage.
struct Page {
  std::string file;
  int subimage;
};

class TiffSlabs final : public SlabSource {
 public:
  TiffSlabs(std::string name, std::vector<Page> pages, VolumeInfo info)
      : name_(std::move(name)), pages_(std::move(pages)), info_(std::move(info)) {}
  const VolumeInfo& info() const override { return info_; }
  std::string name() const override { return name_; }
  Status readSlices(int64_t, int64_t z0, int64_t n, void* out) override {
    const size_t plane = size_t(info_.dims.x * info_.dims.y) * voxelTypeSize(info_.sourceType);
    for (int64_t k = 0; k < n; ++k) {
      const Page& p = pages_[size_t(z0 + k)];
      auto in = OIIO::ImageInput::open(p.file);
      if (!in) return dataLoss("cannot open '" + p.file + "': " + OIIO::geterror());
      OIIO::ImageSpec spec;
      if (!in->seek_subimage(p.subimage, 0))
        return dataLoss("'" + p.file + "': page " + std::to_string(p.subimage) + " is missing: " + in->geterror());
      spec = in->spec();
      if (spec.width != info_.dims.x || spec.height != info_.dims.y)
        return invalidArgument("'" + p.file + "' page " + std::to_string(p.subimage) + " is " + std::to_string(spec.width) +
                               "x" + std::to_string(spec.height) + ", the first page " + std::to_string(info_.dims.x) +
                               "x" + std::to_string(info_.dims.y));
      if (!in->read_image(p.subimage, 0, 0, 1, oiioType(info_.sourceType), static_cast<uint8_t*>(out) + size_t(k) * plane))
        return dataLoss("cannot read '" + p.file + "' page " + std::to_string(p.subimage) + ": " + in->geterror());
    }
    return okStatus();
  }

 private:
  std::string name_;
  std::vector<Page> pages_;
  VolumeInfo info_;
};

}  // namespace

Result<std::unique_ptr<SlabSource>> tiffSource(const std::string& path) {
  std::error_code ec;
  std::vector<std::string> files;
  if (fs::is_directory(path, ec)) {
    for (const auto& e : fs::directory_iterator(path, ec)) {
      std::string ext = e.path().extension().string();
      std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return char(std::tolower(c)); });
      if (e.is_regular_file() && (ext == ".tif" || ext == ".tiff")) files.push_back(e.path().string());
    }
    std::sort(files.begin(), files.end());
    if (files.empty()) return invalidArgument("folder '" + path + "' holds no .tif/.tiff slices");
  } else if (fs::exists(path, ec)) {
    files.push_back(path);
  } else {
    return notFound("TIFF input '" + path + "' not found");
  }
  std::vector<Page> pages;
  VolumeInfo info;
  bool first = true;
  for (const std::string& f : files) {
    auto in = OIIO::ImageInput::open(f);
    if (!in) return invalidArgument("cannot open '" + f + "' as TIFF: " + OIIO::geterror());
    for (int sub = 0; in->seek_subimage(sub, 0); ++sub) {
      const OIIO::ImageSpec& spec = in->spec();
      const std::string where = "'" + f + "' page " + std::to_string(sub);
      if (spec.nchannels != 1)
        return invalidArgument(where + " has " + std::to_string(spec.nchannels) + " channels; volume slices need 1");
      if (spec.depth > 1) return invalidArgument(where + " is a 3D TIFF tile; only 2D pages are supported");
      auto type = voxelTypeOf(spec.format, where);
      if (!type) return type.error();
      if (first) {
        info.dims = {spec.width, spec.height, 0};
        info.sourceType = *type;
        first = false;
      } else if (spec.width != info.dims.x || spec.height != info.dims.y || *type != info.sourceType) {
        return invalidArgument(where + " is " + std::to_string(spec.width) + "x" + std::to_string(spec.height) + " " +
                               voxelTypeName(*type) + ", the first page " + std::to_string(info.dims.x) + "x" +
                               std::to_string(info.dims.y) + " " + voxelTypeName(info.sourceType) + ": all slices must agree");
      }
      pages.push_back({f, sub});
    }
  }
  info.dims.z = int64_t(pages.size());
  info.timesteps = 1;
  info.sourcePath = path;
  return std::unique_ptr<SlabSource>(new TiffSlabs(path, std::move(pages), info));
}

}  // namespace brickray::ingest

#include "dataserver/ingest.h"

#include "common/brick.h"

#include <nlohmann/json.hpp>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>

#include "common/byte_order.h"
#include "common/minmax_grid.h"
#include "common/procedural.h"
#include "common/zarr_store.h"

namespace brickray::ingest {

namespace {

template <class T>
bool allFit(const Volume& v) {
  for (int64_t t = 0; t < v.info().timesteps; ++t)
    for (float f : v.step(t))
      if (!(f >= float(std::numeric_limits<T>::lowest()) && f <= float(std::numeric_limits<T>::max()) &&
            std::floor(f) == f))
        return false;
  return true;
}

class VolumeSlabs final : public SlabSource {
 public:
  explicit VolumeSlabs(std::shared_ptr<const Volume> v) : volume_(std::move(v)), info_(volume_->info()) {
    const VoxelType t = info_.sourceType;
    bool keep = false;
    switch (t) {
      case VoxelType::kUInt8: keep = allFit<uint8_t>(*volume_); break;
      case VoxelType::kInt8: keep = allFit<int8_t>(*volume_); break;
      case VoxelType::kUInt16: keep = allFit<uint16_t>(*volume_); break;
      case VoxelType::kInt16: keep = allFit<int16_t>(*volume_); break;
      case VoxelType::kUInt32: keep = allFit<uint32_t>(*volume_); break;
      case VoxelType::kInt32: keep = allFit<int32_t>(*volume_); break;
      default: break;
    }
    if (!keep) info_.sourceType = VoxelType::kFloat32;
  }
  const VolumeInfo& info() const override { return info_; }
  std::string name() const override { return info_.sourcePath; }
  Status readSlices(int64_t t, int64_t z0, int64_t n, void* out) override {
    const int64_t plane = info_.dims.x * info_.dims.y;
    const float* src = volume_->step(t).data() + z0 * plane;
    dispatchVoxelType(info_.sourceType, [&](auto zero) {
      using T = decltype(zero);
      T* dst = static_cast<T*>(out);
      for (int64_t i = 0; i < n * plane; ++i) dst[i] = T(src[i]);
      return 0;
    });
    return okStatus();
  }

 private:
  std::shared_ptr<const Volume> volume_;
  VolumeInfo info_;
};

class ProceduralSlabs final : public SlabSource {
 public:
  ProceduralSlabs(ProceduralField f, double lo, double hi, int64_t n, VoxelType type, std::string name)
      : field_(std::move(f)), lo_(lo), hi_(hi), name_(std::move(name)) {
    info_.dims = {n, n, n};
    info_.sourceType = type;
    const double s = 2.0 / double(n - 1);
    info_.axes = Mat3d::diagonal({s, s, s});
    info_.origin = {-1, -1, -1};
    info_.sourcePath = name_;
  }
  const VolumeInfo& info() const override { return info_; }
  std::string name() const override { return name_; }
  Status readSlices(int64_t, int64_t z0, int64_t n, void* out) override {
    const Vec3l& d = info_.dims;
    const double s = info_.axes.m[0][0];
    tbb::parallel_for(int64_t(0), n * d.y, [&](int64_t row) {
      const int64_t z = row / d.y, y = row % d.y;
        for (int64_t x = 0; x < d.x; ++x) {
          const double v = field_.value({-1.0 + s * double(x), -1.0 + s * double(y), -1.0 + s * double(z0 + z)});
          const size_t i = size_t(x + d.x * (y + d.y * z));
          if (info_.sourceType == VoxelType::kUInt8)
            static_cast<uint8_t*>(out)[i] = uint8_t(std::lround(std::clamp((v - lo_) / (hi_ - lo_), 0.0, 1.0) * 255.0));
          else
            static_cast<float*>(out)[i] = float(v);
        }
    });
    return okStatus();
  }

 private:
  ProceduralField field_;
  double lo_, hi_;
  std::string name_;
  VolumeInfo info_;
};

class RawSlabs final : public SlabSource {
 public:
  explicit RawSlabs(RawLayout layout) : layout_(std::move(layout)) {}
  ~RawSlabs() override {
    if (file_) std::fclose(file_);
  }
  const VolumeInfo& info() const override { return layout_.info; }
  std::string name() const override { return layout_.info.sourcePath; }
  Status readSlices(int64_t t, int64_t z0, int64_t n, void* out) override {
    const std::string& path = layout_.info.sourcePath;
    if (!file_) file_ = std::fopen(path.c_str(), "rb");
    if (!file_) return notFound("raw file '" + path + "': cannot open: " + std::strerror(errno));
    const size_t es = voxelTypeSize(layout_.info.sourceType);
    const int64_t plane = layout_.info.dims.x * layout_.info.dims.y;
    const int64_t offset = t * layout_.stepBytes + z0 * plane * int64_t(es);
    const size_t bytes = size_t(n * plane) * es;
    if (fseeko(file_, off_t(offset), SEEK_SET) != 0 || std::fread(out, 1, bytes, file_) != bytes)
      return dataLoss("raw file '" + path + "': cannot read slices " + std::to_string(z0) + ".." +
                      std::to_string(z0 + n - 1) + " of time step " + std::to_string(t) + " (the file changed?)");
    if (layout_.bigEndian != hostIsBigEndian()) swapBytes(static_cast<uint8_t*>(out), bytes / es, es);
    return okStatus();
  }

 private:
  RawLayout layout_;
  std::FILE* file_ = nullptr;
};

class NiftiSlabs final : public SlabSource {
 public:
  explicit NiftiSlabs(NiftiLayout layout) : reader_(layout), info_(reader_.layout().info) {
    if (reader_.layout().scaled) info_.sourceType = VoxelType::kFloat32;
  }
  const VolumeInfo& info() const override { return info_; }
  std::string name() const override { return info_.sourcePath; }
  Status readSlices(int64_t t, int64_t z0, int64_t n, void* out) override {
    if (reader_.layout().scaled) return reader_.readFloats(t, z0, n, static_cast<float*>(out));
    return reader_.readStored(t, z0, n, out);
  }

 private:
  NiftiSlabReader reader_;
  VolumeInfo info_;
};

class NrrdSlabs final : public SlabSource {
 public:
  explicit NrrdSlabs(NrrdLayout layout) : reader_(std::move(layout)) {}
  const VolumeInfo& info() const override { return reader_.layout().info; }
  std::string name() const override { return reader_.layout().info.sourcePath; }
  Status readSlices(int64_t t, int64_t z0, int64_t n, void* out) override { return reader_.readStored(t, z0, n, out); }

 private:
  NrrdSlabReader reader_;
};

template <class T>
void rangeOf(const void* data, size_t n, double& lo, double& hi) {
  const T* p = static_cast<const T*>(data);
  for (size_t i = 0; i < n; ++i) {
    const double v = double(p[i]);
    if (!std::isfinite(v)) continue;
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
}

Status writeGrid(const std::string& store, int64_t t, const MinMaxGrid& g) {
  std::error_code ec;
  std::filesystem::create_directories(std::filesystem::path(store) / "minmax", ec);
  if (ec) return dataLoss("cannot create '" + store + "/minmax': " + ec.message());
  const auto bytes = g.serialize();
  return zarr::writeFileAtomically(storeGridPath(store, t), bytes.data(), bytes.size());
}

}  // namespace

std::unique_ptr<SlabSource> volumeSource(std::shared_ptr<const Volume> volume) {
  return std::make_unique<VolumeSlabs>(std::move(volume));
}

Result<std::unique_ptr<SlabSource>> rawSource(const std::string& path, const ImportOptions& options) {
  auto layout = rawLayout(path, options);
  if (!layout) return layout.error();
  return std::unique_ptr<SlabSource>(new RawSlabs(std::move(layout).value()));
}

Result<std::unique_ptr<SlabSource>> niftiSource(const std::string& path) {
  auto layout = niftiLayout(path);
  if (!layout) return layout.error();
  return std::unique_ptr<SlabSource>(new NiftiSlabs(std::move(layout).value()));
}

Result<std::unique_ptr<SlabSource>> nrrdSource(const std::string& path, std::string* note) {
  auto layout = nrrdLayout(path);
  if (!layout) return layout.error();
  if (layout->streamable) return std::unique_ptr<SlabSource>(new NrrdSlabs(std::move(layout).value()));
  if (note) *note = path + ": " + layout->whyNot;
  auto volume = loadVolume(path, {});
  if (!volume) return volume.error();
  return volumeSource(std::make_shared<const Volume>(std::move(volume).value()));
}

Result<std::unique_ptr<SlabSource>> proceduralSource(const std::string& name, int64_t n, VoxelType type) {
  if (n < 2) return invalidArgument("procedural volume '" + name + "': size must be at least 2");
  if (type != VoxelType::kUInt8 && type != VoxelType::kFloat32)
    return invalidArgument("procedural volume '" + name + "': type must be uint8 or float32");
  const std::string label = "procedural:" + name + ":" + std::to_string(n);
  if (name == "marschner-lobb")
    return std::unique_ptr<SlabSource>(new ProceduralSlabs(marschnerLobbField(), 0.0, 1.0, n, type, label));
  if (name == "sphere")
    return std::unique_ptr<SlabSource>(new ProceduralSlabs(sphereDistanceField({0, 0, 0}), 0.0, std::sqrt(3.0), n, type, label));
  if (name == "ramp")
    return std::unique_ptr<SlabSource>(new ProceduralSlabs(linearRampField({1.0 / 3, 1.0 / 3, 1.0 / 3}, 0.0), -1.0, 1.0, n, type, label));
  return invalidArgument("unknown procedural volume '" + name + "' (known: marschner-lobb, sphere, ramp)");
}

Result<Summary> ingest(const std::vector<SlabSource*>& inputs, const std::string& path, const Options& options) {
  const auto start = std::chrono::steady_clock::now();
  if (inputs.empty()) return invalidArgument("ingest: no input");
  const int64_t B = options.brick;
  if (B < 8 || B > 1024 || (B & (B - 1)) != 0)
    return invalidArgument("--brick " + std::to_string(B) + ": must be a power of two in [8, 1024]");
  const VolumeInfo& first = inputs[0]->info();
  int64_t T = 0;
  for (SlabSource* in : inputs) {
    const VolumeInfo& i = in->info();
    if (i.dims != first.dims)
      return invalidArgument("input '" + in->name() + "' has dims " + std::to_string(i.dims.x) + "x" +
                             std::to_string(i.dims.y) + "x" + std::to_string(i.dims.z) + ", '" + inputs[0]->name() +
                             "' has " + std::to_string(first.dims.x) + "x" + std::to_string(first.dims.y) + "x" +
                             std::to_string(first.dims.z) + ": time steps must agree");
    if (i.sourceType != first.sourceType)
      return invalidArgument("input '" + in->name() + "' holds " + voxelTypeName(i.sourceType) + ", '" +
                             inputs[0]->name() + "' " + voxelTypeName(first.sourceType) + ": time steps must agree");
    T += i.timesteps;
  }
  const Vec3l& d = first.dims;
  zarr::ArrayMeta meta;
  meta.shape = {T, d.z, d.y, d.x};
  meta.chunkShape = {1, B, B, B};
  meta.dataType = first.sourceType;
  meta.zstdLevel = options.zstdLevel;
  meta.dimensionNames = {"t", "z", "y", "x"};
  auto writer = zarr::ArrayWriter::create(path, meta);
  if (!writer) return writer.error();

  const size_t es = voxelTypeSize(first.sourceType);
  const int64_t plane = d.x * d.y;
  const int64_t cz = (d.z + B - 1) / B, cy = (d.y + B - 1) / B, cx = (d.x + B - 1) / B;
  std::vector<uint8_t> slab(size_t(B * plane) * es);
  std::vector<float> scratch;
  Summary sum;
  sum.timesteps = T;
  nlohmann::json ranges = nlohmann::json::array();
  std::vector<std::string> sources;
  int64_t tOut = 0, slabsDone = 0;
  const int64_t slabsAll = T * cz;
  for (SlabSource* in : inputs) {
    sources.push_back(in->name());
    for (int64_t t = 0; t < in->info().timesteps; ++t, ++tOut) {
      double lo = INFINITY, hi = -INFINITY;
      MinMaxGrid::Builder grid(d);
      for (int64_t k = 0; k < cz; ++k) {
        const int64_t z0 = k * B, nz = std::min(B, d.z - z0);
        if (auto st = in->readSlices(t, z0, nz, slab.data()); !st)
          return Error{st.error().code, "input '" + in->name() + "': " + st.error().message};
        sum.bytesIn += nz * plane * int64_t(es);
        dispatchVoxelType(first.sourceType, [&](auto zero) {
          rangeOf<decltype(zero)>(slab.data(), size_t(nz * plane), lo, hi);
          return 0;
        });
        zarr::addSlicesOfType(grid, first.sourceType, slab.data(), z0, nz, plane, scratch);
        // The slab's chunks, cut and compressed in parallel, then written in order.
        std::vector<Result<std::vector<uint8_t>>> encoded(size_t(cy * cx), Error{});
        tbb::parallel_for(int64_t(0), cy * cx, [&](int64_t c) {
          const int64_t j = c / cx, i = c % cx;
          std::vector<uint8_t> chunk(size_t(B * B * B) * es, 0);  // fill value 0 beyond the edges
          const int64_t y0 = j * B, x0 = i * B, ny = std::min(B, d.y - y0), nx = std::min(B, d.x - x0);
          for (int64_t z = 0; z < nz; ++z)
            for (int64_t y = 0; y < ny; ++y)
              std::memcpy(&chunk[size_t((z * B + y) * B) * es], &slab[size_t(z * plane + (y0 + y) * d.x + x0) * es],
                          size_t(nx) * es);
          encoded[size_t(c)] = writer->encode(chunk.data());
        });
        for (int64_t c = 0; c < cy * cx; ++c) {
          if (!encoded[size_t(c)]) return encoded[size_t(c)].error();
          if (auto st = writer->writeEncoded({tOut, k, c / cx, c % cx}, *encoded[size_t(c)]); !st) return st.error();
          ++sum.chunks;
        }
        ++slabsDone;
        if (options.progress) options.progress(slabsDone, slabsAll);
      }
      ranges.push_back(lo <= hi ? nlohmann::json::array({lo, hi}) : nlohmann::json::array({nullptr, nullptr}));
      if (auto st = writeGrid(path, tOut, grid.finish()); !st) return st.error();
    }
  }
  nlohmann::json attrs;
  auto& b = attrs["brickray"];
  const Vec3d sp = first.spacing();
  b["spacing"] = {sp.x, sp.y, sp.z};
  b["origin"] = {first.origin.x, first.origin.y, first.origin.z};
  b["axes"] = nlohmann::json::array();
  for (int c = 0; c < 3; ++c) {
    const Vec3d col = first.axes.column(c);
    b["axes"].push_back({col.x, col.y, col.z});
  }
  b["valueRange"] = ranges;
  b["sources"] = sources;
  writer->setAttributesJson(attrs.dump());
  if (auto st = writer->finish(); !st) return st.error();
  sum.bytesOut = writer->bytesWritten();
  sum.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return sum;
}

Result<int64_t> index(const std::string& store, const std::function<void(int64_t, int64_t)>& progress) {
  auto reader = zarr::ArrayReader::open(store);
  if (!reader) return reader.error();
  auto layout = zarr::volumeLayout(reader->meta(), store);
  if (!layout) return layout.error();
  const int64_t T = layout->timesteps;
  for (int64_t t = 0; t < T; ++t) {
    auto grid = zarr::computeGrid(*reader, t, [&](int64_t done, int64_t all) {
      if (progress) progress(t * all + done, T * all);
    });
    if (!grid) return grid.error();
    if (auto st = writeGrid(store, t, *grid); !st) return st.error();
  }
  return T;
}

}  // namespace brickray::ingest

#include "dataserver/ingest.h"

#include "common/brick.h"

#include <nlohmann/json.hpp>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cctype>
#include <cmath>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <optional>

#include "common/byte_order.h"
#include "common/minmax_grid.h"
#include "common/multiscale.h"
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
  if (name == "slab")
    return std::unique_ptr<SlabSource>(new ProceduralSlabs(slabField(), 0.0, 1.0, n, type, label));
  return invalidArgument("unknown procedural volume '" + name + "' (known: marschner-lobb, sphere, ramp, slab)");
}

namespace {

// The levels of a store being written, fed one level-0 slab at a time: each level keeps a slab
// of B of its own slices, cuts it into chunks when full, builds its grid and value range, and
// hands every second slice pair, averaged (zarr::downsampleSlices), to the level above. Memory:
// one slab and two slices per level (bufferBytes()).
class LevelChain {
 public:
  struct Level {
    VolumeInfo info;       // this level's placement
    std::string path;      // its array's folder
    std::optional<zarr::ArrayWriter> writer;  // null: level 0 of `brickray index --levels` (kept as is)
    std::vector<uint8_t> slab;
    int64_t slabSlices = 0, zNext = 0;
    std::optional<MinMaxGrid::Builder> grid;
    double lo = INFINITY, hi = -INFINITY;
    std::vector<uint8_t> pending, down;
    bool havePending = false;
    nlohmann::json ranges = nlohmann::json::array();
  };

  LevelChain(VoxelType type, int64_t brick) : type_(type), es_(voxelTypeSize(type)), B_(brick) {}
  // A sparse source: chunks are padded with `fill` (the arrays' fill value) and a chunk that
  // holds nothing else is left out.
  void setSparseFill(double fill) {
    fillChunk_.assign(size_t(B_ * B_ * B_) * es_, 0);
    dispatchVoxelType(type_, [&](auto zero) {
      using T = decltype(zero);
      const T v = T(fill);
      for (size_t i = 0; i < size_t(B_ * B_ * B_); ++i) std::memcpy(&fillChunk_[i * es_], &v, es_);
      return 0;
    });
  }
  std::vector<Level> levels;

  void beginStep() {
    for (Level& l : levels) {
      l.slabSlices = l.zNext = 0;
      l.havePending = false;
      l.lo = INFINITY;
      l.hi = -INFINITY;
      l.grid.emplace(l.info.dims);
      const size_t plane = size_t(l.info.dims.x * l.info.dims.y) * es_;
      l.slab.resize(size_t(B_) * plane);
      l.pending.resize(plane);
      const Vec3l up = zarr::levelDims(l.info.dims, 1);
      l.down.resize(size_t(up.x * up.y) * es_);
    }
  }
  // The voxel buffers the chain holds (every level's slab, pending and downsampled slices):
  // about (B + 2) slices of level 0 times 4/3 (each level's slice a quarter of the one below),
  // whatever the volume's depth.
  int64_t bufferBytes() const {
    int64_t n = 0;
    for (const Level& l : levels) n += int64_t(l.slab.capacity() + l.pending.capacity() + l.down.capacity());
    return n;
  }
  // Level 0's slab (its `slab` buffer, nz slices) of time step tOut.
  Status level0Slab(int64_t tOut, int64_t nz, Summary& sum) { return processSlab(0, tOut, nz, sum); }
  // The step's last slices, up the chain; then each level's grid and range.
  Status endStep(int64_t tOut, Summary& sum) {
    for (size_t k = 0; k < levels.size(); ++k) {
      Level& l = levels[k];
      if (l.slabSlices > 0)
        if (auto st = processSlab(k, tOut, l.slabSlices, sum); !st) return st;
      if (l.havePending && k + 1 < levels.size()) {
        zarr::downsampleSlices(type_, l.pending.data(), nullptr, l.info.dims, l.down.data());
        l.havePending = false;
        if (auto st = pushSlice(k + 1, tOut, l.down.data(), sum); !st) return st;
      }
    }
    for (Level& l : levels) {
      l.ranges.push_back(l.lo <= l.hi ? nlohmann::json::array({l.lo, l.hi}) : nlohmann::json::array({nullptr, nullptr}));
      if (l.writer)
        if (auto st = writeGrid(l.path, std::max<int64_t>(tOut, 0), l.grid->finish()); !st) return st;
    }
    return okStatus();
  }

 private:
  std::vector<uint8_t> fillChunk_;  // setSparseFill: one chunk of the fill value (empty: dense)

  Status pushSlice(size_t k, int64_t tOut, const uint8_t* slice, Summary& sum) {
    Level& l = levels[k];
    const size_t plane = size_t(l.info.dims.x * l.info.dims.y) * es_;
    std::memcpy(l.slab.data() + size_t(l.slabSlices) * plane, slice, plane);
    if (++l.slabSlices == B_) return processSlab(k, tOut, B_, sum);
    return okStatus();
  }

  Status processSlab(size_t k, int64_t tOut, int64_t nz, Summary& sum) {
    Level& l = levels[k];
    const Vec3l& d = l.info.dims;
    const int64_t plane = d.x * d.y, z0 = l.zNext;
    l.zNext += nz;
    l.slabSlices = 0;
    if (l.writer) {
      dispatchVoxelType(type_, [&](auto zero) {
        rangeOf<decltype(zero)>(l.slab.data(), size_t(nz * plane), l.lo, l.hi);
        return 0;
      });
      zarr::addSlicesOfType(*l.grid, type_, l.slab.data(), z0, nz, plane, scratch_);
      // The slab's chunks, cut and compressed in parallel, then written in order.
      const int64_t cy = (d.y + B_ - 1) / B_, cx = (d.x + B_ - 1) / B_;
      std::vector<Result<std::vector<uint8_t>>> encoded(size_t(cy * cx), Error{});
      std::vector<uint8_t> leftOut(size_t(cy * cx), 0);
      const size_t es = es_;
      const int64_t B = B_;
      const bool sparse = !fillChunk_.empty();
      tbb::parallel_for(int64_t(0), cy * cx, [&](int64_t c) {
        const int64_t j = c / cx, i = c % cx;
        // The fill value beyond the edges (0, or a sparse source's background).
        std::vector<uint8_t> chunk = sparse ? fillChunk_ : std::vector<uint8_t>(size_t(B * B * B) * es, 0);
        const int64_t y0 = j * B, x0 = i * B, ny = std::min(B, d.y - y0), nx = std::min(B, d.x - x0);
        for (int64_t z = 0; z < nz; ++z)
          for (int64_t y = 0; y < ny; ++y)
            std::memcpy(&chunk[size_t((z * B + y) * B) * es], &l.slab[size_t(z * plane + (y0 + y) * d.x + x0) * es],
                        size_t(nx) * es);
        if (sparse && chunk == fillChunk_) {
          leftOut[size_t(c)] = 1;
          encoded[size_t(c)] = std::vector<uint8_t>{};
          return;
        }
        encoded[size_t(c)] = l.writer->encode(chunk.data());
      });
      for (int64_t c = 0; c < cy * cx; ++c) {
        if (!encoded[size_t(c)]) return encoded[size_t(c)].error();
        if (leftOut[size_t(c)]) {
          ++sum.chunksLeftOut;
          continue;
        }
        // tOut < 0: an array without a time axis (levels added to another tool's 3D array).
        const std::vector<int64_t> index = tOut < 0 ? std::vector<int64_t>{z0 / B_, c / cx, c % cx}
                                                    : std::vector<int64_t>{tOut, z0 / B_, c / cx, c % cx};
        if (auto st = l.writer->writeEncoded(index, *encoded[size_t(c)]); !st) return st.error();
        ++sum.chunks;
      }
    }
    if (k + 1 >= levels.size()) return okStatus();
    // Every slice pair, averaged, to the level above.
    for (int64_t z = 0; z < nz; ++z) {
      const uint8_t* slice = l.slab.data() + size_t(z * plane) * es_;
      if (!l.havePending) {
        std::memcpy(l.pending.data(), slice, size_t(plane) * es_);
        l.havePending = true;
        continue;
      }
      zarr::downsampleSlices(type_, l.pending.data(), slice, d, l.down.data());
      l.havePending = false;
      if (auto st = pushSlice(k + 1, tOut, l.down.data(), sum); !st) return st;
    }
    return okStatus();
  }

  VoxelType type_;
  size_t es_;
  int64_t B_;
  std::vector<float> scratch_;
};

nlohmann::json placementJson(const VolumeInfo& v) {
  nlohmann::json b;
  const Vec3d sp = v.spacing();
  b["spacing"] = {sp.x, sp.y, sp.z};
  b["origin"] = {v.origin.x, v.origin.y, v.origin.z};
  b["axes"] = nlohmann::json::array();
  for (int c = 0; c < 3; ++c) {
    const Vec3d col = v.axes.column(c);
    b["axes"].push_back({col.x, col.y, col.z});
  }
  return b;
}

// One level's array: shape (T, Z, Y, X), chunk (1, B, B, B); without a time axis (levels added
// to another tool's 3D array) (Z, Y, X), chunk (B, B, B).
Result<zarr::ArrayWriter> levelWriter(const std::string& path, const Vec3l& d, int64_t T, int64_t B, VoxelType type,
                                      int zstdLevel, bool hasTime = true, double fillValue = 0.0) {
  zarr::ArrayMeta meta;
  meta.fillValue = fillValue;
  meta.shape = hasTime ? std::vector<int64_t>{T, d.z, d.y, d.x} : std::vector<int64_t>{d.z, d.y, d.x};
  meta.chunkShape = hasTime ? std::vector<int64_t>{1, B, B, B} : std::vector<int64_t>{B, B, B};
  meta.dataType = type;
  meta.zstdLevel = zstdLevel;
  meta.dimensionNames = hasTime ? std::vector<std::string>{"t", "z", "y", "x"} : std::vector<std::string>{"z", "y", "x"};
  return zarr::ArrayWriter::create(path, meta);
}

// Time step t of `in`, slab by slab of B slices, through the chain as its level 0's step tOut
// (tOut < 0: an array without a time axis); afterSlab() after each slab.
Status feedStep(LevelChain& chain, SlabSource& in, int64_t t, int64_t tOut, int64_t B, Summary& sum,
                const std::function<void()>& afterSlab) {
  chain.beginStep();
  sum.bufferBytes = std::max(sum.bufferBytes, chain.bufferBytes());
  std::vector<uint8_t>& slab = chain.levels[0].slab;
  const Vec3l& d = in.info().dims;
  const int64_t bytesPerSlice = d.x * d.y * int64_t(voxelTypeSize(in.info().sourceType));
  for (int64_t z0 = 0; z0 < d.z; z0 += B) {
    const int64_t nz = std::min(B, d.z - z0);
    if (auto st = in.readSlices(t, z0, nz, slab.data()); !st)
      return Error{st.error().code, "input '" + in.name() + "': " + st.error().message};
    sum.bytesIn += nz * bytesPerSlice;
    if (auto st = chain.level0Slab(tOut, nz, sum); !st) return st;
    afterSlab();
  }
  return chain.endStep(tOut, sum);
}

// Finishes every written level's array (its attributes: placement, value ranges, sources).
Status finishLevels(LevelChain& chain, const std::vector<std::string>& sources, Summary& sum) {
  for (size_t k = 0; k < chain.levels.size(); ++k) {
    LevelChain::Level& l = chain.levels[k];
    if (!l.writer) continue;
    nlohmann::json attrs;
    attrs["brickray"] = placementJson(l.info);
    attrs["brickray"]["valueRange"] = l.ranges;
    attrs["brickray"]["sources"] = sources;
    if (chain.levels.size() > 1) attrs["brickray"]["level"] = k;
    l.writer->setAttributesJson(attrs.dump());
    if (auto st = l.writer->finish(); !st) return st;
    sum.bytesOut += l.writer->bytesWritten();
  }
  return okStatus();
}

}  // namespace

Result<Summary> ingest(const std::vector<SlabSource*>& inputs, const std::string& path, const Options& options) {
  const auto start = std::chrono::steady_clock::now();
  if (inputs.empty()) return invalidArgument("ingest: no input");
  const int64_t B = options.brick;
  if (B < 8 || B > 1024 || (B & (B - 1)) != 0)
    return invalidArgument("--brick " + std::to_string(B) + ": must be a power of two in [8, 1024]");
  if (options.levels < 0 || options.levels > 30)
    return invalidArgument("--levels " + std::to_string(options.levels) + ": must be auto or 1 … 30");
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
  // levels 1: a plain array (the single-level store); else an OME-Zarr group, level k in PATH/k.
  const bool group = options.levels != 1;
  const int L = options.levels == 0 ? zarr::autoLevels(d, B) : options.levels;
  if (group) {
    std::error_code ec;
    if (std::filesystem::exists(path, ec) && !std::filesystem::is_empty(path, ec))
      return invalidArgument("store '" + path + "' exists and is not empty (remove it first)");
  }
  LevelChain chain(first.sourceType, B);
  // Sparse inputs (every one with the same background): chunks of background only are left
  // out of every level (a level's mean of background is the background).
  std::optional<double> background = inputs[0]->background();
  for (SlabSource* in : inputs)
    if (in->background() != background) background.reset();
  if (background) chain.setSparseFill(*background);
  for (int k = 0; k < L; ++k) {
    LevelChain::Level l;
    l.info = zarr::levelInfo(first, k);
    l.path = group ? (std::filesystem::path(path) / std::to_string(k)).string() : path;
    auto w = levelWriter(l.path, l.info.dims, T, B, first.sourceType, options.zstdLevel, true, background.value_or(0.0));
    if (!w) return w.error();
    l.writer.emplace(std::move(w).value());
    chain.levels.push_back(std::move(l));
  }
  const int64_t cz = (d.z + B - 1) / B;
  Summary sum;
  sum.timesteps = T;
  sum.levels = L;
  std::vector<std::string> sources;
  int64_t tOut = 0, slabsDone = 0;
  const int64_t slabsAll = T * cz;
  for (SlabSource* in : inputs) {
    sources.push_back(in->name());
    for (int64_t t = 0; t < in->info().timesteps; ++t, ++tOut) {
      auto st = feedStep(chain, *in, t, tOut, B, sum, [&] {
        ++slabsDone;
        if (options.progress) options.progress(slabsDone, slabsAll);
      });
      if (!st) return st.error();
    }
  }
  if (auto st = finishLevels(chain, sources, sum); !st) return st.error();
  if (group) {
    nlohmann::json attrs = {{"ome", nlohmann::json::parse(zarr::omeAttributes(L, first.spacing(), first.origin, true,
                                                                              std::filesystem::path(path).filename()))}};
    attrs["brickray"] = placementJson(first);
    attrs["brickray"]["levels"] = L;
    attrs["brickray"]["sources"] = sources;
    if (auto st = zarr::writeGroupMeta(path, attrs.dump()); !st) return st.error();
  }
  sum.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return sum;
}

namespace {

// Every time step's sidecar grid of the first `count` levels of a store (all when negative),
// computed from their chunks. Returns level 0's time steps.
Result<int64_t> indexLevels(const zarr::Multiscale& ms, const std::function<void(int64_t, int64_t)>& progress,
                            int count = -1) {
  const size_t n = count < 0 ? ms.levels.size() : std::min(ms.levels.size(), size_t(count));
  std::vector<int64_t> steps;
  int64_t done = 0, all = 0;
  for (size_t k = 0; k < n; ++k) {
    auto layout = zarr::volumeLayout(ms.levels[k].meta, ms.levels[k].path);
    if (!layout) return layout.error();
    steps.push_back(layout->timesteps);
    all += layout->timesteps;
  }
  for (size_t k = 0; k < n; ++k) {
    const zarr::LevelRef& l = ms.levels[k];
    auto reader = zarr::ArrayReader::open(l.path);
    if (!reader) return reader.error();
    for (int64_t t = 0; t < steps[k]; ++t, ++done) {
      auto grid = zarr::computeGrid(*reader, t, [&](int64_t d, int64_t a) {
        if (progress) progress(done * a + d, all * a);
      });
      if (!grid) return grid.error();
      if (auto st = writeGrid(l.path, t, *grid); !st) return st.error();
    }
  }
  return steps.empty() ? int64_t(0) : steps[0];
}

// The name of the level after `names` (all digits: the next number; PREFIXdigits: the same
// prefix and the next number; otherwise the level's index).
std::string nextLevelName(const std::vector<std::string>& names, int index) {
  const std::string& last = names.back();
  size_t p = last.size();
  while (p > 0 && std::isdigit(static_cast<unsigned char>(last[p - 1]))) --p;
  if (p == last.size()) return std::to_string(index);
  return last.substr(0, p) + std::to_string(std::stoll(last.substr(p)) + 1);
}

// The array folder of a plain array moved one level down, into ROOT/0: ROOT becomes a group.
Status moveArrayDown(const std::string& root) {
  namespace fs = std::filesystem;
  const fs::path tmp = fs::path(root) / ".level0.partial", dst = fs::path(root) / "0";
  std::error_code ec;
  if (fs::exists(dst, ec)) return invalidArgument("'" + dst.string() + "' exists: cannot make '" + root + "' a group");
  fs::create_directories(tmp, ec);
  if (ec) return dataLoss("cannot create '" + tmp.string() + "': " + ec.message());
  // zarr.json last, so an interruption leaves either the array or the moved one complete.
  std::vector<fs::path> entries;
  for (const auto& e : fs::directory_iterator(root)) {
    if (e.path() == tmp || e.path().filename() == "zarr.json") continue;
    entries.push_back(e.path());
  }
  entries.push_back(fs::path(root) / "zarr.json");
  for (const fs::path& e : entries) {
    fs::rename(e, tmp / e.filename(), ec);
    if (ec) return dataLoss("cannot move '" + e.string() + "' into '" + tmp.string() + "': " + ec.message());
  }
  fs::rename(tmp, dst, ec);
  if (ec) return dataLoss("cannot rename '" + tmp.string() + "' to '" + dst.string() + "': " + ec.message());
  // OME-Zarr 0.5 wants dimension_names on every level's array, naming the group's axes.
  const std::string metaPath = (dst / "zarr.json").string();
  std::ifstream in(metaPath);
  nlohmann::json j = nlohmann::json::parse(in, nullptr, false);
  if (!j.is_object() || !j.contains("shape") || !j["shape"].is_array())
    return dataLoss(metaPath + ": not an array's zarr.json after the move");
  if (!j.contains("dimension_names") || !j["dimension_names"].is_array()) {
    j["dimension_names"] = j["shape"].size() == 4 ? nlohmann::json{"t", "z", "y", "x"} : nlohmann::json{"z", "y", "x"};
    const std::string text = j.dump(2);
    if (auto st = zarr::writeFileAtomically(metaPath, text.data(), text.size()); !st) return st;
  }
  return okStatus();
}

class ArraySlabs final : public SlabSource {
 public:
  ArraySlabs(zarr::ArrayReader reader, VolumeInfo info) : reader_(std::move(reader)), info_(std::move(info)) {}
  const VolumeInfo& info() const override { return info_; }
  std::string name() const override { return reader_.path(); }
  Status readSlices(int64_t t, int64_t z0, int64_t n, void* out) override {
    return zarr::readSlices(reader_, t, z0, n, out);
  }

 private:
  zarr::ArrayReader reader_;
  VolumeInfo info_;
};

}  // namespace

Result<int64_t> index(const std::string& store, const std::function<void(int64_t, int64_t)>& progress) {
  auto ms = zarr::openMultiscale(store);
  if (!ms) return ms.error();
  return indexLevels(*ms, progress);
}

Result<LevelsAdded> addLevels(const std::string& store, int levels, const std::function<void(int64_t, int64_t)>& progress) {
  namespace fs = std::filesystem;
  if (levels < 0 || levels > 30) return invalidArgument("--levels " + std::to_string(levels) + ": must be auto or 1 … 30");
  auto ms = zarr::openMultiscale(store);
  if (!ms) return ms.error();
  auto vols = describeLevels(*ms);
  if (!vols) return vols.error();
  const StoreVolume& v0 = (*vols)[0];
  const int want = levels == 0 ? zarr::autoLevels(v0.info.dims, v0.brick) : levels;
  LevelsAdded out;
  out.before = int(ms->levels.size());
  out.after = std::max(out.before, want);
  if (want > out.before) {
    if (!ms->group) {
      if (auto st = moveArrayDown(store); !st) return st.error();
      ms->levels[0].name = "0";
      ms->levels[0].path = (fs::path(store) / "0").string();
    }
    // The coarsest level, read slab by slab, starts the chain; the new levels follow it.
    const zarr::LevelRef& base = ms->levels.back();
    const StoreVolume& bv = vols->back();
    auto reader = zarr::ArrayReader::open(base.path);
    if (!reader) return reader.error();
    const VoxelType type = base.meta.dataType;
    const int64_t B = bv.brick, T = bv.info.timesteps;
    LevelChain chain(type, B);
    std::vector<std::string> names;
    for (const auto& l : ms->levels) names.push_back(l.name);
    {
      LevelChain::Level l;
      l.info = bv.info;
      l.path = base.path;
      chain.levels.push_back(std::move(l));
    }
    for (int k = out.before; k < want; ++k) {
      LevelChain::Level l;
      l.info = zarr::levelInfo(bv.info, k - out.before + 1);
      const std::string name = nextLevelName(names, k);
      names.push_back(name);
      l.path = (fs::path(store) / name).string();
      auto w = levelWriter(l.path, l.info.dims, T, B, type, zarr::ArrayMeta{}.zstdLevel, bv.layout.hasTime);
      if (!w) return w.error();
      l.writer.emplace(std::move(w).value());
      chain.levels.push_back(std::move(l));
    }
    ArraySlabs src(std::move(reader).value(), bv.info);
    const int64_t cz = (bv.info.dims.z + B - 1) / B;
    Summary sum;
    int64_t slabsDone = 0;
    for (int64_t t = 0; t < T; ++t) {
      auto st = feedStep(chain, src, t, bv.layout.hasTime ? t : -1, B, sum, [&] {
        ++slabsDone;
        if (progress) progress(slabsDone, T * cz);
      });
      if (!st) return st.error();
    }
    if (auto st = finishLevels(chain, {store}, sum); !st) return st.error();
    // The group's metadata: the datasets so far, and the new ones (2× the coarsest, with the
    // voxel centres of the mean).
    nlohmann::json attrs = nlohmann::json::parse(ms->group ? ms->groupAttributesJson : std::string("{}"));
    if (!ms->group) {
      attrs = nlohmann::json::parse(zarr::omeAttributes(out.after, v0.info.spacing(), v0.info.origin, v0.layout.hasTime,
                                                        fs::path(store).filename()));
      attrs = {{"ome", attrs}};
      attrs["brickray"] = placementJson(v0.info);
    } else {
      nlohmann::json& ome = attrs.contains("ome") ? attrs["ome"] : attrs;
      nlohmann::json& datasets = ome["multiscales"][0]["datasets"];
      const zarr::LevelRef& last = ms->levels.back();
      const size_t rank = last.meta.shape.size();
      for (int k = out.before; k < want; ++k) {
        const double f = std::ldexp(1.0, k - out.before + 1), half = (f - 1.0) / 2.0;
        nlohmann::json scale = nlohmann::json::array(), trans = nlohmann::json::array();
        if (rank == 4) {
          scale.push_back(1.0);
          trans.push_back(0.0);
        }
        // In the dataset's own terms: the multiscale's transformations apply on top of these,
        // so the new scale and translation are relative to the coarsest dataset's.
        const nlohmann::json lastT = datasets.back()["coordinateTransformations"];
        std::vector<double> ls(rank, 1.0), lt(rank, 0.0);
        for (const auto& tr : lastT) {
          if (tr.value("type", "") == "scale")
            for (size_t a = 0; a < rank; ++a) ls[a] = tr["scale"][a].get<double>();
          if (tr.value("type", "") == "translation")
            for (size_t a = 0; a < rank; ++a) lt[a] = tr["translation"][a].get<double>();
        }
        for (size_t a = rank - 3; a < rank; ++a) {
          scale.push_back(ls[a] * f);
          trans.push_back(lt[a] + ls[a] * half);
        }
        datasets.push_back({{"path", names[size_t(k)]},
                            {"coordinateTransformations",
                             nlohmann::json::array({{{"type", "scale"}, {"scale", scale}},
                                                    {{"type", "translation"}, {"translation", trans}}})}});
      }
      if (attrs.contains("brickray") && attrs["brickray"].is_object()) attrs["brickray"]["levels"] = out.after;
    }
    if (auto st = zarr::writeGroupMeta(store, attrs.dump()); !st) return st.error();
    out.chunks = sum.chunks;
  }
  // The levels there were (the new ones got their grids as they were written).
  auto again = zarr::openMultiscale(store);
  if (!again) return again.error();
  auto n = indexLevels(*again, {}, out.before);
  if (!n) return n.error();
  return out;
}

}  // namespace brickray::ingest

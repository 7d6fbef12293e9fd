#include "worker/render/store_brick_source.h"

#include <nlohmann/json.hpp>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>

namespace brickray::render {

namespace {

namespace fs = std::filesystem;

BrickType brickTypeFor(VoxelType t) {
  switch (t) {
    case VoxelType::kUInt8: return BrickType::kUInt8;
    case VoxelType::kUInt16: return BrickType::kUInt16;
    case VoxelType::kInt8:
    case VoxelType::kInt16: return BrickType::kInt16;
    default: return BrickType::kFloat32;
  }
}

size_t brickElementSize(BrickType t) {
  switch (t) {
    case BrickType::kUInt8: return 1;
    case BrickType::kUInt16:
    case BrickType::kInt16: return 2;
    case BrickType::kFloat32: return 4;
  }
  return 4;
}

// Element i of `src` (store type) written as the brick type into dst.
void convertElement(VoxelType from, const uint8_t* src, BrickType to, uint8_t* dst) {
  const double v = dispatchVoxelType(from, [&](auto zero) {
    using T = decltype(zero);
    T x;
    std::memcpy(&x, src, sizeof(T));
    return double(x);
  });
  switch (to) {
    case BrickType::kUInt8: *dst = uint8_t(v); break;
    case BrickType::kUInt16: {
      const uint16_t x = uint16_t(v);
      std::memcpy(dst, &x, 2);
      break;
    }
    case BrickType::kInt16: {
      const int16_t x = int16_t(v);
      std::memcpy(dst, &x, 2);
      break;
    }
    case BrickType::kFloat32: {
      const float x = float(v);
      std::memcpy(dst, &x, 4);
      break;
    }
  }
}

}  // namespace

Result<std::unique_ptr<StoreBrickSource>> StoreBrickSource::open(const std::string& path) {
  auto reader = zarr::ArrayReader::open(path);
  if (!reader) return reader.error();
  auto layout = zarr::volumeLayout(reader->meta(), path);
  if (!layout) return layout.error();
  const auto& cs = reader->meta().chunkShape;
  const size_t o = layout->hasTime ? 1 : 0;
  const int64_t b = cs[o];
  if (cs[o + 1] != b || cs[o + 2] != b || b < MinMaxGrid::kLeafCells || (b & (b - 1)) != 0)
    return invalidArgument("store '" + path + "': rendering needs cubic chunks with a power-of-two edge of at least 8 "
                           "voxels, this one has chunks " + std::to_string(cs[o + 2]) + "x" + std::to_string(cs[o + 1]) +
                           "x" + std::to_string(cs[o]) + " (re-ingest it with brickray ingest --brick)");
  std::unique_ptr<StoreBrickSource> s(new StoreBrickSource());
  s->layout_ = *layout;
  s->brick_ = b;
  s->type_ = brickTypeFor(reader->meta().dataType);
  s->info_.dims = layout->dims;
  s->info_.timesteps = layout->timesteps;
  s->info_.sourceType = reader->meta().dataType;
  s->info_.sourcePath = path;
  // Placement and value ranges from brickray's attributes when the store has them.
  const nlohmann::json attrs = nlohmann::json::parse(reader->meta().attributesJson, nullptr, false);
  bool haveRange = false;
  if (attrs.is_object() && attrs.contains("brickray") && attrs["brickray"].is_object()) {
    const auto& br = attrs["brickray"];
    try {
      if (br.contains("axes")) {
        const auto& a = br["axes"];
        auto col = [&](int i) { return Vec3d{a[i][0].get<double>(), a[i][1].get<double>(), a[i][2].get<double>()}; };
        s->info_.axes = Mat3d::fromColumns(col(0), col(1), col(2));
      }
      if (br.contains("origin"))
        s->info_.origin = {br["origin"][0].get<double>(), br["origin"][1].get<double>(), br["origin"][2].get<double>()};
      if (br.contains("valueRange")) {
        double lo = std::numeric_limits<double>::infinity(), hi = -lo;
        for (const auto& r : br["valueRange"])
          if (r.is_array() && r.size() == 2 && r[0].is_number() && r[1].is_number()) {
            lo = std::min(lo, r[0].get<double>());
            hi = std::max(hi, r[1].get<double>());
          }
        if (lo <= hi) {
          s->valueMin_ = lo;
          s->valueMax_ = hi;
        }
        haveRange = true;
      }
    } catch (const std::exception& e) {
      return invalidArgument(path + "/zarr.json: attributes.brickray: " + e.what());
    }
  }
  if (s->info_.axes.determinant() == 0.0) return invalidArgument(path + "/zarr.json: attributes.brickray.axes are degenerate");
  s->reader_.emplace(std::move(reader).value());
  s->grids_ = std::make_unique<GridCache>(layout->timesteps);
  if (!haveRange) {  // another tool's store: the range from every time step's grid
    double lo = std::numeric_limits<double>::infinity(), hi = -lo;
    for (int64_t t = 0; t < layout->timesteps; ++t) {
      const MinMaxGrid& g = s->grid(t);
      if (g.valueMin() <= g.valueMax()) {
        lo = std::min(lo, double(g.valueMin()));
        hi = std::max(hi, double(g.valueMax()));
      }
    }
    if (auto st = s->error(); !st) return st.error();
    if (lo <= hi) {
      s->valueMin_ = lo;
      s->valueMax_ = hi;
    }
  }
  return s;
}

void StoreBrickSource::fail(const Error& e) {
  std::lock_guard<std::mutex> lock(errorMutex_);
  if (!error_) error_ = e;
}

Status StoreBrickSource::error() const {
  std::lock_guard<std::mutex> lock(errorMutex_);
  if (error_) return *error_;
  return okStatus();
}

const std::vector<uint8_t>* StoreBrickSource::chunk(int64_t t, const Vec3l& c) {
  const auto& m = reader_->meta();
  const auto counts = m.chunkCounts();
  const size_t o = layout_.hasTime ? 1 : 0;
  const int64_t ct = layout_.hasTime ? m.chunkShape[0] : 1;
  const int64_t tc = t / ct;
  const int64_t key = c.x + counts[o + 2] * (c.y + counts[o + 1] * c.z);
  Chunk* ch;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto& p = chunks_[{tc, key}];
    if (!p) p = std::make_unique<Chunk>();
    ch = p.get();
  }
  std::call_once(ch->once, [&] {
    std::vector<int64_t> idx;
    if (layout_.hasTime) idx.push_back(tc);
    idx.insert(idx.end(), {c.z, c.y, c.x});
    auto r = reader_->readChunk(idx);
    if (!r) {
      fail(r.error());
      return;
    }
    ch->decoded = std::move(r).value();
    ++chunksDecoded_;
  });
  return ch->decoded.empty() ? nullptr : &ch->decoded;
}

BrickView StoreBrickSource::brick(int64_t t, const Vec3l& b) {
  const int64_t B = brick_, E = B + 1;
  const Vec3l& d = info_.dims;
  const Vec3l nb{(d.x - 1 + B - 1) / B, (d.y - 1 + B - 1) / B, (d.z - 1 + B - 1) / B};
  Brick* br;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto& p = bricks_[{t, b.x + nb.x * (b.y + nb.y * b.z)}];
    if (!p) p = std::make_unique<Brick>();
    br = p.get();
  }
  std::call_once(br->once, [&] {
    const size_t es = brickElementSize(type_), ses = reader_->meta().elementSize();
    br->voxels.assign(size_t(E * E * E) * es, 0);
    const auto& m = reader_->meta();
    const int64_t ct = layout_.hasTime ? m.chunkShape[0] : 1;
    const size_t tOff = size_t((t % ct) * B * B * B) * ses;
    const auto counts = m.chunkCounts();
    const size_t o = layout_.hasTime ? 1 : 0;
    bool failed = false;
    // The brick's voxels [bB, bB + B] per axis: chunk b, and voxel layer B from chunk b + 1.
    for (int dz = 0; dz < 2; ++dz)
      for (int dy = 0; dy < 2; ++dy)
        for (int dx = 0; dx < 2; ++dx) {
          const Vec3l c{b.x + dx, b.y + dy, b.z + dz};
          if (c.x >= counts[o + 2] || c.y >= counts[o + 1] || c.z >= counts[o]) continue;
          const std::vector<uint8_t>* data = chunk(t, c);
          if (!data) {
            failed = true;
            continue;
          }
          // Local ranges inside the brick: [0, B) from chunk b, [B, B + 1) from chunk b + 1.
          const int64_t x0 = dx ? B : 0, x1 = dx ? E : B, y0 = dy ? B : 0, y1 = dy ? E : B, z0 = dz ? B : 0, z1 = dz ? E : B;
          for (int64_t z = z0; z < z1; ++z)
            for (int64_t y = y0; y < y1; ++y)
              for (int64_t x = x0; x < x1; ++x) {
                const int64_t gx = b.x * B + x, gy = b.y * B + y, gz = b.z * B + z;
                if (gx >= d.x || gy >= d.y || gz >= d.z) continue;
                const int64_t lx = x - (dx ? B : 0), ly = y - (dy ? B : 0), lz = z - (dz ? B : 0);
                convertElement(m.dataType, data->data() + tOff + size_t(lx + B * (ly + B * lz)) * ses, type_,
                               br->voxels.data() + size_t(x + E * (y + E * z)) * es);
              }
        }
    if (failed) {  // NaN voxels: no surface, no contribution (the error is kept for the caller)
      const size_t n = size_t(E * E * E);
      if (type_ == BrickType::kFloat32) {
        const float nan = std::numeric_limits<float>::quiet_NaN();
        for (size_t i = 0; i < n; ++i) std::memcpy(br->voxels.data() + i * 4, &nan, 4);
      }
    }
  });
  BrickView v;
  v.voxels = br->voxels.data();
  v.strideY = E;
  v.strideZ = E * E;
  v.firstVoxel = {b.x * B, b.y * B, b.z * B};
  return v;
}

const MinMaxGrid& StoreBrickSource::grid(int64_t t) {
  return grids_->get(t, [&](int64_t step, MinMaxGrid& grid) {
    const std::string side = (fs::path(info_.sourcePath) / "minmax" / ("t" + std::to_string(step) + ".grid")).string();
    std::error_code ec;
    if (fs::exists(side, ec)) {
      std::ifstream f(side, std::ios::binary);
      std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
      auto g = MinMaxGrid::deserialize(bytes, side);
      const Vec3l cells{info_.dims.x - 1, info_.dims.y - 1, info_.dims.z - 1};
      if (g.ok() && g->cellDims() == cells) {
        grid = std::move(g).value();
        return false;  // loaded, not built
      }
    }
    auto g = zarr::computeGrid(*reader_, step);
    if (g.ok())
      grid = std::move(g).value();
    else
      fail(g.error());
    return true;
  });
}

}  // namespace brickray::render

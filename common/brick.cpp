#include "common/brick.h"

#include <cmath>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>

namespace brickray {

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

const char* brickTypeName(BrickType t) {
  switch (t) {
    case BrickType::kUInt8: return "uint8";
    case BrickType::kUInt16: return "uint16";
    case BrickType::kInt16: return "int16";
    case BrickType::kFloat32: return "float32";
  }
  return "float32";
}

Result<StoreVolume> describeStore(const zarr::ArrayMeta& meta, const std::string& path) {
  auto layout = zarr::volumeLayout(meta, path);
  if (!layout) return layout.error();
  const auto& cs = meta.chunkShape;
  const size_t o = layout->hasTime ? 1 : 0;
  const int64_t b = cs[o];
  if (cs[o + 1] != b || cs[o + 2] != b || b < MinMaxGrid::kLeafCells || (b & (b - 1)) != 0)
    return invalidArgument("store '" + path + "': rendering needs cubic chunks with a power-of-two edge of at least 8 "
                           "voxels, this one has chunks " + std::to_string(cs[o + 2]) + "x" + std::to_string(cs[o + 1]) +
                           "x" + std::to_string(cs[o]) + " (re-ingest it with brickray ingest --brick)");
  StoreVolume s;
  s.layout = *layout;
  s.brick = b;
  s.type = brickTypeFor(meta.dataType);
  s.info.dims = layout->dims;
  s.info.timesteps = layout->timesteps;
  s.info.sourceType = meta.dataType;
  s.info.sourcePath = path;
  // Placement and value ranges from brickray's attributes when the store has them.
  const nlohmann::json attrs = nlohmann::json::parse(meta.attributesJson, nullptr, false);
  if (attrs.is_object() && attrs.contains("brickray") && attrs["brickray"].is_object()) {
    const auto& br = attrs["brickray"];
    const std::string where = path + "/zarr.json: attributes.brickray.";
    // Three finite numbers (a column of the axes, the origin), checked before they are read.
    auto vec3 = [&](const nlohmann::json& v, const std::string& field) -> Result<Vec3d> {
      if (!v.is_array() || v.size() != 3) return invalidArgument(where + field + ": must be an array of 3 numbers, not " + v.dump());
      Vec3d out;
      for (int i = 0; i < 3; ++i) {
        if (!v[size_t(i)].is_number() || !std::isfinite(v[size_t(i)].get<double>()))
          return invalidArgument(where + field + "[" + std::to_string(i) + "]: must be a finite number, not " +
                                 v[size_t(i)].dump());
        out[i] = v[size_t(i)].get<double>();
      }
      return out;
    };
    s.placed = br.contains("axes") || br.contains("origin");
    if (br.contains("axes")) {
      const auto& a = br["axes"];
      if (!a.is_array() || a.size() != 3)
        return invalidArgument(where + "axes: must be 3 columns of 3 numbers, not " + a.dump());
      Vec3d col[3];
      for (int i = 0; i < 3; ++i) {
        auto c = vec3(a[size_t(i)], "axes[" + std::to_string(i) + "]");
        if (!c) return c.error();
        col[i] = *c;
      }
      s.info.axes = Mat3d::fromColumns(col[0], col[1], col[2]);
    }
    if (br.contains("origin")) {
      auto o = vec3(br["origin"], "origin");
      if (!o) return o.error();
      s.info.origin = *o;
    }
    if (br.contains("valueRange")) {
      if (!br["valueRange"].is_array())
        return invalidArgument(where + "valueRange: must be an array of [min, max] pairs, not " + br["valueRange"].dump());
      double lo = std::numeric_limits<double>::infinity(), hi = -lo;
      for (const auto& r : br["valueRange"])
        if (r.is_array() && r.size() == 2 && r[0].is_number() && r[1].is_number()) {
          lo = std::min(lo, r[0].get<double>());
          hi = std::max(hi, r[1].get<double>());
        }
      if (lo <= hi) {
        s.valueMin = lo;
        s.valueMax = hi;
      }
      s.haveRange = true;
    }
  }
  if (s.info.axes.determinant() == 0.0) return invalidArgument(path + "/zarr.json: attributes.brickray.axes are degenerate");
  return s;
}

Result<std::vector<StoreVolume>> describeLevels(const zarr::Multiscale& store) {
  std::vector<StoreVolume> out;
  for (const zarr::LevelRef& l : store.levels) {
    auto v = describeStore(l.meta, l.path);
    if (!v) return v.error();
    if (!v->placed && l.hasOmePlacement) {
      v->info.axes = Mat3d::diagonal(l.scale);
      v->info.origin = l.translation;
    }
    if (!out.empty() && v->info.timesteps != out[0].info.timesteps)
      return invalidArgument(l.path + ": level " + std::to_string(out.size()) + " has " +
                             std::to_string(v->info.timesteps) + " time steps, level 0 has " +
                             std::to_string(out[0].info.timesteps));
    out.push_back(*v);
  }
  return out;
}

std::string storeGridPath(const std::string& store, int64_t t) {
  return (std::filesystem::path(store) / "minmax" / ("t" + std::to_string(t) + ".grid")).string();
}

Result<MinMaxGrid> storeGrid(const zarr::ArrayReader& reader, const StoreVolume& volume, int64_t t, bool& computed) {
  const std::string side = storeGridPath(reader.path(), t);
  std::error_code ec;
  computed = false;
  if (std::filesystem::exists(side, ec)) {
    std::ifstream f(side, std::ios::binary);
    std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    // A corrupt sidecar is an error naming it (it would skip the wrong space), not a silent
    // rebuild; one of another volume's size (a stale file) is rebuilt.
    auto g = MinMaxGrid::deserialize(bytes, side);
    if (!g) return g.error();
    const Vec3l& d = volume.info.dims;
    if (g->cellDims() == Vec3l{d.x - 1, d.y - 1, d.z - 1}) return g;
  }
  computed = true;
  return zarr::computeGrid(reader, t);
}

BrickAssembler::BrickAssembler(const zarr::ArrayMeta& meta, const StoreVolume& v)
    : brick_(v.brick),
      es_(brickElementSize(v.type)),
      brickBytes_(size_t((v.brick + 1) * (v.brick + 1) * (v.brick + 1)) * brickElementSize(v.type)),
      type_(v.type),
      stored_(meta.dataType),
      dims_(v.info.dims),
      timesteps_(v.info.timesteps),
      hasTime_(v.layout.hasTime),
      timeChunk_(v.layout.hasTime ? meta.chunkShape[0] : 1) {
  const auto n = meta.chunkCounts();
  const size_t o = hasTime_ ? 1 : 0;
  counts_ = {n[o + 2], n[o + 1], n[o]};
}

void BrickAssembler::decompose(int64_t key, int64_t& t, Vec3l& c) const {
  const int64_t per = chunksPerStep();
  t = key / per;
  int64_t r = key % per;
  c.x = r % counts_.x;
  r /= counts_.x;
  c.y = r % counts_.y;
  c.z = r / counts_.y;
}

std::vector<int64_t> BrickAssembler::chunkIndex(int64_t t, const Vec3l& c) const {
  if (hasTime_) return {t / timeChunk_, c.z, c.y, c.x};
  return {c.z, c.y, c.x};
}

namespace {

template <class S, class D>
void fillTyped(const S* src, D* dst, int64_t B, const Vec3l& n) {
  const int64_t E = B + 1;
  for (int64_t z = 0; z < B; ++z)
    for (int64_t y = 0; y < B; ++y) {
      D* row = dst + E * (y + E * z);
      int64_t x = 0;
      if (z < n.z && y < n.y) {
        const S* in = src + B * (y + B * z);
        for (; x < n.x; ++x) row[x] = D(in[x]);
      }
      for (; x < B; ++x) row[x] = D(0);
    }
}

template <class S>
void fillFrom(BrickType to, const S* src, uint8_t* dst, int64_t B, const Vec3l& n) {
  switch (to) {
    case BrickType::kUInt8: fillTyped(src, dst, B, n); break;
    case BrickType::kUInt16: fillTyped(src, reinterpret_cast<uint16_t*>(dst), B, n); break;
    case BrickType::kInt16: fillTyped(src, reinterpret_cast<int16_t*>(dst), B, n); break;
    case BrickType::kFloat32: fillTyped(src, reinterpret_cast<float*>(dst), B, n); break;
  }
}

}  // namespace

void BrickAssembler::fillInterior(int64_t t, const Vec3l& c, const uint8_t* decoded, uint8_t* brick) const {
  const int64_t B = brick_;
  const Vec3l n{std::clamp<int64_t>(dims_.x - c.x * B, 0, B), std::clamp<int64_t>(dims_.y - c.y * B, 0, B),
                std::clamp<int64_t>(dims_.z - c.z * B, 0, B)};
  const uint8_t* src = decoded + size_t((t % timeChunk_) * B * B * B) * voxelTypeSize(stored_);
  dispatchVoxelType(stored_, [&](auto zero) {
    using S = decltype(zero);
    fillFrom(type_, reinterpret_cast<const S*>(src), brick, B, n);
    return 0;
  });
}

int BrickAssembler::neighbours(const Vec3l& c, Vec3l out[7]) const {
  int k = 0;
  for (int e = 1; e < 8; ++e) {
    const Vec3l n{c.x + (e & 1), c.y + ((e >> 1) & 1), c.z + ((e >> 2) & 1)};
    if (n.x < counts_.x && n.y < counts_.y && n.z < counts_.z) out[k++] = n;
  }
  return k;
}

void BrickAssembler::clearFaces(uint8_t* brick) const {
  const int64_t B = brick_, E = B + 1;
  for (int64_t z = 0; z < E; ++z)
    for (int64_t y = 0; y < E; ++y) {
      uint8_t* row = brick + size_t(E * (y + E * z)) * es_;
      if (z == B || y == B)
        std::memset(row, 0, size_t(E) * es_);
      else
        std::memset(row + size_t(B) * es_, 0, es_);
    }
}

void BrickAssembler::copyFace(const Vec3l& c, uint8_t* brick, const Vec3l& n, const uint8_t* neighbour) const {
  const int64_t B = brick_, E = B + 1;
  const Vec3l e{n.x - c.x, n.y - c.y, n.z - c.z};
  // Brick-local ranges: layer B where e is 1, [0, B) where it is 0; the neighbour's local
  // index is the brick's minus e·B.
  const int64_t x0 = e.x ? B : 0, x1 = e.x ? E : B, y0 = e.y ? B : 0, y1 = e.y ? E : B, z0 = e.z ? B : 0,
                z1 = e.z ? E : B;
  const size_t rowBytes = size_t(x1 - x0) * es_;
  for (int64_t z = z0; z < z1; ++z)
    for (int64_t y = y0; y < y1; ++y)
      std::memcpy(brick + size_t(x0 + E * (y + E * z)) * es_,
                  neighbour + size_t((x0 - e.x * B) + E * ((y - e.y * B) + E * (z - e.z * B))) * es_, rowBytes);
}

}  // namespace brickray

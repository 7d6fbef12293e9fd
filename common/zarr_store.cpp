#include "common/zarr_store.h"

#include <nlohmann/json.hpp>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "common/byte_order.h"
#include "common/crc32c.h"
#include "common/json_depth.h"
#include "common/zstd_codec.h"

namespace brickray::zarr {

namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {

// brickray's voxel type names (voxelTypeName) are Zarr v3's data type names.
bool isFloat(VoxelType t) { return t == VoxelType::kFloat32 || t == VoxelType::kFloat64; }

// Chunks are decoded whole, their element count computed in int64: a bound that keeps that
// product and its byte count far from overflowing (2^31 float64 elements are 16 GiB).
constexpr int64_t kMaxChunkElements = int64_t(1) << 31;
constexpr int64_t kMaxChunks = int64_t(1) << 40;

// Whether v is a value of the integer type t (Zarr v3: the fill value must be one); converting
// anything else to t is undefined behaviour. Float types take any number.
bool representable(VoxelType t, double v) {
  if (isFloat(t)) return true;
  return dispatchVoxelType(t, [&](auto zero) {
    using T = decltype(zero);
    return std::floor(v) == v && v >= double(std::numeric_limits<T>::lowest()) &&
           v <= double(std::numeric_limits<T>::max());
  });
}

// The fill value as one element's native bytes.
std::vector<uint8_t> fillBytes(const ArrayMeta& m) {
  std::vector<uint8_t> out(m.elementSize());
  dispatchVoxelType(m.dataType, [&](auto zero) {
    using T = decltype(zero);
    const T v = T(m.fillValue);
    std::memcpy(out.data(), &v, sizeof v);
    return 0;
  });
  return out;
}

Result<std::string> readFile(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return Error{errno == ENOENT ? ErrorCode::kNotFound : ErrorCode::kInvalidArgument,
                       "cannot open '" + path + "': " + std::strerror(errno)};
  std::ostringstream s;
  s << f.rdbuf();
  if (f.bad()) return dataLoss("cannot read '" + path + "'");
  return s.str();
}

}  // namespace

Status writeFileAtomically(const std::string& path, const void* data, size_t size) {
  const std::string tmp = path + ".partial";
  {
    std::FILE* f = std::fopen(tmp.c_str(), "wb");
    if (!f) return invalidArgument("cannot create '" + tmp + "': " + std::strerror(errno));
    const bool ok = std::fwrite(data, 1, size, f) == size;
    const bool closed = std::fclose(f) == 0;
    if (!ok || !closed) return dataLoss("cannot write '" + tmp + "': " + std::strerror(errno));
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) return dataLoss("cannot rename '" + tmp + "' to '" + path + "': " + ec.message());
  return okStatus();
}

int64_t ArrayMeta::chunkElements() const {
  int64_t n = 1;
  for (int64_t c : chunkShape) n *= c;
  return n;
}

std::vector<int64_t> ArrayMeta::chunkCounts() const {
  std::vector<int64_t> out;
  // Division first: shape + chunk − 1 overflows for shapes near 2^63.
  for (size_t i = 0; i < shape.size(); ++i) out.push_back(shape[i] / chunkShape[i] + (shape[i] % chunkShape[i] != 0));
  return out;
}

std::string chunkKey(const std::vector<int64_t>& index) {
  std::string k = "c";
  for (int64_t i : index) k += "/" + std::to_string(i);
  return k;
}

std::string arrayMetaJson(const ArrayMeta& m) {
  json j;
  j["zarr_format"] = 3;
  j["node_type"] = "array";
  j["shape"] = m.shape;
  j["data_type"] = voxelTypeName(m.dataType);
  j["chunk_grid"] = {{"name", "regular"}, {"configuration", {{"chunk_shape", m.chunkShape}}}};
  j["chunk_key_encoding"] = {{"name", "default"}, {"configuration", {{"separator", "/"}}}};
  if (isFloat(m.dataType) && std::isnan(m.fillValue))
    j["fill_value"] = "NaN";
  else if (isFloat(m.dataType))
    j["fill_value"] = m.fillValue;
  else
    j["fill_value"] = int64_t(m.fillValue);
  json codecs = json::array();
  json bytes = {{"name", "bytes"}};
  if (m.elementSize() > 1) bytes["configuration"] = {{"endian", m.bigEndian ? "big" : "little"}};
  codecs.push_back(bytes);
  if (m.zstd) codecs.push_back({{"name", "zstd"}, {"configuration", {{"level", m.zstdLevel}, {"checksum", m.zstdChecksum}}}});
  if (m.crc32c) codecs.push_back({{"name", "crc32c"}});
  j["codecs"] = codecs;
  j["attributes"] = json::parse(m.attributesJson.empty() ? "{}" : m.attributesJson);
  if (!m.dimensionNames.empty()) j["dimension_names"] = m.dimensionNames;
  return j.dump(2) + "\n";
}

namespace {

Result<ArrayMeta> parseArrayMetaChecked(const std::string& text, const std::string& where) {
  bool tooDeep = false;
  const json j = parseJsonWithin(text, tooDeep);
  if (tooDeep) return invalidArgument(where + ": nested deeper than " + std::to_string(kMaxJsonDepth) + " levels");
  if (j.is_discarded() || !j.is_object()) return invalidArgument(where + ": not a JSON object");
  auto bad = [&](const std::string& field, const std::string& why) { return invalidArgument(where + ": " + field + ": " + why); };
  // Typed members: a member of another type than the field's is an error naming the field.
  auto object = [&](const json& parent, const char* key, const std::string& field, json& out) -> Status {
    out = json::object();
    if (!parent.contains(key)) return okStatus();
    if (!parent[key].is_object()) return bad(field, "must be an object, not " + parent[key].dump());
    out = parent[key];
    return okStatus();
  };
  auto string = [&](const json& parent, const char* key, const std::string& dflt, const std::string& field,
                    std::string& out) -> Status {
    out = dflt;
    if (!parent.contains(key)) return okStatus();
    if (!parent[key].is_string()) return bad(field, "must be a string, not " + parent[key].dump());
    out = parent[key].get<std::string>();
    return okStatus();
  };
  if (!j.contains("zarr_format") || j["zarr_format"] != 3) return bad("zarr_format", "must be 3 (a Zarr v3 array)");
  if (!j.contains("node_type") || j["node_type"] != "array") return bad("node_type", "must be \"array\"");
  ArrayMeta m;
  auto dims = [&](const json& v, const char* field, std::vector<int64_t>& out, int64_t minValue) -> Status {
    if (!v.is_array() || v.empty()) return bad(field, "must be a non-empty array of integers");
    for (size_t i = 0; i < v.size(); ++i) {
      if (!v[i].is_number_integer() || v[i].get<int64_t>() < minValue)
        return bad(std::string(field) + "[" + std::to_string(i) + "]", "must be an integer ≥ " + std::to_string(minValue));
      out.push_back(v[i].get<int64_t>());
    }
    return okStatus();
  };
  if (auto st = dims(j.value("shape", json()), "shape", m.shape, 0); !st) return st.error();
  if (!j.contains("data_type") || !j["data_type"].is_string()) return bad("data_type", "must be a string");
  {
    const std::string t = j["data_type"];
    bool found = false;
    for (VoxelType vt : {VoxelType::kUInt8, VoxelType::kInt8, VoxelType::kUInt16, VoxelType::kInt16, VoxelType::kUInt32,
                         VoxelType::kInt32, VoxelType::kFloat32, VoxelType::kFloat64})
      if (t == voxelTypeName(vt)) {
        m.dataType = vt;
        found = true;
      }
    if (!found) return bad("data_type", "'" + t + "' is not supported (uint8, int8, uint16, int16, uint32, int32, float32, float64)");
  }
  if (!j.contains("chunk_grid") || !j["chunk_grid"].is_object()) return bad("chunk_grid", "must be an object");
  const json& grid = j["chunk_grid"];
  {
    std::string name;
    if (auto st = string(grid, "name", "", "chunk_grid.name", name); !st) return st.error();
    if (name != "regular") return bad("chunk_grid.name", "must be \"regular\"");
    json conf;
    if (auto st = object(grid, "configuration", "chunk_grid.configuration", conf); !st) return st.error();
    if (auto st = dims(conf.value("chunk_shape", json()), "chunk_grid.configuration.chunk_shape", m.chunkShape, 1); !st)
      return st.error();
  }
  if (m.chunkShape.size() != m.shape.size()) return bad("chunk_grid.configuration.chunk_shape", "rank differs from shape");
  {
    int64_t elements = 1;  // chunk_shape entries are ≥ 1
    for (size_t i = 0; i < m.shape.size(); ++i) {
      if (m.chunkShape[i] > kMaxChunkElements / elements)
        return bad("chunk_grid.configuration.chunk_shape", "a chunk of more than 2^31 elements is not supported");
      elements *= m.chunkShape[i];
    }
    // The chunk grid: its chunk count (and each product over it) stays far from overflowing.
    int64_t chunks = 1;
    for (size_t i = 0; i < m.shape.size(); ++i) {
      const int64_t n = std::max<int64_t>(1, m.shape[i] / m.chunkShape[i] + (m.shape[i] % m.chunkShape[i] != 0));
      if (n > kMaxChunks / chunks)
        return bad("shape[" + std::to_string(i) + "]", "too large: with this chunk_shape the array has more than 2^40 "
                                                        "chunks, which is not supported");
      chunks *= n;
    }
  }
  {
    const json cke = j.value("chunk_key_encoding", json());
    std::string name, separator = "/";
    json conf;
    if (cke.is_object()) {
      if (auto st = string(cke, "name", "", "chunk_key_encoding.name", name); !st) return st.error();
      if (auto st = object(cke, "configuration", "chunk_key_encoding.configuration", conf); !st) return st.error();
      if (auto st = string(conf, "separator", "/", "chunk_key_encoding.configuration.separator", separator); !st)
        return st.error();
    }
    if (name != "default" || separator != "/")
      return bad("chunk_key_encoding", "only the default encoding with separator \"/\" is supported");
  }
  if (!j.contains("fill_value")) return bad("fill_value", "missing");
  {
    const json& f = j["fill_value"];
    if (f.is_number()) m.fillValue = f.get<double>();
    else if (f.is_string() && f == "NaN" && isFloat(m.dataType)) m.fillValue = std::nan("");
    else if (f.is_string() && f == "Infinity" && isFloat(m.dataType)) m.fillValue = INFINITY;
    else if (f.is_string() && f == "-Infinity" && isFloat(m.dataType)) m.fillValue = -INFINITY;
    else if (f.is_boolean()) m.fillValue = f.get<bool>() ? 1 : 0;
    else return bad("fill_value", "unsupported value " + f.dump());
    if (!representable(m.dataType, m.fillValue))
      return bad("fill_value", f.dump() + " is not a " + voxelTypeName(m.dataType) + " value");
  }
  if (!j.contains("codecs") || !j["codecs"].is_array() || j["codecs"].empty())
    return bad("codecs", "must be a non-empty array");
  m.zstd = false;
  m.zstdChecksum = false;
  const json& codecs = j["codecs"];
  for (size_t i = 0; i < codecs.size(); ++i) {
    const std::string field = "codecs[" + std::to_string(i) + "]";
    const json& c = codecs[i];
    std::string name;
    json conf = json::object();
    if (c.is_object()) {
      if (auto st = string(c, "name", "", field + ".name", name); !st) return st.error();
      if (auto st = object(c, "configuration", field + ".configuration", conf); !st) return st.error();
    } else if (c.is_string()) {
      name = c.get<std::string>();
    } else {
      return bad(field, "must be an object or a name, not " + c.dump());
    }
    if (i == 0) {
      if (name != "bytes") return bad(field, "codec '" + name + "' is not supported first (brickray reads bytes [+ zstd])");
      std::string endian;
      if (auto st = string(conf, "endian", "little", field + ".configuration.endian", endian); !st) return st.error();
      if (endian != "little" && endian != "big") return bad(field + ".configuration.endian", "must be little or big");
      m.bigEndian = endian == "big" && m.elementSize() > 1;  // one-byte types have no byte order (none is written)
    } else if (i == 1 && name == "zstd") {
      m.zstd = true;
      m.zstdLevel = 0;
      if (conf.contains("level")) {
        if (!conf["level"].is_number_integer())
          return bad(field + ".configuration.level", "must be an integer, not " + conf["level"].dump());
        m.zstdLevel = conf["level"].get<int>();
      }
      if (conf.contains("checksum") && !conf["checksum"].is_boolean())
        return bad(field + ".configuration.checksum", "must be true or false, not " + conf["checksum"].dump());
      m.zstdChecksum = conf.value("checksum", false);
    } else if (i + 1 == codecs.size() && i >= 1 && name == "crc32c") {
      m.crc32c = true;
    } else {
      return bad(field, "codec '" + name +
                            "' is not supported (supported: bytes, then optionally zstd, then optionally crc32c)");
    }
  }
  if (j.contains("storage_transformers") && j["storage_transformers"].is_array() && !j["storage_transformers"].empty())
    return bad("storage_transformers", "not supported");
  if (j.contains("dimension_names") && j["dimension_names"].is_array())
    for (const auto& n : j["dimension_names"]) m.dimensionNames.push_back(n.is_string() ? n.get<std::string>() : "");
  json attributes;
  if (auto st = object(j, "attributes", "attributes", attributes); !st) return st.error();
  m.attributesJson = attributes.dump();
  return m;
}

}  // namespace

Result<ArrayMeta> parseArrayMeta(const std::string& text, const std::string& where) {
  // Every member is type-checked above; this only keeps a case missed there from aborting.
  try {
    return parseArrayMetaChecked(text, where);
  } catch (const json::exception& e) {
    return invalidArgument(where + ": " + e.what());
  }
}

Result<ArrayWriter> ArrayWriter::create(const std::string& path, ArrayMeta meta) {
  if (meta.shape.empty() || meta.shape.size() != meta.chunkShape.size())
    return invalidArgument("array '" + path + "': shape and chunk shape must have the same, non-zero rank");
  std::error_code ec;
  if (fs::exists(path, ec) && !fs::is_empty(path, ec))
    return invalidArgument("store '" + path + "' exists and is not empty (remove it first)");
  fs::create_directories(path, ec);
  if (ec) return invalidArgument("cannot create store folder '" + path + "': " + ec.message());
  ArrayWriter w;
  w.path_ = path;
  w.meta_ = std::move(meta);
  // Every chunk brickray writes is checksummed: zstd's own, or a crc32c codec on raw bytes.
  if (w.meta_.zstd) w.meta_.zstdChecksum = true;
  else w.meta_.crc32c = true;
  return w;
}

Result<std::vector<uint8_t>> ArrayWriter::encode(const void* data) const {
  const size_t bytes = size_t(meta_.chunkElements()) * meta_.elementSize();
  std::vector<uint8_t> raw(static_cast<const uint8_t*>(data), static_cast<const uint8_t*>(data) + bytes);
  if (meta_.bigEndian != hostIsBigEndian()) swapBytes(raw.data(), size_t(meta_.chunkElements()), meta_.elementSize());
  if (meta_.zstd) {
    auto z = zstdCompress(raw.data(), raw.size(), meta_.zstdLevel);
    if (!z) return z.error();
    raw = std::move(z).value();
  }
  if (meta_.crc32c) {
    const uint32_t c = crc32c(raw.data(), raw.size());
    for (int i = 0; i < 4; ++i) raw.push_back(uint8_t(c >> (8 * i)));
  }
  return raw;
}

Status ArrayWriter::writeEncoded(const std::vector<int64_t>& index, const std::vector<uint8_t>& stored) {
  const fs::path file = fs::path(path_) / chunkKey(index);
  std::error_code ec;
  fs::create_directories(file.parent_path(), ec);
  if (ec) return dataLoss("cannot create '" + file.parent_path().string() + "': " + ec.message());
  bytesWritten_ += int64_t(stored.size());
  return writeFileAtomically(file.string(), stored.data(), stored.size());
}

Status ArrayWriter::writeChunk(const std::vector<int64_t>& index, const void* data) {
  auto stored = encode(data);
  if (!stored) return stored.error();
  return writeEncoded(index, *stored);
}

Status ArrayWriter::finish() {
  const std::string text = arrayMetaJson(meta_);
  return writeFileAtomically((fs::path(path_) / "zarr.json").string(), text.data(), text.size());
}

Result<ArrayReader> ArrayReader::open(const std::string& path) {
  const std::string metaPath = (fs::path(path) / "zarr.json").string();
  auto text = readFile(metaPath);
  if (!text) {
    if (text.error().code == ErrorCode::kNotFound)
      return notFound("store '" + path + "' has no zarr.json (not a Zarr v3 array, or an unfinished write)");
    return text.error();
  }
  auto meta = parseArrayMeta(*text, metaPath);
  if (!meta) return meta.error();
  ArrayReader r;
  r.path_ = path;
  r.meta_ = std::move(meta).value();
  return r;
}

Result<std::vector<uint8_t>> ArrayReader::readEncoded(const std::vector<int64_t>& index) const {
  const std::string key = chunkKey(index);
  const auto counts = meta_.chunkCounts();
  if (index.size() != counts.size()) return invalidArgument(path_ + ": chunk " + key + ": wrong rank");
  for (size_t i = 0; i < index.size(); ++i)
    if (index[i] < 0 || index[i] >= counts[i]) return outOfRange(path_ + ": chunk " + key + " is outside the chunk grid");
  const std::string file = (fs::path(path_) / key).string();
  std::error_code ec;
  if (!fs::exists(file, ec)) return std::vector<uint8_t>{};
  auto text = readFile(file);
  if (!text) return Error{text.error().code, path_ + ": chunk " + key + ": " + text.error().message};
  return std::vector<uint8_t>(text->begin(), text->end());
}

Result<std::vector<uint8_t>> ArrayReader::decode(const std::vector<uint8_t>& encoded, const std::string& key) const {
  const size_t n = size_t(meta_.chunkElements()), w = meta_.elementSize();
  if (encoded.empty()) {
    const auto fill = fillBytes(meta_);
    std::vector<uint8_t> out(n * w);
    for (size_t i = 0; i < n; ++i) std::memcpy(&out[i * w], fill.data(), w);
    return out;
  }
  std::vector<uint8_t> raw;
  const std::string what = path_ + ": chunk " + key;
  const uint8_t* data = encoded.data();
  size_t size = encoded.size();
  if (meta_.crc32c) {
    if (size < 4) return dataLoss(what + ": holds " + std::to_string(size) + " bytes, too few for its crc32c");
    size -= 4;
    uint32_t stored = 0;
    for (int i = 0; i < 4; ++i) stored |= uint32_t(data[size + size_t(i)]) << (8 * i);
    if (crc32c(data, size) != stored) return dataLoss(what + ": crc32c mismatch (the chunk is corrupt)");
  }
  if (meta_.zstd) {
    auto d = zstdDecompress(data, size, n * w, what);
    if (!d) return d.error();
    raw = std::move(d).value();
  } else {
    if (size != n * w)
      return dataLoss(what + ": holds " + std::to_string(size) + " bytes, expected " + std::to_string(n * w));
    raw.assign(data, data + size);
  }
  if (meta_.bigEndian != hostIsBigEndian()) swapBytes(raw.data(), n, w);
  return raw;
}

Result<std::vector<uint8_t>> ArrayReader::readChunk(const std::vector<int64_t>& index) const {
  auto enc = readEncoded(index);
  if (!enc) return enc.error();
  return decode(*enc, chunkKey(index));
}

Result<VolumeLayout> volumeLayout(const ArrayMeta& m, const std::string& where) {
  if (m.shape.size() != 3 && m.shape.size() != 4)
    return invalidArgument(where + ": a " + std::to_string(m.shape.size()) +
                           "-dimensional array; expected (Z, Y, X) or (T, Z, Y, X)");
  VolumeLayout l;
  l.hasTime = m.shape.size() == 4;
  const size_t o = l.hasTime ? 1 : 0;
  l.timesteps = l.hasTime ? m.shape[0] : 1;
  l.dims = {m.shape[o + 2], m.shape[o + 1], m.shape[o]};
  if (l.dims.x < 1 || l.dims.y < 1 || l.dims.z < 1 || l.timesteps < 1) return invalidArgument(where + ": empty array");
  return l;
}

Status readSlices(const ArrayReader& reader, int64_t t, int64_t z0, int64_t n, void* out) {
  const ArrayMeta& m = reader.meta();
  auto layout = volumeLayout(m, reader.path());
  if (!layout) return layout.error();
  const size_t o = layout->hasTime ? 1 : 0;
  const Vec3l& d = layout->dims;
  const Vec3l c{m.chunkShape[o + 2], m.chunkShape[o + 1], m.chunkShape[o]};
  const int64_t ct = layout->hasTime ? m.chunkShape[0] : 1;
  const size_t es = m.elementSize();
  const int64_t plane = d.x * d.y;
  const auto counts = m.chunkCounts();
  uint8_t* dst = static_cast<uint8_t*>(out);
  for (int64_t kz = z0 / c.z; kz * c.z < z0 + n; ++kz)
    for (int64_t ky = 0; ky < counts[o + 1]; ++ky)
      for (int64_t kx = 0; kx < counts[o + 2]; ++kx) {
        std::vector<int64_t> idx;
        if (layout->hasTime) idx.push_back(t / ct);
        idx.insert(idx.end(), {kz, ky, kx});
        auto chunk = reader.readChunk(idx);
        if (!chunk) return chunk.error();
        const size_t tOff = size_t((t % ct) * c.z * c.y * c.x) * es;
        const int64_t y0 = ky * c.y, x0 = kx * c.x, ny = std::min(c.y, d.y - y0), nx = std::min(c.x, d.x - x0);
        for (int64_t z = std::max(z0, kz * c.z); z < std::min({z0 + n, kz * c.z + c.z, d.z}); ++z)
          for (int64_t y = 0; y < ny; ++y)
            std::memcpy(dst + size_t((z - z0) * plane + (y0 + y) * d.x + x0) * es,
                        chunk->data() + tOff + size_t(((z - kz * c.z) * c.y + y) * c.x) * es, size_t(nx) * es);
      }
  return okStatus();
}

void addSlicesOfType(MinMaxGrid::Builder& b, VoxelType type, const void* data, int64_t z0, int64_t n, int64_t plane,
                     std::vector<float>& scratch) {
  scratch.resize(size_t(plane));
  const size_t es = voxelTypeSize(type);
  for (int64_t k = 0; k < n; ++k) {
    const uint8_t* src = static_cast<const uint8_t*>(data) + size_t(k * plane) * es;
    dispatchVoxelType(type, [&](auto zero) {
      using T = decltype(zero);
      for (int64_t i = 0; i < plane; ++i) {
        T v;
        std::memcpy(&v, src + size_t(i) * sizeof(T), sizeof(T));
        scratch[size_t(i)] = float(v);
      }
      return 0;
    });
    b.addSlices(z0 + k, 1, scratch.data());
  }
}

Result<MinMaxGrid> computeGrid(const ArrayReader& reader, int64_t t, const std::function<void(int64_t, int64_t)>& progress) {
  auto layout = volumeLayout(reader.meta(), reader.path());
  if (!layout) return layout.error();
  if (t < 0 || t >= layout->timesteps) return outOfRange(reader.path() + ": time step " + std::to_string(t) + " is out of range");
  const Vec3l& d = layout->dims;
  const int64_t cz = reader.meta().chunkShape[layout->hasTime ? 1 : 0];
  const int64_t plane = d.x * d.y;
  std::vector<uint8_t> slab(size_t(cz * plane) * reader.meta().elementSize());
  std::vector<float> scratch;
  MinMaxGrid::Builder grid(d);
  const int64_t rows = (d.z + cz - 1) / cz;
  for (int64_t k = 0; k < rows; ++k) {
    const int64_t z0 = k * cz, nz = std::min(cz, d.z - z0);
    if (auto st = readSlices(reader, t, z0, nz, slab.data()); !st) return st.error();
    addSlicesOfType(grid, reader.meta().dataType, slab.data(), z0, nz, plane, scratch);
    if (progress) progress(k + 1, rows);
  }
  return grid.finish();
}

}  // namespace brickray::zarr

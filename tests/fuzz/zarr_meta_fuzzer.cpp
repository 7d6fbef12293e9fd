// Zarr v3 metadata: the input as an array's zarr.json (parseArrayMeta, then what a reader does
// with the metadata: its chunk grid, its volume layout, a missing chunk's fill value, the
// metadata written back), as a multiscale group's attributes (describeMultiscale, what a worker
// runs on a DataServer's AttachReply), and as the root zarr.json of a store folder
// (openMultiscale, whose group datasets "0" and "1" are small arrays made at start-up); each
// result then goes through describeStore / describeLevels (common/brick.h), what the render
// side makes of a store.
#include <nlohmann/json.hpp>

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "common/brick.h"
#include "common/json_depth.h"
#include "common/multiscale.h"
#include "common/zarr_store.h"
#include "tests/fuzz/fuzz_support.h"

using namespace brickray;
using json = nlohmann::json;

namespace {

namespace fs = std::filesystem;

constexpr uint64_t kMaxFillBytes = 1 << 20;  // decode a missing chunk only when it is this small

zarr::ArrayMeta levelMeta(int level, size_t rank) {
  zarr::ArrayMeta m;
  const int64_t edge = 64 >> level;
  m.shape = {edge, edge, edge};
  m.chunkShape = {16, 16, 16};
  if (rank == 4) {
    m.shape.insert(m.shape.begin(), 2);
    m.chunkShape.insert(m.chunkShape.begin(), 1);
  }
  m.dataType = VoxelType::kUInt16;
  return m;
}

std::string store() { return fuzz::scratchDir() + "/store"; }

// The store folder with two level arrays, and the seeds (zarr.json texts brickray writes).
void setUp() {
  for (int level = 0; level < 2; ++level) {
    auto w = zarr::ArrayWriter::create(store() + "/" + std::to_string(level), levelMeta(level, 4));
    fuzz::check(w.ok() && w->finish().ok(), "the level arrays are written");
  }
  if (!fuzz::wantSeeds()) return;
  auto seed = [](const std::string& name, const std::string& text) {
    fuzz::writeSeed(name, std::vector<uint8_t>(text.begin(), text.end()));
  };
  zarr::ArrayMeta a = levelMeta(0, 4);
  a.dimensionNames = {"t", "z", "y", "x"};
  a.attributesJson = R"({"brickray": {"spacing": [1, 1, 2]}})";
  seed("array_zstd.json", zarr::arrayMetaJson(a));
  a.zstd = false;
  a.crc32c = true;
  a.dataType = VoxelType::kFloat32;
  a.bigEndian = true;
  a.fillValue = -1.5;
  seed("array_crc32c.json", zarr::arrayMetaJson(a));
  const std::string attrs = zarr::omeAttributes(2, {1, 1, 2}, {0, 0, 0}, true, "fuzz");
  seed("group_attributes.json", attrs);
  seed("group_zarr.json", json{{"zarr_format", 3}, {"node_type", "group"}, {"attributes", json::parse(attrs)}}.dump(2));
}

void fuzzArrayMeta(const std::string& text) {
  auto meta = zarr::parseArrayMeta(text, "fuzz");
  fuzz::note("parseArrayMeta", meta);
  if (!meta) return;
  (void)meta->chunkCounts();
  (void)meta->chunkElements();
  (void)zarr::volumeLayout(*meta, "fuzz");
  fuzz::note("describeStore", describeStore(*meta, "fuzz"));
  // Written back and read again: the same metadata.
  auto back = zarr::parseArrayMeta(zarr::arrayMetaJson(*meta), "fuzz (written back)");
  fuzz::check(back.ok(), "metadata brickray writes parses again");
  fuzz::check(back->shape == meta->shape && back->chunkShape == meta->chunkShape && back->dataType == meta->dataType &&
                  back->zstd == meta->zstd && back->crc32c == meta->crc32c && back->bigEndian == meta->bigEndian,
              "metadata survives a round trip");
}

// The datasets' array metadata for describeMultiscale: as many as the attributes name (at most
// 8), in the rank of their axes.
std::vector<std::pair<std::string, zarr::ArrayMeta>> datasetsFor(const json& attrs) {
  std::vector<std::pair<std::string, zarr::ArrayMeta>> out;
  const json* ome = attrs.is_object() && attrs.contains("ome") ? &attrs["ome"] : &attrs;
  if (!ome->is_object() || !ome->contains("multiscales") || !(*ome)["multiscales"].is_array() ||
      (*ome)["multiscales"].empty() || !(*ome)["multiscales"][0].is_object())
    return out;
  const json& ms = (*ome)["multiscales"][0];
  const json ds = ms.contains("datasets") ? ms["datasets"] : json();
  const json axes = ms.contains("axes") ? ms["axes"] : json();
  const size_t rank = axes.is_array() && axes.size() == 3 ? 3 : 4;
  const size_t n = ds.is_array() ? std::min<size_t>(ds.size(), 8) : 0;
  for (size_t i = 0; i < n; ++i) out.emplace_back(std::to_string(i), levelMeta(int(std::min<size_t>(i, 6)), rank));
  return out;
}

void fuzzGroupAttributes(const std::string& text) {
  bool tooDeep = false;  // the harness's own copies and dumps must not overflow either
  const json j = parseJsonWithin(text, tooDeep);
  // A whole group zarr.json: its attributes; else the text is the attributes themselves.
  const bool whole = !tooDeep && j.is_object() && j.contains("attributes");
  const std::string attrs = whole ? j["attributes"].dump() : text;
  auto ms = zarr::describeMultiscale(store(), attrs, datasetsFor(whole ? j["attributes"] : j));
  fuzz::note("describeMultiscale", ms);
  if (ms) (void)describeLevels(*ms);
}

void fuzzStoreFolder(const std::string& text) {
  fuzz::writeFile(store() + "/zarr.json", text.data(), text.size());
  auto ms = zarr::openMultiscale(store());
  fuzz::note("openMultiscale", ms);
  if (ms) {
    fuzz::check(!ms->levels.empty(), "an opened store has a level");
    fuzz::note("describeLevels", describeLevels(*ms));
  }
  auto reader = zarr::ArrayReader::open(store());
  if (!reader) return;
  const auto& m = reader->meta();
  // A missing chunk decodes to the fill value (only small chunks: the bound is the harness's).
  uint64_t bytes = m.elementSize();
  for (int64_t c : m.chunkShape) {
    if (c <= 0 || uint64_t(c) > kMaxFillBytes / bytes) return;
    bytes *= uint64_t(c);
  }
  auto fill = reader->decode({}, "c/0/0/0/0");
  fuzz::check(fill.ok() && fill->size() == bytes, "a missing chunk decodes to the fill value");
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  setUp();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  fuzzArrayMeta(text);
  fuzzGroupAttributes(text);
  fuzzStoreFolder(text);
  return 0;
}

// Chunk bytes as a DataServer reads them from a store or receives them from a peer:
// zarr::ArrayReader::decode on arrays of each codec chain brickray reads, and zstdDecompress
// directly. The first byte picks the array (or the direct call); the rest are the bytes.
//
// The arrays are made at start-up in the scratch folder: (a) bytes + zstd with checksum and
// (b) bytes + crc32c, both by ArrayWriter (brickray's own stores), (c) bytes only, (d) bytes +
// zstd without checksum (stores other tools write; zarr.json written by hand), (e) bytes only,
// big endian float64.
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "common/byte_order.h"
#include "common/crc32c.h"
#include "common/zarr_store.h"
#include "common/zstd_codec.h"
#include "tests/fuzz/fuzz_support.h"

using namespace brickray;

namespace {

struct Variant {
  const char* name;
  VoxelType type;
  bool zstd, crc32c, zstdChecksum, bigEndian;
};

constexpr Variant kVariants[] = {
    {"zstd_checksum", VoxelType::kUInt16, true, false, true, false},
    {"crc32c", VoxelType::kUInt16, false, true, false, false},
    {"bytes", VoxelType::kFloat32, false, false, false, false},
    {"zstd_plain", VoxelType::kUInt8, true, false, false, false},
    {"bytes_big_endian", VoxelType::kFloat64, false, false, false, true},
};
constexpr size_t kVariantCount = sizeof(kVariants) / sizeof(kVariants[0]);

std::vector<zarr::ArrayReader>& readers() {
  static std::vector<zarr::ArrayReader> r;
  return r;
}

zarr::ArrayMeta metaOf(const Variant& v) {
  zarr::ArrayMeta m;
  m.shape = {1, 6, 5, 7};
  m.chunkShape = {1, 4, 4, 4};
  m.dataType = v.type;
  m.zstd = v.zstd;
  m.crc32c = v.crc32c;
  m.zstdChecksum = v.zstdChecksum;
  m.bigEndian = v.bigEndian;
  m.fillValue = 7;
  return m;
}

// A chunk's elements: a ramp in the array's type.
std::vector<uint8_t> sampleChunk(const zarr::ArrayMeta& m) {
  std::vector<uint8_t> out(size_t(m.chunkElements()) * m.elementSize());
  dispatchVoxelType(m.dataType, [&](auto zero) {
    using T = decltype(zero);
    for (int64_t i = 0; i < m.chunkElements(); ++i) {
      const T v = T(i % 100);
      std::memcpy(&out[size_t(i) * sizeof(T)], &v, sizeof(T));
    }
    return 0;
  });
  return out;
}

void setUp() {
  for (size_t i = 0; i < kVariantCount; ++i) {
    const Variant& v = kVariants[i];
    const std::string path = fuzz::scratchDir() + "/" + v.name;
    const zarr::ArrayMeta m = metaOf(v);
    if ((v.zstd && v.zstdChecksum) || v.crc32c) {
      auto w = zarr::ArrayWriter::create(path, m);  // the writer adds its checksum itself
      fuzz::check(w.ok() && w->finish().ok(), "ArrayWriter makes the store");
    } else {
      const std::string text = zarr::arrayMetaJson(m);
      std::filesystem::create_directories(path);
      fuzz::writeFile(path + "/zarr.json", text.data(), text.size());
    }
    auto r = zarr::ArrayReader::open(path);
    fuzz::check(r.ok(), "the store opens");
    readers().push_back(std::move(r).value());
  }
  if (!fuzz::wantSeeds()) return;
  // One valid stored chunk per array, and a zstd frame for the direct call.
  for (size_t i = 0; i < kVariantCount; ++i) {
    const zarr::ArrayMeta& m = readers()[i].meta();
    const std::vector<uint8_t> elems = sampleChunk(m);
    std::vector<uint8_t> stored;
    std::vector<uint8_t> raw = elems;
    if (m.bigEndian) swapBytes(raw.data(), size_t(m.chunkElements()), m.elementSize());
    if (m.zstd) {
      auto z = zstdCompress(raw.data(), raw.size(), 3);
      fuzz::check(z.ok(), "zstd compresses");
      raw = *z;
    }
    if (m.crc32c) {
      const uint32_t c = crc32c(raw.data(), raw.size());
      for (int k = 0; k < 4; ++k) raw.push_back(uint8_t(c >> (8 * k)));
    }
    stored.push_back(uint8_t(i));
    stored.insert(stored.end(), raw.begin(), raw.end());
    fuzz::writeSeed(std::string("chunk_") + kVariants[i].name, stored);
  }
  const std::vector<uint8_t> text(200, 'a');
  auto z = zstdCompress(text.data(), text.size(), 1);
  std::vector<uint8_t> direct = {uint8_t(kVariantCount), 200, 0};  // direct call, expected size 200
  direct.insert(direct.end(), z->begin(), z->end());
  fuzz::writeSeed("zstd_direct", direct);
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  setUp();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const size_t pick = data[0] % (kVariantCount + 1);
  if (pick == kVariantCount) {
    // zstdDecompress directly: bytes 1-2 the expected size (little endian, at most 64 KiB).
    if (size < 3) return 0;
    const size_t expected = size_t(data[1]) | size_t(data[2]) << 8;
    auto out = zstdDecompress(data + 3, size - 3, expected, "fuzz");
    fuzz::note("zstdDecompress", out);
    if (out) fuzz::check(out->size() == expected, "zstd output has the expected size");
    return 0;
  }
  const zarr::ArrayReader& reader = readers()[pick];
  const std::vector<uint8_t> encoded(data + 1, data + size);
  auto out = reader.decode(encoded, "c/0/0/0/0");
  fuzz::note(kVariants[pick].name, out);
  if (out) fuzz::check(out->size() == size_t(reader.meta().chunkElements()) * reader.meta().elementSize(),
                       "a decoded chunk has the chunk's size");
  return 0;
}

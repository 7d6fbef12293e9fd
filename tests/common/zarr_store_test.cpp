// The Zarr v3 store layer: metadata round trip and errors, chunks written and read back (edge
// chunks padded, missing chunks = fill value, both byte orders, with and without zstd),
// corrupted and truncated chunks named by key, unfinished stores not taken for complete.
#include "common/zarr_store.h"

#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <vector>

#include <functional>

#include <nlohmann/json.hpp>

#include "common/brick.h"
#include "common/crc32c.h"
#include "common/zstd_codec.h"
#include "tests/support/test_support.h"

namespace brickray::zarr {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

ArrayMeta meta16() {
  ArrayMeta m;
  m.shape = {2, 5, 6, 7};
  m.chunkShape = {1, 4, 4, 4};
  m.dataType = VoxelType::kUInt16;
  m.dimensionNames = {"t", "z", "y", "x"};
  m.attributesJson = R"({"spacing": [1, 2, 3]})";
  return m;
}

// Chunk (t, cz, cy, cx) of the array v(t, z, y, x) = t·1000 + z·100 + y·10 + x, padded with 0.
std::vector<uint16_t> chunkOf(const ArrayMeta& m, const std::vector<int64_t>& c) {
  std::vector<uint16_t> out(size_t(m.chunkElements()), 0);
  for (int64_t z = 0; z < 4; ++z)
    for (int64_t y = 0; y < 4; ++y)
      for (int64_t x = 0; x < 4; ++x) {
        const int64_t gz = c[1] * 4 + z, gy = c[2] * 4 + y, gx = c[3] * 4 + x;
        if (gz < m.shape[1] && gy < m.shape[2] && gx < m.shape[3])
          out[size_t(x + 4 * (y + 4 * z))] = uint16_t(c[0] * 1000 + gz * 100 + gy * 10 + gx);
      }
  return out;
}

TEST(ZarrStoreTest, MetadataRoundTripAndKeys) {
  const ArrayMeta m = meta16();
  auto back = parseArrayMeta(arrayMetaJson(m), "x/zarr.json");
  ASSERT_TRUE(back.ok()) << back.error().toString();
  EXPECT_EQ(back->shape, m.shape);
  EXPECT_EQ(back->chunkShape, m.chunkShape);
  EXPECT_EQ(back->dataType, VoxelType::kUInt16);
  EXPECT_TRUE(back->zstd);
  EXPECT_FALSE(back->bigEndian);
  EXPECT_EQ(back->dimensionNames, m.dimensionNames);
  EXPECT_NE(back->attributesJson.find("spacing"), std::string::npos);
  EXPECT_EQ(back->chunkCounts(), (std::vector<int64_t>{2, 2, 2, 2}));
  EXPECT_EQ(chunkKey({0, 1, 2, 3}), "c/0/1/2/3");
}

TEST(ZarrStoreTest, MetadataErrorsNameFileAndField) {
  auto expect = [](const std::string& text, const char* fragment) {
    auto r = parseArrayMeta(text, "s.zarr/zarr.json");
    ASSERT_FALSE(r.ok()) << text;
    EXPECT_NE(r.error().message.find("s.zarr/zarr.json"), std::string::npos) << r.error().message;
    EXPECT_NE(r.error().message.find(fragment), std::string::npos) << r.error().message;
  };
  std::string good = arrayMetaJson(meta16());
  auto with = [&](const std::string& from, const std::string& to) {
    std::string s = good;
    const size_t p = s.find(from);
    EXPECT_NE(p, std::string::npos) << from;
    return s.replace(p, from.size(), to);
  };
  expect("[1, 2]", "not a JSON object");
  expect(with("\"zarr_format\": 3", "\"zarr_format\": 2"), "zarr_format");
  expect(with("\"uint16\"", "\"complex64\""), "data_type");
  expect(with("\"name\": \"zstd\"", "\"name\": \"blosc\""), "codecs[1]: codec 'blosc' is not supported");
  expect(with("\"regular\"", "\"rectilinear\""), "chunk_grid.name");
  expect(with("\"separator\": \"/\"", "\"separator\": \".\""), "chunk_key_encoding");
  // Members of another JSON type than their field's are errors naming the field, not aborts.
  json j = json::parse(good);
  auto expectJson = [&](const std::function<void(json&)>& edit, const char* fragment) {
    json k = j;
    edit(k);
    expect(k.dump(), fragment);
  };
  expectJson([](json& k) { k["codecs"][1]["configuration"] = json::array(); }, "codecs[1].configuration: must be an object");
  expectJson([](json& k) { k["codecs"][1]["configuration"]["level"] = "high"; }, "codecs[1].configuration.level: must be an integer");
  expectJson([](json& k) { k["codecs"][1]["configuration"]["checksum"] = 1; }, "codecs[1].configuration.checksum");
  expectJson([](json& k) { k["codecs"][0]["configuration"] = 5; }, "codecs[0].configuration: must be an object");
  expectJson([](json& k) { k["codecs"][0]["configuration"]["endian"] = 7; }, "codecs[0].configuration.endian: must be a string");
  expectJson([](json& k) { k["codecs"][1] = 3; }, "codecs[1]: must be an object or a name");
  expectJson([](json& k) { k["codecs"][1]["name"] = json::array(); }, "codecs[1].name: must be a string");
  expectJson([](json& k) { k["chunk_grid"]["configuration"] = json::array(); }, "chunk_grid.configuration: must be an object");
  expectJson([](json& k) { k["chunk_grid"] = "regular"; }, "chunk_grid: must be an object");
  expectJson([](json& k) { k["chunk_grid"]["name"] = 1; }, "chunk_grid.name: must be a string");
  expectJson([](json& k) { k["chunk_key_encoding"]["configuration"] = json::array(); }, "chunk_key_encoding.configuration");
  expectJson([](json& k) { k["chunk_key_encoding"]["configuration"]["separator"] = 0; }, "chunk_key_encoding.configuration.separator");
  expectJson([](json& k) { k["attributes"] = json::array(); }, "attributes: must be an object");
}

// brickray's placement attributes are checked before they are read: a malformed axis, origin
// or value range is an error naming it (an empty axes column used to read past the array).
TEST(ZarrStoreTest, MalformedBrickrayAttributesNameTheField) {
  ArrayMeta renderable = meta16();  // chunks a renderer accepts: 16³
  renderable.shape = {1, 20, 20, 20};
  renderable.chunkShape = {1, 16, 16, 16};
  renderable.dataType = VoxelType::kUInt8;
  const std::string good = arrayMetaJson(renderable);
  auto describe = [&](const json& brickray) {
    json j = json::parse(good);
    j["attributes"]["brickray"] = brickray;
    auto m = parseArrayMeta(j.dump(), "s.zarr/zarr.json");
    EXPECT_TRUE(m.ok()) << m.error().toString();
    return describeStore(*m, "s.zarr");
  };
  const json axes = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
  EXPECT_TRUE(describe({{"axes", axes}, {"origin", {0, 0, 0}}}).ok());
  struct Case {
    json brickray;
    const char* fragment;
  };
  const Case cases[] = {
      {{{"axes", {{1, 0, 0}, {0, 1, 0}, json::array()}}}, "attributes.brickray.axes[2]: must be an array of 3 numbers"},
      {{{"axes", {{1, 0, 0}, {0, 1, 0}}}}, "attributes.brickray.axes: must be 3 columns"},
      {{{"axes", {{1, 0, 0}, {0, "y", 0}, {0, 0, 1}}}}, "attributes.brickray.axes[1][1]: must be a finite number"},
      {{{"axes", "identity"}}, "attributes.brickray.axes"},
      {{{"origin", {0, 0}}}, "attributes.brickray.origin: must be an array of 3 numbers"},
      {{{"origin", {0, 0, nullptr}}}, "attributes.brickray.origin[2]"},
      {{{"valueRange", 5}}, "attributes.brickray.valueRange"},
      {{{"axes", {{1, 0, 0}, {1, 0, 0}, {0, 0, 1}}}}, "degenerate"},
  };
  for (const Case& c : cases) {
    auto r = describe(c.brickray);
    ASSERT_FALSE(r.ok()) << c.brickray.dump();
    EXPECT_NE(r.error().message.find("s.zarr/zarr.json"), std::string::npos) << r.error().message;
    EXPECT_NE(r.error().message.find(c.fragment), std::string::npos) << r.error().message;
  }
}

TEST(ZarrStoreTest, ChunksRoundTripWithAndWithoutZstdInBothByteOrders) {
  for (bool zstd : {true, false})
    for (bool big : {false, true}) {
      ArrayMeta m = meta16();
      m.zstd = zstd;
      m.bigEndian = big;
      const std::string path = test::tempDir() + "/rt_" + std::to_string(zstd) + std::to_string(big) + ".zarr";
      auto w = ArrayWriter::create(path, m);
      ASSERT_TRUE(w.ok()) << w.error().toString();
      // All chunks but one (t 1, chunk 1 1 1), which stays missing: the fill value.
      for (int64_t t = 0; t < 2; ++t)
        for (int64_t z = 0; z < 2; ++z)
          for (int64_t y = 0; y < 2; ++y)
            for (int64_t x = 0; x < 2; ++x) {
              if (t == 1 && z == 1 && y == 1 && x == 1) continue;
              const auto c = chunkOf(m, {t, z, y, x});
              ASSERT_TRUE(w->writeChunk({t, z, y, x}, c.data()).ok());
            }
      EXPECT_FALSE(ArrayReader::open(path).ok()) << "no zarr.json before finish(): not a complete store";
      ASSERT_TRUE(w->finish().ok());
      auto r = ArrayReader::open(path);
      ASSERT_TRUE(r.ok()) << r.error().toString();
      for (int64_t t = 0; t < 2; ++t)
        for (int64_t z = 0; z < 2; ++z)
          for (int64_t y = 0; y < 2; ++y)
            for (int64_t x = 0; x < 2; ++x) {
              auto got = r->readChunk({t, z, y, x});
              ASSERT_TRUE(got.ok()) << got.error().toString();
              const bool missing = t == 1 && z == 1 && y == 1 && x == 1;
              const auto want = missing ? std::vector<uint16_t>(64, 0) : chunkOf(m, {t, z, y, x});
              ASSERT_EQ(got->size(), want.size() * 2);
              EXPECT_EQ(0, std::memcmp(got->data(), want.data(), got->size())) << zstd << big << " " << chunkKey({t, z, y, x});
            }
      // Stored bytes are what a peer gets: zstd frames (with zstd's checksum) when compressed,
      // raw bytes and their crc32c otherwise.
      auto enc = r->readEncoded({0, 0, 0, 0});
      ASSERT_TRUE(enc.ok());
      EXPECT_EQ(r->meta().crc32c, !zstd);
      EXPECT_EQ(r->meta().zstdChecksum, zstd);
      if (!zstd) {
        ASSERT_EQ(enc->size(), 128u + 4u);
        const uint32_t c = crc32c(enc->data(), 128);
        for (int i = 0; i < 4; ++i) EXPECT_EQ((*enc)[128 + size_t(i)], uint8_t(c >> (8 * i)));
      }
    }
}

TEST(ZarrStoreTest, CorruptAndTruncatedChunksNameTheirKey) {
  const ArrayMeta m = meta16();
  const std::string path = test::tempDir() + "/corrupt.zarr";
  auto w = ArrayWriter::create(path, m);
  ASSERT_TRUE(w.ok());
  const auto c = chunkOf(m, {0, 0, 0, 0});
  ASSERT_TRUE(w->writeChunk({0, 0, 0, 0}, c.data()).ok());
  ASSERT_TRUE(w->writeChunk({0, 0, 0, 1}, c.data()).ok());
  ASSERT_TRUE(w->finish().ok());
  {  // truncate one chunk, overwrite the other with garbage
    const std::string f = path + "/c/0/0/0/0";
    const auto size = fs::file_size(f);
    fs::resize_file(f, size / 2);
    std::ofstream(path + "/c/0/0/0/1", std::ios::binary | std::ios::trunc) << "not zstd at all";
  }
  auto r = ArrayReader::open(path);
  ASSERT_TRUE(r.ok());
  for (const auto& idx : {std::vector<int64_t>{0, 0, 0, 0}, std::vector<int64_t>{0, 0, 0, 1}}) {
    auto got = r->readChunk(idx);
    ASSERT_FALSE(got.ok());
    EXPECT_EQ(got.error().code, ErrorCode::kDataLoss);
    EXPECT_NE(got.error().message.find(chunkKey(idx)), std::string::npos) << got.error().message;
  }
  // The others still read.
  EXPECT_TRUE(r->readChunk({0, 1, 0, 0}).ok());
  EXPECT_EQ(r->readChunk({0, 2, 0, 0}).error().code, ErrorCode::kOutOfRange);
}

// Verified bytes: every single-bit flip anywhere in a stored chunk (zstd with its content
// checksum, or raw bytes with a crc32c codec), tried exhaustively, is DATA_LOSS naming the
// chunk or decodes to the same voxels (a flip in a field zstd's decoder ignores, e.g. the
// frame header's unused bit); never other voxels. A store of another tool without checksums
// cannot be checked.
TEST(ZarrStoreTest, EverySingleBitFlipInAChunkIsDataLossOrHarmless) {
  for (bool zstd : {true, false}) {
    ArrayMeta m = meta16();
    m.zstd = zstd;
    const std::string path = test::tempDir() + (zstd ? "/flip_zstd.zarr" : "/flip_raw.zarr");
    auto w = ArrayWriter::create(path, m);
    ASSERT_TRUE(w.ok());
    const auto c = chunkOf(m, {0, 0, 0, 0});
    ASSERT_TRUE(w->writeChunk({0, 0, 0, 0}, c.data()).ok());
    ASSERT_TRUE(w->finish().ok());
    auto r = ArrayReader::open(path);
    ASSERT_TRUE(r.ok());
    auto enc = r->readEncoded({0, 0, 0, 0});
    ASSERT_TRUE(enc.ok());
    auto clean = r->decode(*enc, "c/0/0/0/0");
    ASSERT_TRUE(clean.ok());
    int detected = 0, harmless = 0;
    const size_t bits = enc->size() * 8;
    for (size_t bit = 0; bit < bits; ++bit) {
      std::vector<uint8_t> flipped = *enc;
      flipped[bit / 8] ^= uint8_t(1u << (bit % 8));
      auto got = r->decode(flipped, "c/0/0/0/0");
      if (got.ok() && *got == *clean) {
        ++harmless;
      } else if (!got.ok() && got.error().code == ErrorCode::kDataLoss &&
                 got.error().message.find("c/0/0/0/0") != std::string::npos) {
        ++detected;
      } else {
        ADD_FAILURE() << (zstd ? "zstd" : "raw") << ": bit " << bit << " of " << bits
                      << " flipped: " << (got.ok() ? "other voxels, no error" : got.error().toString());
      }
    }
    EXPECT_EQ(size_t(detected + harmless), bits) << (zstd ? "zstd" : "raw");
    if (!zstd) EXPECT_EQ(harmless, 0) << "crc32c detects every single-bit flip";
    EXPECT_LE(harmless, 16) << (zstd ? "zstd" : "raw") << ": only ignored header bits";
    std::printf("%s chunk of %zu bytes: %d of %zu single-bit flips detected, %d harmless (ignored by the decoder)\n",
                zstd ? "zstd" : "raw", enc->size(), detected, bits, harmless);
  }
}

TEST(Crc32c, KnownValues) {
  EXPECT_EQ(crc32c("123456789", 9), 0xE3069283u);  // the check value of CRC-32C
  EXPECT_EQ(crc32c("", 0), 0u);
  std::vector<uint8_t> zeros(32, 0);
  EXPECT_EQ(crc32c(zeros.data(), zeros.size()), 0x8A9136AAu);  // RFC 3720 B.4: 32 zero bytes
  std::vector<uint8_t> ones(32, 0xFF);
  EXPECT_EQ(crc32c(ones.data(), ones.size()), 0x62A8AB43u);  // 32 bytes of 0xFF
  // Incremental equals whole, for every split (tails of the 8-byte loop included).
  std::vector<uint8_t> v(37);
  for (size_t i = 0; i < v.size(); ++i) v[i] = uint8_t(i * 7 + 3);
  for (size_t k = 0; k <= v.size(); ++k)
    EXPECT_EQ(crc32c(v.data() + k, v.size() - k, crc32c(v.data(), k)), crc32c(v.data(), v.size())) << k;
}

TEST(ZarrStoreTest, RefusesToOverwriteAStore) {
  const std::string path = test::tempDir() + "/exists.zarr";
  fs::create_directories(path);
  std::ofstream(path + "/zarr.json") << "{}";
  auto w = ArrayWriter::create(path, meta16());
  ASSERT_FALSE(w.ok());
  EXPECT_NE(w.error().message.find("exists.zarr"), std::string::npos);
}

TEST(ZstdCodecTest, RoundTripAndSizeChecks) {
  std::vector<uint8_t> data(10000);
  for (size_t i = 0; i < data.size(); ++i) data[i] = uint8_t((i * 7) % 13);
  auto z = zstdCompress(data.data(), data.size(), 3);
  ASSERT_TRUE(z.ok());
  EXPECT_LT(z->size(), data.size());
  auto d = zstdDecompress(z->data(), z->size(), data.size(), "k");
  ASSERT_TRUE(d.ok()) << d.error().toString();
  EXPECT_EQ(*d, data);
  EXPECT_FALSE(zstdDecompress(z->data(), z->size(), data.size() - 1, "k").ok());
  EXPECT_FALSE(zstdDecompress(z->data(), z->size(), data.size() + 1, "k").ok());
  EXPECT_FALSE(zstdCompress(data.data(), data.size(), 99).ok());
}

}  // namespace
}  // namespace brickray::zarr

// Inputs the libFuzzer targets (tests/fuzz, scripts/fuzz.sh) found crashing or leaking, each
// fed to the function that failed: each must now give a clean error. The bytes are the
// minimised crash inputs, without the harness's selector byte where a target has one.
#include <gtest/gtest.h>

#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

#include "common/crc32c.h"
#include "common/importer.h"
#include "common/minmax_grid.h"
#include "common/multiscale.h"
#include "common/scene.h"
#include "common/zarr_store.h"
#include "tests/support/test_support.h"

namespace brickray {
namespace {

void writeBytes(const std::string& path, const std::string& bytes) {
  std::FILE* f = std::fopen(path.c_str(), "wb");
  ASSERT_NE(f, nullptr) << path;
  ASSERT_EQ(std::fwrite(bytes.data(), 1, bytes.size(), f), bytes.size());
  ASSERT_EQ(std::fclose(f), 0);
}

template <class R>
void expectCleanError(const R& result, ErrorCode code, const std::string& where, const std::string& words) {
  ASSERT_FALSE(result.ok());
  EXPECT_EQ(result.error().code, code) << result.error().toString();
  EXPECT_NE(result.error().message.find(where), std::string::npos) << result.error().toString();
  EXPECT_NE(result.error().message.find(words), std::string::npos) << result.error().toString();
}

// fuzz target grid: a version 1 grid (no checksum) with one level of 2^38 x 2^30 x 2^22 nodes.
// deserialize computed 2·x·y·z in int64 (signed overflow, UBSan) and would have sized the leaf
// level from it; it now checks the node count against the bytes left before allocating.
const std::vector<uint8_t> kGridLevelDimsOverflow = {
    0x42, 0x52, 0x47, 0x52, 0x49, 0x44, 0x30, 0x31, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0xfa, 0x42, 0x00, 0x00, 0x00, 0x00, 0x00, 0xfa, 0x42, 0xfa, 0x42, 0x00, 0x00,
    0x00, 0xfa, 0x42, 0x42, 0xfa, 0x42, 0x00, 0x00, 0x00, 0x00, 0x00, 0xfa, 0x42, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0xfa, 0x42, 0x00, 0x00, 0x00, 0x00, 0x00, 0x42, 0x00, 0x00, 0x00, 0x00, 0x00,
    0xfa, 0x42, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xfa, 0x42, 0x00, 0x00, 0x00, 0x00, 0x00,
};

TEST(FuzzRegressionTest, GridWithHugeLevelDimensionsIsDataLossNotAnAllocation) {
  expectCleanError(MinMaxGrid::deserialize(kGridLevelDimsOverflow, "t0.grid"), ErrorCode::kDataLoss, "t0.grid",
                   "truncated leaf level");
  // The same as version 2, with a valid checksum: the size check, not the CRC, refuses it.
  std::vector<uint8_t> v2 = kGridLevelDimsOverflow;
  v2[7] = '2';
  const uint32_t crc = crc32c(v2.data(), v2.size());
  for (int i = 0; i < 4; ++i) v2.push_back(uint8_t(crc >> (8 * i)));
  expectCleanError(MinMaxGrid::deserialize(v2, "t0.grid"), ErrorCode::kDataLoss, "t0.grid", "truncated leaf level");
  // Upper levels too: a valid 1x1x1 leaf level, then a level of 2^40 x 2^40 x 1 nodes.
  std::vector<uint8_t> upper(kGridLevelDimsOverflow.begin(), kGridLevelDimsOverflow.begin() + 56);
  upper[8] = 2;  // two levels
  auto put64 = [&](int64_t v) {
    for (int i = 0; i < 8; ++i) upper.push_back(uint8_t(uint64_t(v) >> (8 * i)));
  };
  put64(1), put64(1), put64(1);
  put64(int64_t(1) << 40), put64(int64_t(1) << 40), put64(1);
  upper.push_back(0), upper.push_back(255);
  expectCleanError(MinMaxGrid::deserialize(upper, "t0.grid"), ErrorCode::kDataLoss, "t0.grid", "truncated level 1");
}

// fuzz target headers: files named .nrrd/.nhdr whose first line starts with "NRRD000" but is
// not a NRRD magic line. loadVolume and nrrdLayout handed them to teem, which read them as
// plain text and leaked on the malformed "text" (LeakSanitizer); nrrdLayout did not check the
// magic at all. Both now refuse them, naming the file, before teem runs.
TEST(FuzzRegressionTest, NrrdWithoutAMagicLineIsRefusedBeforeTeemReadsIt) {
  const std::string dir = test::tempDir();
  const std::vector<std::pair<std::string, std::string>> files = {
      {"bad_version.nrrd", "NRRD000pi\n\n"},
      {"junk_after_magic.nrrd", "NRRD0004$\x9fty-pi int\ndimension: 2\nsizes: 3 2\nencoding: ascii\n\n1 2 3\n4 5 6\n"},
      {"text.nhdr", "\xff\xffTX\x93\xc6 1 2 3\n"},
  };
  for (const auto& [name, content] : files) {
    SCOPED_TRACE(name);
    const std::string path = dir + "/" + name;
    writeBytes(path, content);
    expectCleanError(loadVolume(path), ErrorCode::kInvalidArgument, path, "NRRD magic");
    expectCleanError(nrrdLayout(path), ErrorCode::kInvalidArgument, path, "NRRD magic");
  }
  // A real magic line still reads, with "\r\n" too.
  const std::string ok = dir + "/crlf.nrrd";
  writeBytes(ok, std::string("NRRD0004\r\ntype: uchar\r\ndimension: 3\r\nsizes: 2 1 1\r\nencoding: raw\r\n\r\n\x01\x02", 70));
  auto v = loadVolume(ok);
  ASSERT_TRUE(v.ok()) << v.error().toString();
  EXPECT_EQ(v->info().dims.x, 2);
  EXPECT_TRUE(nrrdLayout(ok).ok());
}

// fuzz target zarr_meta: metadata parseArrayMeta accepted although the reader's own
// arithmetic on it is undefined behaviour (UBSan): a fill value outside the integer type
// (converted with T(fillValue) for a missing chunk, int64_t(fillValue) when written back), a
// chunk whose element count overflows int64 (chunkElements()), a shape whose chunk count
// overflows (chunkCounts() computes shape + chunk − 1). Each is now an error naming the field.
std::string arrayJson(const std::string& shape, const std::string& type, const std::string& chunk,
                      const std::string& fill) {
  return R"({"zarr_format":3,"node_type":"array","shape":)" + shape + R"(,"data_type":")" + type +
         R"(","chunk_grid":{"name":"regular","configuration":{"chunk_shape":)" + chunk +
         R"(}},"chunk_key_encoding":{"name":"default"},"fill_value":)" + fill + R"(,"codecs":["bytes"]})";
}

TEST(FuzzRegressionTest, ArrayMetadataTheReaderCannotUseIsRefused) {
  struct Case {
    std::string json, field;
  };
  const std::vector<Case> cases = {
      {arrayJson("[4,4,4]", "uint8", "[4,4,4]", "-1"), "fill_value: -1 is not a uint8 value"},
      {arrayJson("[4,4,4]", "uint8", "[4,4,4]", "256"), "fill_value: 256 is not a uint8 value"},
      {arrayJson("[4,4,4]", "int32", "[4,4,4]", "1e300"), "fill_value"},
      {arrayJson("[4,4,4]", "uint16", "[4,4,4]", "0.5"), "fill_value"},
      {arrayJson("[4,4,4]", "uint8", "[4000000000,4000000000,4000000000]", "0"), "chunk_grid.configuration.chunk_shape"},
      {arrayJson("[4,4,4,4]", "uint8", "[2048,2048,2048,1]", "0"), "chunk_grid.configuration.chunk_shape"},
      {arrayJson("[9223372036854775807,4,4]", "uint8", "[2,4,4]", "0"), "shape[0]"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.json);
    expectCleanError(zarr::parseArrayMeta(c.json, "s/zarr.json"), ErrorCode::kInvalidArgument, "s/zarr.json", c.field);
  }
  // The limits leave real metadata alone: the largest fill values, 1024³ chunks, NaN for floats.
  for (const std::string& ok : {arrayJson("[4,4,4]", "uint8", "[4,4,4]", "255"),
                                arrayJson("[4,4,4]", "int32", "[4,4,4]", "-2147483648"),
                                arrayJson("[1,4096,4096,4096]", "float32", "[1,1024,1024,1024]", "\"NaN\""),
                                arrayJson("[4,4,4]", "float32", "[4,4,4]", "1e300")}) {
    auto m = zarr::parseArrayMeta(ok, "s/zarr.json");
    EXPECT_TRUE(m.ok()) << ok << ": " << m.error().toString();
  }
}

// Found with the fuzz targets' harnesses on inputs longer than libFuzzer makes (see
// tests/fuzz): JSON nested ~100 000 levels deep (200 KB). nlohmann parses it iteratively,
// but copies and dumps recurse per level: parseArrayMeta, describeMultiscale and
// openMultiscale overflowed the stack (ASan stack-overflow), and parseScene's duplicate-key
// finder kept each open container's path (3 GB for 200 KB). All now refuse more than 64 levels.
std::string nested(int depth) { return std::string(size_t(depth), '[') + std::string(size_t(depth), ']'); }

TEST(FuzzRegressionTest, DeeplyNestedJsonIsRefusedWithoutRecursion) {
  const std::string deep = nested(100000);
  expectCleanError(zarr::parseArrayMeta(R"({"zarr_format":3,"attributes":{"x":)" + deep + "}}", "s/zarr.json"),
                   ErrorCode::kInvalidArgument, "s/zarr.json", "nested deeper than 64 levels");
  const std::string attrs = R"({"ome":{"multiscales":[{"axes":)" + deep + "}]}}";
  expectCleanError(zarr::describeMultiscale("s", attrs, {}), ErrorCode::kInvalidArgument, "zarr.json",
                   "nested deeper than 64 levels");
  const std::string root = test::tempDir() + "/deep.zarr";
  ASSERT_TRUE(zarr::writeGroupMeta(root, "{}").ok());
  writeBytes(root + "/zarr.json", R"({"zarr_format":3,"node_type":"group","attributes":)" + attrs + "}");
  expectCleanError(zarr::openMultiscale(root), ErrorCode::kInvalidArgument, root, "nested deeper than 64 levels");
  expectCleanError(parseScene(R"({"volume":{"path":"v.nhdr"},"x":)" + deep + "}", "", SceneFiles::kNone),
                   ErrorCode::kInvalidArgument, "x[0][0]", "nested deeper than 64 levels");
  // 64 levels are still JSON the parsers read (here: an unknown key, not a nesting error).
  auto scene = parseScene(R"({"volume":{"path":"v.nhdr"},"x":)" + nested(63) + "}", "", SceneFiles::kNone);
  ASSERT_FALSE(scene.ok());
  EXPECT_NE(scene.error().message.find("unknown key 'x'"), std::string::npos) << scene.error().toString();
}

// fuzz target headers (a 120 s run): a NIfTI header (read through zlib, as .nii.gz) declaring
// about 55 G voxels in a 409-byte file. readImpl sized its float planes from the header and the
// allocation aborted under ASan (without it, a bad_alloc, or on an overcommitting system a
// process killed later). Volumes are now checked against what the process can allocate from
// their header, before anything is allocated.
const std::vector<uint8_t> kNiftiHugeDims = {
    0x5c, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x40, 0x00, 0x00, 0x00, 0x00, 0x72, 0x00, 0x04, 0x00, 0x40, 0x00, 0x04, 0x73, 0x65, 0x72,
    0x69, 0x65, 0x73, 0x5f, 0x33, 0x78, 0x32, 0x78, 0x65, 0x72, 0x4c, 0x49, 0x53, 0x54, 0x32, 0x78,
    0x32, 0x6e, 0x67, 0x6e, 0x65, 0x78, 0x40, 0x00, 0x18, 0x00, 0x04, 0x00, 0x01, 0x00, 0x01, 0x00,
    0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x32, 0x78, 0x32, 0x5f, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x10, 0x00, 0x20, 0x00, 0x00, 0x00, 0x00, 0x00, 0x80, 0xbf, 0x68, 0x61,
    0x62, 0x65, 0x6e, 0x75, 0x63, 0x68, 0x61, 0x7a, 0x2a, 0x35, 0x4e, 0x75, 0x63, 0x68, 0x61, 0x72,
    0x7e, 0x00, 0x00, 0x82, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x40, 0x1e, 0x44, 0x00, 0x80, 0xdf, 0x43, 0x00, 0x00, 0xcd, 0x43, 0x00, 0x00, 0x75, 0x43,
    0x0a, 0x00, 0x00, 0x00, 0x00, 0x00, 0xc0, 0x5c, 0x44, 0x00, 0x20, 0x9f, 0x44, 0x00, 0x80, 0xb8,
    0x44, 0x00, 0xa0, 0xbb, 0x44, 0x00, 0x60, 0xc9, 0x44, 0x00, 0x40, 0xd1, 0x44, 0x00, 0x40, 0xd4,
    0x44, 0x00, 0xa0, 0xb7, 0x44, 0x00, 0x28, 0x94, 0x44, 0x00, 0x00, 0x1a, 0x44, 0x00, 0x00, 0x07,
    0x43, 0x00, 0x00, 0x16, 0x44, 0x00, 0xc0, 0x9f, 0x44, 0x00, 0xa0, 0xa8, 0x44, 0x00, 0x20, 0xad,
    0x44, 0x00, 0x00, 0xac, 0x6c, 0x69, 0x6e, 0x65, 0x20, 0x73, 0x6b, 0x69, 0x70, 0x3a, 0x20, 0x44,
    0x00, 0xe0, 0xa8, 0x44, 0x00, 0xa0, 0x6b, 0x0a, 0xcf, 0xdf, 0xcd, 0xdf, 0xcc, 0xf5, 0xcb, 0xd8,
    0x35, 0x20, 0x36, 0x0a, 0x00, 0x00, 0x00, 0x00, 0x00, 0x44, 0x00, 0x22, 0x22, 0x22, 0x22, 0x22,
    0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0x00, 0x00, 0x00, 0x30,
    0x00, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22, 0xeb, 0xeb, 0xeb, 0xeb,
    0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb,
    0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb,
    0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb,
    0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb,
    0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0xeb, 0x22, 0x22, 0x22, 0x22, 0x22, 0x22,
    0x22, 0x22, 0x22, 0x22, 0x70, 0x40, 0xa3, 0x41, 0x44, 0x00, 0x60, 0xaa, 0x44, 0x00, 0x60, 0xb0,
    0x44, 0x00, 0x80, 0xb0, 0x44, 0x00, 0x20, 0xb9, 0x44
};

TEST(FuzzRegressionTest, AVolumeLargerThanMemoryIsRefusedFromItsHeader) {
  const std::string path = test::tempDir() + "/huge.nii.gz";
  writeBytes(path, std::string(kNiftiHugeDims.begin(), kNiftiHugeDims.end()));
  auto v = loadVolume(path, ImportOptions{});
  ASSERT_FALSE(v.ok());
  EXPECT_EQ(v.error().code, ErrorCode::kResourceExhausted) << v.error().toString();
  EXPECT_NE(v.error().message.find(path), std::string::npos) << v.error().toString();
  // Refused from the header (not a bad_alloc caught after trying).
  EXPECT_NE(v.error().message.find("this process can allocate"), std::string::npos) << v.error().toString();
}

// fuzz target zarr_meta (a 120 s run): shape [2^63 - 1, 4, 4] in chunks of [1, 4, 4] passed the
// earlier bound (shape + chunk - 1 fits when chunk is 1) and chunkCounts() then overflowed
// computing shape + chunk - 1 (UBSan). Counts are now divisions, and an array of more than 2^40
// chunks is refused naming the shape.
TEST(FuzzRegressionTest, AnArrayOfTooManyChunksIsRefusedNamingItsShape) {
  expectCleanError(zarr::parseArrayMeta(arrayJson("[9223372036854775807,4,4]", "uint8", "[1,4,4]", "0"), "s/zarr.json"),
                   ErrorCode::kInvalidArgument, "s/zarr.json", "shape[0]: too large");
  expectCleanError(zarr::parseArrayMeta(arrayJson("[1048576,1048576,1048576]", "uint8", "[64,64,64]", "0"), "s/zarr.json"),
                   ErrorCode::kInvalidArgument, "s/zarr.json", "more than 2^40 chunks");
  // 2^36 chunks (a 262144³ volume in 64³ bricks) is still an array.
  auto big = zarr::parseArrayMeta(arrayJson("[262144,262144,262144]", "uint8", "[64,64,64]", "0"), "s/zarr.json");
  EXPECT_TRUE(big.ok()) << big.error().toString();
  const std::vector<int64_t> counts = big->chunkCounts();
  EXPECT_EQ(counts, (std::vector<int64_t>{4096, 4096, 4096}));
}

}  // namespace
}  // namespace brickray

namespace {

// fuzz target zarr_meta: a uint8 array whose bytes codec says "endian": "big" parsed as
// big-endian, but brickray writes no endian for one-byte types, so the metadata written back
// read as little-endian: the round trip changed it. One-byte types now have no byte order.
TEST(FuzzRegressionTest, AnEndianOnOneByteTypesSurvivesTheRoundTrip) {
  const std::string text =
      R"({"zarr_format":3,"node_type":"array","shape":[40,30,20],"data_type":"uint8","chunk_grid":{"name":"regular",)"
      R"("configuration":{"chunk_shape":[16,16,16]}},"chunk_key_encoding":{"name":"default"},"fill_value":0,)"
      R"("codecs":[{"name":"bytes","configuration":{"endian":"big"}}]})";
  auto meta = brickray::zarr::parseArrayMeta(text, "test");
  ASSERT_TRUE(meta.ok()) << meta.error().toString();
  EXPECT_FALSE(meta->bigEndian);
  auto back = brickray::zarr::parseArrayMeta(brickray::zarr::arrayMetaJson(*meta), "test (written back)");
  ASSERT_TRUE(back.ok()) << back.error().toString();
  EXPECT_EQ(back->bigEndian, meta->bigEndian);
  // A two-byte type keeps its byte order.
  std::string u16 = text;
  u16.replace(u16.find("uint8"), 5, "uint16");
  auto m16 = brickray::zarr::parseArrayMeta(u16, "test");
  ASSERT_TRUE(m16.ok()) << m16.error().toString();
  EXPECT_TRUE(m16->bigEndian);
}

}  // namespace

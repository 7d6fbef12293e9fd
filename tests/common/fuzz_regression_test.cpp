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

}  // namespace
}  // namespace brickray

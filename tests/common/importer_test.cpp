// Importer tests: every real raw/NRRD/NIfTI file in ../shared/data, synthetic files written
// here byte by byte (so the expected voxels are known exactly, independent of the libraries
// the importers use), and bad input that must come back as an Error naming the file.
#include "common/importer.h"

#include <gtest/gtest.h>
#include <nifti/nifti1.h>
#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <thread>
#include <vector>

#include "tests/support/test_support.h"

namespace brickray {
namespace {

namespace fs = std::filesystem;
using Bytes = std::vector<uint8_t>;

// ---- helpers -------------------------------------------------------------------------------

Bytes readBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return Bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

void writeBytes(const std::string& path, const Bytes& bytes) {
  std::ofstream out(path, std::ios::binary);
  out.write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
}

void writeText(const std::string& path, const std::string& text) { writeBytes(path, Bytes(text.begin(), text.end())); }

Bytes gzipBytes(const Bytes& raw) {
  z_stream zs{};
  EXPECT_EQ(deflateInit2(&zs, 6, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY), Z_OK);
  Bytes out(deflateBound(&zs, uLong(raw.size())) + 64);
  zs.next_in = const_cast<Bytef*>(raw.data());
  zs.avail_in = uInt(raw.size());
  zs.next_out = out.data();
  zs.avail_out = uInt(out.size());
  EXPECT_EQ(deflate(&zs, Z_FINISH), Z_STREAM_END);
  out.resize(zs.total_out);
  deflateEnd(&zs);
  return out;
}

// Inflates a gzip stream (used to read the real gzip files ourselves).
Bytes gunzipBytes(const uint8_t* data, size_t size) {
  z_stream zs{};
  EXPECT_EQ(inflateInit2(&zs, 15 + 16), Z_OK);
  Bytes out;
  uint8_t chunk[1 << 16];
  zs.next_in = const_cast<Bytef*>(data);
  zs.avail_in = uInt(size);
  int rc = Z_OK;
  while (rc == Z_OK) {
    zs.next_out = chunk;
    zs.avail_out = sizeof(chunk);
    rc = inflate(&zs, Z_NO_FLUSH);
    out.insert(out.end(), chunk, chunk + (sizeof(chunk) - zs.avail_out));
  }
  EXPECT_EQ(rc, Z_STREAM_END);
  inflateEnd(&zs);
  return out;
}

template <class T>
Bytes toBytes(const std::vector<T>& values, bool bigEndian = false) {
  Bytes out(values.size() * sizeof(T));
  std::memcpy(out.data(), values.data(), out.size());
  if (bigEndian)
    for (size_t i = 0; i < values.size(); ++i)
      std::reverse(out.begin() + i * sizeof(T), out.begin() + (i + 1) * sizeof(T));
  return out;
}

template <class T>
std::vector<T> fromBytes(const uint8_t* data, size_t count) {
  std::vector<T> v(count);
  std::memcpy(v.data(), data, count * sizeof(T));
  return v;
}

// A ramp with negative values for signed types: value(n) = n * mul + add.
template <class T>
std::vector<T> ramp(size_t n, double mul = 1.0, double add = 0.0) {
  std::vector<T> v(n);
  for (size_t i = 0; i < n; ++i) v[i] = T(double(i) * mul + add);
  return v;
}

template <class T>
void expectValues(const Volume& vol, int64_t t, const std::vector<T>& expected) {
  ASSERT_EQ(vol.step(t).size(), expected.size());
  for (size_t i = 0; i < expected.size(); ++i) ASSERT_EQ(vol.step(t)[i], float(expected[i])) << "voxel " << i;
}

double sum(const std::vector<float>& v) {
  double s = 0;
  for (float x : v) s += x;
  return s;
}

void expectAxes(const VolumeInfo& info, const Vec3d& c0, const Vec3d& c1, const Vec3d& c2, double tol = 1e-9) {
  const Vec3d cols[3] = {c0, c1, c2};
  for (int c = 0; c < 3; ++c)
    for (int r = 0; r < 3; ++r)
      EXPECT_NEAR(info.axes.column(c)[r], cols[c][r], tol) << "axes column " << c << " row " << r;
}

void expectVec(const Vec3d& got, const Vec3d& want, double tol = 1e-9) {
  EXPECT_NEAR(got.x, want.x, tol);
  EXPECT_NEAR(got.y, want.y, tol);
  EXPECT_NEAR(got.z, want.z, tol);
}

// An error that names the file and contains each of `needles`.
void expectError(const Result<Volume>& r, ErrorCode code, const std::string& path,
                 std::initializer_list<std::string> needles = {}) {
  ASSERT_FALSE(r.ok()) << "expected an error for " << path;
  EXPECT_EQ(r.error().code, code) << r.error().toString();
  EXPECT_NE(r.error().message.find(path), std::string::npos) << "message does not name the file: " << r.error().message;
  for (const auto& n : needles)
    EXPECT_NE(r.error().message.find(n), std::string::npos) << "message lacks '" << n << "': " << r.error().message;
}

// ---- NIfTI-1 writer (by hand, from nifti1.h's header struct) -----------------------------

struct NiftiSpec {
  int dims[4] = {1, 1, 1, 1};  // nx, ny, nz, nt
  int ndim = 3;
  short datatype = DT_FLOAT32;
  short bitpix = 32;
  float pixdim[4] = {1, 1, 1, 1};
  float slope = 0, inter = 0;
  short qformCode = 0, sformCode = 0;
  float quat[3] = {0, 0, 0}, qoffset[3] = {0, 0, 0}, qfac = 1;
  float srow[3][4] = {{0, 0, 0, 0}, {0, 0, 0, 0}, {0, 0, 0, 0}};
  bool bigEndian = false;
};

Bytes niftiFile(const NiftiSpec& s, const Bytes& data) {
  nifti_1_header h;
  std::memset(&h, 0, sizeof(h));
  h.sizeof_hdr = 348;
  h.dim[0] = short(s.ndim);
  for (int i = 0; i < 4; ++i) h.dim[i + 1] = short(s.dims[i]);
  for (int i = 5; i < 8; ++i) h.dim[i] = 1;
  h.datatype = s.datatype;
  h.bitpix = s.bitpix;
  h.pixdim[0] = s.qfac;
  for (int i = 0; i < 4; ++i) h.pixdim[i + 1] = s.pixdim[i];
  h.vox_offset = 352;
  h.scl_slope = s.slope;
  h.scl_inter = s.inter;
  h.qform_code = s.qformCode;
  h.sform_code = s.sformCode;
  h.quatern_b = s.quat[0];
  h.quatern_c = s.quat[1];
  h.quatern_d = s.quat[2];
  h.qoffset_x = s.qoffset[0];
  h.qoffset_y = s.qoffset[1];
  h.qoffset_z = s.qoffset[2];
  std::memcpy(h.srow_x, s.srow[0], sizeof(h.srow_x));
  std::memcpy(h.srow_y, s.srow[1], sizeof(h.srow_y));
  std::memcpy(h.srow_z, s.srow[2], sizeof(h.srow_z));
  std::memcpy(h.magic, "n+1", 4);
  if (s.bigEndian) {
    auto sw = [](auto& v) {
      uint8_t b[sizeof(v)];
      std::memcpy(b, &v, sizeof(v));
      std::reverse(b, b + sizeof(v));
      std::memcpy(&v, b, sizeof(v));
    };
    sw(h.sizeof_hdr);
    for (auto& d : h.dim) sw(d);
    sw(h.datatype);
    sw(h.bitpix);
    for (auto& p : h.pixdim) sw(p);
    sw(h.vox_offset);
    sw(h.scl_slope);
    sw(h.scl_inter);
    sw(h.qform_code);
    sw(h.sform_code);
    sw(h.quatern_b);
    sw(h.quatern_c);
    sw(h.quatern_d);
    sw(h.qoffset_x);
    sw(h.qoffset_y);
    sw(h.qoffset_z);
    for (auto& v : h.srow_x) sw(v);
    for (auto& v : h.srow_y) sw(v);
    for (auto& v : h.srow_z) sw(v);
  }
  Bytes out(352 + data.size(), 0);  // header, 4 zero extension bytes, voxels
  std::memcpy(out.data(), &h, sizeof(h));
  if (!data.empty()) std::memcpy(out.data() + 352, data.data(), data.size());
  return out;
}

// ---- real data: raw --------------------------------------------------------------------------

struct RawCase {
  const char* file;
  Vec3l dims;
  VoxelType type;
};

const RawCase kRawCases[] = {
    {"fuel/fuel_64x64x64_uint8", {64, 64, 64}, VoxelType::kUInt8},
    {"nucleon/nucleon_41x41x41_uint8", {41, 41, 41}, VoxelType::kUInt8},
    {"neghip/neghip_66x66x66_uint8", {66, 66, 66}, VoxelType::kUInt8},
    {"hydrogen/hydrogen_64x64x64_float32", {64, 64, 64}, VoxelType::kFloat32},
    {"embryo/embryo_256x256x256_uint8", {256, 256, 256}, VoxelType::kUInt8},
};

// What the file's own bytes say, read here without the importer.
std::vector<float> expectedRawValues(const std::string& path, VoxelType type) {
  const Bytes b = readBytes(path);
  std::vector<float> v;
  if (type == VoxelType::kUInt8) {
    v.assign(b.begin(), b.end());
  } else {
    const auto f = fromBytes<float>(b.data(), b.size() / 4);
    v.assign(f.begin(), f.end());
  }
  return v;
}

TEST(RawImporterData, EveryRawFileLoadsByItsName) {
  BRICKRAY_REQUIRE_DATA();
  for (const auto& c : kRawCases) {
    SCOPED_TRACE(c.file);
    const std::string path = test::dataPath(std::string(c.file) + ".raw");
    auto r = loadVolume(path);
    ASSERT_TRUE(r.ok()) << r.error().toString();
    const VolumeInfo& info = r->info();
    EXPECT_EQ(info.dims, c.dims);
    EXPECT_EQ(info.timesteps, 1);
    EXPECT_EQ(info.sourceType, c.type);
    EXPECT_EQ(info.sourcePath, path);
    expectAxes(info, {1, 0, 0}, {0, 1, 0}, {0, 0, 1});
    expectVec(info.origin, {0, 0, 0});
    const std::vector<float> expected = expectedRawValues(path, c.type);
    ASSERT_EQ(r->step(0).size(), expected.size());
    EXPECT_EQ(r->step(0).front(), expected.front());
    EXPECT_EQ(r->step(0).back(), expected.back());
    EXPECT_EQ(r->at(0, c.dims.x - 1, c.dims.y - 1, c.dims.z - 1), expected.back());
    EXPECT_EQ(sum(r->step(0)), sum(expected));
    EXPECT_TRUE(r->step(0) == expected);
  }
}

// ---- real data: NRRD -------------------------------------------------------------------------

TEST(NrrdImporterData, DetachedHeadersGiveTheSameVoxelsAsTheRawFiles) {
  BRICKRAY_REQUIRE_DATA();
  for (const auto& c : kRawCases) {
    SCOPED_TRACE(c.file);
    auto raw = loadVolume(test::dataPath(std::string(c.file) + ".raw"));
    auto nhdr = loadVolume(test::dataPath(std::string(c.file) + ".nhdr"));
    ASSERT_TRUE(raw.ok()) << raw.error().toString();
    ASSERT_TRUE(nhdr.ok()) << nhdr.error().toString();
    EXPECT_EQ(nhdr->info().dims, c.dims);
    EXPECT_EQ(nhdr->info().timesteps, 1);
    EXPECT_EQ(nhdr->info().sourceType, c.type);
    expectAxes(nhdr->info(), {1, 0, 0}, {0, 1, 0}, {0, 0, 1});
    EXPECT_TRUE(nhdr->step(0) == raw->step(0));
  }
}

TEST(NrrdImporterData, HeadSqSliceListWithSpaceAndSpacings) {
  BRICKRAY_REQUIRE_DATA();
  const std::string path = test::dataPath("headsq_ct/quarter.nhdr");
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  const VolumeInfo& info = r->info();
  EXPECT_EQ(info.dims, (Vec3l{64, 64, 93}));
  EXPECT_EQ(info.timesteps, 1);
  EXPECT_EQ(info.sourceType, VoxelType::kInt16);
  EXPECT_TRUE(info.axisAligned());
  expectAxes(info, {3.2, 0, 0}, {0, 3.2, 0}, {0, 0, 1.5});
  expectVec(info.origin, {0, 0, 0});
  // Slice k of the volume is file quarter.(k+1), 64x64 little-endian int16.
  double expectedSum = 0;
  for (int k = 0; k < 93; ++k) {
    const Bytes b = readBytes(test::dataPath("headsq_ct/quarter." + std::to_string(k + 1)));
    ASSERT_EQ(b.size(), 64u * 64u * 2u);
    const auto v = fromBytes<int16_t>(b.data(), 64 * 64);
    for (int16_t x : v) expectedSum += x;
    ASSERT_EQ(r->at(0, 0, 0, k), float(v.front())) << "slice " << k;
    ASSERT_EQ(r->at(0, 63, 63, k), float(v.back())) << "slice " << k;
    ASSERT_EQ(r->at(0, 17, 40, k), float(v[17 + 64 * 40])) << "slice " << k;
  }
  EXPECT_EQ(sum(r->step(0)), expectedSum);
}

TEST(NrrdImporterData, FlairObliqueDirectionsBecomeAnAffine) {
  BRICKRAY_REQUIRE_DATA();
  const std::string path = test::dataPath("flair/FLAIR.nrrd");
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  const VolumeInfo& info = r->info();
  EXPECT_EQ(info.dims, (Vec3l{124, 160, 140}));
  EXPECT_EQ(info.timesteps, 1);
  EXPECT_EQ(info.sourceType, VoxelType::kUInt8);
  EXPECT_FALSE(info.axisAligned());
  expectAxes(info, {-0.99359200921208746, 0.04970492721885441, -0.10151029228632795},
             {-0.016005020190061219, -0.95093665139041228, -0.30897139733494045},
             {-0.11188725988575336, -0.30536684015686016, 0.94563858529983524}, 1e-12);
  expectVec(info.origin, {64.898239135742202, 110.4311447143555, -27.92553901672364}, 1e-9);
  expectVec(info.indexToWorld({1, 0, 0}), info.origin + info.axes.column(0), 1e-12);

  // Inflate the attached gzip payload ourselves: it starts after the blank line ending the header.
  const Bytes file = readBytes(path);
  const std::string text(file.begin(), file.end());
  const size_t end = text.find("\n\n");
  ASSERT_NE(end, std::string::npos);
  const Bytes voxels = gunzipBytes(file.data() + end + 2, file.size() - end - 2);
  ASSERT_EQ(voxels.size(), size_t(124 * 160 * 140));
  EXPECT_EQ(r->step(0).front(), float(voxels.front()));
  EXPECT_EQ(r->step(0).back(), float(voxels.back()));
  EXPECT_TRUE(r->step(0) == std::vector<float>(voxels.begin(), voxels.end()));
}

// ---- real data: NIfTI ------------------------------------------------------------------------

TEST(NiftiImporterData, AslMultiDelay4dTimeSeries) {
  BRICKRAY_REQUIRE_DATA();
  const std::string path = test::dataPath("asl_mpld_4d/mpld_asl.nii.gz");
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  const VolumeInfo& info = r->info();
  EXPECT_EQ(info.dims, (Vec3l{64, 64, 24}));
  EXPECT_EQ(info.timesteps, 25);
  EXPECT_EQ(info.sourceType, VoxelType::kFloat32);
  expectVec(info.spacing(), {3.4375, 3.4375, 4.95}, 1e-5);
  // sform_code 1: a flipped x axis and a translation, as niftilib and the header agree.
  expectAxes(info, {-3.4375, 0, 0}, {0, 3.4375, 0}, {0, 0, 4.95}, 1e-5);
  expectVec(info.origin, {106.973, -85.376, -41.1865}, 1e-3);

  // Read the header and voxels ourselves: vox_offset from the header, scl_slope checked.
  const Bytes compressed = readBytes(path);
  const Bytes file = gunzipBytes(compressed.data(), compressed.size());
  nifti_1_header h;
  ASSERT_GE(file.size(), sizeof(h));
  std::memcpy(&h, file.data(), sizeof(h));
  ASSERT_EQ(h.sizeof_hdr, 348);
  ASSERT_TRUE(h.scl_slope == 0.0f || (h.scl_slope == 1.0f && h.scl_inter == 0.0f));
  const size_t perStep = 64 * 64 * 24;
  ASSERT_EQ(file.size(), size_t(h.vox_offset) + perStep * 25 * 4);
  for (int64_t t : {0, 12, 24}) {
    const auto v = fromBytes<float>(file.data() + size_t(h.vox_offset) + size_t(t) * perStep * 4, perStep);
    EXPECT_TRUE(r->step(t) == std::vector<float>(v.begin(), v.end())) << "time step " << t;
    EXPECT_EQ(r->step(t).back(), v.back());
  }
  EXPECT_NE(sum(r->step(0)), sum(r->step(24)));  // a real series: steps differ
}

// ---- synthetic raw ---------------------------------------------------------------------------

TEST(RawImporter, OptionsGiveTheLayoutOfAnUnnamedFile) {
  const std::string path = test::tempDir() + "/plain.raw";
  const auto values = ramp<uint16_t>(4 * 3 * 2 * 2, 7.0, 3.0);
  writeBytes(path, toBytes(values));
  ImportOptions opt;
  opt.dims = Vec3l{4, 3, 2};
  opt.type = VoxelType::kUInt16;
  opt.spacing = Vec3d{0.5, 2.0, -1.25};
  opt.timesteps = 2;
  auto r = loadVolume(path, opt);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().dims, (Vec3l{4, 3, 2}));
  EXPECT_EQ(r->info().timesteps, 2);
  EXPECT_EQ(r->info().sourceType, VoxelType::kUInt16);
  expectAxes(r->info(), {0.5, 0, 0}, {0, 2, 0}, {0, 0, -1.25});
  expectValues(*r, 0, std::vector<uint16_t>(values.begin(), values.begin() + 24));
  expectValues(*r, 1, std::vector<uint16_t>(values.begin() + 24, values.end()));
  EXPECT_EQ(r->at(1, 3, 2, 1), float(values.back()));
}

TEST(RawImporter, OptionsOverrideTheFileName) {
  // The name says 2x2x2 uint8 (8 bytes); the options say 2x2x1 int16 (also 8 bytes).
  const std::string path = test::tempDir() + "/vol_2x2x2_uint8.raw";
  const std::vector<int16_t> values = {-300, 2, 3, 32000};
  writeBytes(path, toBytes(values));
  ImportOptions opt;
  opt.dims = Vec3l{2, 2, 1};
  opt.type = VoxelType::kInt16;
  auto r = loadVolume(path, opt);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().dims, (Vec3l{2, 2, 1}));
  expectValues(*r, 0, values);
  auto byName = loadVolume(path);
  ASSERT_TRUE(byName.ok()) << byName.error().toString();
  EXPECT_EQ(byName->info().dims, (Vec3l{2, 2, 2}));
  EXPECT_EQ(byName->info().sourceType, VoxelType::kUInt8);
}

TEST(RawImporter, FourthDimensionInTheNameIsTimeSteps) {
  const std::string path = test::tempDir() + "/my_series_3x2x2x5_int32.raw";
  const auto values = ramp<int32_t>(3 * 2 * 2 * 5, -1000.5, 17.0);
  writeBytes(path, toBytes(values));
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().dims, (Vec3l{3, 2, 2}));
  EXPECT_EQ(r->info().timesteps, 5);
  EXPECT_EQ(r->info().sourceType, VoxelType::kInt32);
  for (int64_t t = 0; t < 5; ++t)
    expectValues(*r, t, std::vector<int32_t>(values.begin() + t * 12, values.begin() + (t + 1) * 12));
}

TEST(RawImporter, BigEndianMultiByteTypes) {
  const std::string dir = test::tempDir();
  {
    const std::vector<int16_t> values = {1, -2, 258, -32768, 32767, 0, 1000, -1000};
    const std::string path = dir + "/be_2x2x2_int16.raw";
    writeBytes(path, toBytes(values, /*bigEndian=*/true));
    ImportOptions opt;
    opt.bigEndian = true;
    auto r = loadVolume(path, opt);
    ASSERT_TRUE(r.ok()) << r.error().toString();
    expectValues(*r, 0, values);
    auto little = loadVolume(path);  // the same bytes read little-endian differ
    ASSERT_TRUE(little.ok());
    EXPECT_EQ(little->step(0)[0], 256.0f);
  }
  {
    const std::vector<float> values = {1.5f, -2.25f, 1e-3f, 3e8f, 0.0f, -0.0f, 42.0f, 7.0f};
    const std::string path = dir + "/be_2x2x2_float32.raw";
    writeBytes(path, toBytes(values, true));
    ImportOptions opt;
    opt.bigEndian = true;
    auto r = loadVolume(path, opt);
    ASSERT_TRUE(r.ok()) << r.error().toString();
    expectValues(*r, 0, values);
  }
  {
    const std::vector<double> values = {1.0 / 3.0, -1e10, 2.5, 4.0};
    const std::string path = dir + "/be_4x1x1_float64.raw";
    writeBytes(path, toBytes(values, true));
    ImportOptions opt;
    opt.bigEndian = true;
    auto r = loadVolume(path, opt);
    ASSERT_TRUE(r.ok()) << r.error().toString();
    expectValues(*r, 0, values);
  }
}

TEST(RawImporter, EveryTypeNameAndAlias) {
  const std::string dir = test::tempDir();
  auto check = [&](const std::string& typeName, VoxelType type, const Bytes& bytes, const std::vector<float>& want) {
    SCOPED_TRACE(typeName);
    const std::string path = dir + "/t_" + std::to_string(want.size()) + "x1x1_" + typeName + ".raw";
    writeBytes(path, bytes);
    auto r = loadVolume(path);
    ASSERT_TRUE(r.ok()) << r.error().toString();
    EXPECT_EQ(r->info().sourceType, type);
    EXPECT_TRUE(r->step(0) == want);
  };
  check("int8", VoxelType::kInt8, toBytes(std::vector<int8_t>{-128, 5, 127}), {-128, 5, 127});
  check("uchar", VoxelType::kUInt8, toBytes(std::vector<uint8_t>{0, 255}), {0, 255});
  check("uint16", VoxelType::kUInt16, toBytes(std::vector<uint16_t>{65535, 1}), {65535, 1});
  check("short", VoxelType::kInt16, toBytes(std::vector<int16_t>{-5}), {-5});
  check("uint32", VoxelType::kUInt32, toBytes(std::vector<uint32_t>{4000000000u, 3}), {4000000000.0f, 3});
  check("int32", VoxelType::kInt32, toBytes(std::vector<int32_t>{-7, 1 << 20}), {-7, float(1 << 20)});
  check("float", VoxelType::kFloat32, toBytes(std::vector<float>{0.25f}), {0.25f});
  check("double", VoxelType::kFloat64, toBytes(std::vector<double>{-0.5, 8}), {-0.5f, 8});
}

TEST(RawImporter, SizeMismatchStatesExpectedAndActualBytes) {
  const std::string dir = test::tempDir();
  const std::string truncated = dir + "/cut_4x4x4_uint16.raw";
  writeBytes(truncated, Bytes(100, 1));
  expectError(loadVolume(truncated), ErrorCode::kInvalidArgument, truncated, {"128", "100", "truncated"});
  const std::string tooLong = dir + "/long_2x2x2_uint8.raw";
  writeBytes(tooLong, Bytes(9, 1));
  expectError(loadVolume(tooLong), ErrorCode::kInvalidArgument, tooLong, {"8", "9"});
  // Timesteps count too: 2x2x2 uint8 x 3 steps needs 24 bytes.
  ImportOptions opt;
  opt.timesteps = 3;
  expectError(loadVolume(tooLong, opt), ErrorCode::kInvalidArgument, tooLong, {"24", "9"});
}

TEST(RawImporter, UnknownLayoutTellsTheUserWhatToDo) {
  const std::string dir = test::tempDir();
  const std::string noDims = dir + "/mystery.raw";
  writeBytes(noDims, Bytes(8, 0));
  expectError(loadVolume(noDims), ErrorCode::kInvalidArgument, noDims, {"name_XxYxZ_type.raw", "dims"});
  ImportOptions onlyDims;
  onlyDims.dims = Vec3l{2, 2, 2};
  expectError(loadVolume(noDims, onlyDims), ErrorCode::kInvalidArgument, noDims, {"type"});
  const std::string badType = dir + "/vol_2x2x2_quaternion.raw";
  writeBytes(badType, Bytes(8, 0));
  expectError(loadVolume(badType), ErrorCode::kInvalidArgument, badType, {"quaternion"});
}

TEST(RawImporter, ZeroOrNegativeDimsAndSpacingAreRejected) {
  const std::string dir = test::tempDir();
  const std::string path = dir + "/z_2x2x2_uint8.raw";
  writeBytes(path, Bytes(8, 0));
  ImportOptions zero;
  zero.dims = Vec3l{2, 0, 4};
  zero.type = VoxelType::kUInt8;
  expectError(loadVolume(path, zero), ErrorCode::kInvalidArgument, path, {"dims", "2x0x4"});
  ImportOptions negT;
  negT.timesteps = 0;
  expectError(loadVolume(path, negT), ErrorCode::kInvalidArgument, path, {"timesteps"});
  ImportOptions flat;
  flat.spacing = Vec3d{1, 0, 1};
  expectError(loadVolume(path, flat), ErrorCode::kInvalidArgument, path, {"spacing"});
  // A zero in the name does not parse as a grid at all.
  const std::string zeroName = dir + "/z_0x2x2_uint8.raw";
  writeBytes(zeroName, Bytes(0));
  expectError(loadVolume(zeroName), ErrorCode::kInvalidArgument, zeroName, {"name_XxYxZ_type.raw"});
  // Overflowing products are an error, not a wrap-around.
  ImportOptions huge;
  huge.dims = Vec3l{int64_t(1) << 40, int64_t(1) << 40, 4};
  huge.type = VoxelType::kFloat64;
  expectError(loadVolume(path, huge), ErrorCode::kInvalidArgument, path, {"overflow"});
}

// ---- dispatch --------------------------------------------------------------------------------

TEST(ImporterDispatch, UnknownExtensionListsTheSupportedOnes) {
  const std::string path = test::tempDir() + "/volume.vtk";
  writeText(path, "# vtk DataFile Version 3.0\n");
  expectError(loadVolume(path), ErrorCode::kInvalidArgument, path, {".raw", ".nrrd", ".nhdr", ".nii", ".nii.gz"});
}

TEST(ImporterDispatch, MissingFileIsNotFound) {
  for (const char* name : {"/nope.raw", "/nope.nrrd", "/nope.nhdr", "/nope.nii", "/nope.nii.gz", "/nope.xyz"}) {
    const std::string path = test::tempDir() + name;
    expectError(loadVolume(path), ErrorCode::kNotFound, path);
  }
  // The importers themselves say the same when called directly.
  const std::string path = test::tempDir() + "/gone.nii";
  expectError(makeNiftiImporter()->read(path, {}), ErrorCode::kNotFound, path);
  expectError(makeNrrdImporter()->read(path, {}), ErrorCode::kNotFound, path);
  expectError(makeRawImporter()->read(path, {}), ErrorCode::kNotFound, path);
}

TEST(ImporterDispatch, DirectoryIsRejected) {
  const std::string dir = test::tempDir() + "/folder.nrrd";
  fs::create_directories(dir);
  expectError(loadVolume(dir), ErrorCode::kInvalidArgument, dir, {"directory"});
}

TEST(ImporterDispatch, CanReadByExtensionCaseInsensitive) {
  auto raw = makeRawImporter();
  auto nrrd = makeNrrdImporter();
  auto nifti = makeNiftiImporter();
  EXPECT_STREQ(raw->name(), "raw");
  EXPECT_STREQ(nrrd->name(), "nrrd");
  EXPECT_STREQ(nifti->name(), "nifti");
  EXPECT_TRUE(raw->canRead("a/b_1x1x1_uint8.RAW"));
  EXPECT_FALSE(raw->canRead("a/b.nrrd"));
  EXPECT_TRUE(nrrd->canRead("x.nrrd"));
  EXPECT_TRUE(nrrd->canRead("x.NHDR"));
  EXPECT_FALSE(nrrd->canRead("x.nii"));
  EXPECT_TRUE(nifti->canRead("x.nii"));
  EXPECT_TRUE(nifti->canRead("x.Nii.Gz"));
  EXPECT_FALSE(nifti->canRead("x.gz"));
}

// ---- synthetic NRRD --------------------------------------------------------------------------

std::string nrrdHeader(const std::string& type, const std::string& sizes, const std::string& extra,
                       const std::string& encoding = "raw", const std::string& endian = "little") {
  std::string dim = std::to_string(1 + std::count(sizes.begin(), sizes.end(), ' '));
  return "NRRD0004\n# written by brickray's importer test\ntype: " + type + "\ndimension: " + dim +
         "\nsizes: " + sizes + "\nendian: " + endian + "\nencoding: " + encoding + "\n" + extra;
}

void writeAttachedNrrd(const std::string& path, const std::string& header, const Bytes& payload) {
  Bytes file(header.begin(), header.end());
  file.push_back('\n');  // the blank line ends the header
  file.insert(file.end(), payload.begin(), payload.end());
  writeBytes(path, file);
}

TEST(NrrdImporter, AttachedRawWithSpacingsBigEndian) {
  const std::string path = test::tempDir() + "/a.nrrd";
  const auto values = ramp<int16_t>(5 * 4 * 3, -97.0, 1234.0);
  writeAttachedNrrd(path, nrrdHeader("short", "5 4 3", "spacings: 0.5 0.25 2\n", "raw", "big"), toBytes(values, true));
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().dims, (Vec3l{5, 4, 3}));
  EXPECT_EQ(r->info().sourceType, VoxelType::kInt16);
  EXPECT_EQ(r->info().sourcePath, path);
  expectAxes(r->info(), {0.5, 0, 0}, {0, 0.25, 0}, {0, 0, 2});
  expectValues(*r, 0, values);
}

TEST(NrrdImporter, AttachedGzip) {
  const std::string path = test::tempDir() + "/g.nrrd";
  const auto values = ramp<float>(6 * 5 * 4, 0.125, -3.0);
  writeAttachedNrrd(path, nrrdHeader("float", "6 5 4", "", "gzip"), gzipBytes(toBytes(values)));
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().dims, (Vec3l{6, 5, 4}));
  EXPECT_EQ(r->info().sourceType, VoxelType::kFloat32);
  expectValues(*r, 0, values);
}

TEST(NrrdImporter, DetachedHeaderRawAndGzipDataFiles) {
  const std::string dir = test::tempDir();
  const auto values = ramp<uint16_t>(3 * 3 * 3, 1000.0, 5.0);
  writeBytes(dir + "/data.raw", toBytes(values));
  writeText(dir + "/d.nhdr", nrrdHeader("ushort", "3 3 3", "data file: data.raw\n"));
  auto r = loadVolume(dir + "/d.nhdr");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().sourceType, VoxelType::kUInt16);
  expectValues(*r, 0, values);

  writeBytes(dir + "/data.raw.gz", gzipBytes(toBytes(values)));
  writeText(dir + "/dz.nhdr", nrrdHeader("ushort", "3 3 3", "data file: ./data.raw.gz\n", "gzip"));
  auto z = loadVolume(dir + "/dz.nhdr");
  ASSERT_TRUE(z.ok()) << z.error().toString();
  expectValues(*z, 0, values);
}

TEST(NrrdImporter, SliceListDataFiles) {
  const std::string dir = test::tempDir();
  const auto values = ramp<int32_t>(4 * 3 * 5, -33.0, 100.0);
  // Slices numbered 2, 4, ..., 10 with a zero-padded name: the %03d form of the list.
  for (int k = 0; k < 5; ++k) {
    char name[32];
    std::snprintf(name, sizeof(name), "/slice%03d.bin", 2 + 2 * k);
    writeBytes(dir + name, toBytes(std::vector<int32_t>(values.begin() + k * 12, values.begin() + (k + 1) * 12)));
  }
  writeText(dir + "/s.nhdr", nrrdHeader("int", "4 3 5", "spacings: 1 1 3\ndata file: slice%03d.bin 2 10 2\n"));
  auto r = loadVolume(dir + "/s.nhdr");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().dims, (Vec3l{4, 3, 5}));
  expectAxes(r->info(), {1, 0, 0}, {0, 1, 0}, {0, 0, 3});
  expectValues(*r, 0, values);
}

TEST(NrrdImporter, AxisAlignedSpaceDirectionsKeepTheirSign) {
  const std::string path = test::tempDir() + "/neg.nrrd";
  const auto values = ramp<uint8_t>(2 * 3 * 4, 1.0, 10.0);
  writeAttachedNrrd(path,
                    nrrdHeader("uint8", "2 3 4",
                               "space: left-posterior-superior\nspace directions: (-2,0,0) (0,3,0) (0,0,-0.5)\n"
                               "space origin: (10,-20,30.5)\nkinds: domain domain domain\n"),
                    toBytes(values));
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_TRUE(r->info().axisAligned());
  expectAxes(r->info(), {-2, 0, 0}, {0, 3, 0}, {0, 0, -0.5});
  expectVec(r->info().spacing(), {2, 3, 0.5});
  expectVec(r->info().origin, {10, -20, 30.5});
  expectVec(r->info().indexToWorld({1, 2, 3}), {8, -14, 29});
  expectValues(*r, 0, values);
}

TEST(NrrdImporter, ObliqueSpaceDirectionsBecomeAnAffine) {
  const std::string path = test::tempDir() + "/obl.nrrd";
  const auto values = ramp<uint8_t>(3 * 3 * 3, 3.0);
  // A 30 degree rotation about z with anisotropic steps.
  const double pi = std::acos(-1.0);
  const double c = std::cos(pi / 6), s = std::sin(pi / 6);
  char dirs[256];
  std::snprintf(dirs, sizeof(dirs), "space directions: (%.17g,%.17g,0) (%.17g,%.17g,0) (0,0,2.5)\n", c, s, -2 * s,
                2 * c);
  writeAttachedNrrd(path, nrrdHeader("uchar", "3 3 3", std::string("space: RAS\n") + dirs + "space origin: (1,2,3)\n"),
                    toBytes(values));
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_FALSE(r->info().axisAligned());
  expectAxes(r->info(), {c, s, 0}, {-2 * s, 2 * c, 0}, {0, 0, 2.5}, 1e-12);
  expectVec(r->info().origin, {1, 2, 3});
  expectVec(r->info().spacing(), {1, 2, 2.5}, 1e-12);
  expectVec(r->info().indexToWorld({1, 1, 1}), {1 + c - 2 * s, 2 + s + 2 * c, 5.5}, 1e-12);
  expectValues(*r, 0, values);
}

TEST(NrrdImporter, FourDimensionalTimeLast) {
  const std::string dir = test::tempDir();
  const auto values = ramp<float>(3 * 2 * 2 * 4, 0.5, -1.0);
  auto checkSteps = [&](const Volume& v) {
    EXPECT_EQ(v.info().dims, (Vec3l{3, 2, 2}));
    ASSERT_EQ(v.info().timesteps, 4);
    for (int64_t t = 0; t < 4; ++t)
      expectValues(v, t, std::vector<float>(values.begin() + t * 12, values.begin() + (t + 1) * 12));
  };
  // No kinds at all: x,y,z,t by convention.
  writeAttachedNrrd(dir + "/plain.nrrd", nrrdHeader("float", "3 2 2 4", "spacings: 2 2 2 NaN\n"), toBytes(values));
  auto plain = loadVolume(dir + "/plain.nrrd");
  ASSERT_TRUE(plain.ok()) << plain.error().toString();
  checkSteps(*plain);
  expectAxes(plain->info(), {2, 0, 0}, {0, 2, 0}, {0, 0, 2});
  // Kinds and space directions with "none" for the time axis.
  writeAttachedNrrd(dir + "/dirs.nrrd",
                    nrrdHeader("float", "3 2 2 4",
                               "kinds: space space space time\nspace: RAS\n"
                               "space directions: (1.5,0,0) (0,1.5,0) (0,0,3) none\nspace origin: (0,0,-7)\n"),
                    toBytes(values));
  auto dirs = loadVolume(dir + "/dirs.nrrd");
  ASSERT_TRUE(dirs.ok()) << dirs.error().toString();
  checkSteps(*dirs);
  expectAxes(dirs->info(), {1.5, 0, 0}, {0, 1.5, 0}, {0, 0, 3});
  expectVec(dirs->info().origin, {0, 0, -7});
}

TEST(NrrdImporter, FourDimensionalTimeFirst) {
  const std::string dir = test::tempDir();
  // Stored t fastest: element (t, i, j, k) at t + 3*(i + 2*(j + 2*k)).
  const int64_t T = 3, X = 2, Y = 2, Z = 2;
  std::vector<int16_t> stored(size_t(T * X * Y * Z));
  auto value = [](int64_t t, int64_t v) { return int16_t(100 * t - v); };
  for (int64_t v = 0; v < X * Y * Z; ++v)
    for (int64_t t = 0; t < T; ++t) stored[size_t(t + T * v)] = value(t, v);
  writeAttachedNrrd(dir + "/tfirst.nrrd", nrrdHeader("short", "3 2 2 2", "kinds: list domain domain domain\n"),
                    toBytes(stored));
  auto r = loadVolume(dir + "/tfirst.nrrd");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().dims, (Vec3l{2, 2, 2}));
  ASSERT_EQ(r->info().timesteps, 3);
  for (int64_t t = 0; t < T; ++t)
    for (int64_t v = 0; v < X * Y * Z; ++v) ASSERT_EQ(r->step(t)[size_t(v)], float(value(t, v))) << t << "," << v;

  // The same via space directions: the axis with "none" is time.
  writeAttachedNrrd(dir + "/tfirst_dirs.nrrd",
                    nrrdHeader("short", "3 2 2 2", "space: LPS\nspace directions: none (1,0,0) (0,1,0) (0,0,1)\n"),
                    toBytes(stored));
  auto d = loadVolume(dir + "/tfirst_dirs.nrrd");
  ASSERT_TRUE(d.ok()) << d.error().toString();
  ASSERT_EQ(d->info().timesteps, 3);
  EXPECT_TRUE(d->step(2) == r->step(2));
}

TEST(NrrdImporter, TwoDimensionalImageIsOneSliceThick) {
  const std::string path = test::tempDir() + "/img.nrrd";
  const auto values = ramp<uint8_t>(4 * 3, 2.0);
  writeAttachedNrrd(path, nrrdHeader("uchar", "4 3", "spacings: 0.5 0.5\n"), toBytes(values));
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().dims, (Vec3l{4, 3, 1}));
  expectAxes(r->info(), {0.5, 0, 0}, {0, 0.5, 0}, {0, 0, 1});
  expectValues(*r, 0, values);
}

TEST(NrrdImporter, EverySupportedType) {
  const std::string dir = test::tempDir();
  auto check = [&](const std::string& type, VoxelType want, const Bytes& payload, const std::vector<float>& values) {
    SCOPED_TRACE(type);
    const std::string path = dir + "/" + std::to_string(int(want)) + ".nrrd";
    writeAttachedNrrd(path, nrrdHeader(type, std::to_string(values.size()) + " 1 1", ""), payload);
    auto r = loadVolume(path);
    ASSERT_TRUE(r.ok()) << r.error().toString();
    EXPECT_EQ(r->info().sourceType, want);
    EXPECT_TRUE(r->step(0) == values);
  };
  check("signed char", VoxelType::kInt8, toBytes(std::vector<int8_t>{-128, 127}), {-128, 127});
  check("uint8", VoxelType::kUInt8, toBytes(std::vector<uint8_t>{255, 0}), {255, 0});
  check("int16", VoxelType::kInt16, toBytes(std::vector<int16_t>{-32768, 9}), {-32768, 9});
  check("uint16", VoxelType::kUInt16, toBytes(std::vector<uint16_t>{65535}), {65535});
  check("int32", VoxelType::kInt32, toBytes(std::vector<int32_t>{-2000000, 3}), {-2000000, 3});
  check("unsigned int", VoxelType::kUInt32, toBytes(std::vector<uint32_t>{4000000000u}), {4000000000.0f});
  check("float", VoxelType::kFloat32, toBytes(std::vector<float>{-1.5f, 1e20f}), {-1.5f, 1e20f});
  check("double", VoxelType::kFloat64, toBytes(std::vector<double>{0.1, -4}), {float(0.1), -4});
}

TEST(NrrdImporter, UnsupportedTypesNameTheType) {
  const std::string dir = test::tempDir();
  const std::string i64 = dir + "/i64.nrrd";
  writeAttachedNrrd(i64, nrrdHeader("int64", "2 1 1", ""), Bytes(16, 0));
  expectError(loadVolume(i64), ErrorCode::kUnimplemented, i64, {"type", "long long"});
  const std::string block = dir + "/block.nrrd";
  writeAttachedNrrd(block, nrrdHeader("block", "2 1 1", "block size: 3\n"), Bytes(6, 0));
  expectError(loadVolume(block), ErrorCode::kUnimplemented, block, {"type", "block"});
  const std::string rgb = dir + "/rgb.nrrd";
  writeAttachedNrrd(rgb, nrrdHeader("uchar", "3 2 2", "kinds: RGB-color domain domain\n"), Bytes(12, 0));
  expectError(loadVolume(rgb), ErrorCode::kUnimplemented, rgb, {"RGB-color"});
  const std::string five = dir + "/five.nrrd";
  writeAttachedNrrd(five, nrrdHeader("uchar", "1 1 1 1 2", ""), Bytes(2, 0));
  expectError(loadVolume(five), ErrorCode::kUnimplemented, five, {"dimension 5"});
}

TEST(NrrdImporter, BadHeadersCarryTeemsMessage) {
  const std::string dir = test::tempDir();
  // Garbage after a valid magic line: teem refuses, we pass on its words.
  const std::string garbage = dir + "/garbage.nrrd";
  writeText(garbage, "NRRD0004\ntype: uchar\ndimension: three\nsizes: 2 2 2\nencoding: raw\n\n12345678");
  expectError(loadVolume(garbage), ErrorCode::kInvalidArgument, garbage, {"[nrrd]", "dimension"});
  // No magic at all.
  const std::string random = dir + "/random.nrrd";
  Bytes noise(64);
  for (size_t i = 0; i < noise.size(); ++i) noise[i] = uint8_t(i * 37 + 11);
  writeBytes(random, noise);
  expectError(loadVolume(random), ErrorCode::kInvalidArgument, random, {"magic"});
  const std::string empty = dir + "/empty.nhdr";
  writeText(empty, "");
  expectError(loadVolume(empty), ErrorCode::kInvalidArgument, empty, {"magic"});
  // Zero size along an axis.
  const std::string zero = dir + "/zero.nrrd";
  writeAttachedNrrd(zero, nrrdHeader("uchar", "4 0 4", ""), Bytes());
  expectError(loadVolume(zero), ErrorCode::kInvalidArgument, zero, {"[nrrd]", "size"});
  // Directions and spacings together violate the spec; teem 1.12 refuses with its reason.
  const std::string both = dir + "/both.nrrd";
  writeAttachedNrrd(
      both, nrrdHeader("uchar", "2 2 2", "space: RAS\nspace directions: (1,0,0) (0,1,0) (0,0,1)\nspacings: 1 1 1\n"),
      Bytes(8, 0));
  expectError(loadVolume(both), ErrorCode::kInvalidArgument, both, {"[nrrd]", "spacing"});
}

TEST(NrrdImporter, TruncatedDataIsAnError) {
  const std::string dir = test::tempDir();
  const std::string rawCut = dir + "/cut.nrrd";
  writeAttachedNrrd(rawCut, nrrdHeader("ushort", "8 8 8", ""), Bytes(100, 7));
  expectError(loadVolume(rawCut), ErrorCode::kInvalidArgument, rawCut, {"[nrrd]"});
  const std::string gzCut = dir + "/cutgz.nrrd";
  Bytes gz = gzipBytes(toBytes(ramp<float>(1000)));
  gz.resize(gz.size() / 2);
  writeAttachedNrrd(gzCut, nrrdHeader("float", "10 10 10", "", "gzip"), gz);
  expectError(loadVolume(gzCut), ErrorCode::kInvalidArgument, gzCut, {"[nrrd]"});
  const std::string missing = dir + "/missing.nhdr";
  writeText(missing, nrrdHeader("uchar", "2 2 2", "data file: not_there.raw\n"));
  expectError(loadVolume(missing), ErrorCode::kInvalidArgument, missing, {"[nrrd]", "not_there.raw"});
  const std::string missingSlice = dir + "/slices.nhdr";
  writeBytes(dir + "/sl1.raw", Bytes(4, 0));
  writeText(missingSlice, nrrdHeader("uchar", "2 2 2", "data file: sl%d.raw 1 2 1\n"));
  expectError(loadVolume(missingSlice), ErrorCode::kInvalidArgument, missingSlice, {"[nrrd]"});
}

// ---- synthetic NIfTI -------------------------------------------------------------------------

TEST(NiftiImporter, ThreeDInt16ScaledWithPixdimPlacement) {
  const std::string path = test::tempDir() + "/s.nii";
  NiftiSpec s;
  s.dims[0] = 4;
  s.dims[1] = 3;
  s.dims[2] = 2;
  s.datatype = DT_INT16;
  s.bitpix = 16;
  s.pixdim[0] = 0.5f;
  s.pixdim[1] = 0.75f;
  s.pixdim[2] = 2.0f;
  s.slope = 2.0f;
  s.inter = -5.0f;
  const auto stored = ramp<int16_t>(24, -301.0, 1000.0);
  writeBytes(path, niftiFile(s, toBytes(stored)));
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().dims, (Vec3l{4, 3, 2}));
  EXPECT_EQ(r->info().timesteps, 1);
  EXPECT_EQ(r->info().sourceType, VoxelType::kInt16);
  // qform_code = sform_code = 0: diag(pixdim), origin 0.
  expectAxes(r->info(), {0.5, 0, 0}, {0, 0.75, 0}, {0, 0, 2});
  expectVec(r->info().origin, {0, 0, 0});
  for (size_t i = 0; i < stored.size(); ++i) ASSERT_EQ(r->step(0)[i], 2.0f * stored[i] - 5.0f) << i;
}

TEST(NiftiImporter, SlopeZeroMeansNoScaling) {
  const std::string path = test::tempDir() + "/noscale.nii";
  NiftiSpec s;
  s.dims[0] = 3;
  s.dims[1] = 2;
  s.dims[2] = 1;
  s.datatype = DT_UINT8;
  s.bitpix = 8;
  s.slope = 0.0f;
  s.inter = 100.0f;  // ignored with slope 0
  const auto stored = ramp<uint8_t>(6, 40.0, 1.0);
  writeBytes(path, niftiFile(s, toBytes(stored)));
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().sourceType, VoxelType::kUInt8);
  expectValues(*r, 0, stored);
}

TEST(NiftiImporter, FourDGzipFloat32WithObliqueSform) {
  const std::string path = test::tempDir() + "/t.nii.gz";
  NiftiSpec s;
  s.ndim = 4;
  s.dims[0] = 3;
  s.dims[1] = 2;
  s.dims[2] = 2;
  s.dims[3] = 6;
  s.datatype = DT_FLOAT32;
  s.bitpix = 32;
  s.pixdim[0] = s.pixdim[1] = s.pixdim[2] = 9.0f;  // must not be used: the sform wins
  s.slope = 0.5f;
  s.inter = 1.0f;
  s.qformCode = 1;  // identity qform, overridden by the sform
  s.sformCode = 2;
  const float srow[3][4] = {{0.0f, -2.0f, 0.5f, 10.0f}, {1.5f, 0.0f, 0.0f, -4.0f}, {0.0f, 0.25f, 3.0f, 7.5f}};
  std::memcpy(s.srow, srow, sizeof(srow));
  const auto stored = ramp<float>(12 * 6, 0.75, -20.0);
  writeBytes(path, gzipBytes(niftiFile(s, toBytes(stored))));
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().dims, (Vec3l{3, 2, 2}));
  ASSERT_EQ(r->info().timesteps, 6);
  EXPECT_EQ(r->info().sourceType, VoxelType::kFloat32);
  expectAxes(r->info(), {0, 1.5, 0}, {-2, 0, 0.25}, {0.5, 0, 3});
  expectVec(r->info().origin, {10, -4, 7.5});
  for (int64_t t = 0; t < 6; ++t)
    for (size_t i = 0; i < 12; ++i)
      ASSERT_EQ(r->step(t)[i], float(0.5 * stored[size_t(t) * 12 + i] + 1.0)) << t << "," << i;
}

TEST(NiftiImporter, QformRotationWhenNoSform) {
  const std::string path = test::tempDir() + "/q.nii";
  NiftiSpec s;
  s.dims[0] = 2;
  s.dims[1] = 2;
  s.dims[2] = 2;
  s.datatype = DT_UINT16;
  s.bitpix = 16;
  s.pixdim[0] = 1.0f;
  s.pixdim[1] = 2.0f;
  s.pixdim[2] = 3.0f;
  s.qformCode = 1;
  // 90 degrees about z: quaternion (a, b, c, d) = (cos45, 0, 0, sin45).
  s.quat[2] = float(std::sqrt(0.5));
  s.qoffset[0] = 5;
  s.qoffset[1] = 6;
  s.qoffset[2] = 7;
  s.qfac = -1.0f;  // flips k
  const auto stored = ramp<uint16_t>(8, 9000.0);
  writeBytes(path, niftiFile(s, toBytes(stored)));
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().sourceType, VoxelType::kUInt16);
  expectAxes(r->info(), {0, 1, 0}, {-2, 0, 0}, {0, 0, -3}, 1e-6);
  expectVec(r->info().origin, {5, 6, 7});
  expectValues(*r, 0, stored);
}

TEST(NiftiImporter, BigEndianFile) {
  const std::string path = test::tempDir() + "/be.nii";
  NiftiSpec s;
  s.dims[0] = 3;
  s.dims[1] = 1;
  s.dims[2] = 2;
  s.datatype = DT_INT32;
  s.bitpix = 32;
  s.pixdim[0] = 1.5f;
  s.pixdim[1] = 1.5f;
  s.pixdim[2] = 1.5f;
  s.bigEndian = true;
  const std::vector<int32_t> stored = {1, -2, 70000, -70000, 0, 123456789};
  writeBytes(path, niftiFile(s, toBytes(stored, true)));
  auto r = loadVolume(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->info().dims, (Vec3l{3, 1, 2}));
  EXPECT_EQ(r->info().sourceType, VoxelType::kInt32);
  expectAxes(r->info(), {1.5, 0, 0}, {0, 1.5, 0}, {0, 0, 1.5});
  expectValues(*r, 0, stored);
}

TEST(NiftiImporter, EverySupportedDatatype) {
  const std::string dir = test::tempDir();
  auto check = [&](short dt, short bitpix, VoxelType want, const Bytes& payload, const std::vector<float>& values) {
    SCOPED_TRACE(dt);
    const std::string path = dir + "/dt" + std::to_string(dt) + ".nii";
    NiftiSpec s;
    s.dims[0] = int(values.size());
    s.datatype = dt;
    s.bitpix = bitpix;
    writeBytes(path, niftiFile(s, payload));
    auto r = loadVolume(path);
    ASSERT_TRUE(r.ok()) << r.error().toString();
    EXPECT_EQ(r->info().sourceType, want);
    EXPECT_TRUE(r->step(0) == values);
  };
  check(DT_UINT8, 8, VoxelType::kUInt8, toBytes(std::vector<uint8_t>{0, 200}), {0, 200});
  check(DT_INT8, 8, VoxelType::kInt8, toBytes(std::vector<int8_t>{-100, 100}), {-100, 100});
  check(DT_INT16, 16, VoxelType::kInt16, toBytes(std::vector<int16_t>{-32768, 5}), {-32768, 5});
  check(DT_UINT16, 16, VoxelType::kUInt16, toBytes(std::vector<uint16_t>{65535, 5}), {65535, 5});
  check(DT_INT32, 32, VoxelType::kInt32, toBytes(std::vector<int32_t>{-9, 1 << 24}), {-9, float(1 << 24)});
  check(DT_UINT32, 32, VoxelType::kUInt32, toBytes(std::vector<uint32_t>{3000000000u}), {3000000000.0f});
  check(DT_FLOAT32, 32, VoxelType::kFloat32, toBytes(std::vector<float>{-0.5f, 2.5f}), {-0.5f, 2.5f});
  check(DT_FLOAT64, 64, VoxelType::kFloat64, toBytes(std::vector<double>{1e-3, -7}), {float(1e-3), -7});
}

TEST(NiftiImporter, UnsupportedDatatypesNameTheDatatype) {
  const std::string dir = test::tempDir();
  NiftiSpec s;
  s.dims[0] = 2;
  s.datatype = DT_INT64;
  s.bitpix = 64;
  const std::string i64 = dir + "/i64.nii";
  writeBytes(i64, niftiFile(s, Bytes(16, 0)));
  expectError(loadVolume(i64), ErrorCode::kUnimplemented, i64, {"datatype", "1024", "INT64"});
  s.datatype = DT_RGB24;
  s.bitpix = 24;
  const std::string rgb = dir + "/rgb.nii";
  writeBytes(rgb, niftiFile(s, Bytes(6, 0)));
  expectError(loadVolume(rgb), ErrorCode::kUnimplemented, rgb, {"datatype", "RGB24"});
  // Vector-valued (5D) images.
  NiftiSpec v;
  v.ndim = 5;
  v.dims[0] = 2;
  const std::string vec = dir + "/vec.nii";
  Bytes file = niftiFile(v, Bytes(2 * 3 * 4, 0));
  nifti_1_header h;
  std::memcpy(&h, file.data(), sizeof(h));
  h.dim[5] = 3;
  std::memcpy(file.data(), &h, sizeof(h));
  writeBytes(vec, file);
  expectError(loadVolume(vec), ErrorCode::kUnimplemented, vec, {"dim[5..7]"});
}

TEST(NiftiImporter, TruncatedDataIsDataLoss) {
  const std::string dir = test::tempDir();
  NiftiSpec s;
  s.dims[0] = 8;
  s.dims[1] = 8;
  s.dims[2] = 8;
  s.datatype = DT_INT16;
  s.bitpix = 16;
  Bytes file = niftiFile(s, toBytes(ramp<int16_t>(512)));
  file.resize(file.size() - 100);
  const std::string plain = dir + "/cut.nii";
  writeBytes(plain, file);
  expectError(loadVolume(plain), ErrorCode::kDataLoss, plain, {"truncated", "1024", std::to_string(file.size())});
  const std::string gz = dir + "/cut.nii.gz";
  writeBytes(gz, gzipBytes(file));
  expectError(loadVolume(gz), ErrorCode::kDataLoss, gz, {"1024"});
  // A gzip stream cut in the middle.
  Bytes z = gzipBytes(niftiFile(s, toBytes(ramp<int16_t>(512, 77.0))));
  z.resize(z.size() * 2 / 3);
  const std::string gzCut = dir + "/cutstream.nii.gz";
  writeBytes(gzCut, z);
  auto r = loadVolume(gzCut);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error().message.find(gzCut), std::string::npos) << r.error().message;
}

TEST(NiftiImporter, GarbageAndZeroDimsAreErrors) {
  const std::string dir = test::tempDir();
  const std::string text = dir + "/text.nii";
  writeText(text, "this is not a NIfTI file at all, just some words\n");
  expectError(loadVolume(text), ErrorCode::kInvalidArgument, text, {"header"});
  const std::string noise = dir + "/noise.nii.gz";
  Bytes n(400);
  for (size_t i = 0; i < n.size(); ++i) n[i] = uint8_t((i * 131 + 7) ^ (i >> 3));
  writeBytes(noise, gzipBytes(n));
  expectError(loadVolume(noise), ErrorCode::kInvalidArgument, noise, {"sizeof_hdr"});
  const std::string empty = dir + "/empty.nii";
  writeText(empty, "");
  expectError(loadVolume(empty), ErrorCode::kInvalidArgument, empty, {"short"});

  NiftiSpec s;
  s.dims[0] = 4;
  s.dims[1] = 0;
  s.dims[2] = 4;
  const std::string zero = dir + "/zero.nii";
  writeBytes(zero, niftiFile(s, Bytes()));
  expectError(loadVolume(zero), ErrorCode::kInvalidArgument, zero, {"dim[2]", "0"});
  NiftiSpec bad;
  bad.ndim = 9;
  const std::string badRank = dir + "/rank.nii";
  writeBytes(badRank, niftiFile(bad, Bytes(4, 0)));
  expectError(loadVolume(badRank), ErrorCode::kInvalidArgument, badRank, {"dim[0]"});
  // A header claiming 32767^4 int16 voxels in a tiny file: refused before any allocation.
  NiftiSpec huge;
  huge.ndim = 4;
  huge.dims[0] = huge.dims[1] = huge.dims[2] = huge.dims[3] = 32767;
  huge.datatype = DT_INT16;
  huge.bitpix = 16;
  const std::string hugePath = dir + "/huge.nii";
  writeBytes(hugePath, niftiFile(huge, Bytes(64, 0)));
  expectError(loadVolume(hugePath), ErrorCode::kDataLoss, hugePath, {"truncated"});
}

TEST(NiftiImporter, Nifti2IsRecognisedAndRefused) {
  const std::string path = test::tempDir() + "/two.nii";
  Bytes file(544 + 8, 0);
  const int32_t size = 540;
  std::memcpy(file.data(), &size, 4);
  std::memcpy(file.data() + 4, "n+2\0\r\n\032\n", 8);
  writeBytes(path, file);
  expectError(loadVolume(path), ErrorCode::kUnimplemented, path, {"NIfTI-2"});
}

// teem's error stack is process-global; the importers serialise their library calls, so
// concurrent loads (good and bad files mixed) each get their own result and message.
TEST(ImporterDispatch, ConcurrentLoadsKeepTheirOwnResults) {
  const std::string dir = test::tempDir();
  const auto values = ramp<uint16_t>(4 * 4 * 4, 3.0);
  writeAttachedNrrd(dir + "/good.nrrd", nrrdHeader("ushort", "4 4 4", "", "gzip"), gzipBytes(toBytes(values)));
  writeText(dir + "/bad.nrrd", "NRRD0004\ntype: nonsense\n\n");
  NiftiSpec s;
  s.dims[0] = 4;
  s.dims[1] = 4;
  s.dims[2] = 4;
  s.datatype = DT_UINT16;
  s.bitpix = 16;
  writeBytes(dir + "/good.nii.gz", gzipBytes(niftiFile(s, toBytes(values))));
  std::vector<std::thread> threads;
  std::vector<int> failures(8, 0);
  for (int t = 0; t < 8; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < 20; ++i) {
        const std::string name = t % 3 == 0 ? "/bad.nrrd" : (t % 3 == 1 ? "/good.nrrd" : "/good.nii.gz");
        auto r = loadVolume(dir + name);
        const bool right = t % 3 == 0 ? (!r.ok() && r.error().message.find(dir + "/bad.nrrd") != std::string::npos &&
                                         r.error().message.find("nonsense") != std::string::npos)
                                      : (r.ok() && r->step(0) == std::vector<float>(values.begin(), values.end()));
        if (!right) ++failures[size_t(t)];
      }
    });
  }
  for (auto& th : threads) th.join();
  for (int t = 0; t < 8; ++t) EXPECT_EQ(failures[size_t(t)], 0) << "thread " << t;
}

}  // namespace
}  // namespace brickray

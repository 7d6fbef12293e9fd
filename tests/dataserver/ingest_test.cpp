// Ingest into the Zarr store: every value back bit for bit (3D, 4D, several inputs, edge
// chunks, the source type kept), the attributes, procedural inputs streamed, and failures:
// an interrupted ingest leaves no zarr.json, mismatched inputs and bad options are named.
#include "common/brick.h"
#include "dataserver/ingest.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <memory>

#include "common/importer.h"
#include "common/minmax_grid.h"
#include "common/multiscale.h"
#include "common/zarr_store.h"
#include "tests/support/test_support.h"

namespace brickray::ingest {
namespace {

namespace fs = std::filesystem;

std::shared_ptr<const Volume> smallVolume(VoxelType type, int64_t timesteps, float scale = 1.0f) {
  VolumeInfo info;
  info.dims = {19, 11, 13};
  info.timesteps = timesteps;
  info.sourceType = type;
  info.axes = Mat3d::diagonal({0.5, 1.0, 2.0});
  info.origin = {1, 2, 3};
  std::vector<std::vector<float>> steps;
  for (int64_t t = 0; t < timesteps; ++t) {
    std::vector<float> v(size_t(19 * 11 * 13));
    for (size_t i = 0; i < v.size(); ++i) v[i] = float((int64_t(i) * 7 + t * 3) % 251 - 100) * scale;
    steps.push_back(std::move(v));
  }
  return std::make_shared<const Volume>(info, std::move(steps));
}

// Every voxel of the store against the volume (the value as float, in the store's type).
void expectStoreEquals(const std::string& path, const Volume& vol, int64_t tOffset, VoxelType storedType) {
  auto r = zarr::ArrayReader::open(path);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  const zarr::ArrayMeta& m = r->meta();
  ASSERT_EQ(m.dataType, storedType);
  const int64_t B = m.chunkShape[1];
  const Vec3l& d = vol.info().dims;
  int64_t wrong = 0;
  for (int64_t t = 0; t < vol.info().timesteps; ++t)
    for (int64_t cz = 0; cz < m.chunkCounts()[1]; ++cz)
      for (int64_t cy = 0; cy < m.chunkCounts()[2]; ++cy)
        for (int64_t cx = 0; cx < m.chunkCounts()[3]; ++cx) {
          auto c = r->readChunk({t + tOffset, cz, cy, cx});
          ASSERT_TRUE(c.ok()) << c.error().toString();
          for (int64_t z = 0; z < B; ++z)
            for (int64_t y = 0; y < B; ++y)
              for (int64_t x = 0; x < B; ++x) {
                const int64_t gx = cx * B + x, gy = cy * B + y, gz = cz * B + z;
                const bool inside = gx < d.x && gy < d.y && gz < d.z;
                const size_t i = size_t(x + B * (y + B * z));
                const double got = dispatchVoxelType(storedType, [&](auto zero) {
                  using T = decltype(zero);
                  T v;
                  std::memcpy(&v, c->data() + i * sizeof(T), sizeof(T));
                  return double(v);
                });
                const double want = inside ? double(vol.at(t, gx, gy, gz)) : 0.0;  // padding: the fill value
                if (got != want) ++wrong;
              }
        }
  EXPECT_EQ(wrong, 0) << path;
}

TEST(IngestTest, VolumesRoundTripInTheirOwnType) {
  const std::string dir = test::tempDir();
  auto v16 = smallVolume(VoxelType::kInt16, 1);
  auto src = volumeSource(v16);
  Options o;
  o.brick = 8;  // 19x11x13 voxels: edge chunks on every axis
  auto sum = ingest({src.get()}, dir + "/i16.zarr", o);
  ASSERT_TRUE(sum.ok()) << sum.error().toString();
  EXPECT_EQ(sum->chunks, 3 * 2 * 2);
  EXPECT_EQ(sum->bytesIn, 19 * 11 * 13 * 2);
  EXPECT_GT(sum->bytesOut, 0);
  expectStoreEquals(dir + "/i16.zarr", *v16, 0, VoxelType::kInt16);
  // Scaled values that do not fit the file's type are kept as float32.
  auto scaled = smallVolume(VoxelType::kInt16, 1, 0.25f);
  auto ssrc = volumeSource(scaled);
  ASSERT_TRUE(ingest({ssrc.get()}, dir + "/scaled.zarr", o).ok());
  expectStoreEquals(dir + "/scaled.zarr", *scaled, 0, VoxelType::kFloat32);
}

TEST(IngestTest, FourDAndSeveralInputsBecomeTimeSteps) {
  const std::string dir = test::tempDir();
  auto a = smallVolume(VoxelType::kInt16, 3), b = smallVolume(VoxelType::kInt16, 2);
  auto sa = volumeSource(a), sb = volumeSource(b);
  Options o;
  o.brick = 16;
  int64_t calls = 0, last = 0, all = 0;
  o.progress = [&](int64_t done, int64_t n) {
    ++calls;
    EXPECT_GT(done, last);
    last = done;
    all = n;
  };
  auto sum = ingest({sa.get(), sb.get()}, dir + "/t.zarr", o);
  ASSERT_TRUE(sum.ok()) << sum.error().toString();
  EXPECT_EQ(sum->timesteps, 5);
  EXPECT_EQ(calls, all);
  EXPECT_EQ(last, all);
  expectStoreEquals(dir + "/t.zarr", *a, 0, VoxelType::kInt16);
  expectStoreEquals(dir + "/t.zarr", *b, 3, VoxelType::kInt16);
  auto r = zarr::ArrayReader::open(dir + "/t.zarr");
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->meta().shape, (std::vector<int64_t>{5, 13, 11, 19}));
  // Attributes: spacing, origin, the value range of each time step.
  const std::string attrs = r->meta().attributesJson;
  EXPECT_NE(attrs.find("\"spacing\":[0.5,1.0,2.0]"), std::string::npos) << attrs;
  EXPECT_NE(attrs.find("\"origin\":[1.0,2.0,3.0]"), std::string::npos) << attrs;
  EXPECT_NE(attrs.find("\"valueRange\":[[-100.0,150.0]"), std::string::npos) << attrs;
}

TEST(IngestTest, ProceduralInputIsStreamed) {
  auto src = proceduralSource("sphere", 40, VoxelType::kUInt8);
  ASSERT_TRUE(src.ok()) << src.error().toString();
  Options o;
  o.brick = 16;
  const std::string path = test::tempDir() + "/sphere.zarr";
  ASSERT_TRUE(ingest({src->get()}, path, o).ok());
  // The same voxels as the in-memory procedural volume, quantised the same way.
  auto r = zarr::ArrayReader::open(path);
  ASSERT_TRUE(r.ok());
  auto c = r->readChunk({0, 1, 1, 1});
  ASSERT_TRUE(c.ok());
  // Voxel (16, 16, 16) is at −1 + 32/39 per axis: |p| / √3 of the range.
  const double p = -1.0 + 2.0 * 16.0 / 39.0;
  const double want = std::round(std::sqrt(3.0 * p * p) / std::sqrt(3.0) * 255.0);
  EXPECT_EQ(double((*c)[0]), want);
  EXPECT_FALSE(proceduralSource("cube", 8, VoxelType::kUInt8).ok());
}

class FailingSource final : public SlabSource {
 public:
  explicit FailingSource(std::unique_ptr<SlabSource> inner) : inner_(std::move(inner)) {}
  const VolumeInfo& info() const override { return inner_->info(); }
  std::string name() const override { return "failing"; }
  Status readSlices(int64_t t, int64_t z0, int64_t n, void* out) override {
    if (z0 > 0) return dataLoss("read error at slice " + std::to_string(z0));
    return inner_->readSlices(t, z0, n, out);
  }

 private:
  std::unique_ptr<SlabSource> inner_;
};

TEST(IngestTest, AnInterruptedIngestNeverLooksComplete) {
  FailingSource src(volumeSource(smallVolume(VoxelType::kInt16, 1)));
  Options o;
  o.brick = 8;
  const std::string path = test::tempDir() + "/broken.zarr";
  auto sum = ingest({&src}, path, o);
  ASSERT_FALSE(sum.ok());
  EXPECT_NE(sum.error().message.find("failing"), std::string::npos) << sum.error().message;
  EXPECT_NE(sum.error().message.find("slice 8"), std::string::npos) << sum.error().message;
  EXPECT_TRUE(fs::exists(path + "/c"));         // chunks written before the failure
  EXPECT_FALSE(fs::exists(path + "/zarr.json"));  // but no metadata: not a store
  EXPECT_FALSE(zarr::ArrayReader::open(path).ok());
}

TEST(IngestTest, BadInputsAndOptionsAreNamed) {
  auto a = volumeSource(smallVolume(VoxelType::kInt16, 1));
  auto b = proceduralSource("ramp", 10, VoxelType::kUInt8);
  ASSERT_TRUE(b.ok());
  Options o;
  auto mismatch = ingest({a.get(), b->get()}, test::tempDir() + "/m.zarr", o);
  ASSERT_FALSE(mismatch.ok());
  EXPECT_NE(mismatch.error().message.find("procedural:ramp:10"), std::string::npos) << mismatch.error().message;
  o.brick = 48;
  auto brick = ingest({a.get()}, test::tempDir() + "/b.zarr", o);
  ASSERT_FALSE(brick.ok());
  EXPECT_NE(brick.error().message.find("--brick 48"), std::string::npos);
  EXPECT_FALSE(ingest({}, test::tempDir() + "/e.zarr", Options{}).ok());
}

TEST(IngestTest, RealVolumesRoundTrip) {
  BRICKRAY_REQUIRE_DATA();
  for (const char* f : {"fuel/fuel_64x64x64_uint8.nhdr", "headsq_ct/quarter.nhdr", "hydrogen/hydrogen_64x64x64_float32.nhdr",
                        "asl_mpld_4d/mpld_asl.nii.gz"}) {
    auto v = loadVolume(test::dataPath(f), {});
    ASSERT_TRUE(v.ok()) << v.error().toString();
    auto shared = std::make_shared<const Volume>(std::move(v).value());
    auto src = volumeSource(shared);
    Options o;
    o.brick = 32;
    const std::string path = test::tempDir() + "/" + fs::path(f).stem().string() + ".zarr";
    ASSERT_TRUE(ingest({src.get()}, path, o).ok()) << f;
    expectStoreEquals(path, *shared, 0, src->info().sourceType);
  }
}

}  // namespace
}  // namespace brickray::ingest

namespace brickray::ingest {
namespace {

// Ingest writes each time step's min/max grid beside the chunks: equal, bit for bit, to the
// grid the renderer builds from the volume in memory; `index` computes the same from the
// chunks of a store that has none (as one written by another tool).
TEST(IngestTest, GridSidecarsEqualTheInMemoryGridAndIndexRecomputesThem) {
  auto vol = smallVolume(VoxelType::kInt16, 2);
  auto src = volumeSource(vol);
  Options o;
  o.brick = 8;
  const std::string path = test::tempDir() + "/grid.zarr";
  ASSERT_TRUE(ingest({src.get()}, path, o).ok());
  std::vector<std::vector<uint8_t>> expected;
  for (int64_t t = 0; t < 2; ++t) {
    expected.push_back(MinMaxGrid::build(vol->step(t).data(), vol->info().dims).serialize());
    std::ifstream f(storeGridPath(path, t), std::ios::binary);
    ASSERT_TRUE(f) << storeGridPath(path, t);
    std::vector<uint8_t> got((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    EXPECT_EQ(got, expected.back()) << "time step " << t;
  }
  fs::remove_all(path + "/minmax");
  int64_t calls = 0;
  auto n = index(path, [&](int64_t, int64_t) { ++calls; });
  ASSERT_TRUE(n.ok()) << n.error().toString();
  EXPECT_EQ(*n, 2);
  EXPECT_EQ(calls, 2 * 2);  // 13 slices in chunks of 8: 2 chunk rows per time step
  for (int64_t t = 0; t < 2; ++t) {
    std::ifstream f(storeGridPath(path, t), std::ios::binary);
    std::vector<uint8_t> got((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    EXPECT_EQ(got, expected[size_t(t)]) << "index, time step " << t;
  }
  auto missing = index(test::tempDir() + "/nothing.zarr");
  ASSERT_FALSE(missing.ok());
  EXPECT_NE(missing.error().message.find("nothing.zarr"), std::string::npos);
}

// A volume of the given dims whose values exercise the pyramid's rounding (negative and odd
// sums for signed types).
std::shared_ptr<const Volume> rampVolume(VoxelType type, const Vec3l& dims, int64_t timesteps = 1) {
  VolumeInfo info;
  info.dims = dims;
  info.timesteps = timesteps;
  info.sourceType = type;
  info.axes = Mat3d::diagonal({0.5, 1.0, 2.0});
  info.origin = {1, 2, 3};
  std::vector<std::vector<float>> steps;
  const bool isFloat = type == VoxelType::kFloat32 || type == VoxelType::kFloat64;
  const bool isSigned = type == VoxelType::kInt8 || type == VoxelType::kInt16 || type == VoxelType::kInt32 || isFloat;
  for (int64_t t = 0; t < timesteps; ++t) {
    std::vector<float> v(size_t(dims.x * dims.y * dims.z));
    for (size_t i = 0; i < v.size(); ++i) {
      const int64_t r = (int64_t(i) * 37 + t * 11) % 201;
      v[i] = isFloat ? float(r) * 0.37f - 20.0f : float(isSigned ? r - 100 : r);
    }
    steps.push_back(std::move(v));
  }
  return std::make_shared<const Volume>(info, std::move(steps));
}

// Level k + 1 from level k, written here independently of common/multiscale.cpp: the mean of
// each 2×2×2 block (fewer voxels at an odd far edge), integers rounded half up
// (floor((2·sum + n) / (2·n))), floats as the double mean rounded once.
std::vector<double> meanUp(const std::vector<double>& v, const Vec3l& d, bool isFloat, Vec3l& up) {
  up = {(d.x + 1) / 2, (d.y + 1) / 2, (d.z + 1) / 2};
  std::vector<double> out(size_t(up.x * up.y * up.z));
  for (int64_t z = 0; z < up.z; ++z)
    for (int64_t y = 0; y < up.y; ++y)
      for (int64_t x = 0; x < up.x; ++x) {
        double sum = 0;
        int n = 0;
        for (int64_t dz = 0; dz < 2; ++dz)
          for (int64_t dy = 0; dy < 2; ++dy)
            for (int64_t dx = 0; dx < 2; ++dx) {
              const int64_t X = 2 * x + dx, Y = 2 * y + dy, Z = 2 * z + dz;
              if (X >= d.x || Y >= d.y || Z >= d.z) continue;
              sum += v[size_t(X + d.x * (Y + d.y * Z))];
              ++n;
            }
        out[size_t(x + up.x * (y + up.y * z))] =
            isFloat ? double(float(sum / n)) : std::floor((2.0 * sum + n) / (2.0 * n));
      }
  return out;
}

TEST(IngestTest, PyramidLevelsAreTheRoundedMeanOfTheLevelBelowWithTheirOwnGrids) {
  for (VoxelType type : {VoxelType::kUInt8, VoxelType::kInt16, VoxelType::kFloat32}) {
    auto vol = rampVolume(type, {19, 11, 13}, 2);
    auto src = volumeSource(vol);
    Options o;
    o.brick = 8;
    o.levels = 0;
    const std::string path = test::tempDir() + "/pyramid_" + voxelTypeName(type) + ".zarr";
    auto sum = ingest({src.get()}, path, o);
    ASSERT_TRUE(sum.ok()) << sum.error().toString();
    EXPECT_EQ(sum->levels, 3);  // 19x11x13 → 10x6x7 → 5x3x4 (fits one 8³ brick)
    auto ms = zarr::openMultiscale(path);
    ASSERT_TRUE(ms.ok()) << ms.error().toString();
    ASSERT_TRUE(ms->group);
    ASSERT_EQ(ms->levels.size(), 3u);
    const bool isFloat = type == VoxelType::kFloat32;
    for (int64_t t = 0; t < 2; ++t) {
      std::vector<double> want(vol->step(t).begin(), vol->step(t).end());
      Vec3l d = vol->info().dims;
      for (size_t k = 0; k < 3; ++k) {
        const std::string what = std::string(voxelTypeName(type)) + " level " + std::to_string(k) + " step " +
                                 std::to_string(t);
        if (k > 0) {
          Vec3l up;
          want = meanUp(want, d, isFloat, up);
          d = up;
        }
        auto r = zarr::ArrayReader::open(ms->levels[k].path);
        ASSERT_TRUE(r.ok()) << r.error().toString();
        ASSERT_EQ(r->meta().dataType, type) << what;
        ASSERT_EQ(r->meta().shape, (std::vector<int64_t>{2, d.z, d.y, d.x})) << what;
        std::vector<float> level(size_t(d.x * d.y * d.z));
        const int64_t B = 8;
        int64_t wrong = 0;
        for (int64_t cz = 0; cz * B < d.z; ++cz)
          for (int64_t cy = 0; cy * B < d.y; ++cy)
            for (int64_t cx = 0; cx * B < d.x; ++cx) {
              auto c = r->readChunk({t, cz, cy, cx});
              ASSERT_TRUE(c.ok()) << c.error().toString();
              for (int64_t z = 0; z < B && cz * B + z < d.z; ++z)
                for (int64_t y = 0; y < B && cy * B + y < d.y; ++y)
                  for (int64_t x = 0; x < B && cx * B + x < d.x; ++x) {
                    const size_t i = size_t(x + B * (y + B * z));
                    const double got = dispatchVoxelType(type, [&](auto zero) {
                      using T = decltype(zero);
                      T v;
                      std::memcpy(&v, c->data() + i * sizeof(T), sizeof(T));
                      return double(v);
                    });
                    const size_t g = size_t((cx * B + x) + d.x * ((cy * B + y) + d.y * (cz * B + z)));
                    level[g] = float(got);
                    if (got != want[g]) ++wrong;
                  }
            }
        EXPECT_EQ(wrong, 0) << what;
        // The level's grid sidecar is the grid of the level's own voxels.
        std::ifstream f(storeGridPath(ms->levels[k].path, t), std::ios::binary);
        ASSERT_TRUE(f) << storeGridPath(ms->levels[k].path, t);
        std::vector<uint8_t> got((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
        EXPECT_EQ(got, MinMaxGrid::build(level.data(), d).serialize()) << what;
      }
    }
  }
}

TEST(IngestTest, APyramidIsBuiltWhileStreamingInMemoryOfAFewSlabsNotTheVolume) {
  const Vec3l dims{48, 40, 640};
  auto vol = rampVolume(VoxelType::kUInt8, dims);
  auto src = volumeSource(vol);
  Options o;
  o.brick = 16;
  o.levels = 0;
  auto sum = ingest({src.get()}, test::tempDir() + "/tall.zarr", o);
  ASSERT_TRUE(sum.ok()) << sum.error().toString();
  EXPECT_EQ(sum->levels, 7);  // z: 640 → 320 → … → 10
  const int64_t plane = dims.x * dims.y, volume = plane * dims.z;
  // Each level holds a slab of B of its slices and two more; a level's slice is a quarter of
  // the one below (plus odd-edge rounding): at most 4/3 of level 0's share over all levels.
  EXPECT_LE(sum->bufferBytes, (16 + 2) * (plane * 4 / 3 + 64)) << sum->bufferBytes;
  EXPECT_LT(sum->bufferBytes, volume / 20);
}

}  // namespace
}  // namespace brickray::ingest

namespace brickray::ingest {
namespace {

// A raw file streamed slab by slab gives the store the importer's whole-file read gives:
// time steps, big-endian data, and a real file.
TEST(IngestTest, RawFilesStreamLikeTheImporterReads) {
  const std::string dir = test::tempDir();
  const std::string path = dir + "/beam_9x7x11x3_uint16.raw";
  {
    std::FILE* f = std::fopen(path.c_str(), "wb");
    ASSERT_TRUE(f);
    for (int i = 0; i < 9 * 7 * 11 * 3; ++i) {
      const uint16_t v = uint16_t(i * 37 % 65521);
      const uint8_t be[2] = {uint8_t(v >> 8), uint8_t(v & 255)};
      std::fwrite(be, 1, 2, f);
    }
    std::fclose(f);
  }
  ImportOptions big;
  big.bigEndian = true;
  auto loaded = loadVolume(path, big);
  ASSERT_TRUE(loaded.ok()) << loaded.error().toString();
  auto whole = std::make_shared<const Volume>(std::move(loaded).value());
  auto raw = rawSource(path, big);
  ASSERT_TRUE(raw.ok()) << raw.error().toString();
  Options o;
  o.brick = 8;
  ASSERT_TRUE(ingest({raw->get()}, dir + "/beam.zarr", o).ok());
  expectStoreEquals(dir + "/beam.zarr", *whole, 0, VoxelType::kUInt16);
  EXPECT_FALSE(rawSource(dir + "/nothing_4x4x4_uint8.raw").ok());
  if (!test::dataDir().empty()) {
    const std::string fuel = test::dataPath("fuel/fuel_64x64x64_uint8.raw");
    auto v = loadVolume(fuel, {});
    ASSERT_TRUE(v.ok());
    auto fs = rawSource(fuel);
    ASSERT_TRUE(fs.ok());
    ASSERT_TRUE(ingest({fs->get()}, dir + "/fuel.zarr", o).ok());
    expectStoreEquals(dir + "/fuel.zarr", *v, 0, VoxelType::kUInt8);
    // NIfTI (4D, gzip, float32) streamed equals the importer's whole read.
    const std::string asl = test::dataPath("asl_mpld_4d/mpld_asl.nii.gz");
    auto a = loadVolume(asl, {});
    ASSERT_TRUE(a.ok());
    auto ns = niftiSource(asl);
    ASSERT_TRUE(ns.ok()) << ns.error().toString();
    ASSERT_TRUE(ingest({ns->get()}, dir + "/asl.zarr", o).ok());
    const Volume& av = *a;
    for (int64_t t : {int64_t(0), int64_t(12), int64_t(24)}) {
      VolumeInfo one = av.info();
      one.timesteps = 1;
      const Volume step(one, {av.step(t)});
      expectStoreEquals(dir + "/asl.zarr", step, t, VoxelType::kFloat32);
    }
  }
}

}  // namespace
}  // namespace brickray::ingest

namespace brickray::ingest {
namespace {

// Every slice of every time step, read through the source, as floats.
std::vector<float> allValues(SlabSource& s) {
  const VolumeInfo& i = s.info();
  const size_t plane = size_t(i.dims.x * i.dims.y), es = voxelTypeSize(i.sourceType);
  std::vector<float> out;
  std::vector<uint8_t> slice(plane * es);
  for (int64_t t = 0; t < i.timesteps; ++t)
    for (int64_t z = 0; z < i.dims.z; ++z) {
      EXPECT_TRUE(s.readSlices(t, z, 1, slice.data()).ok());
      dispatchVoxelType(i.sourceType, [&](auto zero) {
        using T = decltype(zero);
        for (size_t k = 0; k < plane; ++k) {
          T v;
          std::memcpy(&v, slice.data() + k * sizeof(T), sizeof(T));
          out.push_back(float(v));
        }
        return 0;
      });
    }
  return out;
}

void expectStreamsLikeTheImporter(const std::string& path, bool streamable) {
  std::string note;
  auto src = nrrdSource(path, &note);
  ASSERT_TRUE(src.ok()) << src.error().toString();
  EXPECT_EQ(note.empty(), streamable) << path << ": " << note;
  auto whole = loadVolume(path, {});
  ASSERT_TRUE(whole.ok()) << whole.error().toString();
  EXPECT_EQ((*src)->info().dims, whole->info().dims) << path;
  ASSERT_EQ((*src)->info().timesteps, whole->info().timesteps) << path;
  std::vector<float> want;
  for (int64_t t = 0; t < whole->info().timesteps; ++t) want.insert(want.end(), whole->step(t).begin(), whole->step(t).end());
  const std::vector<float> got = allValues(**src);
  ASSERT_EQ(got.size(), want.size()) << path;
  EXPECT_EQ(0, std::memcmp(got.data(), want.data(), got.size() * 4)) << path;
}

void writeText(const std::string& path, const std::string& text) { std::ofstream(path, std::ios::binary) << text; }

TEST(IngestTest, NrrdFilesStreamLikeTheImporterReads) {
  const std::string dir = test::tempDir() + "/nrrd";
  fs::create_directories(dir);
  // Detached raw int16, big endian, one line and three bytes skipped: 5×4×3.
  {
    std::string data = "junk line\nxyz";
    for (int i = 0; i < 60; ++i) {
      const int16_t v = int16_t(i * 911 - 20000);
      data += char(uint16_t(v) >> 8);
      data += char(uint16_t(v) & 255);
    }
    writeText(dir + "/be.raw", data);
    writeText(dir + "/be.nhdr",
              "NRRD0004\ntype: short\ndimension: 3\nsizes: 5 4 3\nendian: big\nencoding: raw\nline skip: 1\n"
              "byte skip: 3\ndata file: be.raw\n");
    expectStreamsLikeTheImporter(dir + "/be.nhdr", true);
  }
  // Attached raw float with byte skip −1 (data at the end), 4D with time last: 3×3×2×4.
  {
    std::string data;
    for (int i = 0; i < 72; ++i) {
      const float v = float(i) * 0.25f - 3.0f;
      data.append(reinterpret_cast<const char*>(&v), 4);
    }
    writeText(dir + "/t4.nrrd", "NRRD0004\ntype: float\ndimension: 4\nsizes: 3 3 2 4\nkinds: domain domain domain list\n"
                                "endian: little\nencoding: raw\nbyte skip: -1\n\n" + data);
    expectStreamsLikeTheImporter(dir + "/t4.nrrd", true);
  }
  // Time first (interleaved): read whole, with a note.
  {
    std::string data;
    for (int i = 0; i < 72; ++i) data += char(i);
    writeText(dir + "/tfirst.nrrd",
              "NRRD0004\ntype: uchar\ndimension: 4\nsizes: 4 3 3 2\nkinds: list domain domain domain\nencoding: raw\n\n" + data);
    expectStreamsLikeTheImporter(dir + "/tfirst.nrrd", false);
  }
  // Too short a data file is refused before any slab is read.
  writeText(dir + "/short.raw", std::string(10, 'x'));
  writeText(dir + "/short.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 4 4\nencoding: raw\ndata file: short.raw\n");
  auto bad = nrrdSource(dir + "/short.nhdr");
  EXPECT_FALSE(bad.ok());
  if (!bad.ok()) {
    EXPECT_NE(bad.error().message.find("short"), std::string::npos) << bad.error().message;
  }
  if (!test::dataDir().empty()) {
    for (const char* f : {"fuel/fuel_64x64x64_uint8.nhdr", "hydrogen/hydrogen_64x64x64_float32.nhdr",
                          "headsq_ct/quarter.nhdr", "flair/FLAIR.nrrd", "neghip/neghip_66x66x66_uint8.nhdr"})
      expectStreamsLikeTheImporter(test::dataPath(f), true);
  }
}

}  // namespace
}  // namespace brickray::ingest

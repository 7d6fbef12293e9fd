// Rendering through a DataServer's shared-memory cache smaller than the volume gives the pixels
// of rendering the whole volume in memory, bit for bit: the BrickSource over the cache pins
// only the bricks in use, so eviction under a running frame never changes a sample.
#include <gtest/gtest.h>

#include <signal.h>

#include <cstring>
#include <memory>
#include <regex>

#include "common/importer.h"
#include "dataserver/ingest.h"
#include "tests/support/process.h"
#include "tests/support/test_support.h"
#include "worker/node/dataserver_brick_source.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/renderer.h"

namespace {

using namespace brickray;
using namespace std::chrono_literals;

// The whole store read into memory: the reference.
std::shared_ptr<const Volume> readWhole(const std::string& store) {
  auto reader = zarr::ArrayReader::open(store);
  EXPECT_TRUE(reader.ok());
  auto sv = describeStore(reader->meta(), store);
  const VolumeInfo info = sv->info;
  std::vector<std::vector<float>> steps;
  for (int64_t t = 0; t < info.timesteps; ++t) {
    std::vector<uint8_t> raw(size_t(info.voxelsPerStep()) * voxelTypeSize(info.sourceType));
    EXPECT_TRUE(zarr::readSlices(*reader, t, 0, info.dims.z, raw.data()).ok());
    std::vector<float> v(size_t(info.voxelsPerStep()));
    dispatchVoxelType(info.sourceType, [&](auto zero) {
      using T = decltype(zero);
      for (size_t i = 0; i < v.size(); ++i) {
        T x;
        std::memcpy(&x, raw.data() + i * sizeof(T), sizeof(T));
        v[i] = float(x);
      }
      return 0;
    });
    steps.push_back(std::move(v));
  }
  return std::make_shared<const Volume>(info, std::move(steps));
}

struct Served {
  std::unique_ptr<test::Process> server;
  std::string socket;
};

Served serve(const std::string& store, const std::string& cache, const std::string& name) {
  Served s;
  s.socket = test::tempDir() + "/" + name + ".sock";
  s.server = std::make_unique<test::Process>(
      test::binaryPath("brickray-dataserver"),
      std::vector<std::string>{"--store", store, "--socket", s.socket, "--cache-bytes", cache},
      test::tempDir() + "/" + name + ".log");
  EXPECT_TRUE(s.server->waitForOutput(" ready: ", 20s)) << s.server->output();
  return s;
}

void compareModes(const std::string& store, const std::string& cache, const std::string& name, bool expectEvictions,
                  const std::vector<Scene>& scenes) {
  auto whole = readWhole(store);
  render::InMemoryBrickSource inMemory(whole);
  Served s = serve(store, cache, name);
  auto cached = worker::DataServerBrickSource::connect(s.socket);
  ASSERT_TRUE(cached.ok()) << cached.error().toString();
  for (const Scene& scene : scenes) {
    auto a = render::renderFrame(scene, inMemory, {});
    auto b = render::renderFrame(scene, **cached, {});
    ASSERT_TRUE(a.ok() && b.ok());
    ASSERT_TRUE((*cached)->error().ok()) << (*cached)->error().error().toString();
    const std::string what = name + " " + renderModeName(scene.mode);
    test::expectNonTrivial(a->image, what + " in memory");
    test::expectSameImage(b->image, a->image, what);
  }
  auto st = (*cached)->client().stats();
  ASSERT_TRUE(st.ok());
  if (expectEvictions) {
    EXPECT_GT(st->evictions, 0u) << "the cache was smaller than the frame's bricks";
  }
  std::printf("%s: %s\n", name.c_str(), dataserver::formatStats(*st).c_str());
}

std::vector<Scene> scenesFor(const VolumeInfo& info, double lo, double hi) {
  std::vector<Scene> out;
  for (const char* mode : {"iso", "dvr", "mip"}) {
    Scene s = test::perspectiveView(info, mode, 96);
    s.shading = std::string(mode) == "iso";
    s.iso = {{lo + 0.45 * (hi - lo), {0.9f, 0.8f, 0.7f}}};
    s.transferFunction.given = true;
    s.transferFunction.colormap = "viridis";
    s.transferFunction.opacity = {{lo + 0.3 * (hi - lo), 0.0f}, {hi, 0.5f}};
    out.push_back(s);
  }
  return out;
}

TEST(DataServerRender, ThroughA32MiBCacheEqualsTheWholeVolumeInMemory) {
  // Marschner–Lobb 384³ uint8 in 64³ chunks: 216 bricks of 65³ voxels (59 MB) through a
  // 32 MiB cache (120 slots).
  auto src = ingest::proceduralSource("marschner-lobb", 384, VoxelType::kUInt8);
  ASSERT_TRUE(src.ok());
  ingest::Options o;
  o.brick = 64;
  const std::string store = test::tempDir() + "/ml384.zarr";
  ASSERT_TRUE(ingest::ingest({src->get()}, store, o).ok());
  auto reader = zarr::ArrayReader::open(store);
  const VolumeInfo info = describeStore(reader->meta(), store)->info;
  compareModes(store, "32M", "ml384", true, scenesFor(info, 0, 255));
}

TEST(DataServerRender, EmbryoThroughAQuarterSizedCacheEqualsTheInMemoryRender) {
  BRICKRAY_REQUIRE_DATA();
  auto vol = loadVolume(test::dataPath("embryo/embryo_256x256x256_uint8.nhdr"), {});
  ASSERT_TRUE(vol.ok());
  auto shared = std::make_shared<const Volume>(std::move(vol).value());
  auto src = ingest::volumeSource(shared);
  ingest::Options o;
  o.brick = 32;
  const std::string store = test::tempDir() + "/embryo.zarr";
  ASSERT_TRUE(ingest::ingest({src.get()}, store, o).ok());
  compareModes(store, "4M", "embryo", true, scenesFor(shared->info(), 20, 160));
}

}  // namespace

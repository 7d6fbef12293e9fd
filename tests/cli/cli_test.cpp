// The `brickray` command as a user meets it: each run is a real process; its exit status is
// checked, and every file it says it wrote is read back and compared with the same scene
// rendered in this process (the PNG byte for byte against encodePng, the EXR float for float).
// Bad input exits with status 1 and a message naming the file and the key; a bad command line
// with status 2.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include <chrono>
#include <cmath>
#include <limits>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <memory>
#include <functional>
#include <random>
#include <regex>
#include <string>
#include <vector>

#include "common/camera.h"
#include "common/image_io.h"
#include "common/importer.h"
#include "common/scene.h"
#include "common/zarr_store.h"
#include "tests/cli/cli_support.h"
#include "tests/support/leftovers.h"
#include "tests/support/process.h"
#include "tests/support/test_support.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/renderer.h"
#include "worker/render/store_brick_source.h"

namespace {

using namespace brickray;
using namespace std::chrono_literals;
using json = nlohmann::json;
namespace fs = std::filesystem;
using test::brickray;
using test::CliRun;
using test::readBytes;
using test::writeScene;

const bool kLeftoverCheck = (test::installLeftoverCheck(), true);

json mlScene(const std::string& mode, int width, int height) {
  json s = {{"volume", {{"path", "procedural:marschner-lobb:41"}}},
            {"camera", {{"eye", {2.6, -1.9, 2.2}}, {"lookAt", {0, 0, 0}}, {"up", {0, 0, 1}}}},
            {"image", {{"width", width}, {"height", height}}},
            {"render", {{"mode", mode}}}};
  if (mode == "iso") s["render"]["iso"] = {{"values", {0.5}}};
  if (mode == "mip") s["transferFunction"] = {{"colormap", "viridis"}};
  return s;
}

// The scene file rendered in this process, as `brickray render` renders it.
Image inProcess(const std::string& scenePath, const CameraDesc* camera = nullptr) {
  auto scene = loadScene(scenePath);
  if (!scene) {
    ADD_FAILURE() << scene.error().toString();
    return {};
  }
  if (camera) scene->camera = *camera;
  std::unique_ptr<render::BrickSource> source;
  if (fs::exists(fs::path(scene->volumePath) / "zarr.json")) {
    auto s = render::StoreBrickSource::open(scene->volumePath);
    if (!s) {
      ADD_FAILURE() << s.error().toString();
      return {};
    }
    source = std::move(s).value();
  } else {
    auto v = loadVolume(scene->volumePath, scene->import);
    if (!v) {
      ADD_FAILURE() << v.error().toString();
      return {};
    }
    source = std::make_unique<render::InMemoryBrickSource>(std::make_shared<const Volume>(std::move(v).value()));
  }
  auto frame = render::renderFrame(*scene, *source, {});
  if (!frame) {
    ADD_FAILURE() << frame.error().toString();
    return {};
  }
  return frame->image;
}

// The PNG file is the PNG of `expected`, byte for byte.
void expectPngOf(const std::string& path, const Image& expected) {
  auto png = encodePng(expected);
  ASSERT_TRUE(png.ok()) << png.error().toString();
  ASSERT_TRUE(fs::exists(path)) << path;
  EXPECT_EQ(readBytes(path), std::string(png->begin(), png->end())) << path << " is not the PNG of the in-process render";
}

// The EXR file holds `expected`'s colour, depth and (where it has one) value planes, bit for bit.
void expectExrOf(const std::string& path, const Image& expected) {
  auto exr = readImage(path);
  ASSERT_TRUE(exr.ok()) << exr.error().toString();
  test::expectSameImage(*exr, expected, path);
}

TEST(Cli, RenderWritesThePngAndExrOfTheSceneAndItsStats) {
  const std::string scene = writeScene("ml.json", mlScene("iso", 64, 48));
  const std::string dir = test::tempDir();
  const CliRun r = brickray({"render", scene, "-o", dir + "/ml.png", "--exr", dir + "/ml.exr", "--stats", "--threads", "2"});
  ASSERT_EQ(r.status, 0) << r.output;
  const Image want = inProcess(scene);
  test::expectNonTrivial(want, "the in-process render");
  expectPngOf(dir + "/ml.png", want);
  expectExrOf(dir + "/ml.exr", want);
  EXPECT_NE(r.output.find("wrote " + fs::absolute(dir + "/ml.png").string() + " (64x48)"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("ml.exr (R G B A Z, float)"), std::string::npos) << r.output;
  // The stats describe this frame: 41³ voxels have 5³ leaves under one root (two levels), and
  // the ray and hit counts are the image's.
  size_t hits = 0;
  for (float z : want.depth) hits += std::isfinite(z);
  EXPECT_NE(r.output.find("min/max grid for time step 0: 2 level(s)"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("rays        3072 cast"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find(", " + std::to_string(hits) + " hit\n"), std::string::npos) << hits << " hits\n" << r.output;
  EXPECT_NE(r.output.find("no Embree device"), std::string::npos) << r.output;
}

// `brickray extract` writes the iso-surface as PLY; a scene with that mesh beside it (a
// relative path) renders it with Embree, and --stats says what was built.
TEST(Cli, ExtractWritesAMeshThatRendersAsASurface) {
  const std::string dir = test::tempDir();
  const std::string iso = writeScene("ml_iso.json", mlScene("iso", 48, 40));
  const CliRun x = brickray({"extract", iso, "-o", dir + "/ml.ply"});
  ASSERT_EQ(x.status, 0) << x.output;
  EXPECT_NE(x.output.find("extract     value 0.5, time step 0: "), std::string::npos) << x.output;
  ASSERT_TRUE(fs::exists(dir + "/ml.ply"));
  EXPECT_EQ(readBytes(dir + "/ml.ply").rfind("ply\nformat binary_little_endian 1.0\n", 0), 0u);
  json withMesh = mlScene("iso", 48, 40);
  withMesh["render"]["iso"] = {{"values", {0.5}}, {"opacities", {0.5}}};
  withMesh["surfaces"] = {{{"path", "ml.ply"}, {"color", {0.9, 0.4, 0.2}}}};
  const std::string scene = dir + "/ml_mesh.json";  // beside the mesh
  std::ofstream(scene) << withMesh.dump(2);
  const CliRun r = brickray({"render", scene, "-o", dir + "/mesh.png", "--stats"});
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("surfaces    embree: 1 surface(s), "), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("no Embree device"), std::string::npos) << r.output;
  const Image want = inProcess(scene);
  test::expectNonTrivial(want, "the mesh render");
  expectPngOf(dir + "/mesh.png", want);
  // Bad input: no value for a volume, a mesh name that is not PLY, a missing mesh file.
  const CliRun noValue = brickray({"extract", "procedural:sphere", "-o", dir + "/s.ply"});
  EXPECT_EQ(noValue.status, 1);
  EXPECT_NE(noValue.output.find("--value is required"), std::string::npos) << noValue.output;
  const CliRun notPly = brickray({"extract", iso, "-o", dir + "/s.obj"});
  EXPECT_EQ(notPly.status, 1);
  EXPECT_NE(notPly.output.find("must end in .ply"), std::string::npos) << notPly.output;
  withMesh["surfaces"][0]["path"] = "gone.ply";
  const CliRun missing = brickray({"render", writeScene("ml_gone.json", withMesh), "-o", dir + "/gone.png"});
  EXPECT_EQ(missing.status, 1);
  EXPECT_NE(missing.output.find("surfaces[0] 'gone.ply': no such mesh file"), std::string::npos) << missing.output;
}

TEST(Cli, MipWritesTheValueChannel) {
  const std::string scene = writeScene("ml_mip.json", mlScene("mip", 32, 24));
  const std::string dir = test::tempDir();
  const CliRun r = brickray({"render", scene, "-o", dir + "/mip.png", "--exr", dir + "/mip.exr", "--stats"});
  ASSERT_EQ(r.status, 0) << r.output;
  const Image want = inProcess(scene);
  ASSERT_EQ(want.value.size(), want.pixelCount());
  test::expectNonTrivial(want, "the in-process MIP");
  expectPngOf(dir + "/mip.png", want);
  expectExrOf(dir + "/mip.exr", want);
  EXPECT_NE(r.output.find("(R G B A Z value, float)"), std::string::npos) << r.output;
  std::smatch m;
  ASSERT_TRUE(std::regex_search(r.output, m, std::regex("samples +([0-9]+) taken"))) << r.output;
  EXPECT_GT(std::stoll(m[1]), 0) << r.output;
  EXPECT_TRUE(std::regex_search(r.output, std::regex("scene +mip"))) << r.output;
}

TEST(Cli, AnOrbitWritesEachFrameOfTheOrbitAndItsTimes) {
  const std::string scene = writeScene("orbit.json", mlScene("mip", 32, 24));
  const std::string dir = test::tempDir();
  const CliRun r = brickray({"render", scene, "-o", dir + "/orbit.png", "--orbit", "3", "--threads", "1"});
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_TRUE(std::regex_search(r.output, std::regex("frame 0 [0-9.]+\nframe 1 [0-9.]+\nframe 2 [0-9.]+\nmedian [0-9.]+\n")))
      << r.output;
  EXPECT_NE(r.output.find("wrote 3 frames " + dir + "/orbit_000.png .. " + dir + "/orbit_002.png"), std::string::npos)
      << r.output;
  auto s = loadScene(scene);
  ASSERT_TRUE(s.ok());
  std::vector<Image> frames;
  for (int i = 0; i < 3; ++i) {
    const CameraDesc cam = orbitCamera(s->camera, i, 3);
    frames.push_back(inProcess(scene, &cam));
    test::expectNonTrivial(frames.back(), "orbit frame " + std::to_string(i));
    expectPngOf(dir + "/orbit_00" + std::to_string(i) + ".png", frames.back());
  }
  EXPECT_NE(readBytes(dir + "/orbit_000.png"), readBytes(dir + "/orbit_001.png")) << "the orbit moved the camera";
  EXPECT_FALSE(fs::exists(dir + "/orbit_003.png"));
}

TEST(Cli, TfPrintsTheResolvedTransferFunction) {
  const std::string scene = writeScene("tf.json", mlScene("mip", 32, 24));
  const CliRun r = brickray({"tf", scene});
  ASSERT_EQ(r.status, 0) << r.output;
  const json got = json::parse(r.output);
  auto s = loadScene(scene);
  ASSERT_TRUE(s.ok());
  auto vol = loadVolume(s->volumePath, s->import);
  ASSERT_TRUE(vol.ok());
  float lo = INFINITY, hi = -INFINITY;
  for (float v : vol->step(0)) {
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
  auto tf = resolveTransferFunction(s->transferFunction, lo, hi);
  ASSERT_TRUE(tf.ok());
  ASSERT_EQ(got["colors"].size(), tf->colorPoints().size());
  for (size_t i = 0; i < tf->colorPoints().size(); ++i) {
    const auto& c = tf->colorPoints()[i];
    EXPECT_FLOAT_EQ(float(got["colors"][i][0].get<double>()), float(c.value)) << i;
    EXPECT_FLOAT_EQ(float(got["colors"][i][1].get<double>()), float(c.rgb.x)) << i;
    EXPECT_FLOAT_EQ(float(got["colors"][i][2].get<double>()), float(c.rgb.y)) << i;
    EXPECT_FLOAT_EQ(float(got["colors"][i][3].get<double>()), float(c.rgb.z)) << i;
  }
  // No opacity points in the scene: opacity 1 everywhere, one point.
  ASSERT_EQ(got["opacity"].size(), 1u) << r.output;
  EXPECT_EQ(got["opacity"][0][1].get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(got["opacityUnitDistance"].get<double>(), 0.05);  // 2/40, the voxel spacing
  EXPECT_FLOAT_EQ(float(got["valueRange"][0].get<double>()), lo);
  EXPECT_FLOAT_EQ(float(got["valueRange"][1].get<double>()), hi);
}

TEST(Cli, InfoDescribesTheVolume) {
  const CliRun r = brickray({"info", "procedural:sphere:17"});
  ASSERT_EQ(r.status, 0) << r.output;
  auto vol = loadVolume("procedural:sphere:17", {});
  ASSERT_TRUE(vol.ok());
  const VolumeInfo& info = vol->info();
  EXPECT_NE(r.output.find("dims        17 x 17 x 17, 1 time step(s)"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("type        " + std::string(voxelTypeName(info.sourceType))), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("bounds      -1 -1 -1 .. 1 1 1 (world), centre 0 0 0"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("range[0]"), std::string::npos) << r.output;
}

TEST(Cli, IngestWritesAStoreThatRendersLikeTheVolumeAndIndexRewritesItsGrids) {
  const std::string dir = test::tempDir();
  const std::string store = dir + "/sphere.zarr";
  const CliRun r = brickray({"ingest", "procedural:sphere:40:float32", "-o", store, "--brick", "16"});
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("ingested " + store), std::string::npos) << r.output;
  // The default, --levels auto: an OME-Zarr image group, halved down to one brick (40 → 20 → 10).
  EXPECT_NE(r.output.find("3 level(s)"), std::string::npos) << r.output;
  const json root = json::parse(readBytes(store + "/zarr.json"));
  EXPECT_EQ(root["node_type"], "group");
  EXPECT_EQ(root["attributes"]["ome"]["version"], "0.5");
  ASSERT_EQ(root["attributes"]["ome"]["multiscales"][0]["datasets"].size(), 3u);
  for (const char* level : {"0", "1", "2"}) ASSERT_TRUE(fs::exists(store + "/" + level + "/zarr.json")) << level;
  // The store, rendered by the command at lod "full", is the procedural volume rendered in
  // this process.
  json s = mlScene("iso", 40, 32);
  s["render"]["iso"]["values"] = {0.5};
  s["volume"]["path"] = "procedural:sphere:40";
  const std::string fromVolume = writeScene("sphere_volume.json", s);
  s["volume"]["path"] = store;
  s["render"]["lod"] = {{"mode", "full"}};
  const std::string fromStore = writeScene("sphere_store.json", s);
  const Image want = inProcess(fromVolume);
  test::expectNonTrivial(want, "the sphere");
  const CliRun render = brickray({"render", fromStore, "-o", dir + "/store.png", "--exr", dir + "/store.exr"});
  ASSERT_EQ(render.status, 0) << render.output;
  expectPngOf(dir + "/store.png", want);
  expectExrOf(dir + "/store.exr", want);
  // index recomputes every level's grid sidecar, to the same bytes ingest wrote.
  for (const char* level : {"0", "1", "2"}) {
    const std::string path = store + "/" + level + "/minmax/t0.grid";
    const std::string grid = readBytes(path);
    ASSERT_FALSE(grid.empty()) << path;
    fs::remove(path);
    const CliRun index = brickray({"index", store});
    ASSERT_EQ(index.status, 0) << index.output;
    EXPECT_EQ(readBytes(path), grid) << path;
  }
  // --levels 1: the single-level array of earlier versions, which still renders.
  const std::string flat = dir + "/flat.zarr";
  ASSERT_EQ(brickray({"ingest", "procedural:sphere:40:float32", "-o", flat, "--brick", "16", "--levels", "1"}).status, 0);
  EXPECT_EQ(json::parse(readBytes(flat + "/zarr.json"))["node_type"], "array");
  s["volume"]["path"] = flat;
  s["render"].erase("lod");
  const std::string fromFlat = writeScene("sphere_flat.json", s);
  const CliRun renderFlat = brickray({"render", fromFlat, "-o", dir + "/flat.png"});
  ASSERT_EQ(renderFlat.status, 0) << renderFlat.output;
  expectPngOf(dir + "/flat.png", want);
}

// brickray compare: PSNR over linear RGB, hit/miss agreement and depth error from EXR Z, in
// text and JSON, against values computed here; a size mismatch is an error naming both files.
TEST(Cli, CompareMeasuresPsnrHitMissAgreementAndDepthError) {
  const std::string dir = test::tempDir();
  Image a(8, 4);
  for (int y = 0; y < 4; ++y)
    for (int x = 0; x < 8; ++x) {
      float* p = a.pixel(x, y);
      p[0] = 0.1f * float(x);
      p[1] = 0.2f;
      p[2] = 0.05f * float(y);
      p[3] = 1.0f;
      a.depthAt(x, y) = x < 6 ? 10.0f + float(x) : std::numeric_limits<float>::infinity();
    }
  Image b = a;
  b.pixel(2, 1)[0] += 0.1f;                              // one channel off by 0.1
  b.depthAt(3, 2) += 0.5f;                               // one depth off by 0.5
  b.depthAt(7, 3) = 4.0f;                                // a hit where the reference misses
  b.depthAt(0, 0) = std::numeric_limits<float>::infinity();  // a miss where it hits
  ASSERT_TRUE(writeExr(a, dir + "/a.exr").ok());
  ASSERT_TRUE(writeExr(b, dir + "/b.exr").ok());
  const CliRun same = brickray({"compare", dir + "/a.exr", dir + "/a.exr", "--json"});
  ASSERT_EQ(same.status, 0) << same.output;
  const json js = json::parse(same.output);
  EXPECT_EQ(js["psnr"], "inf");
  EXPECT_EQ(js["hitMissAgreement"].get<double>(), 1.0);
  const CliRun diff = brickray({"compare", dir + "/a.exr", dir + "/b.exr", "--json"});
  ASSERT_EQ(diff.status, 0) << diff.output;
  const json jd = json::parse(diff.output);
  const double d = double(b.pixel(2, 1)[0]) - double(a.pixel(2, 1)[0]);
  const double mse = d * d / (3.0 * 32.0);
  EXPECT_NEAR(jd["psnrLinear"].get<double>(), 10.0 * std::log10(1.0 / mse), 1e-6);
  // brickray's PSNR: of the 8-bit sRGB values (linear 0.2 and 0.3 are levels 124 and 149).
  const double d8 = double(linearToSrgb8(b.pixel(2, 1)[0])) - double(linearToSrgb8(a.pixel(2, 1)[0]));
  ASSERT_EQ(d8, 25.0);
  EXPECT_NEAR(jd["psnr"].get<double>(), 10.0 * std::log10(255.0 * 255.0 * 3.0 * 32.0 / (d8 * d8)), 1e-6);
  EXPECT_NEAR(jd["maxError"].get<double>(), d, 1e-6);
  EXPECT_DOUBLE_EQ(jd["hitMissAgreement"].get<double>(), 30.0 / 32.0);
  EXPECT_EQ(jd["hitsReference"].get<int>(), 24);
  EXPECT_EQ(jd["bothHit"].get<int>(), 23);
  EXPECT_DOUBLE_EQ(jd["depthErrorMax"].get<double>(), 0.5);
  EXPECT_DOUBLE_EQ(jd["depthErrorMedian"].get<double>(), 0.0);
  const CliRun text = brickray({"compare", dir + "/a.exr", dir + "/b.exr"});
  ASSERT_EQ(text.status, 0) << text.output;
  EXPECT_NE(text.output.find("93.750% of 32 pixels agree"), std::string::npos) << text.output;
  Image c(4, 4);
  ASSERT_TRUE(writeExr(c, dir + "/c.exr").ok());
  const CliRun bad = brickray({"compare", dir + "/a.exr", dir + "/c.exr"});
  EXPECT_EQ(bad.status, 1) << bad.output;
  EXPECT_NE(bad.output.find("c.exr is 4x4"), std::string::npos) << bad.output;
  EXPECT_NE(bad.output.find("a.exr is 8x4"), std::string::npos) << bad.output;
  const CliRun missing = brickray({"compare", dir + "/a.exr", dir + "/none.exr"});
  EXPECT_EQ(missing.status, 1);
  EXPECT_NE(missing.output.find("none.exr"), std::string::npos) << missing.output;
}

// Bad input: status 1, a message naming the file and what is wrong; nothing written.
TEST(Cli, BadInputExitsWithStatusOneNamingFileAndKey) {
  const std::string dir = test::tempDir();
  struct Case {
    std::string file, text, expect;
  };
  const Case cases[] = {
      {"bad_json.json", "{\"volume\": {\"path\": \"x.raw\"},, }", "bad_json\\.json.*line 1"},
      {"unknown_key.json",
       R"({"volume":{"path":"procedural:sphere:8"},"camera":{"eye":[3,0,0],"lookAt":[0,0,0]},"render":{"iso":{"values":[0.5],"colour":[1,0,0]}}})",
       "unknown_key\\.json.*render\\.iso\\.colour"},
      {"missing_volume.json",
       R"({"volume":{"path":"no_such_volume.nhdr"},"camera":{"eye":[3,0,0],"lookAt":[0,0,0]},"render":{"iso":{"values":[0.5]}}})",
       "no_such_volume\\.nhdr.*not found"},
      {"bad_tf.json",
       R"({"volume":{"path":"procedural:marschner-lobb:41"},"camera":{"eye":[2.6,-1.9,2.2],"lookAt":[0,0,0],"up":[0,0,1]},"transferFunction":{"opacity":[[0.5,0.2],[0.1,0.4]]},"render":{"mode":"dvr"}})",
       "bad_tf\\.json.*transferFunction\\.opacity\\[1\\].*must not decrease"},
  };
  for (const Case& c : cases) {
    const std::string scene = dir + "/" + c.file;
    std::ofstream(scene) << c.text;
    const std::string out = dir + "/" + c.file + ".png";
    const CliRun r = brickray({"render", scene, "-o", out});
    EXPECT_EQ(r.status, 1) << c.file << ": " << r.output;
    EXPECT_TRUE(std::regex_search(r.output, std::regex("brickray: error: .*" + c.expect))) << c.file << ": " << r.output;
    EXPECT_FALSE(fs::exists(out)) << c.file << ": an image was written for a bad scene";
  }
}

// A store whose zarr.json has members of the wrong JSON type, and a frame too large for the
// memory the process may use: each exits with status 1 and a message naming the field or the
// size, never an abort (an uncaught nlohmann::json::type_error or std::bad_alloc before).
TEST(Cli, MalformedStoresAndImagesTooLargeForMemoryAreErrorsNotAborts) {
  const std::string dir = test::tempDir() + "/malformed";
  fs::create_directories(dir);
  const std::string store = dir + "/sphere.zarr";
  ASSERT_EQ(brickray({"ingest", "procedural:sphere:24", "-o", store, "--levels", "1"}).status, 0);
  const std::string metaPath = store + "/zarr.json";
  const std::string good = readBytes(metaPath);
  json scene = mlScene("iso", 32, 32);
  scene["volume"]["path"] = store;
  const std::string scenePath = writeScene("malformed_store.json", scene);
  struct Case {
    std::function<void(json&)> edit;
    std::string expect;
    bool index;  // index reads the array's metadata, not brickray's placement
  };
  const std::vector<Case> cases = {
      {[](json& j) { j["codecs"][1]["configuration"] = json::array(); }, "codecs\\[1\\]\\.configuration: must be an object", true},
      {[](json& j) { j["codecs"][1]["configuration"]["level"] = "9"; }, "codecs\\[1\\]\\.configuration\\.level", true},
      {[](json& j) { j["chunk_grid"]["configuration"] = json::array(); }, "chunk_grid\\.configuration: must be an object", true},
      {[](json& j) { j["attributes"]["brickray"]["axes"][2] = json::array(); }, "attributes\\.brickray\\.axes\\[2\\]", false},
  };
  for (const Case& c : cases) {
    json j = json::parse(good);
    c.edit(j);
    std::ofstream(metaPath) << j.dump(2);
    std::vector<std::vector<std::string>> runs{{"render", scenePath, "-o", dir + "/out.png"}};
    if (c.index) runs.push_back({"index", store});
    for (const std::vector<std::string>& args : runs) {
      const CliRun r = brickray(args);
      EXPECT_EQ(r.status, 1) << args[0] << ", " << c.expect << ": " << r.output;
      EXPECT_TRUE(std::regex_search(r.output, std::regex("brickray: error: .*sphere\\.zarr.*" + c.expect)))
          << args[0] << ": " << r.output;
    }
  }
  std::ofstream(metaPath) << good;
  // 16384 x 16384 under a 6 GB address-space limit: refused before anything is allocated.
  json big = mlScene("iso", 16384, 16384);
  const std::string bigPath = writeScene("too_big.json", big);
  static int serial = 0;
  test::Process p("/bin/sh",
                  {"-c", "ulimit -v 6000000 && exec " + test::binaryPath("brickray") + " render " + bigPath + " -o " +
                             dir + "/big.png"},
                  dir + "/big" + std::to_string(serial++) + ".log");
  const int status = p.wait(120s);
  EXPECT_EQ(status, 1) << p.output();
  EXPECT_TRUE(std::regex_search(p.output(), std::regex("brickray: error: .*image\\.width x image\\.height = 16384x16384 needs [0-9]+ MB")))
      << p.output();
  EXPECT_FALSE(fs::exists(dir + "/big.png"));
}

// Bit flips in a store brickray wrote, through the whole command (ZarrStoreTest tries every
// bit of a chunk): 12 random single-bit flips in one chunk file each either fail the render
// naming the chunk (zstd's content checksum) or leave the image as it was; a flip in a grid
// sidecar fails it naming the file.
TEST(Cli, BitFlipsInChunksAndGridsAreErrorsNeverAnotherImage) {
  const std::string dir = test::tempDir() + "/flips";
  fs::create_directories(dir);
  const std::string store = dir + "/sphere.zarr";
  ASSERT_EQ(brickray({"ingest", "procedural:sphere:40", "-o", store, "--levels", "1", "--brick", "16"}).status, 0);
  json scene = mlScene("dvr", 48, 48);
  scene["volume"]["path"] = store;
  scene["transferFunction"] = {{"colormap", "viridis"}, {"opacity", {{0.1, 0.0}, {1.0, 0.8}}}};
  const std::string scenePath = writeScene("flips.json", scene);
  ASSERT_EQ(brickray({"render", scenePath, "-o", dir + "/clean.png"}).status, 0);
  const std::string clean = readBytes(dir + "/clean.png");
  // The chunk at the sphere's centre (16³ bricks of 40³: chunk (1, 1, 1)).
  const std::string chunk = store + "/c/0/1/1/1";
  ASSERT_TRUE(fs::exists(chunk));
  const std::string original = readBytes(chunk);
  std::mt19937 rng(5);
  int errors = 0, same = 0;
  for (int trial = 0; trial < 12; ++trial) {
    std::string bytes = original;
    const size_t bit = rng() % (bytes.size() * 8);
    bytes[bit / 8] = char(uint8_t(bytes[bit / 8]) ^ uint8_t(1u << (bit % 8)));
    std::ofstream(chunk, std::ios::binary | std::ios::trunc) << bytes;
    fs::remove(dir + "/flip.png");
    const CliRun r = brickray({"render", scenePath, "-o", dir + "/flip.png"});
    if (r.status == 1) {
      ++errors;
      EXPECT_TRUE(std::regex_search(r.output, std::regex("brickray: error: .*chunk c/0/1/1/1.*(checksum|corrupt)")))
          << "bit " << bit << ": " << r.output;
    } else {
      EXPECT_EQ(r.status, 0) << r.output;
      EXPECT_EQ(readBytes(dir + "/flip.png"), clean) << "bit " << bit << " of the chunk flipped: another image, exit 0";
      ++same;
    }
  }
  std::ofstream(chunk, std::ios::binary | std::ios::trunc) << original;
  std::printf("12 single-bit flips in chunk c/0/1/1/1 (%zu bytes): %d failed naming it, %d rendered the same image\n",
              original.size(), errors, same);
  EXPECT_GE(errors, 10);
  // The grid sidecar.
  const std::string grid = store + "/minmax/t0.grid";
  ASSERT_TRUE(fs::exists(grid));
  std::string g = readBytes(grid);
  g[g.size() / 2] = char(uint8_t(g[g.size() / 2]) ^ 0x10);
  std::ofstream(grid, std::ios::binary | std::ios::trunc) << g;
  const CliRun r = brickray({"render", scenePath, "-o", dir + "/grid.png"});
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_TRUE(std::regex_search(r.output, std::regex("brickray: error: .*minmax/t0\\.grid.*checksum mismatch"))) << r.output;
}

TEST(Cli, UsageErrorsExitWithStatusTwo) {
  for (const std::vector<std::string>& args : std::vector<std::vector<std::string>>{
           {"render"}, {"render", "x.json"}, {"render", "x.json", "-o", "x.png", "--threads", "0"}, {"no-such-command"},
           {"render", "x.json", "-o", "x.png", "--no-such-flag"}}) {
    const CliRun r = brickray(args);
    std::string line;
    for (const auto& a : args) line += a + " ";
    EXPECT_EQ(r.status, 2) << line << ": " << r.output;
    EXPECT_FALSE(r.output.empty()) << line << ": no message";
  }
}

}  // namespace

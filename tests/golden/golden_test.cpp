// Golden-image tests: every scene in tests/golden/scenes/ is rendered in-process with
// renderFrame and compared with its baseline in tests/golden/baselines/ (OSPRay's habit:
// one test per scene, a script that regenerates the baselines).
//
// Conventions
// - A scene's volume.path is relative to the real-data folder (../shared/data, or
//   $BRICKRAY_DATA_DIR): the scene is parsed with dataDir() as its base folder, so neither
//   scenes nor baselines depend on where the checkout lives. Scene JSON has no comments; what
//   each scene shows is listed in kSceneNotes below.
// - NAME.json has two baselines: NAME.png (the 8-bit sRGB colour exactly as `brickray render`
//   writes it) and NAME_depth.exr (the depth channel Z; its colour channels are zero).
// - Tolerances live in tests/golden/tolerances.h, with the reasons.
// - A failing scene writes NAME_actual.png, NAME_expected.png, NAME_diff.png and
//   NAME_actual.exr (colour + depth) into $BRICKRAY_GOLDEN_FAILURES, by default
//   BUILD/golden-failures (the build folder, wherever the binary is run from); the failure
//   message names the folder and explains the colours of the diff image.
// - BRICKRAY_REGEN_GOLDEN=1 makes each test write its baselines instead of comparing (and
//   report itself skipped); scripts/regen_golden.sh does that for all scenes.
// - Without the real data every scene test skips.
#include <gtest/gtest.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "common/image.h"
#include "common/image_io.h"
#include "common/importer.h"
#include "common/scene.h"
#include "tests/golden/tolerances.h"
#include "tests/support/test_support.h"
#include "worker/render/in_memory_brick_source.h"
#include "worker/render/renderer.h"

namespace brickray::golden {
namespace {

namespace fs = std::filesystem;

// What each scene shows (the JSON cannot say it); every scene needs an entry (checked below).
const std::map<std::string, std::string> kSceneNotes = {
    {"embryo_marmitt", "embryo 256^3 uint8, iso 40, perspective 3/4 view: the whole embryo surface"},
    {"fuel_ortho_marmitt", "fuel 64^3 uint8, iso 20, orthographic side view: injector jet and its breakup"},
    {"headsq_skin_marmitt", "headsq CT 64x64x93 int16, spacing 3.2x3.2x1.5, iso 500: the skin of the face"},
    {"headsq_bone_marmitt", "headsq CT, iso 1400: the skull (thin bone, anisotropic cells)"},
    {"headsq_bone_neubauer", "headsq CT, iso 1400, neubauer: the skull by repeated linear interpolation"},
    {"headsq_bone_cardano", "headsq CT, iso 1400, cardano: the skull by analytic cubic roots"},
    {"embryo_dvr", "embryo DVR, step 0.5, ERT 0.99: viridis over [20, 160], opacity 0 at 30, 0.05 at 60, 0.2 at 100, "
                   "0.6 at 160 (per voxel): the embryo's tissue, brightest in the heart and limb buds"},
    {"hydrogen_dvr", "hydrogen 64^3 float32 DVR, step 0.25, gradient shading: cool-warm over [0, 0.6]: the 3d "
                     "orbital's two lobes and torus"},
    {"fuel_mip", "fuel 64^3 MIP, exact per-cell maximum, grayscale over the data range: the injector jet"},
    {"headsq_xray", "headsq CT X-ray, mu = 1e-4 (v - 1000) per mm, orthographic front view: transmittance, skull "
                    "and teeth dark"},
    {"asl_dvr_t0", "asl_mpld_4d (4D NIfTI, float32) DVR at time step 0 (the bright calibration volume): the brain"},
    {"asl_dvr_t12", "asl_mpld_4d DVR at time step 12, same transfer function: the perfusion-weighted brain, dimmer"},
    {"headsq_slice_iso", "headsq CT: skin iso 500 at opacity 0.35 over a coronal slice (j = 32, grayscale [0, 2500]): "
                         "the slice shows through the skin in depth order"},
    {"headsq_two_iso_transparent", "headsq CT: skin iso 500 at opacity 0.3 over the opaque skull iso 1400 (Wald's "
                                   "two-surface figure)"},
};

fs::path goldenDir() { return fs::path(test::sourceDir()) / "tests" / "golden"; }
fs::path scenesDir() { return goldenDir() / "scenes"; }
fs::path baselinesDir() { return goldenDir() / "baselines"; }

bool regenerating() {
  const char* v = std::getenv("BRICKRAY_REGEN_GOLDEN");
  return v && *v && std::string(v) != "0";
}

fs::path failuresDir() {
  const char* v = std::getenv("BRICKRAY_GOLDEN_FAILURES");
  return fs::absolute(v && *v ? fs::path(v) : fs::path(BRICKRAY_BINARY_DIR) / "golden-failures");
}

// Scene names (file stems), sorted; read once when the test list is built.
std::vector<std::string> sceneNames() {
  std::vector<std::string> names;
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(scenesDir(), ec))
    if (entry.is_regular_file() && entry.path().extension() == ".json") names.push_back(entry.path().stem().string());
  std::sort(names.begin(), names.end());
  return names;
}

std::string readText(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// Volumes and their sources are shared by the scenes of one process, so each volume is read
// and its min/max grid built once.
Result<render::InMemoryBrickSource*> sourceFor(const Scene& scene) {
  static std::map<std::string, std::unique_ptr<render::InMemoryBrickSource>> cache;
  auto& slot = cache[scene.volumePath];
  if (!slot) {
    auto volume = loadVolume(scene.volumePath, scene.import);
    if (!volume) return volume.error();
    slot = std::make_unique<render::InMemoryBrickSource>(std::make_shared<const Volume>(std::move(volume).value()));
  }
  return slot.get();
}

// One channel as writePng stores it.
int toLevel(float linear, bool isAlpha) {
  float v = linear > 0.0f ? std::min(linear, 1.0f) : 0.0f;
  if (!isAlpha) v = linearToSrgb(v);
  return int(std::lround(v * 255.0f));
}

struct Comparison {
  size_t pixels = 0;
  size_t colorDiffering = 0;   // pixels with any channel different
  size_t colorMismatches = 0;  // pixels with a channel beyond kColorLevelsPerChannel
  int maxLevelDiff = 0;
  double meanLevelDiff = 0.0;     // over all channels of all pixels
  size_t hitFlips = 0;            // hit in one render, miss in the other
  size_t depthMismatches = 0;     // both hit, relative error beyond depthBound
  double maxDepthRelError = 0.0;  // over the pixels both hit
  double depthBound = kMaxDepthRelativeError;
  Image diff;

  double colorMismatchShare() const { return double(colorMismatches) / double(pixels); }
  double depthMismatchShare() const { return double(hitFlips + depthMismatches) / double(pixels); }
  bool ok() const {
    return colorMismatchShare() <= kMaxMismatchedPixelShare && meanLevelDiff <= kMaxMeanLevelDifference &&
           depthMismatchShare() <= kMaxDepthMismatchShare;
  }
};

// Diff image legend: exact pixels show the expected image's luminance dimmed to 30%; blue:
// within tolerance but not equal; red: colour beyond tolerance (brighter = larger);
// magenta: hit/miss flip; green: depth beyond tolerance with colour within it.
Comparison compare(const Image& actual, const Image& expectedColor, const Image& expectedDepth, double depthBound) {
  Comparison c;
  c.depthBound = depthBound;
  c.pixels = actual.pixelCount();
  c.diff = Image(actual.width, actual.height);
  double levelSum = 0.0;
  for (int y = 0; y < actual.height; ++y)
    for (int x = 0; x < actual.width; ++x) {
      const float* a = actual.pixel(x, y);
      const float* e = expectedColor.pixel(x, y);
      int d = 0;
      for (int ch = 0; ch < 4; ++ch) {
        const int dc = std::abs(toLevel(a[ch], ch == 3) - toLevel(e[ch], ch == 3));
        levelSum += dc;
        d = std::max(d, dc);
      }
      c.maxLevelDiff = std::max(c.maxLevelDiff, d);
      c.colorDiffering += d > 0;
      const bool colorBad = d > kColorLevelsPerChannel;
      c.colorMismatches += colorBad;

      const float za = actual.depthAt(x, y), ze = expectedDepth.depthAt(x, y);
      const bool hitA = std::isfinite(za), hitE = std::isfinite(ze);
      bool flip = false, depthBad = false;
      if (hitA != hitE) {
        flip = true;
        ++c.hitFlips;
      } else if (hitA) {
        const double rel = std::abs(double(za) - double(ze)) / std::max(std::abs(double(ze)), 1e-30);
        c.maxDepthRelError = std::max(c.maxDepthRelError, rel);
        depthBad = rel > depthBound;
        c.depthMismatches += depthBad;
      }

      float* o = c.diff.pixel(x, y);
      o[3] = 1.0f;
      if (flip) {
        o[0] = 1.0f, o[1] = 0.0f, o[2] = 1.0f;
      } else if (colorBad) {
        o[0] = 0.5f + 0.5f * float(d) / 255.0f, o[1] = 0.0f, o[2] = 0.0f;
      } else if (depthBad) {
        o[0] = 0.0f, o[1] = 1.0f, o[2] = 0.0f;
      } else if (d > 0) {
        o[0] = 0.0f, o[1] = 0.2f, o[2] = 1.0f;
      } else {
        const float lum = 0.3f * (0.2126f * e[0] + 0.7152f * e[1] + 0.0722f * e[2]);
        o[0] = o[1] = o[2] = lum;
      }
    }
  c.meanLevelDiff = levelSum / double(4 * c.pixels);
  return c;
}

std::string fmt(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3g", v);
  return buf;
}

// The depth baseline: only Z matters; zero colour keeps the file small.
Image depthOnly(const Image& img) {
  Image d(img.width, img.height);
  d.depth = img.depth;
  return d;
}

class GoldenTest : public ::testing::TestWithParam<std::string> {};

TEST_P(GoldenTest, MatchesBaseline) {
  BRICKRAY_REQUIRE_DATA();
  const std::string name = GetParam();
  const fs::path scenePath = scenesDir() / (name + ".json");
  auto scene = parseScene(readText(scenePath), test::dataDir());
  ASSERT_TRUE(scene.ok()) << scenePath << ": " << scene.error().toString();
  if (auto it = kSceneNotes.find(name); it != kSceneNotes.end()) RecordProperty("shows", it->second);

  auto source = sourceFor(*scene);
  ASSERT_TRUE(source.ok()) << scenePath << ": " << source.error().toString();
  Result<render::FrameResult> frame = Error{};
  tbb::task_arena arena;  // all cores: the pixels do not depend on the thread count
  arena.execute([&] { frame = render::renderFrame(*scene, **source, render::FrameOptions{}); });
  ASSERT_TRUE(frame.ok()) << scenePath << ": " << frame.error().toString();
  const Image& actual = frame->image;

  const fs::path pngPath = baselinesDir() / (name + ".png");
  const fs::path depthPath = baselinesDir() / (name + "_depth.exr");
  if (regenerating()) {
    fs::create_directories(baselinesDir());
    auto s1 = writePng(actual, pngPath.string());
    ASSERT_TRUE(s1.ok()) << s1.error().toString();
    auto s2 = writeExr(depthOnly(actual), depthPath.string());
    ASSERT_TRUE(s2.ok()) << s2.error().toString();
    GTEST_SKIP() << "BRICKRAY_REGEN_GOLDEN: wrote " << pngPath.string() << " and " << depthPath.string();
  }

  ASSERT_TRUE(fs::exists(pngPath) && fs::exists(depthPath))
      << "no baseline for scene " << name << " (" << pngPath << ", " << depthPath
      << "): run scripts/regen_golden.sh and look at the image before committing it";
  auto expected = readImage(pngPath.string());
  ASSERT_TRUE(expected.ok()) << expected.error().toString();
  auto expectedDepth = readImage(depthPath.string());
  ASSERT_TRUE(expectedDepth.ok()) << expectedDepth.error().toString();
  ASSERT_EQ(expected->width, actual.width) << pngPath;
  ASSERT_EQ(expected->height, actual.height) << pngPath;
  ASSERT_EQ(expectedDepth->width, actual.width) << depthPath;
  ASSERT_EQ(expectedDepth->height, actual.height) << depthPath;

  // MIP/MinIP depth is the extremum's place, ill-conditioned at flat maxima (tolerances.h).
  const bool extremum = scene->mode == RenderMode::kMip || scene->mode == RenderMode::kMinIp;
  const Comparison c =
      compare(actual, *expected, *expectedDepth, extremum ? kMaxExtremumDepthRelativeError : kMaxDepthRelativeError);
  std::printf(
      "[ golden   ] %s: of %zu pixels %zu differ, %zu by more than %d level(s) (max %d, mean %.4f); "
      "%zu hit flips, %zu depths beyond %.0e (max rel. error %.2e)\n",
      name.c_str(), c.pixels, c.colorDiffering, c.colorMismatches, kColorLevelsPerChannel, c.maxLevelDiff,
      c.meanLevelDiff, c.hitFlips, c.depthMismatches, c.depthBound, c.maxDepthRelError);
  if (c.ok()) return;

  const fs::path out = failuresDir();
  fs::create_directories(out);
  const std::string stem = (out / name).string();
  std::error_code ec;
  fs::copy_file(pngPath, stem + "_expected.png", fs::copy_options::overwrite_existing, ec);
  (void)writePng(actual, stem + "_actual.png");
  (void)writeExr(actual, stem + "_actual.exr");
  (void)writePng(c.diff, stem + "_diff.png");
  ADD_FAILURE() << "scene " << name << " differs from its baseline:\n"
                << "  colour: " << c.colorMismatches << " of " << c.pixels << " pixels ("
                << fmt(100.0 * c.colorMismatchShare()) << "%) differ by more than " << kColorLevelsPerChannel
                << " 8-bit level(s) (allowed " << fmt(100.0 * kMaxMismatchedPixelShare) << "%), max " << c.maxLevelDiff
                << "; mean difference " << fmt(c.meanLevelDiff) << " levels (allowed " << fmt(kMaxMeanLevelDifference)
                << ")\n"
                << "  depth: " << c.hitFlips << " hit/miss flips + " << c.depthMismatches
                << " depths beyond relative error " << fmt(c.depthBound) << " ("
                << fmt(100.0 * c.depthMismatchShare()) << "%, allowed " << fmt(100.0 * kMaxDepthMismatchShare) << "%)\n"
                << "  images: " << stem << "_{actual,expected,diff}.png and " << stem << "_actual.exr\n"
                << "  diff legend: dimmed = equal, blue = within tolerance, red = colour beyond tolerance, "
                   "magenta = hit/miss flip, green = depth beyond tolerance\n"
                << "  an intended change: scripts/regen_golden.sh, look at the new images, commit them";
}

INSTANTIATE_TEST_SUITE_P(Scenes, GoldenTest, ::testing::ValuesIn(sceneNames()),
                         [](const ::testing::TestParamInfo<std::string>& info) { return info.param; });
GTEST_ALLOW_UNINSTANTIATED_PARAMETERIZED_TEST(GoldenTest);

// The comparison quantises a baseline read back from PNG exactly as writePng quantised it.
TEST(GoldenSupport, PngLevelsRoundTrip) {
  for (int level = 0; level < 256; ++level) {
    EXPECT_EQ(toLevel(srgbToLinear(float(level) / 255.0f), false), level);
    EXPECT_EQ(toLevel(float(level) / 255.0f, true), level);
  }
}

// Every baseline belongs to a scene, and every scene has a note saying what it shows.
TEST(GoldenSupport, BaselinesAndNotesMatchScenes) {
  const std::vector<std::string> names = sceneNames();
  ASSERT_FALSE(names.empty()) << "no scenes in " << scenesDir();
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(baselinesDir(), ec)) {
    std::string stem = entry.path().stem().string();
    if (const auto pos = stem.rfind("_depth"); pos != std::string::npos && pos + 6 == stem.size()) stem.resize(pos);
    EXPECT_TRUE(std::binary_search(names.begin(), names.end(), stem))
        << entry.path() << " has no scene " << (scenesDir() / (stem + ".json"));
  }
  for (const auto& n : names) EXPECT_TRUE(kSceneNotes.count(n)) << "scene " << n << " has no entry in kSceneNotes";
}

}  // namespace
}  // namespace brickray::golden

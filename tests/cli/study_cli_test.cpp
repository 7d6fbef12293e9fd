// `brickray study` and `brickray render` with render.quality, as a user runs them: real
// processes, the files they write read back, the model saved beside a store and used.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include <filesystem>
#include <regex>
#include <string>

#include "common/image_io.h"
#include "tests/cli/cli_support.h"

namespace {

using namespace brickray;
using json = nlohmann::json;
namespace fs = std::filesystem;
using test::brickray;
using test::CliRun;
using test::readBytes;
using test::writeScene;

json sphereDvr(const std::string& volume) {
  return {{"volume", {{"path", volume}}},
          {"camera", {{"eye", {2.4, 1.7, 2.0}}, {"lookAt", {0, 0, 0}}, {"up", {0, 0, 1}}}},
          {"image", {{"width", 64}, {"height", 48}}},
          {"transferFunction", {{"colormap", "viridis"}, {"opacity", {{0.2, 0.3}, {0.8, 0.0}}}}},
          {"render", {{"mode", "dvr"}}}};
}

TEST(CliStudy, WritesTheTableThePlotsAndTheVerdict) {
  const std::string dir = test::tempDir() + "/study_cli";
  fs::remove_all(dir);
  const std::string scene = writeScene("study_cli.json", sphereDvr("procedural:sphere:24"));
  const CliRun r = brickray({"study", scene, "--knobs", "dvr.step,dvr.jitter", "--views", "2", "--size", "40x30",
                             "-o", dir});
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("study: [10/10]"), std::string::npos) << r.output;  // progress per setting
  EXPECT_NE(r.output.find("reference: dvr step 1/32 voxel, no early ray termination"), std::string::npos) << r.output;
  EXPECT_TRUE(std::regex_search(r.output, std::regex("30 dB \\(worst view\\): fastest dvr\\.step=[0-9.]+"))) << r.output;
  for (const char* f : {"study.tsv", "study.json", "verdict.txt", "pareto_psnr.png", "pareto_psnrWorst.png",
                        "pareto_maxError.png"})
    EXPECT_TRUE(fs::exists(dir + "/" + f)) << f;
  const json j = json::parse(readBytes(dir + "/study.json"));
  EXPECT_EQ(j["width"], 40);
  EXPECT_EQ(j["views"], 2);
  ASSERT_EQ(j["settings"].size(), 10u);
  int defaults = 0;
  for (const json& s : j["settings"]) defaults += s["default"].get<bool>() ? 1 : 0;
  EXPECT_EQ(defaults, 1);
  EXPECT_NE(readBytes(dir + "/verdict.txt").find("study_cli.json (procedural:sphere:24, mode dvr)"), std::string::npos);
  auto png = readImage(dir + "/pareto_psnr.png");
  ASSERT_TRUE(png.ok());

  // --list-knobs and bad knobs.
  const CliRun list = brickray({"study", scene, "--list-knobs"});
  ASSERT_EQ(list.status, 0) << list.output;
  EXPECT_NE(list.output.find("dvr.ertThreshold   0.9 0.95 0.99 1"), std::string::npos) << list.output;
  const CliRun bad = brickray({"study", scene, "--knobs", "iso.method", "-o", dir});
  EXPECT_EQ(bad.status, 1);
  EXPECT_NE(bad.output.find("'iso.method' is not a knob of render.mode 'dvr'"), std::string::npos) << bad.output;
  const CliRun size = brickray({"study", scene, "--size", "40by30", "-o", dir});
  EXPECT_EQ(size.status, 1);
  EXPECT_NE(size.output.find("--size '40by30'"), std::string::npos) << size.output;
}

TEST(CliStudy, AQualityTargetRendersTheChosenSettingsWithAModelFromBesideTheStoreOrComputedOnFirstUse) {
  const std::string dir = test::tempDir();
  const std::string store = dir + "/quality_sphere.zarr";
  fs::remove_all(store);
  fs::remove(store + ".quality.json");
  ASSERT_EQ(brickray({"ingest", "procedural:sphere:24:float32", "-o", store, "--brick", "16", "--levels", "1"}).status, 0);
  json s = sphereDvr(store);
  const std::string plain = writeScene("quality_plain.json", s);
  s["render"]["quality"] = {{"target", {{"psnr", 60}}}};
  const std::string target = writeScene("quality_target.json", s);

  // No model yet: computed on first use, said so, and the frame rendered.
  CliRun first = brickray({"render", target, "-o", dir + "/quality_first.png", "--stats"});
  ASSERT_EQ(first.status, 0) << first.output;
  EXPECT_NE(first.output.find("quality: no model beside the volume; computing one"), std::string::npos) << first.output;
  // The chosen knobs in name order.
  EXPECT_TRUE(std::regex_search(first.output, std::regex("quality     target psnr >= 60 dB: dvr\\.ertThreshold=[0-9.]+ "
                                                         "dvr\\.jitter=(true|false) dvr\\.step=[0-9.]+; "
                                                         "estimated [0-9.]+ dB in 95% of views \\(from 3 study views at 128x128\\), model "
                                                         "computed on first use in [0-9.]+ s")))
      << first.output;
  EXPECT_FALSE(fs::exists(store + ".quality.json")) << "first use keeps its model in memory only";

  // study --save-model stores it beside the store; render then uses it.
  const CliRun st = brickray({"study", plain, "--knobs", "dvr.step,dvr.ertThreshold", "--views", "3", "--size",
                              "48x36", "--save-model", "-o", dir + "/quality_study"});
  ASSERT_EQ(st.status, 0) << st.output;
  EXPECT_NE(st.output.find("quality model saved beside the volume: " + store + ".quality.json"), std::string::npos)
      << st.output;
  const json model = json::parse(readBytes(store + ".quality.json"));
  ASSERT_EQ(model["models"].size(), 1u);
  EXPECT_EQ(model["models"][0]["settings"].size(), 20u);
  CliRun second = brickray({"render", target, "-o", dir + "/quality_second.png"});
  ASSERT_EQ(second.status, 0) << second.output;
  EXPECT_NE(second.output.find("model quality_sphere.zarr.quality.json"), std::string::npos) << second.output;
  EXPECT_EQ(second.output.find("computing one"), std::string::npos) << second.output;
  // The chosen setting, rendered through the scene with those knobs, is the same image.
  const std::smatch m = [&] {
    std::smatch x;
    std::regex_search(second.output, x, std::regex("dvr\\.ertThreshold=([0-9.]+) dvr\\.step=([0-9.]+);"));
    return x;
  }();
  ASSERT_EQ(m.size(), 3u) << second.output;
  json chosen = sphereDvr(store);
  chosen["render"]["dvr"] = {{"ertThreshold", std::stod(m[1])}, {"step", std::stod(m[2])}};
  const std::string chosenScene = writeScene("quality_chosen.json", chosen);
  ASSERT_EQ(brickray({"render", chosenScene, "-o", dir + "/quality_chosen.png"}).status, 0);
  EXPECT_EQ(readBytes(dir + "/quality_second.png"), readBytes(dir + "/quality_chosen.png"));

  // A target no setting reaches renders the most accurate and says so; a depth target on dvr
  // is an error.
  s["render"]["quality"] = {{"target", {{"psnr", 190}}}};
  CliRun far = brickray({"render", writeScene("quality_far.json", s), "-o", dir + "/quality_far.png"});
  ASSERT_EQ(far.status, 0) << far.output;
  EXPECT_NE(far.output.find("the target is not reachable, the most accurate chosen"), std::string::npos) << far.output;
  s["render"]["quality"] = {{"target", {{"depthError", 0.1}}}};
  CliRun depth = brickray({"render", writeScene("quality_depth.json", s), "-o", dir + "/quality_depth.png"});
  EXPECT_EQ(depth.status, 1);
  EXPECT_NE(depth.output.find("depthError applies to render.mode 'iso' only"), std::string::npos) << depth.output;
}

}  // namespace

// Scene keys of the volume modes: transfer functions, dvr/mip/xray options, slices, iso
// opacities; and that bad input names its key.
#include <gtest/gtest.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>

#include "common/scene.h"
#include "tests/support/test_support.h"

namespace brickray {
namespace {

// A scene of the given mode with the given render block extras and top-level extras.
std::string sceneWith(const std::string& render, const std::string& top = "") {
  return R"({"volume": {"path": "v.raw"}, "camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]},
             "render": {)" +
         render + "}" + top + "}";
}

void expectError(const std::string& json, std::initializer_list<const char*> fragments) {
  auto s = parseScene(json, "");
  ASSERT_FALSE(s.ok()) << json;
  EXPECT_EQ(s.error().code, ErrorCode::kInvalidArgument) << s.error().toString();
  for (const char* f : fragments)
    EXPECT_NE(s.error().message.find(f), std::string::npos) << "message '" << s.error().message << "' lacks '" << f << "'";
}

const char* kTf = R"(, "transferFunction": {"colormap": "viridis", "opacity": [[10, 0], [20, 0.5]]})";

TEST(SceneModesTest, DvrWithEveryKey) {
  auto s = parseScene(sceneWith(R"("mode": "dvr", "shading": true,
      "dvr": {"step": 0.25, "ertThreshold": 0.95, "jitter": true},
      "slices": [{"axis": "z", "index": 3.5, "opacity": 0.5}, {"point": [1, 2, 3], "normal": [0, 0, 2]}])",
                                R"(, "transferFunction": {"colormap": "cool-warm", "range": [0, 100],
                                     "opacity": [[10, 0], [20, 0.5], [20, 0.7], [90, 1]]})"),
                      "");
  ASSERT_TRUE(s.ok()) << s.error().toString();
  EXPECT_EQ(s->mode, RenderMode::kDvr);
  EXPECT_TRUE(s->shading);
  EXPECT_EQ(s->dvr.step, 0.25);
  EXPECT_EQ(s->dvr.ertThreshold, 0.95);
  EXPECT_TRUE(s->dvr.jitter);
  ASSERT_EQ(s->slices.size(), 2u);
  EXPECT_EQ(s->slices[0].axis, 2);
  EXPECT_EQ(s->slices[0].index, 3.5);
  EXPECT_FLOAT_EQ(s->slices[0].opacity, 0.5f);
  EXPECT_EQ(s->slices[1].axis, -1);
  EXPECT_EQ(s->slices[1].normal, Vec3d(0, 0, 1));  // normalised
  const TransferFunctionDesc& tf = s->transferFunction;
  EXPECT_TRUE(tf.given);
  EXPECT_EQ(tf.colormap, "cool-warm");
  EXPECT_TRUE(tf.hasRange);
  ASSERT_EQ(tf.opacity.size(), 4u);  // a step (equal values) is allowed
  auto resolved = resolveTransferFunction(tf, 0, 255);
  ASSERT_TRUE(resolved.ok()) << resolved.error().toString();
  EXPECT_EQ(resolved->colorPoints().front().value, 0.0);  // the colour map spans the range
  EXPECT_EQ(resolved->colorPoints().back().value, 100.0);
  EXPECT_FLOAT_EQ(resolved->opacity(15), 0.25f);
}

TEST(SceneModesTest, DefaultsAndResolution) {
  auto s = parseScene(sceneWith(R"("mode": "mip")"), "");
  ASSERT_TRUE(s.ok()) << s.error().toString();
  EXPECT_EQ(s->mip.step, 0.5);
  EXPECT_FALSE(s->mip.exact);
  EXPECT_FALSE(s->transferFunction.given);
  // No transfer function: grayscale over the value range, opaque.
  auto tf = resolveTransferFunction(s->transferFunction, -2, 6);
  ASSERT_TRUE(tf.ok());
  EXPECT_EQ(tf->color(-2), Vec3f(0, 0, 0));
  EXPECT_EQ(tf->color(6), Vec3f(1, 1, 1));
  EXPECT_EQ(tf->opacity(0), 1.0f);
  // A colour map without a range spans the opacity points.
  auto d = parseScene(sceneWith(R"("mode": "dvr")", kTf), "");
  ASSERT_TRUE(d.ok()) << d.error().toString();
  EXPECT_EQ(d->dvr.step, 0.5);
  EXPECT_EQ(d->dvr.ertThreshold, 0.99);
  EXPECT_FALSE(d->dvr.jitter);
  EXPECT_FALSE(d->shading);
  auto dt = resolveTransferFunction(d->transferFunction, 0, 255);
  ASSERT_TRUE(dt.ok());
  EXPECT_EQ(dt->colorPoints().front().value, 10.0);
  EXPECT_EQ(dt->colorPoints().back().value, 20.0);
  auto x = parseScene(sceneWith(R"("mode": "xray", "xray": {"muScale": 0.01, "valueOffset": 5, "step": 1})"), "");
  ASSERT_TRUE(x.ok()) << x.error().toString();
  EXPECT_EQ(x->xray.muScale, 0.01);
  EXPECT_EQ(x->xray.valueOffset, 5.0);
  EXPECT_EQ(x->xray.step, 1.0);
}

TEST(SceneModesTest, IsoOpacities) {
  auto s = parseScene(sceneWith(R"("iso": {"values": [1, 2], "opacities": [0.3, 1]})"), "");
  ASSERT_TRUE(s.ok()) << s.error().toString();
  EXPECT_FLOAT_EQ(s->iso[0].opacity, 0.3f);
  EXPECT_FLOAT_EQ(s->iso[1].opacity, 1.0f);
  expectError(sceneWith(R"("iso": {"values": [1, 2], "opacities": [0.3]})"),
              {"render.iso.opacities: expected one opacity per entry of render.iso.values (2), got 1"});
  expectError(sceneWith(R"("iso": {"values": [1], "opacities": [1.5]})"), {"render.iso.opacities[0]", "[0, 1]"});
}

TEST(SceneModesTest, BadTransferFunctionsNameTheField) {
  auto dvr = [](const std::string& tf) { return sceneWith(R"("mode": "dvr")", R"(, "transferFunction": )" + tf); };
  expectError(dvr(R"({"opacity": [[10, 0.5], [5, 1]]})"), {"transferFunction.opacity[1]", "must not decrease"});
  expectError(dvr(R"({"opacity": [[10, 1.5]]})"), {"transferFunction.opacity[0]", "alpha must be in [0, 1]"});
  expectError(dvr(R"({"opacity": []})"), {"transferFunction.opacity", "at least one point"});
  expectError(dvr(R"({"opacity": [[10, 0]], "colors": []})"), {"transferFunction.colors", "at least one point"});
  expectError(dvr(R"({"opacity": [[10, 0]], "colors": [[0, 1, 1, 2]]})"), {"transferFunction.colors[0]", "[0, 1]"});
  expectError(dvr(R"({"opacity": [[10, 0]], "colors": [[5, 1, 1, 1], [1, 0, 0, 0]]})"),
              {"transferFunction.colors[1]", "must not decrease"});
  // JSON has no NaN or infinity: the parser refuses them with the place (NaN values that reach
  // the transfer function from code are refused by TransferFunction::create, tested there).
  expectError(dvr(R"({"opacity": [[NaN, 0]]})"), {"invalid JSON", "line"});
  expectError(dvr(R"({"opacity": [[1e999, 0]]})"), {"invalid JSON", "1e999"});
  expectError(dvr(R"({"opacity": [[10]]})"), {"transferFunction.opacity[0]", "[value, alpha]"});
  expectError(dvr(R"({"colormap": "jet", "opacity": [[10, 0]]})"),
              {"transferFunction.colormap", "unknown colour map 'jet'", "grayscale, viridis, cool-warm"});
  expectError(dvr(R"({"colormap": "viridis", "colors": [[0, 1, 1, 1]], "opacity": [[10, 0]]})"),
              {"give one of colormap, colors and preset"});
  expectError(dvr(R"({"colormap": "viridis", "range": [5, 5], "opacity": [[10, 0]]})"),
              {"transferFunction.range", "lo must be below hi"});
  expectError(dvr(R"({"colors": [[0, 1, 1, 1]], "range": [0, 5], "opacity": [[10, 0]]})"),
              {"transferFunction.range", "applies to transferFunction.colormap only"});
  expectError(dvr(R"({"opacity": [[10, 0]], "alpha": 1})"), {"unknown key 'transferFunction.alpha'"});
}

TEST(SceneModesTest, BadModeOptionsNameTheField) {
  const std::string tf = kTf;
  expectError(sceneWith(R"("mode": "dvr", "dvr": {"step": 0})", tf), {"render.dvr.step", "must be in"});
  expectError(sceneWith(R"("mode": "dvr", "dvr": {"ertThreshold": 0})", tf), {"render.dvr.ertThreshold", "(0, 1]"});
  expectError(sceneWith(R"("mode": "dvr", "dvr": {"ertThreshold": 1.5})", tf), {"render.dvr.ertThreshold"});
  expectError(sceneWith(R"("mode": "dvr", "dvr": {"jitter": 1})", tf), {"render.dvr.jitter", "boolean"});
  expectError(sceneWith(R"("mode": "mip", "mip": {"exact": "yes"})"), {"render.mip.exact", "boolean"});
  expectError(sceneWith(R"("mode": "xray", "xray": {"step": 1})"), {"missing required key 'render.xray.muScale'"});
  expectError(sceneWith(R"("mode": "slice", "slices": [{"axis": "w", "index": 1}])"), {"render.slices[0].axis", "'w'"});
  expectError(sceneWith(R"("mode": "slice", "slices": [{"axis": "x"}])"), {"render.slices[0].index"});
  expectError(sceneWith(R"("mode": "slice", "slices": [{"point": [0, 0, 0], "normal": [0, 0, 0]}])"),
              {"render.slices[0].normal", "zero vector"});
  expectError(sceneWith(R"("mode": "slice", "slices": [{"axis": "x", "index": 1, "normal": [0, 0, 1]}])"),
              {"render.slices[0]", "not both"});
  expectError(sceneWith(R"("mode": "slice", "slices": [])"), {"render.slices", "1 to 64"});
}

TEST(SceneModesTest, ParaViewPresetRelativeToTheScene) {
  const std::string dir = testing::TempDir() + "/brickray_preset_scene";
  std::filesystem::create_directories(dir);
  {
    std::ofstream f(dir + "/preset.json");
    f << R"([{"Name": "Ramp", "RGBPoints": [0, 0, 0, 0, 100, 1, 1, 1], "Points": [20, 0, 0.5, 0, 80, 0.8, 0.5, 0]}])";
  }
  const std::string json = sceneWith(R"("mode": "dvr")", R"(, "transferFunction": {"preset": "preset.json", "presetName": "Ramp"})");
  auto s = parseScene(json, dir);
  ASSERT_TRUE(s.ok()) << s.error().toString();
  ASSERT_EQ(s->transferFunction.opacity.size(), 2u);
  EXPECT_EQ(s->transferFunction.opacity[1].value, 80.0);
  EXPECT_FLOAT_EQ(s->transferFunction.opacity[1].alpha, 0.8f);
  ASSERT_EQ(s->transferFunction.colors.size(), 2u);
  auto missing = parseScene(sceneWith(R"("mode": "dvr")", R"(, "transferFunction": {"preset": "nope.json"})"), dir);
  ASSERT_FALSE(missing.ok());
  EXPECT_NE(missing.error().message.find("transferFunction.preset"), std::string::npos) << missing.error().message;
  EXPECT_NE(missing.error().message.find("nope.json"), std::string::npos) << missing.error().message;
  auto wrongName = parseScene(sceneWith(R"("mode": "dvr")", R"(, "transferFunction": {"preset": "preset.json", "presetName": "X"})"), dir);
  ASSERT_FALSE(wrongName.ok());
  EXPECT_NE(wrongName.error().message.find("no preset named 'X'"), std::string::npos) << wrongName.error().message;
}

// A server parses client scenes with SceneFiles::kNone: a preset given as a path is refused
// without opening it (the error does not tell whether the file exists); the same preset as
// content (the ParaView JSON inline) gives the same transfer function.
TEST(SceneModesTest, ServersTakePresetsAsContentNeverAsPaths) {
  const std::string dir = testing::TempDir() + "/brickray_preset_content";
  std::filesystem::create_directories(dir);
  const std::string preset = R"([{"Name": "Ramp", "RGBPoints": [0, 0, 0, 0, 100, 1, 1, 1], "Points": [20, 0, 0.5, 0, 80, 0.8, 0.5, 0]}])";
  std::ofstream(dir + "/preset.json") << preset;
  auto fromFile = parseScene(sceneWith(R"("mode": "dvr")", R"(, "transferFunction": {"preset": "preset.json"})"), dir);
  ASSERT_TRUE(fromFile.ok()) << fromFile.error().toString();
  auto inline_ = parseScene(sceneWith(R"("mode": "dvr")", R"(, "transferFunction": {"preset": )" + preset + "}"), "",
                            SceneFiles::kNone);
  ASSERT_TRUE(inline_.ok()) << inline_.error().toString();
  ASSERT_EQ(inline_->transferFunction.opacity.size(), fromFile->transferFunction.opacity.size());
  EXPECT_EQ(inline_->transferFunction.opacity[1].value, fromFile->transferFunction.opacity[1].value);
  ASSERT_EQ(inline_->transferFunction.colors.size(), fromFile->transferFunction.colors.size());
  for (const std::string& path : {dir + "/preset.json", std::string("/dev/zero"), std::string("/no/such/file")}) {
    auto refused = parseScene(sceneWith(R"("mode": "dvr")", R"(, "transferFunction": {"preset": ")" + path + "\"}"), "",
                              SceneFiles::kNone);
    ASSERT_FALSE(refused.ok()) << path;
    EXPECT_EQ(refused.error().code, ErrorCode::kPermissionDenied) << refused.error().toString();
    EXPECT_NE(refused.error().message.find("transferFunction.preset"), std::string::npos) << refused.error().message;
    EXPECT_EQ(refused.error().message.find(path), std::string::npos) << "the error repeats the path: " << refused.error().message;
  }
  auto badContent = parseScene(sceneWith(R"("mode": "dvr")", R"(, "transferFunction": {"preset": {"RGBPoints": [0, 2, 0, 0]}})"),
                               "", SceneFiles::kNone);
  ASSERT_FALSE(badContent.ok());
  EXPECT_NE(badContent.error().message.find("transferFunction.preset"), std::string::npos) << badContent.error().message;
}

}  // namespace
}  // namespace brickray

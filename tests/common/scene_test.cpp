#include "common/scene.h"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <string>

#include "common/image.h"
#include "tests/support/test_support.h"

namespace brickray {
namespace {

// Smallest valid scene; tests splice one change into it.
std::string minimalScene(const std::string& extraTop = "", const std::string& cameraExtra = "",
                         const std::string& isoExtra = "") {
  return R"({"volume": {"path": "v.raw"},
             "camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0])" +
         cameraExtra + R"(},
             "render": {"iso": {"values": [0.5])" +
         isoExtra + "}}" + extraTop + "}";
}

std::string replaced(std::string s, const std::string& from, const std::string& to) {
  const size_t pos = s.find(from);
  EXPECT_NE(pos, std::string::npos) << from;
  if (pos != std::string::npos) s.replace(pos, from.size(), to);
  return s;
}

std::string withIsoValues(const std::string& values) { return replaced(minimalScene(), "[0.5]", values); }

// Expects a parse failure whose message contains every fragment.
void expectError(const std::string& json, std::initializer_list<const char*> fragments,
                 ErrorCode code = ErrorCode::kInvalidArgument) {
  auto s = parseScene(json, "");
  ASSERT_FALSE(s.ok()) << json;
  EXPECT_EQ(s.error().code, code) << s.error().toString();
  for (const char* f : fragments)
    EXPECT_NE(s.error().message.find(f), std::string::npos)
        << "message '" << s.error().message << "' lacks '" << f << "'";
}

TEST(SceneTest, FullExampleWithEveryKey) {
  const std::string json = R"({
    "volume": {"path": "data/skull_256x256x256_uint8.raw", "timestep": 3, "dims": [256, 128, 64],
               "type": "uint16", "spacing": [1.0, 0.5, 2.0]},
    "camera": {"type": "perspective", "eye": [1, 2, 3], "lookAt": [4, 5, 6.5], "up": [0, 0, 1], "fovy": 30},
    "image": {"width": 640, "height": 480},
    "render": {"mode": "iso",
               "iso": {"values": [10, 80.5], "method": "cardano", "colors": [[1, 0, 0], [0, 0.5, 1]]},
               "shading": false},
    "background": [0.1, 0.2, 0.3, 0.5]
  })";
  auto r = parseScene(json, "/scenes");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  const Scene& s = *r;
  EXPECT_EQ(s.volumePath, "/scenes/data/skull_256x256x256_uint8.raw");
  EXPECT_EQ(s.timestep, 3);
  ASSERT_TRUE(s.import.dims);
  EXPECT_EQ(*s.import.dims, Vec3l(256, 128, 64));
  ASSERT_TRUE(s.import.type);
  EXPECT_EQ(*s.import.type, VoxelType::kUInt16);
  ASSERT_TRUE(s.import.spacing);
  EXPECT_EQ(*s.import.spacing, Vec3d(1.0, 0.5, 2.0));
  EXPECT_FALSE(s.import.timesteps);
  EXPECT_EQ(s.camera.type, CameraDesc::Type::kPerspective);
  EXPECT_EQ(s.camera.eye, Vec3d(1, 2, 3));
  EXPECT_EQ(s.camera.lookAt, Vec3d(4, 5, 6.5));
  EXPECT_EQ(s.camera.up, Vec3d(0, 0, 1));
  EXPECT_EQ(s.camera.fovy, 30.0);
  EXPECT_EQ(s.width, 640);
  EXPECT_EQ(s.height, 480);
  EXPECT_EQ(s.mode, RenderMode::kIso);
  ASSERT_EQ(s.iso.size(), 2u);
  EXPECT_EQ(s.iso[0].value, 10.0);
  EXPECT_EQ(s.iso[1].value, 80.5);
  EXPECT_EQ(s.iso[0].color, Vec3f(1, 0, 0));
  EXPECT_EQ(s.iso[1].color, Vec3f(0, 0.5f, 1));
  EXPECT_EQ(s.isoMethod, IsoMethod::kCardano);
  EXPECT_FALSE(s.shading);
  EXPECT_FLOAT_EQ(s.background[0], 0.1f);
  EXPECT_FLOAT_EQ(s.background[1], 0.2f);
  EXPECT_FLOAT_EQ(s.background[2], 0.3f);
  EXPECT_FLOAT_EQ(s.background[3], 0.5f);
}

TEST(SceneTest, OrthographicCamera) {
  auto r = parseScene(R"({"volume": {"path": "v.raw"},
      "camera": {"type": "orthographic", "eye": [0, 0, 5], "lookAt": [0, 0, 0], "height": 3.5},
      "render": {"iso": {"values": [1]}}})",
                      "");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->camera.type, CameraDesc::Type::kOrthographic);
  EXPECT_EQ(r->camera.height, 3.5);
}

TEST(SceneTest, Defaults) {
  auto r = parseScene(minimalScene(), "");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  const Scene& s = *r;
  EXPECT_EQ(s.volumePath, "v.raw");  // empty baseDir leaves it as is
  EXPECT_EQ(s.timestep, 0);
  EXPECT_FALSE(s.import.dims);
  EXPECT_FALSE(s.import.type);
  EXPECT_FALSE(s.import.spacing);
  EXPECT_EQ(s.camera.type, CameraDesc::Type::kPerspective);
  EXPECT_EQ(s.camera.up, Vec3d(0, 1, 0));
  EXPECT_EQ(s.camera.fovy, 45.0);
  EXPECT_EQ(s.width, 512);
  EXPECT_EQ(s.height, 512);
  EXPECT_EQ(s.mode, RenderMode::kIso);
  EXPECT_EQ(s.isoMethod, IsoMethod::kMarmitt);
  EXPECT_TRUE(s.shading);
  EXPECT_EQ(s.background[0], 0.0f);
  EXPECT_EQ(s.background[1], 0.0f);
  EXPECT_EQ(s.background[2], 0.0f);
  EXPECT_EQ(s.background[3], 1.0f);
}

TEST(SceneTest, PaletteColoursAreDistinctLinearAndStartIvory) {
  auto r = parseScene(withIsoValues("[1, 2, 3, 4, 5, 6]"), "");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  ASSERT_EQ(r->iso.size(), 6u);
  for (size_t i = 0; i < r->iso.size(); ++i) {
    const Vec3f c = r->iso[i].color;
    for (int k = 0; k < 3; ++k) {
      EXPECT_GE(c[k], 0.0f);
      EXPECT_LE(c[k], 1.0f);
    }
    for (size_t j = 0; j < i; ++j) EXPECT_NE(c, r->iso[j].color) << i << " vs " << j;
  }
  // Ivory: light, warm (r >= g >= b), nearly unsaturated.
  const Vec3f bone = r->iso[0].color;
  EXPECT_GT(bone.z, 0.5f);
  EXPECT_GE(bone.x, bone.y);
  EXPECT_GE(bone.y, bone.z);
}

TEST(SceneTest, BackgroundWithThreeValuesGetsOpaqueAlpha) {
  auto r = parseScene(minimalScene(R"(, "background": [0.25, 0.5, 1])"), "");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->background[0], 0.25f);
  EXPECT_EQ(r->background[1], 0.5f);
  EXPECT_EQ(r->background[2], 1.0f);
  EXPECT_EQ(r->background[3], 1.0f);
}

TEST(SceneTest, IntegralFloatAcceptedAsInteger) {
  auto r = parseScene(minimalScene(R"(, "image": {"width": 64.0, "height": 1})"), "");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->width, 64);
  EXPECT_EQ(r->height, 1);
}

TEST(SceneTest, RelativePathResolvedAgainstBaseDir) {
  const auto scene = [](const std::string& path) {
    return R"({"volume": {"path": ")" + path +
           R"("}, "camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]}, "render": {"iso": {"values": [0]}}})";
  };
  auto rel = parseScene(scene("vols/a.nrrd"), "/data/scenes");
  ASSERT_TRUE(rel.ok()) << rel.error().toString();
  EXPECT_EQ(rel->volumePath, "/data/scenes/vols/a.nrrd");
  auto up = parseScene(scene("../a.nrrd"), "/data/scenes/");
  ASSERT_TRUE(up.ok());
  EXPECT_EQ(up->volumePath, "/data/scenes/../a.nrrd");
  auto abs = parseScene(scene("/abs/a.nrrd"), "/data/scenes");
  ASSERT_TRUE(abs.ok());
  EXPECT_EQ(abs->volumePath, "/abs/a.nrrd");
}

TEST(SceneTest, LoadSceneResolvesAgainstTheFilesFolder) {
  const std::string dir = test::tempDir();
  const std::string file = dir + "/scene.json";
  std::ofstream(file) << minimalScene();
  auto r = loadScene(file);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->volumePath, dir + "/v.raw");
}

TEST(SceneTest, LoadSceneMissingFileNamesTheFile) {
  const std::string file = test::tempDir() + "/no_such_scene.json";
  auto r = loadScene(file);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().code, ErrorCode::kNotFound);
  EXPECT_NE(r.error().message.find(file), std::string::npos) << r.error().message;
}

TEST(SceneTest, LoadSceneParseErrorNamesFileAndKey) {
  const std::string file = test::tempDir() + "/bad.json";
  std::ofstream(file) << minimalScene(R"(, "image": {"width": "wide"})");
  auto r = loadScene(file);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error().message.find(file), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find("image.width"), std::string::npos) << r.error().message;
}

TEST(SceneErrorTest, UnknownTopLevelKey) {
  expectError(minimalScene(R"(, "lights": [])"),
              {"unknown key 'lights'", "known: volume, camera, image, render, transferFunction, surfaces, background"});
}

TEST(SceneErrorTest, UnknownNestedKey) {
  expectError(minimalScene("", "", R"(, "colour": [[1, 1, 1]])"),
              {"unknown key 'render.iso.colour' (known: values, method, tolerance, colors, opacities)"});
  expectError(minimalScene("", R"(, "fov": 30)"), {"unknown key 'camera.fov'"});
}

TEST(SceneErrorTest, DuplicateKeyNamesPath) {
  expectError(minimalScene("", R"(, "eye": [1, 2, 3])"), {"duplicate key 'camera.eye'"});
}

TEST(SceneErrorTest, WrongTypes) {
  expectError(withIsoValues(R"([1, "two"])"), {"render.iso.values[1]: expected a number, got string"});
  expectError(minimalScene(R"(, "image": {"width": "wide"})"), {"image.width: expected an integer, got string"});
  expectError(minimalScene(R"(, "image": {"width": 1.5})"), {"image.width: expected an integer"});
  expectError(minimalScene(R"(, "render2": 1)"), {"unknown key 'render2'"});
  expectError(minimalScene("", R"(, "up": [0, true, 0])"), {"camera.up[1]: expected a number, got boolean"});
  expectError(minimalScene("", R"(, "up": [0, 1])"), {"camera.up: expected an array of 3 numbers"});
  expectError(minimalScene("", "", R"(, "method": 3)"), {"render.iso.method: expected a string, got number"});
  expectError(R"({"volume": {"path": 7}, "camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]}})",
              {"volume.path: expected a string, got number"});
  expectError(R"({"volume": [], "camera": {}})", {"volume: expected an object, got array"});
  expectError("[1, 2]", {"expected an object, got array"});
  expectError(minimalScene(R"(, "background": "black")"), {"background: expected an array of 3 or 4 numbers"});
}

TEST(SceneErrorTest, ShadingMustBeBoolean) {
  expectError(replaced(minimalScene(), "[0.5]}", R"([0.5]}, "shading": 1)"),
              {"render.shading: expected a boolean, got number"});
}

TEST(SceneErrorTest, MissingRequired) {
  expectError(R"({"camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]}, "render": {"iso": {"values": [1]}}})",
              {"missing required key 'volume'"});
  expectError(R"({"volume": {}, "camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]}})",
              {"missing required key 'volume.path'"});
  expectError(R"({"volume": {"path": "v"}, "camera": {"eye": [0, 0, 5]}})", {"missing required key 'camera.lookAt'"});
  expectError(R"({"volume": {"path": "v"}, "camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]}})",
              {"missing required key 'render.iso.values'"});
  expectError(R"({"volume": {"path": "v"}, "camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]},
                  "render": {"iso": {"method": "neubauer"}}})",
              {"missing required key 'render.iso.values'"});
  expectError(R"({"volume": {"path": "v"}, "camera": {"type": "orthographic", "eye": [0, 0, 5], "lookAt": [0, 0, 0]},
                  "render": {"iso": {"values": [1]}}})",
              {"missing required key 'camera.height'"});
}

TEST(SceneErrorTest, OutOfRange) {
  expectError(minimalScene(R"(, "image": {"width": 0})"), {"image.width: must be in [1, 16384], got 0"});
  expectError(minimalScene(R"(, "image": {"height": 16385})"), {"image.height", "16385"});
  expectError(minimalScene(R"(, "background": [0, 0, 1.5])"), {"background[2]: must be in [0, 1]"});
  expectError(minimalScene(R"(, "background": [0, 0])"), {"background: expected an array of 3 or 4 numbers, got 2"});
  expectError(minimalScene("", R"(, "fovy": 180)"), {"camera.fovy", "(0, 180)"});
  expectError(minimalScene("", "", R"(, "colors": [[0, 0, -0.1]])"), {"render.iso.colors[0][2]: must be in [0, 1]"});
  expectError(withIsoValues("[]"), {"render.iso.values", "non-empty"});
  expectError(R"({"volume": {"path": "v", "timestep": -1}, "camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]},
                  "render": {"iso": {"values": [1]}}})",
              {"volume.timestep: must be in [0, "});
  expectError(R"({"volume": {"path": "v", "dims": [4, 0, 4]}, "camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]},
                  "render": {"iso": {"values": [1]}}})",
              {"volume.dims[1]"});
  expectError(R"({"volume": {"path": "v", "spacing": [1, 1, 0]}, "camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]},
                  "render": {"iso": {"values": [1]}}})",
              {"volume.spacing[2]: must be positive"});
  expectError(replaced(minimalScene(), "[0, 0, 5]", "[0, 0, 0]"), {"camera.lookAt must differ from camera.eye"});
  expectError(minimalScene("", R"(, "up": [0, 0, 2])"), {"camera.up"});
}

TEST(SceneErrorTest, BadEnumValues) {
  expectError(minimalScene("", "", R"(, "method": "newton")"), {"render.iso.method", "newton", "marmitt"});
  expectError(R"({"volume": {"path": "v", "type": "complex64"}, "camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]},
                  "render": {"iso": {"values": [1]}}})",
              {"volume.type"});
  expectError(minimalScene("", R"(, "type": "fisheye")"), {"camera.type", "fisheye"});
}

TEST(SceneErrorTest, RenderModes) {
  auto withMode = [](const std::string& mode) {
    return replaced(minimalScene(), R"("iso": {)", R"("mode": ")" + mode + R"(", "iso": {)");
  };
  ASSERT_TRUE(parseScene(withMode("iso"), "").ok());
  // Every mode of the design parses; what a mode needs is required by name.
  expectError(withMode("dvr"), {"missing required key 'transferFunction.opacity'", "render.mode 'dvr'"});
  expectError(withMode("xray"), {"missing required key 'render.xray.muScale'", "render.mode 'xray'"});
  expectError(withMode("slice"), {"missing required key 'render.slices'", "render.mode 'slice'"});
  for (const char* mode : {"mip", "minip"}) {
    auto s = parseScene(withMode(mode), "");
    ASSERT_TRUE(s.ok()) << mode << ": " << s.error().message;
    EXPECT_STREQ(renderModeName(s->mode), mode);
    EXPECT_FALSE(s->shading) << "shading defaults to off outside iso";
  }
  expectError(withMode("volumetric"), {"render.mode", "volumetric", "accepted: iso, dvr, mip, minip, xray, slice"});
}

TEST(SceneErrorTest, BadJsonGivesLineAndColumn) {
  expectError("{\n  \"volume\": {\"path\": \"v\",}\n}", {"invalid JSON", "line 2", "column"});
  expectError("", {"invalid JSON"});
}

TEST(SceneErrorTest, ColorsLengthMismatch) {
  expectError(minimalScene("", "", R"(, "colors": [[1, 0, 0], [0, 1, 0]])"),
              {"render.iso.colors: expected one colour per entry of render.iso.values (1), got 2"});
}

TEST(SceneErrorTest, CameraKeyForTheOtherType) {
  expectError(R"({"volume": {"path": "v"}, "camera": {"type": "orthographic", "eye": [0, 0, 5], "lookAt": [0, 0, 0],
                  "height": 2, "fovy": 40}, "render": {"iso": {"values": [1]}}})",
              {"camera.fovy", "orthographic"});
  expectError(minimalScene("", R"(, "height": 2)"), {"camera.height", "perspective"});
}

TEST(SceneTest, IsoMethodNamesRoundTrip) {
  for (IsoMethod m : {IsoMethod::kMarmitt, IsoMethod::kNeubauer, IsoMethod::kCardano}) {
    auto parsed = parseIsoMethod(isoMethodName(m));
    ASSERT_TRUE(parsed.ok());
    EXPECT_EQ(*parsed, m);
  }
  EXPECT_STREQ(isoMethodName(IsoMethod::kMarmitt), "marmitt");
  EXPECT_FALSE(parseIsoMethod("Marmitt").ok());
}

}  // namespace
// render.lod: mode, level, footprint, wait; defaults and every bad value named.
TEST(SceneTest, LevelOfDetailOptions) {
  auto d = parseScene(minimalScene(), "");
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->lod.mode, LodMode::kDefault);
  EXPECT_EQ(d->lod.footprint, 1.0);
  EXPECT_EQ(d->lod.wait, LodWait::kExact);
  auto lod = [](const std::string& body) {
    return replaced(minimalScene(), R"("render": {)", R"("render": {"lod": )" + body + ", ");
  };
  auto a = parseScene(lod(R"({"mode": "auto", "footprint": 2})"), "");
  ASSERT_TRUE(a.ok()) << a.error().toString();
  EXPECT_EQ(a->lod.mode, LodMode::kAuto);
  EXPECT_EQ(a->lod.footprint, 2.0);
  auto l = parseScene(lod(R"({"level": 2})"), "");
  ASSERT_TRUE(l.ok()) << l.error().toString();
  EXPECT_EQ(l->lod.mode, LodMode::kLevel);
  EXPECT_EQ(l->lod.level, 2);
  auto f = parseScene(lod(R"({"mode": "full", "wait": "exact"})"), "");
  ASSERT_TRUE(f.ok()) << f.error().toString();
  EXPECT_EQ(f->lod.mode, LodMode::kFull);
  expectError(lod(R"({"mode": "fast"})"), {"render.lod.mode", "fast"});
  expectError(lod(R"({"mode": "level"})"), {"render.lod.level"});
  expectError(lod(R"({"level": 1.5})"), {"render.lod.level", "integer"});
  expectError(lod(R"({"mode": "full", "level": 1})"), {"render.lod.level", "'level'"});
  expectError(lod(R"({"footprint": 0})"), {"render.lod.footprint"});
  expectError(lod(R"({"footprint": 100})"), {"render.lod.footprint"});
  auto r = parseScene(lod(R"({"wait": "resident"})"), "");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->lod.wait, LodWait::kResident);
  expectError(lod(R"({"wait": "soon"})"), {"render.lod.wait", "soon", "exact, resident"});
  expectError(lod(R"({"speed": 1})"), {"render.lod", "speed"});
}

}  // namespace brickray

namespace brickray {
namespace {

// render.filter, render.gradient, render.iso.tolerance, render.quality: the knobs of the
// accurate end and the error budget.
TEST(SceneTest, FilterGradientToleranceAndQualityTarget) {
  auto d = parseScene(minimalScene(), "");
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->filter, FilterMode::kTrilinear);
  EXPECT_EQ(d->gradient, GradientMode::kCell);
  EXPECT_EQ(d->isoTolerance, 1e-5);
  EXPECT_FALSE(d->quality.given());
  const std::string s = replaced(minimalScene("", "", R"(, "tolerance": 0.01)"), R"("render": {)",
                                 R"("render": {"filter": "tricubic-prefiltered", "gradient": "central",
                                    "quality": {"target": {"depthError": 0.05}}, )");
  auto r = parseScene(s, "");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(r->filter, FilterMode::kTricubicPrefiltered);
  EXPECT_EQ(r->gradient, GradientMode::kCentral);
  EXPECT_EQ(r->isoTolerance, 0.01);
  EXPECT_EQ(r->quality.metric, QualityTarget::Metric::kDepthError);
  EXPECT_EQ(r->quality.value, 0.05);
  EXPECT_STREQ(filterModeName(FilterMode::kTricubic), "tricubic");
  EXPECT_STREQ(gradientModeName(GradientMode::kFilter), "filter");
}

TEST(SceneErrorTest, FilterGradientToleranceAndQualityTargetErrors) {
  auto inRender = [](const std::string& keys) { return replaced(minimalScene(), R"("render": {)", "\"render\": {" + keys + ", "); };
  expectError(inRender(R"("filter": "cubic")"), {"render.filter: unknown filter 'cubic'", "tricubic-prefiltered"});
  expectError(inRender(R"("gradient": "sobel")"), {"render.gradient: unknown gradient 'sobel'", "central"});
  expectError(minimalScene("", "", R"(, "tolerance": 0)"), {"render.iso.tolerance"});
  expectError(minimalScene("", "", R"(, "tolerance": 0.6)"), {"render.iso.tolerance"});
  expectError(inRender(R"("quality": {})"), {"render.quality", "target"});
  expectError(inRender(R"("quality": {"target": {}})"), {"render.quality.target: needs psnr (dB) or depthError"});
  expectError(inRender(R"("quality": {"target": {"psnr": 40, "depthError": 0.1}})"), {"not both"});
  expectError(inRender(R"("quality": {"target": {"ssim": 0.9}})"), {"unknown key 'render.quality.target.ssim'"});
  expectError(inRender(R"("quality": {"target": {"psnr": 0}})"), {"render.quality.target.psnr"});
  expectError(replaced(inRender(R"("quality": {"target": {"depthError": 0.1}})"), R"("iso": {)",
                       R"("mode": "dvr", "iso": {)"),
              {"depthError applies to render.mode 'iso' only"});
}

}  // namespace
}  // namespace brickray

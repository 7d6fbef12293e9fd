// SessionScene: merge patches and view changes against the master's datasets and limits.
#include "master/session.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace brickray::master {
namespace {

using json = nlohmann::json;

// 1 time step; the first dataset, so it is also the only one in single-dataset tests.
DatasetDesc embryo() { return DatasetDesc{"embryo", "/data/embryo.zarr", {256, 256, 256}, 1, "uint8"}; }
// 5 time steps.
DatasetDesc cells() { return DatasetDesc{"cells", "/data/cells.zarr", {64, 32, 16}, 5, "float32"}; }

SessionScene twoDatasets(SessionLimits limits = {}) { return SessionScene({embryo(), cells()}, limits); }

// A complete scene, as a client sends it the first time; volume.path is the client's own.
const char* kScene = R"({
  "volume": {"path": "../my/local/copy.nhdr"},
  "camera": {"eye": [400, -110, 330], "lookAt": [127.5, 127.5, 120], "up": [0, 0, 1], "fovy": 30},
  "image": {"width": 64, "height": 48},
  "render": {"mode": "iso", "iso": {"values": [40], "method": "cardano"}},
  "background": [0.1, 0.2, 0.3]
})";

json sceneOf(const SessionScene& s) { return json::parse(s.sceneJson()); }

// Everything a rejected change must leave as it was.
struct Snapshot {
  uint64_t version;
  bool hasScene;
  std::string json;
  int width, height;
  int64_t timestep;
  Vec3d eye, lookAt, up;
  double fovy;
  std::string volumePath;
  std::string dataset;

  explicit Snapshot(const SessionScene& s)
      : version(s.version()),
        hasScene(s.hasScene()),
        json(s.sceneJson()),
        width(s.scene().width),
        height(s.scene().height),
        timestep(s.scene().timestep),
        eye(s.scene().camera.eye),
        lookAt(s.scene().camera.lookAt),
        up(s.scene().camera.up),
        fovy(s.scene().camera.fovy),
        volumePath(s.scene().volumePath),
        dataset(s.hasScene() ? s.dataset().name : "") {}

  void expectSame(const SessionScene& s) const {
    const Snapshot now(s);
    EXPECT_EQ(now.version, version);
    EXPECT_EQ(now.hasScene, hasScene);
    EXPECT_EQ(now.json, json);
    EXPECT_EQ(now.width, width);
    EXPECT_EQ(now.height, height);
    EXPECT_EQ(now.timestep, timestep);
    EXPECT_EQ(now.eye, eye);
    EXPECT_EQ(now.lookAt, lookAt);
    EXPECT_EQ(now.up, up);
    EXPECT_EQ(now.fovy, fovy);
    EXPECT_EQ(now.volumePath, volumePath);
    EXPECT_EQ(now.dataset, dataset);
  }
};

// Expects INVALID_ARGUMENT whose message starts with `field` (and contains every fragment), and
// the session as it was before the change.
void expectRejected(const Result<uint64_t>& r, const std::string& field, const Snapshot& before,
                    const SessionScene& s, std::initializer_list<const char*> fragments = {}) {
  ASSERT_FALSE(r.ok()) << "accepted as version " << *r << ", expected an error naming '" << field << "'";
  EXPECT_EQ(r.error().code, ErrorCode::kInvalidArgument) << r.error().toString();
  EXPECT_EQ(r.error().message.rfind(field, 0), 0u)
      << "message '" << r.error().message << "' does not start with '" << field << "'";
  for (const char* f : fragments)
    EXPECT_NE(r.error().message.find(f), std::string::npos)
        << "message '" << r.error().message << "' lacks '" << f << "'";
  before.expectSame(s);
}

// A session holding kScene on `dataset`, at version 1.
void start(SessionScene& s, const std::string& dataset = "embryo") {
  auto r = s.applyPatch(dataset, kScene);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  ASSERT_EQ(*r, 1u);
}

// ---------------------------------------------------------------------------------------------
// datasetName

TEST(DatasetName, StripsFoldersTrailingSlashesAndZarr) {
  EXPECT_EQ(datasetName("/a/b/embryo.zarr/"), "embryo");
  EXPECT_EQ(datasetName("/a/b/embryo.zarr"), "embryo");
  EXPECT_EQ(datasetName("embryo.zarr"), "embryo");
  EXPECT_EQ(datasetName("rel/cells.zarr//"), "cells");
  EXPECT_EQ(datasetName("x"), "x");
  EXPECT_EQ(datasetName("/data/plain"), "plain");
  EXPECT_EQ(datasetName("a.zarr.bak"), "a.zarr.bak");
  EXPECT_EQ(datasetName(".zarr"), ".zarr");  // nothing would be left of the name
}

// The root has no name, but asking must return. Run in a child process with an alarm, so a
// loop that never ends fails this test instead of hanging the binary.
TEST(DatasetNameDeathTest, RootPathReturns) {
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  EXPECT_EXIT(
      {
        alarm(2);
        const std::string name = datasetName("/");
        _exit(name.size() < 2 ? 0 : 1);
      },
      ::testing::ExitedWithCode(0), "");
}

// ---------------------------------------------------------------------------------------------
// Which dataset

TEST(SessionScene, StartsWithoutAScene) {
  SessionScene s = twoDatasets();
  EXPECT_FALSE(s.hasScene());
  EXPECT_EQ(s.version(), 0u);
  EXPECT_EQ(s.sceneJson(), "{}");
}

TEST(SessionScene, FirstPatchMustNameADatasetWhenSeveralAreServed) {
  SessionScene s = twoDatasets();
  const Snapshot before(s);
  expectRejected(s.applyPatch("", kScene), "dataset", before, s, {"2"});
}

TEST(SessionScene, FirstPatchMayOmitTheDatasetWhenOnlyOneIsServed) {
  SessionScene s({cells()}, SessionLimits{});
  auto r = s.applyPatch("", kScene);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(*r, 1u);
  EXPECT_TRUE(s.hasScene());
  EXPECT_EQ(s.dataset().name, "cells");
  EXPECT_EQ(s.scene().volumePath, "/data/cells.zarr");
}

TEST(SessionScene, UnknownDatasetIsNamedWithTheServedNames) {
  SessionScene s = twoDatasets();
  const Snapshot before(s);
  expectRejected(s.applyPatch("skull", kScene), "dataset", before, s, {"'skull'", "embryo", "cells"});

  start(s);
  const Snapshot started(s);
  expectRejected(s.applyPatch("skull", R"({"image": {"width": 32}})"), "dataset", started, s,
                 {"'skull'", "embryo, cells"});
}

TEST(SessionScene, AnEmptyDatasetKeepsTheCurrentOneAndANamedOneSwitches) {
  SessionScene s = twoDatasets();
  start(s, "cells");
  EXPECT_EQ(s.dataset().name, "cells");

  ASSERT_TRUE(s.applyPatch("", R"({"image": {"width": 32}})").ok());
  EXPECT_EQ(s.dataset().name, "cells");
  EXPECT_EQ(s.scene().volumePath, "/data/cells.zarr");

  auto r = s.applyPatch("embryo", "{}");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(s.dataset().name, "embryo");
  EXPECT_EQ(s.scene().volumePath, "/data/embryo.zarr");
  EXPECT_EQ(sceneOf(s)["volume"]["path"], "/data/embryo.zarr");
  EXPECT_EQ(s.scene().width, 32);  // the scene stays
}

TEST(SessionScene, ARejectedFirstPatchDoesNotChooseTheDataset) {
  SessionScene s = twoDatasets();
  const Snapshot before(s);
  expectRejected(s.applyPatch("cells", R"({"volume": {}})"), "missing required key 'camera'", before, s);
  // Still no dataset: an unnamed one is refused as before.
  expectRejected(s.applyPatch("", kScene), "dataset", before, s);
}

TEST(SessionScene, ARejectedSwitchKeepsTheDataset) {
  SessionScene s = twoDatasets();
  start(s, "embryo");
  const Snapshot before(s);
  expectRejected(s.applyPatch("cells", R"({"image": {"width": 0}})"), "image.width", before, s);
  EXPECT_EQ(s.dataset().name, "embryo");
  // Time step 3 exists in cells but not in embryo, which is still the dataset.
  expectRejected(s.applyPatch("", R"({"volume": {"timestep": 3}})"), "volume.timestep", before, s, {"'embryo'"});
}

// An error budget needs the dataset's quality model (tests/integration/quality_cluster_test.cpp
// renders with one): without it the session is refused in plain words, naming the dataset and
// not the store, rather than render the scene's settings as if they met the target.
TEST(SessionScene, AQualityTargetWithoutAModelIsRefusedNotIgnored) {
  SessionScene s = twoDatasets();
  start(s, "embryo");
  const Snapshot before(s);
  expectRejected(s.applyPatch("", R"({"render": {"quality": {"target": {"psnr": 40}}}})"), "render.quality.target",
                 before, s, {"dataset 'embryo' has no quality model for this scene", "brickray study"});
}

TEST(SessionScene, SwitchingToADatasetWithFewerTimeStepsChecksTheTimeStep) {
  SessionScene s = twoDatasets();
  start(s, "cells");
  ASSERT_TRUE(s.applyPatch("", R"({"volume": {"timestep": 3}})").ok());
  const Snapshot before(s);
  expectRejected(s.applyPatch("embryo", "{}"), "volume.timestep", before, s, {"3", "'embryo'", "1 time step"});
  EXPECT_EQ(s.dataset().name, "cells");
}

// ---------------------------------------------------------------------------------------------
// Merge patches (RFC 7386)

TEST(SessionScene, FirstPatchIsTheWholeScene) {
  SessionScene s = twoDatasets();
  start(s);
  EXPECT_TRUE(s.hasScene());
  const Scene& sc = s.scene();
  EXPECT_EQ(sc.width, 64);
  EXPECT_EQ(sc.height, 48);
  EXPECT_EQ(sc.camera.eye, Vec3d(400, -110, 330));
  EXPECT_EQ(sc.camera.lookAt, Vec3d(127.5, 127.5, 120));
  EXPECT_EQ(sc.camera.up, Vec3d(0, 0, 1));
  EXPECT_EQ(sc.camera.fovy, 30.0);
  EXPECT_EQ(sc.mode, RenderMode::kIso);
  ASSERT_EQ(sc.iso.size(), 1u);
  EXPECT_EQ(sc.iso[0].value, 40.0);
  EXPECT_EQ(sc.isoMethod, IsoMethod::kCardano);
  EXPECT_FLOAT_EQ(sc.background[1], 0.2f);

  json expected = json::parse(kScene);
  expected["volume"]["path"] = "/data/embryo.zarr";
  EXPECT_EQ(sceneOf(s), expected) << s.sceneJson();
}

TEST(SessionScene, ALaterPatchChangesOnlyWhatItNames) {
  SessionScene s = twoDatasets();
  start(s);
  const json before = sceneOf(s);

  auto r = s.applyPatch("", R"({"image": {"width": 100}, "camera": {"fovy": 50}})");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  json expected = before;
  expected["image"]["width"] = 100;
  expected["camera"]["fovy"] = 50;
  EXPECT_EQ(sceneOf(s), expected) << s.sceneJson();
  EXPECT_EQ(s.scene().width, 100);
  EXPECT_EQ(s.scene().height, 48);
  EXPECT_EQ(s.scene().camera.fovy, 50.0);
  EXPECT_EQ(s.scene().camera.eye, Vec3d(400, -110, 330));
  EXPECT_EQ(s.scene().isoMethod, IsoMethod::kCardano);
  ASSERT_EQ(s.scene().iso.size(), 1u);
}

TEST(SessionScene, APatchReplacesArraysWhole) {
  SessionScene s = twoDatasets();
  start(s);
  ASSERT_TRUE(s.applyPatch("", R"({"render": {"iso": {"values": [10, 20, 30]}}})").ok());
  ASSERT_EQ(s.scene().iso.size(), 3u);
  EXPECT_EQ(s.scene().iso[2].value, 30.0);
  EXPECT_EQ(s.scene().isoMethod, IsoMethod::kCardano);  // its sibling stays
  EXPECT_EQ(sceneOf(s)["render"]["iso"]["values"], json::parse("[10, 20, 30]"));
}

TEST(SessionScene, NullRemovesAKey) {
  SessionScene s = twoDatasets();
  start(s);
  auto r = s.applyPatch("", R"({"background": null, "render": {"iso": {"method": null}}, "camera": {"up": null}})");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  const json j = sceneOf(s);
  EXPECT_FALSE(j.contains("background")) << s.sceneJson();
  EXPECT_FALSE(j["render"]["iso"].contains("method")) << s.sceneJson();
  EXPECT_FALSE(j["camera"].contains("up")) << s.sceneJson();
  EXPECT_TRUE(j["camera"].contains("eye"));
  // The defaults come back.
  EXPECT_EQ(s.scene().background[0], 0.0f);
  EXPECT_EQ(s.scene().background[3], 1.0f);
  EXPECT_EQ(s.scene().isoMethod, IsoMethod::kMarmitt);
  EXPECT_EQ(s.scene().camera.up, Vec3d(0, 1, 0));
  EXPECT_EQ(s.scene().camera.fovy, 30.0);
}

TEST(SessionScene, RemovingARequiredKeyIsRejected) {
  SessionScene s = twoDatasets();
  start(s);
  const Snapshot before(s);
  expectRejected(s.applyPatch("", R"({"camera": {"eye": null}})"), "missing required key 'camera.eye'", before, s);
}

TEST(SessionScene, VolumePathIsAlwaysTheDatasetStore) {
  SessionScene s = twoDatasets();
  // A first patch without any volume block.
  auto r = s.applyPatch("cells", R"({"camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]},
                                     "render": {"iso": {"values": [1]}}})");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(sceneOf(s)["volume"]["path"], "/data/cells.zarr");
  EXPECT_EQ(s.scene().volumePath, "/data/cells.zarr");

  // The client's own path is overwritten.
  ASSERT_TRUE(s.applyPatch("", R"({"volume": {"path": "/etc/passwd"}})").ok());
  EXPECT_EQ(sceneOf(s)["volume"]["path"], "/data/cells.zarr");
  EXPECT_EQ(s.scene().volumePath, "/data/cells.zarr");

  // Removing it, or the whole volume block, brings it back.
  ASSERT_TRUE(s.applyPatch("", R"({"volume": {"path": null}})").ok());
  EXPECT_EQ(sceneOf(s)["volume"]["path"], "/data/cells.zarr");
  ASSERT_TRUE(s.applyPatch("", R"({"volume": {"timestep": 2}})").ok());
  ASSERT_TRUE(s.applyPatch("", R"({"volume": null})").ok());
  EXPECT_EQ(sceneOf(s)["volume"], json::parse(R"({"path": "/data/cells.zarr"})")) << s.sceneJson();
  EXPECT_EQ(s.scene().timestep, 0);

  // A volume that is not an object becomes one.
  ASSERT_TRUE(s.applyPatch("", R"({"volume": "somewhere.raw"})").ok());
  EXPECT_EQ(sceneOf(s)["volume"]["path"], "/data/cells.zarr");
}

// ---------------------------------------------------------------------------------------------
// Versions

TEST(SessionScene, VersionsIncreaseByOnePerAcceptedChange) {
  SessionScene s = twoDatasets();
  uint64_t expected = 0;
  auto accept = [&](Result<uint64_t> r) {
    ASSERT_TRUE(r.ok()) << r.error().toString();
    EXPECT_EQ(*r, ++expected);
    EXPECT_EQ(s.version(), expected);
  };
  accept(s.applyPatch("cells", kScene));
  accept(s.applyPatch("", R"({"image": {"height": 40}})"));
  accept(s.applyPatch("", "{}"));  // an accepted change, even if it changes nothing
  ViewChange v;
  v.eye = Vec3d(1, 2, 3);
  accept(s.applyView(v));
  EXPECT_FALSE(s.applyPatch("", "{").ok());
  EXPECT_FALSE(s.applyView(ViewChange{{}, {}, {}, -1.0, {}, {}}).ok());
  EXPECT_EQ(s.version(), expected);
  accept(s.applyView(ViewChange{}));
  accept(s.applyPatch("embryo", "{}"));
  EXPECT_EQ(s.version(), 6u);
}

// ---------------------------------------------------------------------------------------------
// Rejected patches: INVALID_ARGUMENT naming the field, nothing changes

struct BadPatch {
  const char* name;
  const char* patch;
  const char* field;  // what the message starts with
};

class SessionBadPatch : public ::testing::TestWithParam<BadPatch> {};

TEST_P(SessionBadPatch, IsRejectedNamingTheFieldAndChangesNothing) {
  SessionScene s = twoDatasets(SessionLimits{100 * 100});
  start(s, "cells");
  ASSERT_TRUE(s.applyPatch("", R"({"volume": {"timestep": 2}})").ok());
  const Snapshot before(s);
  expectRejected(s.applyPatch("", GetParam().patch), GetParam().field, before, s);
  // The session still takes good changes afterwards, from where it was.
  auto r = s.applyPatch("", R"({"image": {"height": 20}})");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(*r, before.version + 1);
  EXPECT_EQ(s.scene().timestep, 2);
  EXPECT_EQ(s.scene().width, 64);
}

INSTANTIATE_TEST_SUITE_P(
    Patches, SessionBadPatch,
    ::testing::Values(BadPatch{"NotJson", R"({"image": {"width": 32})", "patch"},
                      BadPatch{"Empty", "", "patch"},
                      BadPatch{"Array", "[1, 2]", "patch"},
                      BadPatch{"Number", "42", "patch"},
                      BadPatch{"String", R"("scene")", "patch"},
                      BadPatch{"Null", "null", "patch"},
                      BadPatch{"WidthZero", R"({"image": {"width": 0}})", "image.width"},
                      BadPatch{"HeightNegative", R"({"image": {"height": -4}})", "image.height"},
                      BadPatch{"WidthNotInteger", R"({"image": {"width": 10.5}})", "image.width"},
                      BadPatch{"OverPixelLimit", R"({"image": {"width": 101, "height": 100}})",
                               "image.width x image.height"},
                      BadPatch{"TimestepBeyondDataset", R"({"volume": {"timestep": 5}})", "volume.timestep"},
                      BadPatch{"TimestepNegative", R"({"volume": {"timestep": -1}})", "volume.timestep"},
                      BadPatch{"DvrStepZero", R"({"render": {"dvr": {"step": 0}}})", "render.dvr.step"},
                      BadPatch{"DvrStepNegative", R"({"render": {"dvr": {"step": -0.5}}})", "render.dvr.step"},
                      BadPatch{"EyeIsLookAt", R"({"camera": {"eye": [127.5, 127.5, 120]}})", "camera"},
                      BadPatch{"UpAlongView", R"({"camera": {"eye": [0, 0, 5], "lookAt": [0, 0, 0]}})", "camera"},
                      BadPatch{"FovyOutOfRange", R"({"camera": {"fovy": 180}})", "camera.fovy"},
                      BadPatch{"UnknownKey", R"({"image": {"depth": 3}})", "unknown key 'image.depth'"},
                      BadPatch{"UnknownMode", R"({"render": {"mode": "phong"}})", "render.mode"},
                      BadPatch{"DvrWithoutOpacity", R"({"render": {"mode": "dvr"}})",
                               "missing required key 'transferFunction.opacity'"}),
    [](const ::testing::TestParamInfo<BadPatch>& info) { return std::string(info.param.name); });

TEST(SessionScene, ThePixelLimitIsInclusiveAndNamedInTheMessage) {
  SessionScene s = twoDatasets(SessionLimits{100 * 100});
  start(s);
  auto r = s.applyPatch("", R"({"image": {"width": 100, "height": 100}})");
  ASSERT_TRUE(r.ok()) << r.error().toString();
  const Snapshot before(s);
  expectRejected(s.applyPatch("", R"({"image": {"width": 200, "height": 51}})"), "image.width x image.height",
                 before, s, {"200x51", "10200", "10000"});
}

TEST(SessionScene, TheLastTimeStepOfTheDatasetIsAccepted) {
  SessionScene s = twoDatasets();
  start(s, "cells");
  ASSERT_TRUE(s.applyPatch("", R"({"volume": {"timestep": 4}})").ok());
  EXPECT_EQ(s.scene().timestep, 4);
  const Snapshot before(s);
  expectRejected(s.applyPatch("", R"({"volume": {"timestep": 5}})"), "volume.timestep", before, s,
                 {"5", "'cells'", "5 time step"});
}

TEST(SessionScene, ABadFirstPatchLeavesNoScene) {
  SessionScene s = twoDatasets();
  const Snapshot before(s);
  expectRejected(s.applyPatch("embryo", R"({"camera": {"eye": [1, 1, 1], "lookAt": [1, 1, 1]},
                                          "render": {"iso": {"values": [1]}}})"),
                 "camera", before, s);
  EXPECT_FALSE(s.hasScene());
  EXPECT_EQ(s.sceneJson(), "{}");
}

// ---------------------------------------------------------------------------------------------
// View changes

TEST(SessionView, NeedsASceneFirst) {
  SessionScene s = twoDatasets();
  const Snapshot before(s);
  ViewChange v;
  v.eye = Vec3d(1, 2, 3);
  expectRejected(s.applyView(v), "view", before, s);
  EXPECT_FALSE(s.hasScene());
}

TEST(SessionView, AGoodViewChangesOnlyTheCameraAndTimeStep) {
  SessionScene s = twoDatasets();
  start(s, "cells");
  const json before = sceneOf(s);

  ViewChange v;
  v.eye = Vec3d(10, 20, 30);
  v.lookAt = Vec3d(1, 2, 3.5);
  v.up = Vec3d(0, 1, 0);
  v.fovy = 60.0;
  v.timestep = 4;
  auto r = s.applyView(v);
  ASSERT_TRUE(r.ok()) << r.error().toString();
  EXPECT_EQ(*r, 2u);

  json expected = before;
  expected["camera"]["eye"] = {10.0, 20.0, 30.0};
  expected["camera"]["lookAt"] = {1.0, 2.0, 3.5};
  expected["camera"]["up"] = {0.0, 1.0, 0.0};
  expected["camera"]["fovy"] = 60.0;
  expected["volume"]["timestep"] = 4;
  EXPECT_EQ(sceneOf(s), expected) << s.sceneJson();

  const Scene& sc = s.scene();
  EXPECT_EQ(sc.camera.eye, Vec3d(10, 20, 30));
  EXPECT_EQ(sc.camera.lookAt, Vec3d(1, 2, 3.5));
  EXPECT_EQ(sc.camera.up, Vec3d(0, 1, 0));
  EXPECT_EQ(sc.camera.fovy, 60.0);
  EXPECT_EQ(sc.timestep, 4);
  EXPECT_EQ(sc.width, 64);
  EXPECT_EQ(sc.height, 48);
  EXPECT_EQ(sc.volumePath, "/data/cells.zarr");
  EXPECT_EQ(sc.isoMethod, IsoMethod::kCardano);
}

TEST(SessionView, UnsetFieldsKeepTheirValues) {
  SessionScene s = twoDatasets();
  start(s, "cells");
  ASSERT_TRUE(s.applyPatch("", R"({"volume": {"timestep": 3}})").ok());
  ViewChange v;
  v.eye = Vec3d(-50, 0, 0);
  ASSERT_TRUE(s.applyView(v).ok());
  EXPECT_EQ(s.scene().camera.eye, Vec3d(-50, 0, 0));
  EXPECT_EQ(s.scene().camera.lookAt, Vec3d(127.5, 127.5, 120));
  EXPECT_EQ(s.scene().camera.up, Vec3d(0, 0, 1));
  EXPECT_EQ(s.scene().camera.fovy, 30.0);
  EXPECT_EQ(s.scene().timestep, 3);

  // A later patch starts from the view.
  ASSERT_TRUE(s.applyPatch("", R"({"image": {"width": 16}})").ok());
  EXPECT_EQ(s.scene().camera.eye, Vec3d(-50, 0, 0));
  EXPECT_EQ(s.scene().timestep, 3);
}

TEST(SessionView, OrthographicHeight) {
  SessionScene s = twoDatasets();
  start(s);
  ASSERT_TRUE(s.applyPatch("", R"({"camera": {"type": "orthographic", "fovy": null, "height": 100}})").ok());
  ViewChange v;
  v.height = 250.0;
  ASSERT_TRUE(s.applyView(v).ok());
  EXPECT_EQ(s.scene().camera.type, CameraDesc::Type::kOrthographic);
  EXPECT_EQ(s.scene().camera.height, 250.0);
}

struct BadView {
  const char* name;
  ViewChange view;
  const char* field;
};

ViewChange eyeView(Vec3d eye) {
  ViewChange v;
  v.eye = eye;
  return v;
}
ViewChange lookAtView(Vec3d p) {
  ViewChange v;
  v.lookAt = p;
  return v;
}
ViewChange upView(Vec3d u) {
  ViewChange v;
  v.up = u;
  return v;
}
ViewChange fovyView(double f) {
  ViewChange v;
  v.fovy = f;
  return v;
}
ViewChange heightView(double h) {
  ViewChange v;
  v.height = h;
  return v;
}
ViewChange timestepView(int64_t t) {
  ViewChange v;
  v.timestep = t;
  return v;
}

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

class SessionBadView : public ::testing::TestWithParam<BadView> {};

TEST_P(SessionBadView, IsRejectedNamingTheFieldAndChangesNothing) {
  SessionScene s = twoDatasets();
  start(s, "cells");
  const Snapshot before(s);
  expectRejected(s.applyView(GetParam().view), GetParam().field, before, s);
}

INSTANTIATE_TEST_SUITE_P(
    Views, SessionBadView,
    ::testing::Values(BadView{"EyeNaN", eyeView({kNaN, 0, 0}), "view.eye"},
                      BadView{"EyeInf", eyeView({0, kInf, 0}), "view.eye"},
                      BadView{"LookAtNaN", lookAtView({0, 0, kNaN}), "view.lookAt"},
                      BadView{"LookAtMinusInf", lookAtView({-kInf, 0, 0}), "view.lookAt"},
                      BadView{"UpNaN", upView({kNaN, kNaN, kNaN}), "view.up"},
                      BadView{"UpInf", upView({0, 0, kInf}), "view.up"},
                      BadView{"FovyZero", fovyView(0.0), "view.fovy"},
                      BadView{"FovyNegative", fovyView(-10.0), "view.fovy"},
                      BadView{"Fovy180", fovyView(180.0), "view.fovy"},
                      BadView{"Fovy200", fovyView(200.0), "view.fovy"},
                      BadView{"FovyNaN", fovyView(kNaN), "view.fovy"},
                      BadView{"HeightZero", heightView(0.0), "view.height"},
                      BadView{"HeightInf", heightView(kInf), "view.height"},
                      BadView{"TimestepNegative", timestepView(-1), "view.timestep"},
                      BadView{"TimestepBeyondDataset", timestepView(5), "volume.timestep"},
                      BadView{"EyeIsLookAt", eyeView({127.5, 127.5, 120}), "camera"},
                      BadView{"UpAlongView", upView({272.5, -237.5, 210}), "camera"}),
    [](const ::testing::TestParamInfo<BadView>& info) { return std::string(info.param.name); });

// A bad field is refused even when the other fields of the view are good: nothing is half-applied.
TEST(SessionView, AViewWithOneBadFieldAppliesNone) {
  SessionScene s = twoDatasets();
  start(s, "cells");
  const Snapshot before(s);
  ViewChange v;
  v.eye = Vec3d(1, 2, 3);
  v.timestep = 2;
  v.fovy = 0.0;
  expectRejected(s.applyView(v), "view.fovy", before, s);
  EXPECT_EQ(s.scene().camera.eye, Vec3d(400, -110, 330));
  EXPECT_EQ(s.scene().timestep, 0);
}

TEST(SessionView, FovyJustInsideTheRangeIsAccepted) {
  SessionScene s = twoDatasets();
  start(s);
  ASSERT_TRUE(s.applyView(fovyView(179.5)).ok());
  EXPECT_EQ(s.scene().camera.fovy, 179.5);
  ASSERT_TRUE(s.applyView(fovyView(0.5)).ok());
  EXPECT_EQ(s.scene().camera.fovy, 0.5);
}

}  // namespace
}  // namespace brickray::master

namespace brickray::master {
namespace {

// A client's patch nested 100 000 levels deep (200 KB, inside gRPC's 4 MB message limit):
// merging and copying it recursed once per level and overflowed the master's stack. It is
// refused, naming the patch, and the scene stays as it was.
TEST(SessionScene, ADeeplyNestedPatchIsRefusedAndChangesNothing) {
  SessionScene s = twoDatasets();
  ASSERT_TRUE(s.applyPatch("embryo", kScene).ok());
  const Snapshot before(s);
  const std::string deep = std::string(100000, '[') + std::string(100000, ']');
  auto v = s.applyPatch("", R"({"background": )" + deep + "}");
  ASSERT_FALSE(v.ok());
  EXPECT_EQ(v.error().code, ErrorCode::kInvalidArgument);
  EXPECT_NE(v.error().message.find("patch: nested deeper than 64 levels"), std::string::npos) << v.error().message;
  EXPECT_EQ(s.version(), before.version);
  EXPECT_EQ(s.sceneJson(), before.json);
  // Not JSON at all still says where.
  auto bad = s.applyPatch("", "{\"image\": ");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.error().message.find("patch: not JSON"), std::string::npos) << bad.error().message;
}

}  // namespace
}  // namespace brickray::master

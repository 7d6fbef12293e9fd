// brickray study (worker/study): the knobs each mode sweeps, the settings they make, the
// reference, real studies on procedural volumes with known answers, the files a study writes,
// and error-budgeted rendering's model and choice (held-out views meet the target).
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>

#include "common/camera.h"
#include "common/image_io.h"
#include "common/procedural.h"
#include "common/scene.h"
#include "tests/support/test_support.h"
#include "worker/render/open_source.h"
#include "worker/render/renderer.h"
#include "worker/study/metrics.h"
#include "worker/study/quality.h"
#include "worker/study/report.h"
#include "worker/study/study.h"

namespace brickray::study {
namespace {

using json = nlohmann::json;
namespace fs = std::filesystem;

Scene parsed(const json& j) {
  auto s = parseScene(j.dump(), "");
  EXPECT_TRUE(s.ok()) << (s.ok() ? "" : s.error().message);
  return s.ok() ? *s : Scene{};
}

json isoScene(const std::string& volume, double iso) {
  return {{"volume", {{"path", volume}}},
          {"camera", {{"eye", {2.2, 1.6, 2.6}}, {"lookAt", {0, 0, 0}}, {"up", {0, 0, 1}}, {"fovy", 40}}},
          {"render", {{"mode", "iso"}, {"iso", {{"values", {iso}}}}}}};
}

json dvrScene(const std::string& volume) {
  return {{"volume", {{"path", volume}}},
          {"camera", {{"eye", {2.2, 1.6, 2.6}}, {"lookAt", {0, 0, 0}}, {"up", {0, 0, 1}}, {"fovy", 40}}},
          {"transferFunction",
           {{"colormap", "viridis"}, {"opacity", {{0.0, 0.0}, {0.45, 0.0}, {0.55, 0.08}, {1.0, 0.15}}}}},
          {"render", {{"mode", "dvr"}}}};
}

std::string writeScene(const json& j, const std::string& name) {
  const std::string path = (fs::path(test::tempDir()) / name).string();
  std::ofstream(path) << j.dump(1);
  return path;
}

// A study of `scene` (written to NAME.json): views, size² pixels, the knobs (empty: all).
StudyOptions studyOf(const json& scene, const std::string& name, int views, int size,
                     std::vector<std::string> knobs = {}) {
  StudyOptions o;
  o.scenePath = writeScene(scene, name + ".json");
  o.views = views;
  o.width = o.height = size;
  o.knobs = std::move(knobs);
  return o;
}

std::vector<std::string> names(const std::vector<Knob>& k) {
  std::vector<std::string> n;
  for (const Knob& x : k) n.push_back(x.name);
  return n;
}

const SettingResult* find(const StudyResult& r, const json& knobs) {
  for (const SettingResult& s : r.settings) {
    bool all = true;
    const json k = s.setting.knobsJson();
    for (auto it = knobs.begin(); it != knobs.end(); ++it) all = all && k.contains(it.key()) && k[it.key()] == *it;
    if (all) return &s;
  }
  return nullptr;
}

TEST(StudyKnobs, EachModeSweepsItsOwnKnobsAndLodOnlyWithLevels) {
  const Scene iso = parsed(isoScene("procedural:sphere:17", 0.5));
  auto k = knobsFor(iso, 1, {});
  ASSERT_TRUE(k.ok());
  EXPECT_EQ(names(*k), (std::vector<std::string>{"filter", "iso.method", "iso.tolerance", "gradient"}));
  auto k3 = knobsFor(iso, 3, {});
  ASSERT_TRUE(k3.ok());
  EXPECT_EQ(k3->back().name, "lod");
  EXPECT_EQ(k3->back().values.size(), 1u + 4u + 2u);  // full, auto at 4 footprints, levels 1 and 2

  json dj = dvrScene("procedural:sphere:17");
  auto dvr = knobsFor(parsed(dj), 1, {});
  ASSERT_TRUE(dvr.ok());
  EXPECT_EQ(names(*dvr), (std::vector<std::string>{"dvr.step", "dvr.ertThreshold", "dvr.jitter", "filter"}));
  dj["render"]["shading"] = true;
  EXPECT_EQ(names(*knobsFor(parsed(dj), 1, {})).back(), "gradient");

  json mj = dvrScene("procedural:sphere:17");
  mj["render"]["mode"] = "mip";
  EXPECT_EQ(names(*knobsFor(parsed(mj), 1, {})), (std::vector<std::string>{"filter", "mip.exact", "mip.step"}));
  mj["render"]["mode"] = "xray";
  mj["render"]["xray"] = {{"muScale", 1.0}};
  EXPECT_EQ(names(*knobsFor(parsed(mj), 1, {})), (std::vector<std::string>{"xray.step", "filter"}));
}

TEST(StudyKnobs, AnUnknownKnobIsAnErrorNamingItAndTheKnownOnes) {
  const Scene iso = parsed(isoScene("procedural:sphere:17", 0.5));
  auto k = knobsFor(iso, 1, {"dvr.step"});
  ASSERT_FALSE(k.ok());
  EXPECT_NE(k.error().message.find("'dvr.step'"), std::string::npos) << k.error().message;
  EXPECT_NE(k.error().message.find("iso.method"), std::string::npos) << k.error().message;
  // --knobs keeps the mode's order, whatever order it is given in.
  auto two = knobsFor(iso, 1, {"iso.tolerance", "iso.method"});
  ASSERT_TRUE(two.ok());
  EXPECT_EQ(names(*two), (std::vector<std::string>{"iso.method", "iso.tolerance"}));
}

TEST(StudyKnobs, ValuesCanBeChosenPerKnob) {
  auto k = knobsFor(parsed(dvrScene("procedural:sphere:17")), 1, {"dvr.step", "filter", "dvr.jitter"});
  ASSERT_TRUE(k.ok());
  ASSERT_TRUE(setKnobValues(*k, {"dvr.step=1,0.3", "filter=tricubic", "dvr.jitter=true"}).ok());
  EXPECT_EQ(k->at(0).values, (std::vector<json>{1, 0.3}));
  EXPECT_EQ(k->at(2).values, (std::vector<json>{"tricubic"}));
  EXPECT_EQ(k->at(1).values, (std::vector<json>{true}));
  EXPECT_EQ(enumerateSettings(*k).size(), 2u);
  auto bad = setKnobValues(*k, {"iso.method=cardano"});
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.error().message.find("'iso.method' is not a knob this study sweeps"), std::string::npos);
  EXPECT_FALSE(setKnobValues(*k, {"dvr.step"}).ok());
  EXPECT_FALSE(setKnobValues(*k, {"dvr.step="}).ok());
}

TEST(StudyKnobs, SettingsHoldOnlyTheKnobsThatApply) {
  const Scene iso = parsed(isoScene("procedural:sphere:17", 0.5));
  auto k = knobsFor(iso, 1, {});
  ASSERT_TRUE(k.ok());
  const std::vector<Setting> s = enumerateSettings(*k);
  // trilinear: marmitt × 3 tolerances + neubauer + cardano, × gradient cell|central (filter is
  // cell there); each tricubic filter: 3 tolerances × 3 gradients.
  EXPECT_EQ(s.size(), (3u + 1u + 1u) * 2u + 2u * 3u * 3u);
  std::set<std::string> labels;
  for (const Setting& x : s) {
    labels.insert(x.label());
    const json j = x.knobsJson();
    if (j["filter"] != "trilinear") EXPECT_FALSE(j.contains("iso.method")) << x.label();
    if (j.contains("iso.method") && j["iso.method"] != "marmitt") EXPECT_FALSE(j.contains("iso.tolerance")) << x.label();
    if (j["filter"] == "trilinear") EXPECT_NE(j["gradient"], "filter") << x.label();
  }
  EXPECT_EQ(labels.size(), s.size()) << "settings are distinct";

  json mj = dvrScene("procedural:sphere:17");
  mj["render"]["mode"] = "mip";
  for (const Setting& x : enumerateSettings(*knobsFor(parsed(mj), 1, {}))) {
    const json j = x.knobsJson();
    if (j.value("mip.exact", false)) EXPECT_FALSE(j.contains("mip.step")) << x.label();
  }
}

TEST(StudyKnobs, ASettingIsASceneAndTheScenesOwnValuesAreItsDefault) {
  json j = dvrScene("procedural:sphere:17");
  const Scene base = parsed(j);
  auto k = knobsFor(base, 1, {});
  ASSERT_TRUE(k.ok());
  const Setting def = sceneSetting(base, *k);
  EXPECT_EQ(def.knobsJson(), (json{{"dvr.step", 0.5}, {"dvr.ertThreshold", 0.99}, {"dvr.jitter", false},
                                   {"filter", "trilinear"}}));
  Setting s;
  s.values = {{"dvr.step", 0.25}, {"filter", "tricubic-prefiltered"}, {"dvr.jitter", true}};
  applySetting(s, j);
  const Scene changed = parsed(j);
  EXPECT_EQ(changed.dvr.step, 0.25);
  EXPECT_TRUE(changed.dvr.jitter);
  EXPECT_EQ(changed.filter, FilterMode::kTricubicPrefiltered);
  EXPECT_EQ(changed.dvr.ertThreshold, 0.99);  // untouched
}

TEST(StudyReference, IsTheMostAccurateSettingAndSaysSo) {
  const Reference iso = referenceFor(parsed(isoScene("procedural:sphere:33", 0.5)), 1);
  EXPECT_EQ(iso.patch["iso"]["method"], "cardano");
  EXPECT_EQ(iso.volumePath, "procedural:sphere:129");  // the field 4x finer
  EXPECT_NE(iso.description.find("cardano"), std::string::npos);
  EXPECT_NE(iso.description.find("4x finer"), std::string::npos);
  const Reference dvr = referenceFor(parsed(dvrScene("procedural:sphere:33")), 3);
  EXPECT_EQ(dvr.patch["dvr"]["ertThreshold"], 1.0);
  EXPECT_EQ(dvr.patch["dvr"]["step"], 4.0 / 32.0);  // 1/32 of a study voxel on the 4x finer field
  EXPECT_EQ(dvr.patch["lod"]["mode"], "full");
  EXPECT_NEAR(dvr.opacityUnit, 2.0 / 32.0, 1e-15);
  // 4x of 200 cells would be too large a reference: 385 voxels at most.
  EXPECT_EQ(referenceFor(parsed(isoScene("procedural:sphere:201", 0.5)), 1).volumePath, "procedural:sphere:201");
  EXPECT_EQ(referenceFor(parsed(isoScene("procedural:sphere:129", 0.5)), 1).volumePath, "procedural:sphere:385");
}

TEST(StudyReference, ATricubicReferenceSaysSoAndSamplesWhereTheCellsAreExact) {
  const Reference iso = referenceFor(parsed(isoScene("procedural:sphere:33", 0.5)), 1, FilterMode::kTricubicPrefiltered);
  EXPECT_EQ(iso.patch["filter"], "tricubic-prefiltered");
  EXPECT_EQ(iso.patch["iso"]["tolerance"], 1e-9);
  EXPECT_EQ(iso.patch["gradient"], "filter");
  EXPECT_NE(iso.description.find("tricubic-prefiltered filter"), std::string::npos) << iso.description;
  json mj = dvrScene("procedural:sphere:33");
  mj["render"]["mode"] = "mip";
  const Reference mip = referenceFor(parsed(mj), 1, FilterMode::kTricubic);
  EXPECT_EQ(mip.patch["mip"]["exact"], false);  // exact is the trilinear cells'
  EXPECT_EQ(mip.patch["mip"]["step"], 4.0 / 32.0);
  json withRef = mj;
  for (auto it = mip.patch.begin(); it != mip.patch.end(); ++it) withRef["render"][it.key()] = *it;
  EXPECT_TRUE(parseScene(withRef.dump(), "").ok()) << "the reference is a valid scene";
}

// The slab's iso-surfaces are planes, which the trilinear interpolant reproduces exactly off
// its ridge: every method's depth error against the 4x finer slab is rounding, and the cell
// gradient is the exact normal.
TEST(Study, SlabIsoPlanesAreExactForEveryMethod) {
  json j = isoScene("procedural:slab:21", 0.55);
  j["camera"]["eye"] = {2.5, 1.2, 1.4};
  auto r = runStudy(studyOf(j, "study_slab", 2, 48, {"iso.method"}));
  ASSERT_TRUE(r.ok()) << r.error().message;
  ASSERT_EQ(r->settings.size(), 3u);
  for (const SettingResult& s : r->settings) {
    EXPECT_LT(s.metrics.at("depthMax"), 1e-3) << s.setting.label();
    EXPECT_LT(s.metrics.at("normalP99"), 0.01) << s.setting.label();
    EXPECT_LT(s.metrics.at("missed"), 0.002) << s.setting.label();
  }
}

TEST(StudyMetrics, PsnrQuantilesAndSurfaceAgreement) {
  Image a(2, 1), b(2, 1);
  for (float& v : a.rgba) v = 0.5f;
  b = a;
  EXPECT_TRUE(std::isinf(rgbError(a, b).psnr()));
  EXPECT_TRUE(std::isinf(rgbError(a, b).psnrLinear()));
  b.rgba[0] = 0.6f;  // one channel of six off by 0.1: mse = 0.01 / 6
  EXPECT_NEAR(rgbError(a, b).psnrLinear(), 10.0 * std::log10(6.0 / 0.01), 1e-4);
  EXPECT_NEAR(rgbError(a, b).maxError, 0.1, 1e-6);
  // brickray's PSNR is the 8-bit sRGB images': linear 0.5 and 0.6 are levels 188 and 203.
  ASSERT_EQ(linearToSrgb8(0.5f), 188);
  ASSERT_EQ(linearToSrgb8(0.6f), 203);
  EXPECT_NEAR(rgbError(a, b).psnr(), 10.0 * std::log10(255.0 * 255.0 * 6.0 / (15.0 * 15.0)), 1e-9);
  // A sub-level difference that rounds to the same PNG is no error at all.
  b.rgba[0] = 0.5001f;
  EXPECT_TRUE(std::isinf(rgbError(a, b).psnr()));
  EXPECT_FALSE(std::isinf(rgbError(a, b).psnrLinear()));
  std::vector<double> v{5, 1, 4, 2, 3};
  EXPECT_EQ(quantile(v, 0.5), 3);
  EXPECT_EQ(quantile(v, 1.0), 5);
  EXPECT_EQ(quantile(v, 0.0), 1);
  std::vector<double> empty;
  EXPECT_EQ(quantile(empty, 0.5), 0.0);

  Image r(3, 1), t(3, 1);
  r.depth = {1.0f, 2.0f, std::numeric_limits<float>::infinity()};
  t.depth = {1.5f, std::numeric_limits<float>::infinity(), 3.0f};
  SurfaceError e;
  e.add(r, t, 0.25);
  ASSERT_EQ(e.depth.size(), 1u);
  EXPECT_DOUBLE_EQ(e.depth[0], 2.0);  // 0.5 world = 2 cells of 0.25
  EXPECT_EQ(e.missed, 1);
  EXPECT_EQ(e.spurious, 1);
  EXPECT_DOUBLE_EQ(e.missedFraction(), 0.5);
  EXPECT_DOUBLE_EQ(e.spuriousFraction(), 1.0);
}

TEST(StudyReport, TheParetoFrontIsFastestFirstAndStrictlyMoreAccurate) {
  StudyResult r;
  r.metrics = metricsFor(RenderMode::kDvr);
  auto add = [&](double ms, double psnr) {
    SettingResult s;
    s.ms = {ms};
    s.metrics["psnr"] = psnr;
    r.settings.push_back(s);
  };
  add(10, 30);  // 0: front
  add(20, 29);  // 1: slower and worse
  add(20, 35);  // 2: front
  add(5, 25);   // 3: front (fastest)
  add(40, 35);  // 4: slower, not better
  add(50, std::numeric_limits<double>::quiet_NaN());  // 5: never
  add(60, 40);  // 6: front
  EXPECT_EQ(paretoFront(r, r.metrics[0]), (std::vector<size_t>{3, 0, 2, 6}));
  MetricInfo lower{"maxError", "", false, ""};
  for (size_t i = 0; i < r.settings.size(); ++i) r.settings[i].metrics["maxError"] = 1.0 / double(i + 1);
  // maxError 1/(i+1): index 3 (5 ms) 0.25, 0 (10 ms) 1, 1 and 2 (20 ms) 0.5 and 0.33, 4 0.2, 5 0.167, 6 0.143.
  EXPECT_EQ(paretoFront(r, lower), (std::vector<size_t>{3, 4, 5, 6}));
}

// A real study of the sphere's iso-surface against its analytic normal and a 4x finer field:
// the accurate ends are more accurate, measured.
TEST(Study, SphereIsoAccurateEndsAreMoreAccurate) {
  auto r = runStudy(studyOf(isoScene("procedural:sphere:33", 0.6), "study_sphere_iso", 2, 64));
  ASSERT_TRUE(r.ok()) << r.error().message;
  EXPECT_EQ(r->settings.size(), (3u + 1u + 1u) * 2u + 2u * 3u * 3u);
  int defaults = 0;
  for (const SettingResult& s : r->settings) {
    defaults += s.isDefault ? 1 : 0;
    EXPECT_EQ(s.ms.size(), 2u);
    for (const MetricInfo& m : r->metrics) EXPECT_TRUE(s.metrics.count(m.name)) << m.name;
  }
  EXPECT_EQ(defaults, 1);
  const SettingResult* cell = find(*r, {{"filter", "trilinear"}, {"iso.method", "cardano"}, {"gradient", "cell"}});
  const SettingResult* central = find(*r, {{"filter", "trilinear"}, {"iso.method", "cardano"}, {"gradient", "central"}});
  const SettingResult* cubic =
      find(*r, {{"filter", "tricubic-prefiltered"}, {"iso.tolerance", 1e-5}, {"gradient", "filter"}});
  ASSERT_TRUE(cell && central && cubic);
  // Central differences are exact for a quadratic and close for |p|; the trilinear cell's own
  // gradient is faceted. Degrees against the analytic normal.
  EXPECT_LT(central->metrics.at("normalP99"), 0.25 * cell->metrics.at("normalP99"));
  EXPECT_LT(cubic->metrics.at("normalP99"), 0.25 * central->metrics.at("normalP99"));
  // The interpolating B-spline is closer to the finer field's surface than the trilinear cells.
  EXPECT_LT(cubic->metrics.at("depthP99"), 0.25 * cell->metrics.at("depthP99"));
  EXPECT_LT(cell->metrics.at("depthP99"), 0.5);  // and the trilinear surface is within half a cell
  EXPECT_LT(cubic->metrics.at("missed"), 0.01);
}

// Marschner–Lobb sampled on 41³ voxels into a raw file (a volume without a closed form for
// the study: its reference is the same voxels at the most accurate settings), on [0, 2]³.
std::string mlRawFile() {
  const std::string path = (fs::path(test::tempDir()) / "ml_41x41x41_float32.raw").string();
  const Volume v = sampleOnUnitCube(marschnerLobbField(), 41);
  std::ofstream(path, std::ios::binary)
      .write(reinterpret_cast<const char*>(v.step(0).data()), std::streamsize(v.step(0).size() * sizeof(float)));
  return path;
}

TEST(Study, DvrErrorFallsWithTheStepAndTheFilesSayWhatWasMeasured) {
  json raw = dvrScene(mlRawFile());
  raw["volume"]["spacing"] = {0.05, 0.05, 0.05};
  raw["camera"] = {{"eye", {3.2, 2.6, 3.6}}, {"lookAt", {1, 1, 1}}, {"up", {0, 0, 1}}, {"fovy", 40}};
  auto steps = runStudy(studyOf(raw, "study_raw_dvr", 2, 48, {"dvr.step"}));
  ASSERT_TRUE(steps.ok()) << steps.error().message;
  ASSERT_EQ(steps->settings.size(), 5u);
  EXPECT_EQ(steps->reference.find("finer"), std::string::npos) << "a file has no finer sampling";
  // Against the same voxels at step 1/32, each halving of the step gains PSNR.
  for (size_t i = 1; i < steps->settings.size(); ++i)
    EXPECT_GT(steps->settings[i].metrics.at("psnr"), steps->settings[i - 1].metrics.at("psnr") + 2.0)
        << steps->settings[i].setting.label();

  auto r = runStudy(studyOf(dvrScene("procedural:marschner-lobb:41"), "study_ml_dvr", 2, 48, {"dvr.step", "filter"}));
  ASSERT_TRUE(r.ok()) << r.error().message;
  ASSERT_EQ(r->settings.size(), 15u);
  const double fine = find(*r, {{"dvr.step", 0.125}, {"filter", "trilinear"}})->metrics.at("psnr");
  const double cubic = find(*r, {{"dvr.step", 0.125}, {"filter", "tricubic-prefiltered"}})->metrics.at("psnr");
  // Marschner–Lobb at 41³: trilinear reconstruction dominates the error against the field
  // sampled 4x finer; the interpolating B-spline is closer to it.
  EXPECT_GT(cubic, fine + 1.0);

  const std::string dir = (fs::path(test::tempDir()) / "study_out").string();
  fs::remove_all(dir);
  auto written = writeStudy(*r, dir);
  ASSERT_TRUE(written.ok()) << written.error().message;
  std::ifstream tsv(dir + "/study.tsv");
  std::string header;
  std::getline(tsv, header);
  EXPECT_EQ(header.rfind("dvr.step\tfilter\tms\tpsnr\tpsnrWorst\tmaxError", 0), 0u) << header;
  int rows = 0;
  for (std::string line; std::getline(tsv, line);) ++rows;
  EXPECT_EQ(rows, 15);
  std::ifstream js(dir + "/study.json");
  const json j = json::parse(js);
  EXPECT_EQ(j["mode"], "dvr");
  ASSERT_EQ(j["settings"].size(), 15u);
  for (const json& s : j["settings"]) {
    EXPECT_TRUE(s["knobs"].contains("dvr.step"));
    EXPECT_TRUE(s["ms"].is_number());
    EXPECT_TRUE(s["psnr"].is_number() || s["psnr"] == "inf");
  }
  for (const char* m : {"psnr", "psnrWorst", "maxError"}) {
    auto img = readImage(dir + "/pareto_" + std::string(m) + ".png");
    ASSERT_TRUE(img.ok()) << m;
    EXPECT_EQ(img->width, 800);
  }
  std::ifstream v(dir + "/verdict.txt");
  const std::string verdictText((std::istreambuf_iterator<char>(v)), std::istreambuf_iterator<char>());
  EXPECT_NE(verdictText.find("30 dB (worst view):"), std::string::npos) << verdictText;
  EXPECT_NE(verdictText.find("the scene's settings (dvr.step=0.5 filter=trilinear)"), std::string::npos)
      << verdictText;
}

// A slice by voxel index lies at the same world place on the 4x finer reference (index x 4): the
// trilinear slice of the sphere is then close to the reference's (it was 9 dB off, a different
// plane, before the index was scaled).
TEST(Study, SlicesByIndexAreComparedAtTheSamePlace) {
  json j = dvrScene("procedural:sphere:25");
  j["render"] = {{"mode", "slice"}, {"slices", {{{"axis", "z"}, {"index", 13}}}}};
  j["camera"] = {{"eye", {0, 0, 4}}, {"lookAt", {0, 0, 0}}, {"up", {0, 1, 0}}, {"fovy", 30}};
  auto r = runStudy(studyOf(j, "study_slice", 1, 48));
  ASSERT_TRUE(r.ok()) << r.error().message;
  const SettingResult* tri = find(*r, {{"filter", "trilinear"}});
  ASSERT_NE(tri, nullptr);
  EXPECT_GT(tri->metrics.at("psnr"), 30.0);
}

TEST(Study, BadInputIsAnErrorNamingIt) {
  StudyOptions o;
  o.scenePath = (fs::path(test::tempDir()) / "no_such_scene.json").string();
  auto r = runStudy(o);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error().message.find("no_such_scene.json"), std::string::npos);
  json j = dvrScene("procedural:sphere:17");
  j["render"]["quality"] = {{"target", {{"psnr", 40}}}};
  o.scenePath = writeScene(j, "study_with_target.json");
  r = runStudy(o);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error().message.find("render.quality"), std::string::npos);
}

// ---- error-budgeted rendering ------------------------------------------------------------

QualityModel syntheticModel() {
  QualityModel m;
  m.mode = RenderMode::kDvr;
  m.origin = "test";
  auto add = [&](double step, double ms, double psnr) {
    QualityModel::Entry e;
    e.knobs = {{"dvr.step", step}};
    e.ms = ms;
    e.psnr = {psnr, psnr};
    m.entries.push_back(e);
  };
  add(2.0, 5, 28);
  add(1.0, 9, 36);
  add(0.5, 17, 41);
  add(0.25, 33, 44);
  add(0.75, 40, 45);  // slower and better: chosen only for targets above 44
  return m;
}

TEST(Quality, ChoosesTheFastestSettingPredictedToMeetTheTarget) {
  const QualityModel m = syntheticModel();
  QualityTarget t;
  t.metric = QualityTarget::Metric::kPsnr;
  t.value = 40;
  auto c = choose(m, t);
  ASSERT_TRUE(c.ok());
  EXPECT_TRUE(c->met);
  EXPECT_EQ(c->setting.knobsJson(), (json{{"dvr.step", 0.5}}));
  EXPECT_EQ(c->estimate, 41);
  EXPECT_NE(c->summary(t).find("dvr.step=0.5"), std::string::npos);
  t.value = 44.5;
  EXPECT_EQ(choose(m, t)->setting.knobsJson(), (json{{"dvr.step", 0.75}}));
  t.value = 60;  // unreachable: the most accurate, and it says so
  c = choose(m, t);
  ASSERT_TRUE(c.ok());
  EXPECT_FALSE(c->met);
  EXPECT_EQ(c->estimate, 45);
  EXPECT_NE(c->summary(t).find("not reachable"), std::string::npos);
  t.metric = QualityTarget::Metric::kDepthError;
  t.value = 0.1;
  EXPECT_FALSE(choose(m, t).ok());  // depth error is for iso
}

TEST(Quality, ThePredictionIsTheNinetyFivePercentBoundAndNeverBetterThanTheWorstView) {
  const double inf = std::numeric_limits<double>::infinity();
  // mean 42, sd 2, t(2 df) = 2.920: 42 − 2.920·2·√(4/3).
  EXPECT_NEAR(predictedBound({40, 42, 44}, true), 42.0 - 2.920 * 2.0 * std::sqrt(4.0 / 3.0), 1e-9);
  EXPECT_NEAR(predictedBound({0.1, 0.2, 0.3}, false), 0.2 + 2.920 * 0.1 * std::sqrt(4.0 / 3.0), 1e-9);
  EXPECT_EQ(predictedBound({40, 40, 40}, true), 40);  // no spread: the worst view
  EXPECT_EQ(predictedBound({37}, true), 37);
  EXPECT_EQ(predictedBound({inf, 40}, true), 40);  // an exact view counts as the best finite one
  EXPECT_EQ(predictedBound({inf, inf}, true), inf);
  EXPECT_TRUE(std::isnan(predictedBound({}, true)));
}

TEST(Quality, ModelsAreKeptPerSceneFingerprintBesideTheVolume) {
  const std::string vol = (fs::path(test::tempDir()) / "quality_volume.nrrd").string();
  EXPECT_EQ(modelPathFor(vol), vol + ".quality.json");
  EXPECT_EQ(modelPathFor(vol + "/"), vol + ".quality.json");
  EXPECT_EQ(modelPathFor("procedural:sphere:33"), "");
  const std::string path = modelPathFor(vol);
  fs::remove(path);
  QualityModel a = syntheticModel();
  a.fingerprint = "scene A";
  QualityModel b = syntheticModel();
  b.fingerprint = "scene B";
  b.entries.resize(2);
  ASSERT_TRUE(saveModel(a, path).ok());
  ASSERT_TRUE(saveModel(b, path).ok());
  ASSERT_TRUE(saveModel(a, path).ok());  // replaces A, keeps B
  auto la = loadModel(path, "scene A", RenderMode::kDvr);
  ASSERT_TRUE(la.ok()) << la.error().message;
  EXPECT_EQ(la->entries.size(), 5u);
  EXPECT_EQ(la->origin, "quality_volume.nrrd.quality.json");
  EXPECT_EQ(loadModel(path, "scene B", RenderMode::kDvr)->entries.size(), 2u);
  auto none = loadModel(path, "scene C", RenderMode::kDvr);
  ASSERT_FALSE(none.ok());
  EXPECT_EQ(none.error().code, ErrorCode::kNotFound);
  EXPECT_EQ(loadModel(path, "scene A", RenderMode::kIso).error().code, ErrorCode::kNotFound);
  std::ofstream(path) << "not json";
  EXPECT_FALSE(saveModel(a, path).ok()) << "a file that is not a quality file is not overwritten";
  std::ifstream in(path);
  std::string kept((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_EQ(kept, "not json");
  // The fingerprint ignores the knobs, the camera and the target, not the transfer function.
  json s = dvrScene("procedural:sphere:17");
  json k = s;
  k["render"]["dvr"] = {{"step", 2.0}};
  k["render"]["filter"] = "tricubic";
  k["camera"]["fovy"] = 20;
  k["render"]["quality"] = {{"target", {{"psnr", 30}}}};
  EXPECT_EQ(sceneFingerprint(s), sceneFingerprint(k));
  k["transferFunction"]["colormap"] = "grayscale";
  EXPECT_NE(sceneFingerprint(s), sceneFingerprint(k));
}

// The check: a model fitted on 4 views (golden angles apart) chooses settings that meet
// the target on held-out views (20 others) in at least 95% of frames; on `heldData` (null: the
// fitted scene) the held-out views are of other data.
void expectHeldOutViewsMeetTheTarget(const json& scene, const std::string& name, const std::vector<std::string>& knobs,
                                     QualityTarget target, const json& heldData = nullptr) {
  const StudyOptions fit = studyOf(scene, name + "_fit", 4, 64, knobs);
  auto fitted = runStudy(fit);
  ASSERT_TRUE(fitted.ok()) << fitted.error().message;
  const QualityModel model = modelOf(*fitted);
  auto choice = choose(model, target);
  ASSERT_TRUE(choice.ok()) << choice.error().message;
  ASSERT_TRUE(choice->met) << name << ": the target must be reachable for this test";

  // The chosen setting and the reference on 20 held-out views: frames 1..20 of an orbit of 21
  // (17.1° apart; the fitted views are at 0°, 137.5°, 275° and 52.5°, none of them a frame).
  StudyOptions held = fit;
  held.views = 20;
  held.viewOffset = 1;
  held.orbitFrames = 21;
  held.scenePath = writeScene(heldData.is_null() ? scene : heldData, name + "_held.json");
  held.knobs.clear();
  held.values.clear();
  for (const auto& [k, v] : choice->setting.values) {  // only the chosen values
    held.knobs.push_back(k);
    held.values.push_back(k + "=" + (v.is_string() ? v.get<std::string>() : v.dump()));
  }
  auto r = runStudy(held);
  ASSERT_TRUE(r.ok()) << r.error().message;
  const SettingResult* s = find(*r, choice->setting.knobsJson());
  ASSERT_NE(s, nullptr);
  int met = 0;
  const bool psnr = target.metric == QualityTarget::Metric::kPsnr;
  const std::vector<double>& per = s->perView.at(psnr ? "psnr" : "depthP99");
  for (double v : per) met += (psnr ? v >= target.value : v <= target.value) ? 1 : 0;
  EXPECT_GE(met, 19) << name << ": " << choice->summary(target) << ": " << met << " of 20 held-out views meet it";
}

// The targets are brickray's PSNR, the 8-bit sRGB image's (study/metrics.h); on this scene the
// settings span 30–34.5 dB against the 4x finer reference (their error is the 41³ sampling's),
// so 33 dB rules out step 2 and the lowest early-termination thresholds.
TEST(Quality, HeldOutViewsMeetAPsnrTargetOnMarschnerLobbDvr) {
  QualityTarget t;
  t.metric = QualityTarget::Metric::kPsnr;
  t.value = 33;
  expectHeldOutViewsMeetTheTarget(dvrScene("procedural:marschner-lobb:41"), "quality_ml_dvr",
                                  {"dvr.step", "dvr.ertThreshold"}, t);
}

TEST(Quality, HeldOutViewsOfOtherDataMeetThePsnrTarget) {
  // Fitted on Marschner–Lobb sampled on 41³ voxels, checked on 47³ (other voxels, the same field
  // and transfer function: what a model of one scan tells about the next of its kind).
  QualityTarget t;
  t.metric = QualityTarget::Metric::kPsnr;
  t.value = 33;
  expectHeldOutViewsMeetTheTarget(dvrScene("procedural:marschner-lobb:41"), "quality_ml_other",
                                  {"dvr.step", "dvr.ertThreshold"}, t, dvrScene("procedural:marschner-lobb:47"));
}

TEST(Quality, HeldOutViewsMeetADepthTargetOnTheSphere) {
  QualityTarget t;
  t.metric = QualityTarget::Metric::kDepthError;
  t.value = 0.2;
  expectHeldOutViewsMeetTheTarget(isoScene("procedural:sphere:33", 0.6), "quality_sphere_iso",
                                  {"filter", "iso.method", "iso.tolerance"}, t);
}

}  // namespace
}  // namespace brickray::study

// Error-budgeted rendering's model (render.quality.target): what a study measured per setting,
// and the choice of the fastest setting predicted to meet a target. Here, below the render
// core, so the master can choose for its sessions; `brickray study` (worker/study/) fits models.
//
// The model is a study's measurements: per setting (a value for each knob: a patch of the
// scene JSON) its median time and its error in each study view. Its prediction for a setting
// is what a new view will see in 95% of cases: the one-sided 95% prediction bound of the views'
// errors (mean ± t·sd·√(1 + 1/n), Student's t with n − 1 degrees of freedom), and never better
// than the worst view seen. The choice is the fastest setting whose prediction meets the
// target. Models are stored beside the dataset (VOLUME.quality.json, one model per scene
// fingerprint and mode).
#pragma once

#include <nlohmann/json.hpp>

#include <string>
#include <utility>
#include <vector>

#include "common/error.h"
#include "common/scene.h"

namespace brickray {

// A setting: a value for each knob that applies (knobs that do not apply are absent).
struct Setting {
  std::vector<std::pair<std::string, nlohmann::json>> values;  // in knob order
  // "dvr.step=0.5 dvr.ertThreshold=0.99" (the table's setting column).
  std::string label() const;
  nlohmann::json knobsJson() const;  // {"dvr.step": 0.5, ...}
};

// Writes the setting's values into a scene's JSON (render.<knob path>).
void applySetting(const Setting& s, nlohmann::json& sceneJson);

// A number of a metric for JSON: finite as it is, ±inf as "inf"/"-inf", NaN as null; and back.
nlohmann::json metricJson(double v);
double metricFromJson(const nlohmann::json& j);

// The scene without what a model does not depend on — its camera and image size (the study
// measured views), its knobs' keys, its quality target, its volume's path (the model lives
// beside the volume; the master names stores its own way) — as one string: two scenes with the
// same fingerprint differ only in those (a quality model applies when the fingerprints match).
std::string sceneFingerprint(const nlohmann::json& sceneJson);

// What a model's psnr figures are (study/metrics.h: the 8-bit sRGB image's); a model file
// records it, and models of another definition are not used.
constexpr const char* kPsnrDefinition = "srgb8";

struct QualityModel {
  std::string fingerprint;  // sceneFingerprint() of the scene it was fitted on
  RenderMode mode = RenderMode::kIso;
  std::string origin;       // "VOLUME.quality.json" or "computed on first use (...)", for --stats
  int views = 0, width = 0, height = 0;
  struct Entry {
    nlohmann::json knobs;    // {"dvr.step": 0.5, ...}
    double ms = 0.0;               // median per view at the model's size
    std::vector<double> psnr;      // per view (dB; +inf: the reference itself)
    std::vector<double> depthP99;  // iso: per view, the p99 depth error (cells)
    std::vector<double> missed;    // iso: per view, the missed fraction
  };
  std::vector<Entry> entries;
};

nlohmann::json modelJson(const QualityModel& m);
// The JSON of a file (a scene, a quality file); errors name it as `what` 'path'.
Result<nlohmann::json> readJsonFile(const std::string& path, const std::string& what);
Result<QualityModel> modelFromJson(const nlohmann::json& j, const std::string& where);

// Where a volume's models live: VOLUME.quality.json beside it (a store folder's name + the
// suffix, beside the folder); empty for built-in (procedural:) volumes.
std::string modelPathFor(const std::string& volumePath);
// Adds (or replaces: same fingerprint and mode) the model in the file at path.
Status saveModel(const QualityModel& m, const std::string& path);
// The model in the file at path for this fingerprint and mode; kNotFound when the file or the
// model is not there.
Result<QualityModel> loadModel(const std::string& path, const std::string& fingerprint, RenderMode mode);

// The choice for a target: the setting, what the model predicts for it, and whether the
// target is met (when no setting meets it, the most accurate one is chosen and met is false).
struct QualityChoice {
  Setting setting;
  double ms = 0.0;
  double estimate = 0.0;  // psnr (dB) or depth p99 (cells): predictedBound of the study views
  bool met = false;
  std::string origin;
  int views = 0, width = 0, height = 0;  // of the model's study
  // "target psnr >= 40 dB: dvr.step=1 ...; estimated 41.2 dB in 95% of views (from 4 study views at
  // 256x256), model VOLUME.quality.json"
  std::string summary(const QualityTarget& t) const;
};
Result<QualityChoice> choose(const QualityModel& m, const QualityTarget& t);
// The scene JSON rendered for a choice: its settings applied, the target removed.
nlohmann::json withChoice(nlohmann::json sceneJson, const QualityChoice& c);
// The 95% prediction bound of a new view's value from these views' (higherIsBetter: the lower
// bound), and never better than the worst of them; NaN for none.
double predictedBound(const std::vector<double>& views, bool higherIsBetter);

}  // namespace brickray

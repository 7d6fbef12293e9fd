// `brickray study`: the speed/accuracy trade of a scene, measured. For the scene's mode and
// volume it sweeps every knob that applies (knobsFor), renders each setting over the views of
// an orbit, times it (median over the views) and measures its error against a reference
// render of the same views at the most accurate settings the renderer has (referenceFor).
// The results feed the table, the Pareto fronts, the verdict (report.h) and the quality model
// of error-budgeted rendering (quality.h).
//
// A knob is a key of the scene JSON (render.dvr.step, render.filter, ...): a setting is a JSON
// patch of the scene, parsed by the scene parser like any scene, so the study renders exactly
// what a user's scene with those values renders.
#pragma once

#include <nlohmann/json.hpp>

#include <functional>
#include <map>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/quality_model.h"
#include "common/scene.h"
#include "worker/render/brick_source.h"

namespace brickray::study {

// One knob: its name (the scene key below "render", dotted), the values swept, and when it
// applies given the values of the knobs before it (e.g. iso.tolerance only with marmitt).
struct Knob {
  std::string name;
  std::vector<nlohmann::json> values;
  std::function<bool(const std::map<std::string, nlohmann::json>&)> applies;  // null: always
};

// The knobs of a scene's mode; `levels` is the source's levels of detail (the lod knob only
// with more than one). `only`: the knob names to sweep (empty: all); unknown names are an
// error naming the knob and the known ones.
Result<std::vector<Knob>> knobsFor(const Scene& scene, int levels, const std::vector<std::string>& only);
// Replaces the swept values of knobs: each entry "KNOB=V1,V2,..." (values as JSON: numbers,
// true/false, or bare words as strings; any value the scene parser takes). Errors name the
// entry: no '=', a knob not among `knobs`, no values.
Status setKnobValues(std::vector<Knob>& knobs, const std::vector<std::string>& entries);
// Every combination of the knobs' values, each knob only where it applies.
std::vector<Setting> enumerateSettings(const std::vector<Knob>& knobs);
// The setting the scene itself has (its values of the knobs): "today's defaults" when the
// scene leaves them out.
Setting sceneSetting(const Scene& scene, const std::vector<Knob>& knobs);

// The reference: the most accurate setting of the mode, as a patch (cardano in double; dvr
// and xray at step 1/32 without early termination; exact mip; full resolution) with `filter`
// (trilinear: the field the fast paths approximate; a tricubic filter: the B-spline's field,
// its iso crossings refined to 1e-9 cell, mip sampled at 1/32), and the sentence saying what it
// is.
struct Reference {
  nlohmann::json patch;       // applied over the scene JSON (render.*)
  std::string volumePath;     // a procedural volume's reference is sampled 4x finer
  double opacityUnit = 0.0;   // dvr on the finer volume: the study volume's voxel length
  int indexScale = 1;         // the finer volume's voxels per study voxel (slices by index scale)
  std::string description;
};
Reference referenceFor(const Scene& scene, int levels, FilterMode filter = FilterMode::kTrilinear);

// The metrics of one mode, in table order.
struct MetricInfo {
  std::string name;  // "psnr", "depthP99", ...
  std::string unit;  // "dB", "cells", "deg", "fraction", ""
  bool higherIsBetter = false;
  std::string what;  // one line for the table's legend
};
std::vector<MetricInfo> metricsFor(RenderMode mode);

struct StudyOptions {
  std::string scenePath;             // the scene file (its folder resolves relative paths)
  nlohmann::json sceneJson;          // the scene itself when given (null: read from scenePath)
  std::vector<std::string> knobs;    // --knobs (empty: every knob of the mode)
  std::vector<std::string> values;   // --values KNOB=V1,V2 (setKnobValues)
  std::vector<std::string> skipKnobs;  // knobs of the mode left out (the scene's values kept)
  FilterMode referenceFilter = FilterMode::kTrilinear;  // --reference-filter
  int views = 4;                     // views about the scene's lookAt, timed and compared
  // View i: with orbitFrames > 0, frame viewOffset + i of an orbit of orbitFrames (the CLI's
  // --orbit frames); 0: turned (viewOffset + i) golden angles (137.5°) about the up axis.
  int viewOffset = 0;
  int orbitFrames = 0;
  int width = 256, height = 256;     // the study's image size (0: the scene's)
  int threads = 0;                   // render threads (0: all cores)
  int repeat = 1;                    // timed renders per view (the view's time is their median)
  std::function<void(const std::string&)> progress;  // a line per setting (null: quiet)
};

// One setting's measurements.
struct SettingResult {
  Setting setting;
  bool isDefault = false;
  std::string describe;                       // the mode's --stats line for it
  std::vector<double> ms;                     // per view
  std::map<std::string, double> metrics;      // aggregated (metricsFor)
  std::map<std::string, std::vector<double>> perView;  // psnr, maxError, depthP99, missed per view
  double medianMs() const;
};

struct StudyResult {
  std::string sceneName;     // the scene file's name
  std::string volume;        // volume.path as the scene gives it (no resolved server path)
  RenderMode mode = RenderMode::kIso;
  int views = 0, width = 0, height = 0, threads = 0;
  std::string reference;     // Reference::description
  double referenceMs = 0.0;  // median per view
  std::vector<MetricInfo> metrics;
  std::vector<SettingResult> settings;
  std::string fingerprint;   // what the errors depend on besides the knobs (quality.h)
};

// The camera of view i of a study (StudyOptions::viewOffset, orbitFrames).
CameraDesc studyView(const CameraDesc& camera, const StudyOptions& options, int i);

// Runs the study of options.sceneJson, or of the scene file at options.scenePath.
Result<StudyResult> runStudy(const StudyOptions& options);

}  // namespace brickray::study

// What `brickray study` writes: the table (study.tsv, study.json), one Pareto-front PNG per
// error metric and the verdict (verdict.txt, also printed).
#pragma once

#include <nlohmann/json.hpp>

#include <string>
#include <vector>

#include "common/error.h"
#include "worker/study/study.h"

namespace brickray::study {

// The indices of the settings on the Pareto front of (median ms, metric), fastest first: each
// strictly more accurate than every setting at least as fast. Settings whose metric is NaN are
// never on it.
std::vector<size_t> paretoFront(const StudyResult& r, const MetricInfo& m);

// The verdict's lines: the fastest setting meeting each of the mode's usual targets
// (psnrWorst ≥ 30/40/50 dB; iso also depthP99 ≤ 0.1/0.01 cells), and where the scene's
// defaults sit (their time and error, whether they are on the front, and the fastest setting
// at least as accurate).
std::vector<std::string> verdict(const StudyResult& r);

// The study as JSON (study.json): the settings with their knob values, "ms" and each metric
// by name (+inf PSNR, an exact match, as the string "inf").
nlohmann::json studyJson(const StudyResult& r);

// Writes DIR/study.tsv, DIR/study.json, DIR/pareto_<metric>.png and DIR/verdict.txt
// (creating DIR). Returns the paths written.
Result<std::vector<std::string>> writeStudy(const StudyResult& r, const std::string& dir);

}  // namespace brickray::study

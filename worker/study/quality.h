// Error-budgeted rendering for `brickray render`: a quality model (common/quality_model.h)
// fitted by a study, read from beside the dataset (`brickray study --save-model`) or computed
// on first use from a few small views when there is none.
#pragma once

#include <nlohmann/json.hpp>

#include <string>
#include <vector>

#include "common/error.h"
#include "common/scene.h"
#include "common/quality_model.h"
#include "worker/study/study.h"

namespace brickray::study {

// The model of a finished study.
QualityModel modelOf(const StudyResult& r);
// For `brickray render`: a scene file with render.quality.target becomes the scene with the
// chosen settings (parsed into `scene`); the model comes from beside the volume, else it is
// computed now (a study of 3 views at 128x128, `progress` told).
Result<QualityChoice> resolveQuality(const std::string& scenePath, Scene& scene,
                                     const std::function<void(const std::string&)>& progress);

}  // namespace brickray::study

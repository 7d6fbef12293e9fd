#include "worker/study/quality.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include <unistd.h>

#include "worker/render/open_source.h"
#include "worker/study/report.h"

namespace brickray::study {

using json = nlohmann::json;

namespace {

// Student's t, one-sided 95%, by degrees of freedom (1..30; 1.645 beyond).
}  // namespace

QualityModel modelOf(const StudyResult& r) {
  QualityModel m;
  m.fingerprint = r.fingerprint;
  m.mode = r.mode;
  m.views = r.views;
  m.width = r.width;
  m.height = r.height;
  for (const SettingResult& s : r.settings) {
    QualityModel::Entry e;
    e.knobs = s.setting.knobsJson();
    e.ms = s.medianMs();
    auto pv = [&](const char* name) {
      auto it = s.perView.find(name);
      return it == s.perView.end() ? std::vector<double>{} : it->second;
    };
    e.psnr = pv("psnr");
    e.depthP99 = pv("depthP99");
    e.missed = pv("missed");
    m.entries.push_back(e);
  }
  return m;
}

Result<QualityChoice> resolveQuality(const std::string& scenePath, Scene& scene,
                                     const std::function<void(const std::string&)>& progress) {
  std::ifstream in(scenePath);
  if (!in) return notFound("cannot read scene file '" + scenePath + "'");
  std::stringstream ss;
  ss << in.rdbuf();
  json sj;
  try {
    sj = json::parse(ss.str());
  } catch (const std::exception& e) {
    return invalidArgument("scene file '" + scenePath + "': " + e.what());
  }
  const QualityTarget target = scene.quality;
  const std::string fp = sceneFingerprint(sj);
  const std::string path = modelPathFor(scene.volumePath);
  auto model = loadModel(path, fp, scene.mode);
  if (!model && model.error().code != ErrorCode::kNotFound) return model.error();
  if (!model) {
    // First use: a small study of the scene without its target, the knobs the fast paths
    // have (the tricubic filter is the accurate end, never the fastest way to a target).
    json bare = sj;
    bare["render"].erase("quality");
    // The volume as the scene resolved it: the temporary scene lives in another folder.
    if (bare.contains("volume") && bare["volume"].is_object()) bare["volume"]["path"] = scene.volumePath;
    const std::string tmp = (std::filesystem::temp_directory_path() /
                             ("brickray-quality-" + std::to_string(::getpid()) + ".json")).string();
    {
      std::ofstream o(tmp, std::ios::trunc);
      o << bare.dump();
    }
    StudyOptions so;
    so.scenePath = tmp;
    so.views = 3;
    so.width = so.height = 128;
    so.progress = progress;
    auto parsed = parseScene(bare.dump(), "");
    if (!parsed) {
      std::filesystem::remove(tmp);
      return parsed.error();
    }
    auto src = render::openBrickSource(*parsed);
    const int levels = src ? (*src)->levelCount() : 1;
    src = Error{};
    auto all = knobsFor(*parsed, levels, {});
    if (all)
      for (const Knob& k : *all)
        if (k.name != "filter") so.knobs.push_back(k.name);
    const auto t0 = std::chrono::steady_clock::now();
    if (progress) progress("no model beside the volume; computing one (3 views at 128x128)");
    auto r = runStudy(so);
    std::filesystem::remove(tmp);
    if (!r) return r.error();
    QualityModel m = modelOf(*r);
    char buf[96];
    std::snprintf(buf, sizeof buf, "computed on first use in %.1f s",
                  std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    m.origin = buf;
    model = std::move(m);
  }
  auto c = choose(*model, target);
  if (!c) return c.error();
  applySetting(c->setting, sj);
  sj["render"].erase("quality");
  auto chosen = parseScene(sj.dump(), std::filesystem::path(scenePath).parent_path().string());
  if (!chosen) return chosen.error();
  scene = std::move(chosen).value();  // without the target: the chosen settings are the scene
  return c;
}

}  // namespace brickray::study

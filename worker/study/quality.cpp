#include "worker/study/quality.h"

#include <chrono>
#include <cstdio>
#include <filesystem>

namespace brickray::study {

using json = nlohmann::json;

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
  auto read = readJsonFile(scenePath, "scene file");
  if (!read) return read.error();
  json sj = std::move(read).value();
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
    StudyOptions so;
    so.scenePath = scenePath;  // its folder resolves the scene's relative paths
    so.sceneJson = std::move(bare);
    so.views = 3;
    so.width = so.height = 128;
    so.skipKnobs = {"filter"};
    so.progress = progress;
    const auto t0 = std::chrono::steady_clock::now();
    if (progress) progress("no model beside the volume; computing one (3 views at 128x128)");
    auto r = runStudy(so);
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
  auto chosen = parseScene(withChoice(std::move(sj), *c).dump(), std::filesystem::path(scenePath).parent_path().string());
  if (!chosen) return chosen.error();
  scene = std::move(chosen).value();  // without the target: the chosen settings are the scene
  return c;
}

}  // namespace brickray::study

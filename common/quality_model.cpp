#include "common/quality_model.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

namespace brickray {

using json = nlohmann::json;

namespace {

// The JSON path of a knob below the scene's "render" object: "dvr.step" → [dvr, step].
std::vector<std::string> knobPath(const std::string& name) {
  std::vector<std::string> parts;
  std::stringstream ss(name);
  for (std::string p; std::getline(ss, p, '.');) parts.push_back(p);
  return parts;
}

std::string valueText(const json& v) {
  if (v.is_string()) return v.get<std::string>();
  if (v.is_number_float()) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.6g", v.get<double>());
    return buf;
  }
  return v.dump();
}

double studentT95(int df) {
  static const double t[] = {0,     6.314, 2.920, 2.353, 2.132, 2.015, 1.943, 1.895, 1.860, 1.833, 1.812,
                             1.796, 1.782, 1.771, 1.761, 1.753, 1.746, 1.740, 1.734, 1.729, 1.725, 1.721,
                             1.717, 1.714, 1.711, 1.708, 1.706, 1.703, 1.701, 1.699, 1.697};
  return df >= 1 && df <= 30 ? t[df] : 1.645;
}

json numbers(const std::vector<double>& v) {
  json a = json::array();
  for (double x : v) a.push_back(metricJson(x));
  return a;
}

std::vector<double> numbersFrom(const json& j) {
  std::vector<double> v;
  if (j.is_array())
    for (const json& x : j) v.push_back(metricFromJson(x));
  return v;
}

const char* metricName(QualityTarget::Metric m) {
  return m == QualityTarget::Metric::kPsnr ? "psnr" : "depthError";
}

}  // namespace

json metricJson(double v) {
  if (std::isnan(v)) return nullptr;
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  return v;
}

double metricFromJson(const json& j) {
  if (j.is_number()) return j.get<double>();
  if (j.is_string()) {
    const std::string s = j.get<std::string>();
    if (s == "inf") return std::numeric_limits<double>::infinity();
    if (s == "-inf") return -std::numeric_limits<double>::infinity();
  }
  return std::numeric_limits<double>::quiet_NaN();
}

std::string Setting::label() const {
  std::string s;
  for (const auto& [k, v] : values) {
    if (!s.empty()) s += ' ';
    if (v.is_object()) {
      std::string o;
      for (auto it = v.begin(); it != v.end(); ++it) o += (o.empty() ? "" : ",") + it.key() + ":" + valueText(*it);
      s += k + "=" + o;
    } else {
      s += k + "=" + valueText(v);
    }
  }
  return s.empty() ? "(scene)" : s;
}

json Setting::knobsJson() const {
  json j = json::object();
  for (const auto& [k, v] : values) j[k] = v;
  return j;
}

void applySetting(const Setting& s, json& scene) {
  if (!scene.contains("render") || !scene["render"].is_object()) scene["render"] = json::object();
  for (const auto& [name, v] : s.values) {
    json* at = &scene["render"];
    const std::vector<std::string> path = knobPath(name);
    for (size_t i = 0; i + 1 < path.size(); ++i) {
      if (!at->contains(path[i]) || !(*at)[path[i]].is_object()) (*at)[path[i]] = json::object();
      at = &(*at)[path[i]];
    }
    (*at)[path.back()] = v;
  }
}

std::string sceneFingerprint(const json& sceneJson) {
  json j = sceneJson;
  j.erase("camera");
  j.erase("image");
  if (j.contains("volume") && j["volume"].is_object()) j["volume"].erase("path");
  if (j.contains("render") && j["render"].is_object()) {
    json& r = j["render"];
    r.erase("quality");
    r.erase("filter");
    r.erase("gradient");
    r.erase("lod");
    for (const char* block : {"dvr", "mip", "xray", "iso"})
      if (r.contains(block) && r[block].is_object())
        for (const char* key : {"step", "ertThreshold", "jitter", "exact", "method", "tolerance"}) r[block].erase(key);
    for (const char* block : {"dvr", "mip", "xray", "iso"})
      if (r.contains(block) && r[block].is_object() && r[block].empty()) r.erase(block);
  }
  return j.dump();
}

double predictedBound(const std::vector<double>& views, bool higherIsBetter) {
  // +inf PSNR (a setting that is the reference) stays +inf only when every view is; else the
  // exact views count as the best finite one (a conservative stand-in).
  std::vector<double> v;
  double bestFinite = std::numeric_limits<double>::quiet_NaN();
  for (double x : views)
    if (std::isfinite(x)) {
      v.push_back(x);
      bestFinite = std::isnan(bestFinite) ? x : (higherIsBetter ? std::max(bestFinite, x) : std::min(bestFinite, x));
    }
  if (v.empty()) {
    for (double x : views)
      if (!std::isnan(x)) return x;
    return std::numeric_limits<double>::quiet_NaN();
  }
  v.resize(views.size(), bestFinite);
  const double n = double(v.size());
  double mean = 0.0;
  for (double x : v) mean += x;
  mean /= n;
  const double worst = higherIsBetter ? *std::min_element(v.begin(), v.end()) : *std::max_element(v.begin(), v.end());
  if (v.size() < 2) return worst;
  double ss = 0.0;
  for (double x : v) ss += (x - mean) * (x - mean);
  const double sd = std::sqrt(ss / (n - 1.0));
  const double margin = studentT95(int(v.size()) - 1) * sd * std::sqrt(1.0 + 1.0 / n);
  return higherIsBetter ? std::min(worst, mean - margin) : std::max(worst, mean + margin);
}

json modelJson(const QualityModel& m) {
  json j;
  j["fingerprint"] = m.fingerprint;
  j["mode"] = renderModeName(m.mode);
  j["views"] = m.views;
  j["width"] = m.width;
  j["height"] = m.height;
  j["psnrDefinition"] = kPsnrDefinition;
  json es = json::array();
  for (const auto& e : m.entries)
    es.push_back({{"knobs", e.knobs},
                  {"ms", e.ms},
                  {"psnr", numbers(e.psnr)},
                  {"depthP99", numbers(e.depthP99)},
                  {"missed", numbers(e.missed)}});
  j["settings"] = es;
  return j;
}

Result<QualityModel> modelFromJson(const json& j, const std::string& where) {
  try {
    QualityModel m;
    m.fingerprint = j.at("fingerprint").get<std::string>();
    auto mode = parseRenderMode(j.at("mode").get<std::string>());
    if (!mode) return invalidArgument(where + ": mode: " + mode.error().message);
    m.mode = *mode;
    m.views = j.at("views").get<int>();
    m.width = j.at("width").get<int>();
    m.height = j.at("height").get<int>();
    for (const json& e : j.at("settings")) {
      QualityModel::Entry en;
      en.knobs = e.at("knobs");
      if (!en.knobs.is_object()) return invalidArgument(where + ": settings[].knobs must be an object");
      en.ms = e.at("ms").get<double>();
      en.psnr = numbersFrom(e.at("psnr"));
      en.depthP99 = numbersFrom(e.value("depthP99", json::array()));
      en.missed = numbersFrom(e.value("missed", json::array()));
      m.entries.push_back(std::move(en));
    }
    return m;
  } catch (const std::exception& e) {
    return invalidArgument(where + ": not a quality model: " + e.what());
  }
}

Result<json> readJsonFile(const std::string& path, const std::string& what) {
  std::ifstream in(path);
  if (!in) return notFound("cannot read " + what + " '" + path + "'");
  std::stringstream ss;
  ss << in.rdbuf();
  try {
    return json::parse(ss.str());
  } catch (const std::exception& e) {
    return invalidArgument(what + " '" + path + "' is not JSON: " + e.what());
  }
}

json withChoice(json sceneJson, const QualityChoice& c) {
  applySetting(c.setting, sceneJson);
  sceneJson["render"].erase("quality");
  return sceneJson;
}

std::string modelPathFor(const std::string& volumePath) {
  if (volumePath.empty() || volumePath.rfind("procedural:", 0) == 0) return "";
  std::string p = volumePath;
  while (p.size() > 1 && p.back() == '/') p.pop_back();
  return p + ".quality.json";
}

Status saveModel(const QualityModel& m, const std::string& path) {
  json file{{"format", "brickray-quality/1"}, {"models", json::array()}};
  if (std::filesystem::exists(path)) {
    auto old = readJsonFile(path, "quality file");
    if (!old) return old.error();
    if (!old->is_object() || old->value("format", "") != "brickray-quality/1" || !(*old)["models"].is_array())
      return invalidArgument("'" + path + "' exists and is not a brickray quality file; not overwritten");
    for (const json& o : (*old)["models"])
      if (!(o.value("fingerprint", "") == m.fingerprint && o.value("mode", "") == renderModeName(m.mode)))
        file["models"].push_back(o);
  }
  file["models"].push_back(modelJson(m));
  const std::string tmp = path + ".tmp";
  {
    std::ofstream o(tmp, std::ios::trunc);
    o << file.dump(1) << "\n";
    o.close();
    if (!o) return invalidArgument("cannot write '" + tmp + "'");
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);  // whole or not at all
  if (ec) return invalidArgument("cannot write '" + path + "': " + ec.message());
  return okStatus();
}

Result<QualityModel> loadModel(const std::string& path, const std::string& fingerprint, RenderMode mode) {
  if (path.empty() || !std::filesystem::exists(path)) return notFound("no quality model at '" + path + "'");
  auto file = readJsonFile(path, "quality file");
  if (!file) return file.error();
  if (!file->is_object() || !(*file)["models"].is_array())
    return invalidArgument("'" + path + "' is not a brickray quality file");
  const std::string name = std::filesystem::path(path).filename().string();
  bool stale = false;
  for (const json& o : (*file)["models"]) {
    if (!(o.is_object() && o.value("fingerprint", "") == fingerprint && o.value("mode", "") == renderModeName(mode)))
      continue;
    // A model measured with another PSNR (before brickray's PSNR became the 8-bit sRGB image's)
    // does not predict this one: study again.
    if (o.value("psnrDefinition", "") != kPsnrDefinition) {
      stale = true;
      continue;
    }
    auto m = modelFromJson(o, name);
    if (!m) return m.error();
    m->origin = name;
    return m;
  }
  if (stale)
    return notFound("'" + name + "' has a model for this scene measured with another PSNR (linear RGB, by an earlier "
                    "build): run `brickray study SCENE --save-model` again");
  return notFound("'" + name + "' has no model for this scene (mode " + std::string(renderModeName(mode)) +
                  "; the scene's transfer function or other settings differ)");
}

std::string QualityChoice::summary(const QualityTarget& t) const {
  char buf[256];
  const bool psnr = t.metric == QualityTarget::Metric::kPsnr;
  std::snprintf(buf, sizeof buf, "target %s %s %.4g%s: %s; estimated %.4g%s in 95%% of views (from %d study views at %dx%d)%s, model %s",
                metricName(t.metric), psnr ? ">=" : "<=", t.value, psnr ? " dB" : " cells", setting.label().c_str(),
                estimate, psnr ? " dB" : " cells", views, width, height, met ? "" : "; the target is not reachable, the most accurate chosen",
                origin.c_str());
  return buf;
}

Result<QualityChoice> choose(const QualityModel& m, const QualityTarget& t) {
  if (!t.given()) return invalidArgument("render.quality: no target");
  const bool psnr = t.metric == QualityTarget::Metric::kPsnr;
  if (!psnr && m.mode != RenderMode::kIso)
    return invalidArgument("render.quality.target.depthError applies to render.mode 'iso' only; use psnr");
  const QualityModel::Entry* best = nullptr;     // fastest meeting the target
  const QualityModel::Entry* closest = nullptr;  // most accurate
  double bestV = 0.0, closestV = 0.0;
  for (const auto& e : m.entries) {
    const double v = predictedBound(psnr ? e.psnr : e.depthP99, psnr);
    if (std::isnan(v)) continue;
    if (!closest || (psnr ? v > closestV : v < closestV)) {
      closest = &e;
      closestV = v;
    }
    const bool meets = psnr ? v >= t.value : v <= t.value;
    if (meets && (!best || e.ms < best->ms)) {
      best = &e;
      bestV = v;
    }
  }
  if (!closest) return invalidArgument("the quality model has no setting with a " + std::string(metricName(t.metric)));
  const QualityModel::Entry& e = best ? *best : *closest;
  QualityChoice c;
  for (auto it = e.knobs.begin(); it != e.knobs.end(); ++it) c.setting.values.emplace_back(it.key(), *it);
  c.ms = e.ms;
  c.estimate = best ? bestV : closestV;
  c.met = best != nullptr;
  c.origin = m.origin;
  c.views = m.views;
  c.width = m.width;
  c.height = m.height;
  return c;
}

}  // namespace brickray

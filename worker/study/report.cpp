#include "worker/study/report.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <numeric>

#include "common/image_io.h"
#include "worker/study/plot.h"

namespace brickray::study {

using json = nlohmann::json;

namespace {

double metricOf(const SettingResult& s, const std::string& name) {
  auto it = s.metrics.find(name);
  return it == s.metrics.end() ? std::numeric_limits<double>::quiet_NaN() : it->second;
}

// a at least as accurate as b under m.
bool atLeastAsGood(double a, double b, const MetricInfo& m) { return m.higherIsBetter ? a >= b : a <= b; }

std::string fmtMs(double ms) {
  char buf[32];
  std::snprintf(buf, sizeof buf, ms < 10 ? "%.2f ms" : "%.1f ms", ms);
  return buf;
}

std::string fmtMetric(double v, const MetricInfo& m) {
  char buf[48];
  if (std::isinf(v)) return v > 0 ? "inf (exact)" : "-inf";
  if (m.unit == "dB") std::snprintf(buf, sizeof buf, "%.2f dB", v);
  else if (m.unit == "fraction") std::snprintf(buf, sizeof buf, "%.3g%%", 100.0 * v);
  else std::snprintf(buf, sizeof buf, "%.3g%s%s", v, m.unit.empty() ? "" : " ", m.unit.c_str());
  return buf;
}

const MetricInfo* findMetric(const StudyResult& r, const std::string& name) {
  for (const MetricInfo& m : r.metrics)
    if (m.name == name) return &m;
  return nullptr;
}

// The fastest setting whose metric meets `target` (npos when none does).
size_t fastestMeeting(const StudyResult& r, const MetricInfo& m, double target) {
  size_t best = std::string::npos;
  for (size_t i = 0; i < r.settings.size(); ++i) {
    const double v = metricOf(r.settings[i], m.name);
    if (std::isnan(v) || !atLeastAsGood(v, target, m)) continue;
    if (best == std::string::npos || r.settings[i].medianMs() < r.settings[best].medianMs()) best = i;
  }
  return best;
}

std::string tsvValue(double v) {
  if (std::isnan(v)) return "";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}

std::string tsvKnob(const json& v) {
  if (v.is_string()) return v.get<std::string>();
  if (v.is_object()) {
    std::string s;
    for (auto it = v.begin(); it != v.end(); ++it)
      s += (s.empty() ? "" : ",") + it.key() + ":" + (it->is_string() ? it->get<std::string>() : it->dump());
    return s;
  }
  return v.dump();
}

}  // namespace

std::vector<size_t> paretoFront(const StudyResult& r, const MetricInfo& m) {
  std::vector<size_t> order;
  for (size_t i = 0; i < r.settings.size(); ++i)
    if (!std::isnan(metricOf(r.settings[i], m.name))) order.push_back(i);
  // By time, and among equal times the most accurate first.
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    const double ta = r.settings[a].medianMs(), tb = r.settings[b].medianMs();
    if (ta != tb) return ta < tb;
    const double va = metricOf(r.settings[a], m.name), vb = metricOf(r.settings[b], m.name);
    return m.higherIsBetter ? va > vb : va < vb;
  });
  std::vector<size_t> front;
  for (size_t i : order) {
    const double v = metricOf(r.settings[i], m.name);
    if (front.empty() || (m.higherIsBetter ? v > metricOf(r.settings[front.back()], m.name)
                                           : v < metricOf(r.settings[front.back()], m.name)))
      front.push_back(i);
  }
  return front;
}

std::vector<std::string> verdict(const StudyResult& r) {
  std::vector<std::string> out;
  char buf[512];
  std::snprintf(buf, sizeof buf, "%s (%s, mode %s): %zu settings, %d view(s) at %dx%d, %d thread(s)",
                r.sceneName.c_str(), r.volume.c_str(), renderModeName(r.mode), r.settings.size(), r.views, r.width,
                r.height, r.threads);
  out.push_back(buf);
  out.push_back("reference: " + r.reference + " (" + fmtMs(r.referenceMs) + " per view)");
  auto target = [&](const char* metric, double value, const char* what) {
    const MetricInfo* m = findMetric(r, metric);
    if (!m) return;
    const size_t i = fastestMeeting(r, *m, value);
    if (i == std::string::npos) {
      std::snprintf(buf, sizeof buf, "%s: no setting reaches it", what);
    } else {
      const SettingResult& s = r.settings[i];
      std::snprintf(buf, sizeof buf, "%s: fastest %s (%s, %s)", what, s.setting.label().c_str(),
                    fmtMs(s.medianMs()).c_str(), fmtMetric(metricOf(s, metric), *m).c_str());
    }
    out.push_back(buf);
  };
  target("psnrWorst", 30.0, "30 dB (worst view)");
  target("psnrWorst", 40.0, "40 dB (worst view)");
  target("psnrWorst", 50.0, "50 dB (worst view)");
  if (r.mode == RenderMode::kIso) {
    target("depthP99", 0.1, "depth p99 <= 0.1 cell");
    target("depthP99", 0.01, "depth p99 <= 0.01 cell");
  }
  // The defaults.
  auto d = std::find_if(r.settings.begin(), r.settings.end(), [](const SettingResult& s) { return s.isDefault; });
  if (d == r.settings.end()) return out;
  const std::string key = r.mode == RenderMode::kIso ? "depthP99" : "psnrWorst";
  const MetricInfo* m = findMetric(r, key);
  const size_t di = size_t(d - r.settings.begin());
  const std::vector<size_t> front = paretoFront(r, *m);
  const bool on = std::find(front.begin(), front.end(), di) != front.end();
  const double dv = metricOf(*d, key);
  const size_t faster = fastestMeeting(r, *m, dv);  // fastest at least as accurate as the defaults
  std::snprintf(buf, sizeof buf, "the scene's settings (%s): %s, %s %s; %s the Pareto front of %s",
                d->setting.label().c_str(), fmtMs(d->medianMs()).c_str(), key.c_str(), fmtMetric(dv, *m).c_str(),
                on ? "on" : "off", key.c_str());
  out.push_back(buf);
  if (faster != std::string::npos && faster != di && r.settings[faster].medianMs() < d->medianMs()) {
    const SettingResult& f = r.settings[faster];
    std::snprintf(buf, sizeof buf, "  at least as accurate and faster: %s (%s, %.2fx faster, %s %s)",
                  f.setting.label().c_str(), fmtMs(f.medianMs()).c_str(), d->medianMs() / f.medianMs(), key.c_str(),
                  fmtMetric(metricOf(f, key), *m).c_str());
    out.push_back(buf);
  }
  return out;
}

json studyJson(const StudyResult& r) {
  json j;
  j["format"] = "brickray-study/1";
  j["scene"] = r.sceneName;
  j["volume"] = r.volume;
  j["mode"] = renderModeName(r.mode);
  j["views"] = r.views;
  j["width"] = r.width;
  j["height"] = r.height;
  j["threads"] = r.threads;
  j["fingerprint"] = r.fingerprint;
  j["reference"] = {{"description", r.reference}, {"ms", r.referenceMs}};
  json metrics = json::array();
  for (const MetricInfo& m : r.metrics)
    metrics.push_back({{"name", m.name}, {"unit", m.unit}, {"higherIsBetter", m.higherIsBetter}, {"what", m.what}});
  j["metrics"] = metrics;
  json settings = json::array();
  for (const SettingResult& s : r.settings) {
    json o;
    o["knobs"] = s.setting.knobsJson();
    o["label"] = s.setting.label();
    o["default"] = s.isDefault;
    o["describe"] = s.describe;
    o["ms"] = s.medianMs();
    o["msPerView"] = s.ms;
    for (const MetricInfo& m : r.metrics) o[m.name] = metricJson(metricOf(s, m.name));
    json pv = json::object();
    for (const auto& [name, v] : s.perView) {
      json a = json::array();
      for (double x : v) a.push_back(metricJson(x));
      pv[name] = a;
    }
    o["perView"] = pv;
    settings.push_back(o);
  }
  j["settings"] = settings;
  j["verdict"] = verdict(r);
  return j;
}

Result<std::vector<std::string>> writeStudy(const StudyResult& r, const std::string& dir) {
  namespace fs = std::filesystem;
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return invalidArgument("cannot create output folder '" + dir + "': " + ec.message());
  std::vector<std::string> written;
  auto writeText = [&](const std::string& name, const std::string& text) -> Status {
    const std::string path = (fs::path(dir) / name).string();
    std::ofstream o(path, std::ios::binary | std::ios::trunc);
    o << text;
    o.close();
    if (!o) return invalidArgument("cannot write '" + path + "'");
    written.push_back(path);
    return okStatus();
  };

  // The knob columns: every knob any setting has, in first-seen order.
  std::vector<std::string> knobs;
  for (const SettingResult& s : r.settings)
    for (const auto& [k, v] : s.setting.values)
      if (std::find(knobs.begin(), knobs.end(), k) == knobs.end()) knobs.push_back(k);
  std::string tsv;
  for (const std::string& k : knobs) tsv += k + "\t";
  tsv += "ms";
  for (const MetricInfo& m : r.metrics) tsv += "\t" + m.name;
  tsv += "\tdefault\n";
  for (const SettingResult& s : r.settings) {
    for (const std::string& k : knobs) {
      auto it = std::find_if(s.setting.values.begin(), s.setting.values.end(), [&](const auto& p) { return p.first == k; });
      tsv += (it == s.setting.values.end() ? std::string("-") : tsvKnob(it->second)) + "\t";
    }
    tsv += tsvValue(s.medianMs());
    for (const MetricInfo& m : r.metrics) tsv += "\t" + tsvValue(metricOf(s, m.name));
    tsv += s.isDefault ? "\tyes\n" : "\t\n";
  }
  if (Status st = writeText("study.tsv", tsv); !st) return st.error();
  if (Status st = writeText("study.json", studyJson(r).dump(2) + "\n"); !st) return st.error();

  for (const MetricInfo& m : r.metrics) {
    PlotSpec spec;
    spec.title = std::string(renderModeName(r.mode)) + " on " + r.volume + ": " + m.name + " vs time";
    spec.xLabel = "ms per frame (median of " + std::to_string(r.views) + " views)";
    spec.yLabel = m.name + (m.unit.empty() ? "" : " (" + m.unit + ")");
    spec.higherIsBetter = m.higherIsBetter;
    spec.logY = !m.higherIsBetter;  // errors span decades; PSNR is already logarithmic
    const std::vector<size_t> front = paretoFront(r, m);
    for (size_t i = 0; i < r.settings.size(); ++i) {
      const SettingResult& s = r.settings[i];
      PlotPoint p;
      p.x = s.medianMs();
      p.y = metricOf(s, m.name);
      p.onFront = std::find(front.begin(), front.end(), i) != front.end();
      p.isDefault = s.isDefault;
      if (s.isDefault) p.label = "scene settings";
      spec.points.push_back(p);
    }
    // The reference is exact by definition: on PSNR plots in the "exact" row at its time (error
    // axes are logarithmic and cannot show its 0).
    if (m.higherIsBetter) {
      PlotPoint p;
      p.x = r.referenceMs;
      p.y = std::numeric_limits<double>::infinity();
      p.isReference = true;
      spec.points.push_back(p);
    }
    const std::string path = (fs::path(dir) / ("pareto_" + m.name + ".png")).string();
    if (Status st = writePng(renderPlot(spec), path); !st) return st.error();
    written.push_back(path);
  }
  std::string v;
  for (const std::string& line : verdict(r)) v += line + "\n";
  if (Status st = writeText("verdict.txt", v); !st) return st.error();
  return written;
}

}  // namespace brickray::study

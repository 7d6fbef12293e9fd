#include "worker/study/study.h"

#include <tbb/global_control.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <memory>
#include <sstream>

#include "common/camera.h"
#include "common/importer.h"
#include "worker/render/open_source.h"
#include "worker/render/renderer.h"
#include "worker/study/metrics.h"

namespace brickray::study {

using json = nlohmann::json;
using KnobMap = std::map<std::string, json>;

namespace {

auto knobIs(const std::string& name, json value) {
  return [name, value](const KnobMap& m) {
    auto it = m.find(name);
    return it != m.end() && it->second == value;
  };
}

const std::vector<json> kSteps{2.0, 1.0, 0.5, 0.25, 0.125};

// Every knob of the mode, before --knobs narrows them.
std::vector<Knob> allKnobs(const Scene& scene, int levels) {
  std::vector<Knob> k;
  const json tri = "trilinear";
  // Knobs that only apply with the trilinear filter (the cell methods, the exact extremum).
  auto trilinear = [](const KnobMap& m) {
    auto it = m.find("filter");
    return it == m.end() || it->second == "trilinear";
  };
  switch (scene.mode) {
    case RenderMode::kIso:
      k.push_back({"filter", {"trilinear", "tricubic", "tricubic-prefiltered"}, nullptr});
      k.push_back({"iso.method", {"marmitt", "neubauer", "cardano"}, trilinear});
      k.push_back({"iso.tolerance", {1e-2, 1e-3, 1e-5}, [trilinear](const KnobMap& m) {
                     auto it = m.find("iso.method");
                     return !trilinear(m) || it == m.end() || it->second == "marmitt";
                   }});
      break;
    case RenderMode::kDvr:
      k.push_back({"dvr.step", kSteps, nullptr});
      k.push_back({"dvr.ertThreshold", {0.9, 0.95, 0.99, 1.0}, nullptr});
      k.push_back({"dvr.jitter", {false, true}, nullptr});
      k.push_back({"filter", {"trilinear", "tricubic", "tricubic-prefiltered"}, nullptr});
      break;
    case RenderMode::kMip:
    case RenderMode::kMinIp:
      k.push_back({"filter", {"trilinear", "tricubic", "tricubic-prefiltered"}, nullptr});
      k.push_back({"mip.exact", {false, true}, trilinear});
      k.push_back({"mip.step", kSteps, [](const KnobMap& m) { return !knobIs("mip.exact", true)(m); }});
      break;
    case RenderMode::kXray:
      k.push_back({"xray.step", kSteps, nullptr});
      k.push_back({"filter", {"trilinear", "tricubic", "tricubic-prefiltered"}, nullptr});
      break;
    case RenderMode::kSlice:
      k.push_back({"filter", {"trilinear", "tricubic", "tricubic-prefiltered"}, nullptr});
      break;
  }
  // Gradients shade iso-surfaces and (with shading) dvr samples; "filter" is "cell" unless
  // the filter is tricubic, so it is swept only then.
  if ((scene.mode == RenderMode::kIso || scene.mode == RenderMode::kDvr) && scene.shading)
    k.push_back({"gradient", {"cell", "central", "filter"}, nullptr});
  if (levels > 1) {
    std::vector<json> lods{json{{"mode", "full"}}};
    for (double f : {0.5, 1.0, 2.0, 4.0}) lods.push_back(json{{"mode", "auto"}, {"footprint", f}});
    for (int l = 1; l < levels; ++l) lods.push_back(json{{"mode", "level"}, {"level", l}});
    k.push_back({"lod", lods, nullptr});
  }
  return k;
}

// A combination is kept only when it means something new: gradient "filter" is "cell" for
// the trilinear filter.
bool meaningful(const KnobMap& m) {
  auto g = m.find("gradient");
  auto f = m.find("filter");
  if (g != m.end() && g->second == "filter" && (f == m.end() || f->second == "trilinear")) return false;
  return true;
}

void enumerate(const std::vector<Knob>& knobs, size_t i, KnobMap& m, Setting& cur, std::vector<Setting>& out) {
  if (i == knobs.size()) {
    if (meaningful(m)) out.push_back(cur);
    return;
  }
  const Knob& k = knobs[i];
  if (k.applies && !k.applies(m)) {
    enumerate(knobs, i + 1, m, cur, out);
    return;
  }
  for (const json& v : k.values) {
    m[k.name] = v;
    cur.values.emplace_back(k.name, v);
    enumerate(knobs, i + 1, m, cur, out);
    cur.values.pop_back();
    m.erase(k.name);
  }
}

json lodJson(const Scene& scene, int levels) {
  const LodOptions& l = scene.lod;
  if (l.mode == LodMode::kFull || (l.mode == LodMode::kDefault && levels <= 1)) return json{{"mode", "full"}};
  if (l.mode == LodMode::kLevel) return json{{"mode", "level"}, {"level", l.level}};
  return json{{"mode", "auto"}, {"footprint", l.footprint}};
}

// The scene's own value of a knob.
json currentValue(const Scene& s, const std::string& name, int levels) {
  if (name == "filter") return filterModeName(s.filter);
  if (name == "gradient") return gradientModeName(s.gradient);
  if (name == "iso.method") return isoMethodName(s.isoMethod);
  if (name == "iso.tolerance") return s.isoTolerance;
  if (name == "dvr.step") return s.dvr.step;
  if (name == "dvr.ertThreshold") return s.dvr.ertThreshold;
  if (name == "dvr.jitter") return s.dvr.jitter;
  if (name == "mip.exact") return s.mip.exact;
  if (name == "mip.step") return s.mip.step;
  if (name == "xray.step") return s.xray.step;
  if (name == "lod") return lodJson(s, levels);
  return nullptr;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// The analytic unit normals of a procedural field at an image's hits (NaN on a miss), facing
// the ray: the truth an iso render's normals are measured against.
std::vector<float> analyticNormals(const ProceduralField& field, const Camera& cam, const Image& img) {
  std::vector<float> n(img.pixelCount() * 3, std::numeric_limits<float>::quiet_NaN());
  const double h = 1e-5;
  for (int y = 0; y < img.height; ++y)
    for (int x = 0; x < img.width; ++x) {
      const float t = img.depthAt(x, y);
      if (!std::isfinite(t)) continue;
      const Ray r = cam.generateRay(x, y);
      const Vec3d p = r.org + r.dir * double(t);
      Vec3d g{(field.value(p + Vec3d{h, 0, 0}) - field.value(p - Vec3d{h, 0, 0})) / (2 * h),
              (field.value(p + Vec3d{0, h, 0}) - field.value(p - Vec3d{0, h, 0})) / (2 * h),
              (field.value(p + Vec3d{0, 0, h}) - field.value(p - Vec3d{0, 0, h})) / (2 * h)};
      const double len = length(g);
      if (!(len > 0.0)) continue;
      g = g / len;
      if (dot(g, r.dir) > 0.0) g = -g;
      float* o = &n[(size_t(y) * size_t(img.width) + size_t(x)) * 3];
      o[0] = float(g.x);
      o[1] = float(g.y);
      o[2] = float(g.z);
    }
  return n;
}

}  // namespace

CameraDesc studyView(const CameraDesc& camera, const StudyOptions& o, int i) {
  if (o.orbitFrames > 0) return orbitCamera(camera, (o.viewOffset + i) % o.orbitFrames, o.orbitFrames);
  // The golden angle (2π·0.381966…) between views: no two views a symmetry of the volume's
  // lattice apart (90°, 180°: a study of 4 views at right angles measures 1 view of a cube 4
  // times), every range of angles visited as views are added.
  constexpr int kSteps = 1 << 20;
  const double turn = std::fmod(double(o.viewOffset + i) * 0.38196601125010515, 1.0);
  return orbitCamera(camera, int(std::lround(turn * kSteps)) % kSteps, kSteps);
}

Result<std::vector<Knob>> knobsFor(const Scene& scene, int levels, const std::vector<std::string>& only) {
  std::vector<Knob> all = allKnobs(scene, levels);
  if (only.empty()) return all;
  std::vector<Knob> out;
  for (const std::string& name : only) {
    auto it = std::find_if(all.begin(), all.end(), [&](const Knob& k) { return k.name == name; });
    if (it == all.end()) {
      std::string known;
      for (const Knob& k : all) known += (known.empty() ? "" : ", ") + k.name;
      return invalidArgument("--knobs: '" + name + "' is not a knob of render.mode '" + renderModeName(scene.mode) +
                             "' on this volume (its knobs: " + (known.empty() ? "none" : known) + ")");
    }
  }
  for (const Knob& k : all)  // in the mode's order, so dependencies come first
    if (std::find(only.begin(), only.end(), k.name) != only.end()) out.push_back(k);
  return out;
}

Status setKnobValues(std::vector<Knob>& knobs, const std::vector<std::string>& entries) {
  for (const std::string& e : entries) {
    const size_t eq = e.find('=');
    if (eq == std::string::npos || eq == 0)
      return invalidArgument("--values '" + e + "': expected KNOB=V1,V2,... (e.g. dvr.step=1,0.5)");
    const std::string name = e.substr(0, eq);
    auto k = std::find_if(knobs.begin(), knobs.end(), [&](const Knob& x) { return x.name == name; });
    if (k == knobs.end())
      return invalidArgument("--values '" + e + "': '" + name + "' is not a knob this study sweeps");
    std::vector<json> vals;
    std::stringstream ss(e.substr(eq + 1));
    for (std::string v; std::getline(ss, v, ',');) {
      if (v.empty()) continue;
      try {
        vals.push_back(json::parse(v));
      } catch (const std::exception&) {
        vals.push_back(v);  // a bare word: a string value (trilinear, marmitt)
      }
    }
    if (vals.empty()) return invalidArgument("--values '" + e + "': no values");
    k->values = std::move(vals);
  }
  return okStatus();
}

std::vector<Setting> enumerateSettings(const std::vector<Knob>& knobs) {
  std::vector<Setting> out;
  KnobMap m;
  Setting cur;
  enumerate(knobs, 0, m, cur, out);
  return out;
}

Setting sceneSetting(const Scene& scene, const std::vector<Knob>& knobs) {
  // The scene's values, each knob only where it applies to them (as enumerate does).
  KnobMap m;
  Setting s;
  for (const Knob& k : knobs) {
    if (k.applies && !k.applies(m)) continue;
    // levels only matter for "lod", which knobsFor adds only with levels: the scene's lod as
    // given (default auto).
    json v = currentValue(scene, k.name, k.name == "lod" ? 2 : 1);
    m[k.name] = v;
    s.values.emplace_back(k.name, v);
  }
  return s;
}

Reference referenceFor(const Scene& scene, int levels, FilterMode filter) {
  Reference r;
  r.volumePath = scene.volumePath;
  json& p = r.patch;
  p["filter"] = filterModeName(filter);
  const bool cubic = isTricubic(filter);
  std::string what;
  switch (scene.mode) {
    case RenderMode::kIso:
      if (cubic) {
        p["iso"]["tolerance"] = 1e-9;
        what = "iso crossings of the B-spline refined to 1e-9 cell";
      } else {
        p["iso"]["method"] = "cardano";
        what = "iso method cardano (closed-form roots in double precision)";
      }
      break;
    case RenderMode::kDvr:
      p["dvr"] = {{"step", 1.0 / 32.0}, {"ertThreshold", 1.0}, {"jitter", false}};
      what = "dvr step 1/32 voxel, no early ray termination, no jitter";
      break;
    case RenderMode::kMip:
    case RenderMode::kMinIp:
      if (cubic) {  // the exact extremum is the trilinear cells'
        p["mip"] = {{"exact", false}, {"step", 1.0 / 32.0}};
        what = "mip step 1/32 voxel";
      } else {
        p["mip"]["exact"] = true;
        what = "exact extremum of the trilinear interpolant per cell";
      }
      break;
    case RenderMode::kXray:
      p["xray"]["step"] = 1.0 / 32.0;
      what = "xray step 1/32 voxel";
      break;
    case RenderMode::kSlice:
      what = "slices (point samples)";
      break;
  }
  if (scene.shading && (scene.mode == RenderMode::kIso || scene.mode == RenderMode::kDvr)) {
    p["gradient"] = cubic ? "filter" : "cell";
    what += cubic ? ", the B-spline's own gradient" : ", the interpolant's own gradient";
  }
  if (levels > 1) {
    p["lod"] = {{"mode", "full"}};
    what += ", full resolution";
  }
  what += std::string(", ") + filterModeName(filter) + " filter";
  // A procedural volume has a closed form: its reference samples the field 4x (or 3x, 2x)
  // finer, so every setting's error includes the reconstruction error of the study volume.
  if (scene.volumePath.rfind("procedural:", 0) == 0) {
    auto spec = parseProceduralSpec(scene.volumePath);
    if (spec) {
      const int64_t cells = spec->n - 1;
      int f = 4;
      while (f > 1 && f * cells + 1 > 385) --f;
      if (f > 1) {
        r.volumePath = "procedural:" + spec->name + ":" + std::to_string(f * cells + 1);
        if (scene.mode == RenderMode::kDvr) p["dvr"]["step"] = double(f) / 32.0;  // 1/32 of a study voxel
        if (scene.mode == RenderMode::kXray) p["xray"]["step"] = double(f) / 32.0;
        if (p.contains("mip") && p["mip"].contains("step")) p["mip"]["step"] = double(f) / 32.0;
        r.opacityUnit = 2.0 / double(cells);  // the study volume's voxel on [−1, 1]
        r.indexScale = f;
        what += "; the field sampled " + std::to_string(f) + "x finer (" + r.volumePath + ")";
      }
    }
  }
  r.description = what;
  return r;
}

std::vector<MetricInfo> metricsFor(RenderMode mode) {
  std::vector<MetricInfo> m{
      {"psnr", "dB", true, "PSNR of the 8-bit sRGB images against the reference's, median over the views"},
      {"psnrWorst", "dB", true, "PSNR of the worst view"},
      {"maxError", "", false, "largest channel error (linear RGB, 0..1) over the views"},
  };
  if (mode == RenderMode::kIso) {
    m.push_back({"depthMedian", "cells", false, "depth error where both hit, median over the views' pixels"});
    m.push_back({"depthP99", "cells", false, "depth error where both hit, 99th percentile"});
    m.push_back({"depthMax", "cells", false, "depth error where both hit, largest"});
    m.push_back({"missed", "fraction", false, "reference hits the setting misses"});
    m.push_back({"spurious", "fraction", false, "reference misses the setting hits"});
    m.push_back({"normalMedian", "deg", false, "normal error where both hit, median"});
    m.push_back({"normalP99", "deg", false, "normal error where both hit, 99th percentile"});
  }
  return m;
}

double SettingResult::medianMs() const { return median(ms); }

Result<StudyResult> runStudy(const StudyOptions& opt) {
  auto sceneJson = opt.sceneJson.is_null() ? readJsonFile(opt.scenePath, "scene file") : Result<json>(opt.sceneJson);
  if (!sceneJson) return sceneJson.error();
  const std::string baseDir = std::filesystem::path(opt.scenePath).parent_path().string();
  auto parse = [&](const json& j) -> Result<Scene> {
    auto s = parseScene(j.dump(), baseDir);
    if (!s) return Error{s.error().code, opt.scenePath + ": " + s.error().message};
    return s;
  };
  auto base = parse(*sceneJson);
  if (!base) return base.error();
  if (base->quality.given())
    return invalidArgument(opt.scenePath + ": render.quality: a study measures settings; remove the target");
  if (opt.views < 1) return invalidArgument("--views must be at least 1");

  auto source = render::openBrickSource(*base);
  if (!source) return source.error();
  render::BrickSource& src = **source;
  const int levels = src.levelCount();

  auto knobs = knobsFor(*base, levels, opt.knobs);
  if (!knobs) return knobs.error();
  knobs->erase(std::remove_if(knobs->begin(), knobs->end(),
                              [&](const Knob& k) {
                                return std::find(opt.skipKnobs.begin(), opt.skipKnobs.end(), k.name) !=
                                       opt.skipKnobs.end();
                              }),
               knobs->end());
  if (Status st = setKnobValues(*knobs, opt.values); !st) return st.error();
  std::vector<Setting> settings = enumerateSettings(*knobs);
  const Setting def = sceneSetting(*base, *knobs);
  const bool defSwept = std::any_of(settings.begin(), settings.end(),
                                    [&](const Setting& s) { return s.knobsJson() == def.knobsJson(); });
  if (!defSwept) settings.push_back(def);

  StudyResult res;
  res.sceneName = std::filesystem::path(opt.scenePath).filename().string();
  res.volume = (*sceneJson)["volume"].value("path", std::string());
  res.mode = base->mode;
  res.views = opt.views;
  res.width = opt.width > 0 ? opt.width : base->width;
  res.height = opt.height > 0 ? opt.height : base->height;
  res.metrics = metricsFor(base->mode);
  res.fingerprint = sceneFingerprint(*sceneJson);

  const int threads = opt.threads > 0 ? opt.threads : tbb::this_task_arena::max_concurrency();
  res.threads = threads;
  tbb::global_control parallelism(tbb::global_control::max_allowed_parallelism, size_t(threads));
  tbb::task_arena arena(threads);
  std::vector<CameraDesc> views;
  for (int i = 0; i < opt.views; ++i) views.push_back(studyView(base->camera, opt, i));

  // Renders a scene at view v, at the study's size: the image and its time.
  auto renderView = [&](render::BrickSource& s, render::RenderCache& cache, Scene sc, int v,
                        const render::FrameOptions& fo0, std::string* describe) -> Result<render::FrameResult> {
    sc.camera = views[size_t(v)];
    sc.width = res.width;
    sc.height = res.height;
    render::FrameOptions fo = fo0;
    fo.cache = &cache;
    fo.normals = sc.mode == RenderMode::kIso;
    Result<render::FrameResult> fr = Error{};
    arena.execute([&] { fr = render::renderFrame(sc, s, fo); });
    if (!fr) return fr.error();
    if (auto st = s.error(); !st) return st.error();
    if (describe) *describe = fr->mode;
    return fr;
  };

  // The reference views (on a finer volume for procedural ones).
  const Reference ref = referenceFor(*base, levels, opt.referenceFilter);
  res.reference = ref.description;
  json refJson = *sceneJson;
  {
    refJson["render"].merge_patch(ref.patch);
    refJson["volume"]["path"] = ref.volumePath;
    // Slices by voxel index lie at the same world place on the finer volume at f times the index.
    if (ref.indexScale > 1 && refJson["render"].contains("slices") && refJson["render"]["slices"].is_array())
      for (json& sl : refJson["render"]["slices"])
        if (sl.is_object() && sl.contains("index") && sl["index"].is_number())
          sl["index"] = sl["index"].get<double>() * double(ref.indexScale);
  }
  auto refScene = parse(refJson);
  if (!refScene) return refScene.error();
  std::unique_ptr<render::BrickSource> refOwned;
  render::BrickSource* refSrc = &src;
  if (ref.volumePath != base->volumePath) {
    auto o = render::openBrickSource(*refScene);
    if (!o) return o.error();
    refOwned = std::move(o).value();
    refSrc = refOwned.get();
  }
  std::optional<ProceduralField> field;
  if (base->volumePath.rfind("procedural:", 0) == 0)
    if (auto spec = parseProceduralSpec(base->volumePath)) field = spec->field;
  const Vec3d sp = src.info().spacing();
  const double cell = std::min({sp.x, sp.y, sp.z});

  if (opt.progress) opt.progress("reference: " + ref.description);
  std::vector<Image> refImages;
  std::vector<double> refMs;
  {
    render::RenderCache cache;
    render::FrameOptions fo;
    fo.opacityUnit = ref.opacityUnit;
    for (int v = 0; v < opt.views; ++v) {
      auto fr = renderView(*refSrc, cache, *refScene, v, fo, nullptr);
      if (!fr) return fr.error();
      refMs.push_back(fr->renderSeconds * 1e3);
      refImages.push_back(std::move(fr->image));
    }
  }
  res.referenceMs = median(refMs);

  render::RenderCache cache;
  {  // An untimed frame builds the grids and the selectors the settings share.
    auto warm = renderView(src, cache, *base, 0, {}, nullptr);
    if (!warm) return warm.error();
  }
  int index = 0;
  for (const Setting& s : settings) {
    ++index;
    json sj = *sceneJson;
    applySetting(s, sj);
    auto scene = parse(sj);
    if (!scene) return Error{scene.error().code, "setting " + s.label() + ": " + scene.error().message};
    SettingResult r;
    r.setting = s;
    r.isDefault = s.knobsJson() == def.knobsJson();
    SurfaceError surf;
    for (int v = 0; v < opt.views; ++v) {
      std::vector<double> times;
      Image img;
      for (int rep = 0; rep < std::max(1, opt.repeat); ++rep) {
        auto fr = renderView(src, cache, *scene, v, {}, &r.describe);
        if (!fr) return Error{fr.error().code, "setting " + s.label() + ": " + fr.error().message};
        times.push_back(fr->renderSeconds * 1e3);
        img = std::move(fr->image);
      }
      r.ms.push_back(median(times));
      const RgbError e = rgbError(refImages[size_t(v)], img);
      r.perView["psnr"].push_back(e.psnr());
      r.perView["maxError"].push_back(e.maxError);
      if (base->mode == RenderMode::kIso) {
        SurfaceError one;
        std::vector<float> truth;
        if (field) {
          auto cam = Camera::create(views[size_t(v)], res.width, res.height);
          if (cam) truth = analyticNormals(*field, *cam, img);
        }
        one.add(refImages[size_t(v)], img, cell, field ? &truth : nullptr);
        r.perView["depthP99"].push_back(quantile(one.depth, 0.99));
        r.perView["missed"].push_back(one.missedFraction());
        surf.merge(one);
      }
    }
    const std::vector<double>& ps = r.perView["psnr"];
    r.metrics["psnr"] = median(ps);
    r.metrics["psnrWorst"] = *std::min_element(ps.begin(), ps.end());
    const std::vector<double>& me = r.perView["maxError"];
    r.metrics["maxError"] = *std::max_element(me.begin(), me.end());
    if (base->mode == RenderMode::kIso) {
      r.metrics["depthMedian"] = quantile(surf.depth, 0.5);
      r.metrics["depthP99"] = quantile(surf.depth, 0.99);
      r.metrics["depthMax"] = quantile(surf.depth, 1.0);
      r.metrics["missed"] = surf.missedFraction();
      r.metrics["spurious"] = surf.spuriousFraction();
      r.metrics["normalMedian"] = quantile(surf.normalDeg, 0.5);
      r.metrics["normalP99"] = quantile(surf.normalDeg, 0.99);
    }
    if (opt.progress) {
      char buf[128];
      std::snprintf(buf, sizeof buf, "[%d/%zu] %8.1f ms  psnr %6.2f dB  ", index, settings.size(), r.medianMs(),
                    r.metrics["psnr"]);
      opt.progress(buf + s.label() + (r.isDefault ? "  (scene default)" : ""));
    }
    res.settings.push_back(std::move(r));
  }
  return res;
}

}  // namespace brickray::study

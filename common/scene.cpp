#include "common/scene.h"

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <algorithm>
#include <cstring>
#include <exception>
#include <filesystem>
#include <initializer_list>
#include <limits>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "common/image.h"
#include "common/mesh.h"
#include "common/volume.h"

namespace brickray {

const char* isoMethodName(IsoMethod m) {
  switch (m) {
    case IsoMethod::kMarmitt:
      return "marmitt";
    case IsoMethod::kNeubauer:
      return "neubauer";
    case IsoMethod::kCardano:
      return "cardano";
  }
  return "unknown";
}

const char* filterModeName(FilterMode f) {
  switch (f) {
    case FilterMode::kTrilinear:
      return "trilinear";
    case FilterMode::kTricubic:
      return "tricubic";
    case FilterMode::kTricubicPrefiltered:
      return "tricubic-prefiltered";
  }
  return "unknown";
}

const char* gradientModeName(GradientMode g) {
  switch (g) {
    case GradientMode::kCell:
      return "cell";
    case GradientMode::kCentral:
      return "central";
    case GradientMode::kFilter:
      return "filter";
  }
  return "unknown";
}

Result<IsoMethod> parseIsoMethod(const std::string& name) {
  for (IsoMethod m : {IsoMethod::kMarmitt, IsoMethod::kNeubauer, IsoMethod::kCardano})
    if (name == isoMethodName(m)) return m;
  return invalidArgument("unknown iso method '" + name + "' (accepted: marmitt, neubauer, cardano)");
}

namespace {

using json = nlohmann::json;

constexpr int kMaxImageSize = 16384;

// Thrown only inside this file and turned into an Error by parseScene; the first problem
// found wins.
struct SceneError {
  Error error;
};

[[noreturn]] void fail(std::string msg, ErrorCode code = ErrorCode::kInvalidArgument) {
  throw SceneError{{code, std::move(msg)}};
}

std::string childPath(const std::string& path, const std::string& key) { return path.empty() ? key : path + "." + key; }
std::string elementPath(const std::string& path, size_t i) { return path + "[" + std::to_string(i) + "]"; }

std::string fmt(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

[[noreturn]] void wrongType(const json& j, const std::string& path, const char* expected) {
  fail(path + ": expected " + expected + ", got " + j.type_name());
}

// A JSON object whose keys are checked against a fixed list on construction.
class Object {
 public:
  Object(const json& j, std::string path, std::initializer_list<const char*> known) : j_(j), path_(std::move(path)) {
    if (!j.is_object()) wrongType(j, path_.empty() ? "scene" : path_, "an object");
    for (const auto& item : j.items()) {
      bool found = false;
      for (const char* k : known) found = found || item.key() == k;
      if (found) continue;
      std::string list;
      for (const char* k : known) list += (list.empty() ? "" : ", ") + std::string(k);
      fail("unknown key '" + childPath(path_, item.key()) + "' (known: " + list + ")");
    }
  }

  const json* find(const char* key) const {
    auto it = j_.find(key);
    return it == j_.end() ? nullptr : &*it;
  }
  const json& require(const char* key, const char* why = nullptr) const {
    if (const json* v = find(key)) return *v;
    fail("missing required key '" + path(key) + "'" + (why ? std::string(" (") + why + ")" : std::string()));
  }
  std::string path(const char* key) const { return childPath(path_, key); }

 private:
  const json& j_;
  std::string path_;
};

double finiteNumber(const json& j, const std::string& path) {
  if (!j.is_number()) wrongType(j, path, "a number");
  const double v = j.get<double>();
  if (!std::isfinite(v)) fail(path + ": must be finite, got " + fmt(v));
  return v;
}

double numberIn(const json& j, const std::string& path, double lo, double hi) {
  const double v = finiteNumber(j, path);
  if (!(v >= lo && v <= hi)) fail(path + ": must be in [" + fmt(lo) + ", " + fmt(hi) + "], got " + fmt(v));
  return v;
}

double positiveNumber(const json& j, const std::string& path) {
  const double v = finiteNumber(j, path);
  if (!(v > 0.0)) fail(path + ": must be positive, got " + fmt(v));
  return v;
}

// Integers may be written 512 or 512.0; 1.5 is an error.
int64_t integerIn(const json& j, const std::string& path, int64_t lo, int64_t hi) {
  if (!j.is_number()) wrongType(j, path, "an integer");
  int64_t v;
  if (j.is_number_unsigned()) {
    const uint64_t u = j.get<uint64_t>();
    v = u > uint64_t(std::numeric_limits<int64_t>::max()) ? std::numeric_limits<int64_t>::max() : int64_t(u);
  } else if (j.is_number_integer()) {
    v = j.get<int64_t>();
  } else {
    const double d = j.get<double>();
    if (!std::isfinite(d) || d != std::floor(d)) fail(path + ": expected an integer, got " + fmt(d));
    if (d < double(lo) || d > double(hi))
      fail(path + ": must be in [" + std::to_string(lo) + ", " + std::to_string(hi) + "], got " + fmt(d));
    v = int64_t(d);
  }
  if (v < lo || v > hi)
    fail(path + ": must be in [" + std::to_string(lo) + ", " + std::to_string(hi) + "], got " + j.dump());
  return v;
}

std::string stringValue(const json& j, const std::string& path) {
  if (!j.is_string()) wrongType(j, path, "a string");
  return j.get<std::string>();
}

bool boolean(const json& j, const std::string& path) {
  if (!j.is_boolean()) wrongType(j, path, "a boolean");
  return j.get<bool>();
}

const json& arrayOf(const json& j, const std::string& path, size_t minSize, size_t maxSize, const char* what) {
  if (!j.is_array()) wrongType(j, path, what);
  if (j.size() < minSize || j.size() > maxSize)
    fail(path + ": expected " + what + ", got " + std::to_string(j.size()) + " elements");
  return j;
}

// Each component is checked by `component(json, path)`.
template <class T, class F>
Vec3<T> vec3(const json& j, const std::string& path, F&& component) {
  arrayOf(j, path, 3, 3, "an array of 3 numbers");
  Vec3<T> v;
  for (size_t i = 0; i < 3; ++i) v[int(i)] = T(component(j[i], elementPath(path, i)));
  return v;
}

Vec3d finiteVec3(const json& j, const std::string& path) { return vec3<double>(j, path, finiteNumber); }

Vec3f colour(const json& j, const std::string& path) {
  return vec3<float>(j, path, [](const json& c, const std::string& p) { return numberIn(c, p, 0.0, 1.0); });
}

// Default iso-surface colours, picked in sRGB for being distinct side by side and converted to
// linear. The first is bone/ivory: a single iso-surface of CT data reads as bone.
Vec3f paletteColour(size_t i) {
  static const unsigned char kSrgb[][3] = {
      {240, 230, 210},  // ivory
      {214, 96, 77},    // coral red
      {70, 130, 180},   // steel blue
      {122, 170, 110},  // sage green
      {230, 180, 60},   // golden yellow
      {150, 120, 200},  // lavender
      {60, 170, 170},   // teal
      {220, 120, 160},  // rose
  };
  const auto& c = kSrgb[i % (sizeof kSrgb / sizeof kSrgb[0])];
  return {srgbToLinear(c[0] / 255.0f), srgbToLinear(c[1] / 255.0f), srgbToLinear(c[2] / 255.0f)};
}

void parseVolume(const json& j, const std::string& baseDir, Scene& scene) {
  const Object o(j, "volume", {"path", "timestep", "dims", "type", "spacing", "grid"});
  std::string path = stringValue(o.require("path"), o.path("path"));
  if (path.empty()) fail(o.path("path") + ": must not be empty");
  // Joined without normalising: "a/link/../b" must mean what the kernel makes of it.
  // "procedural:..." names a built-in volume (see loadVolume), not a file.
  if (!baseDir.empty() && path.rfind("procedural:", 0) != 0 && std::filesystem::path(path).is_relative())
    path = (std::filesystem::path(baseDir) / path).string();
  scene.volumePath = path;
  if (const json* v = o.find("timestep"))
    scene.timestep = integerIn(*v, o.path("timestep"), 0, std::numeric_limits<int64_t>::max());
  if (const json* v = o.find("dims"))
    scene.import.dims = vec3<int64_t>(*v, o.path("dims"), [](const json& c, const std::string& p) {
      return integerIn(c, p, 1, std::numeric_limits<int32_t>::max());
    });
  if (const json* v = o.find("type")) {
    auto type = parseVoxelType(stringValue(*v, o.path("type")));
    if (!type.ok()) fail(o.path("type") + ": " + type.error().message);
    scene.import.type = *type;
  }
  if (const json* v = o.find("spacing")) scene.import.spacing = vec3<double>(*v, o.path("spacing"), positiveNumber);
  if (const json* v = o.find("grid")) {
    scene.import.grid = stringValue(*v, o.path("grid"));
    if (scene.import.grid.empty()) fail(o.path("grid") + ": must not be empty");
  }
}

void parseCamera(const json& j, CameraDesc& cam) {
  const Object o(j, "camera", {"type", "eye", "lookAt", "up", "fovy", "height"});
  cam = CameraDesc{};
  if (const json* v = o.find("type")) {
    const std::string type = stringValue(*v, o.path("type"));
    if (type == "perspective")
      cam.type = CameraDesc::Type::kPerspective;
    else if (type == "orthographic")
      cam.type = CameraDesc::Type::kOrthographic;
    else
      fail(o.path("type") + ": unknown camera type '" + type + "' (accepted: perspective, orthographic)");
  }
  cam.eye = finiteVec3(o.require("eye"), o.path("eye"));
  cam.lookAt = finiteVec3(o.require("lookAt"), o.path("lookAt"));
  if (const json* v = o.find("up")) cam.up = finiteVec3(*v, o.path("up"));
  if (cam.type == CameraDesc::Type::kPerspective) {
    if (o.find("height")) fail(o.path("height") + ": not allowed for a perspective camera (use camera.fovy)");
    if (const json* v = o.find("fovy")) {
      cam.fovy = finiteNumber(*v, o.path("fovy"));
      if (!(cam.fovy > 0.0 && cam.fovy < 180.0))
        fail(o.path("fovy") + ": must be in (0, 180) degrees, got " + fmt(cam.fovy));
    }
  } else {
    if (o.find("fovy")) fail(o.path("fovy") + ": not allowed for an orthographic camera (use camera.height)");
    cam.height = positiveNumber(o.require("height", "orthographic camera"), o.path("height"));
  }
}

void parseImage(const json& j, Scene& scene) {
  const Object o(j, "image", {"width", "height"});
  if (const json* v = o.find("width")) scene.width = int(integerIn(*v, o.path("width"), 1, kMaxImageSize));
  if (const json* v = o.find("height")) scene.height = int(integerIn(*v, o.path("height"), 1, kMaxImageSize));
}

void parseIso(const json* j, Scene& scene) {
  if (!j) fail("missing required key 'render.iso.values' (render.mode 'iso')");
  const Object o(*j, "render.iso", {"values", "method", "tolerance", "colors", "opacities"});
  const std::string valuesPath = o.path("values");
  const json& values =
      arrayOf(o.require("values"), valuesPath, 1, std::numeric_limits<size_t>::max(), "a non-empty array of numbers");
  scene.iso.clear();
  for (size_t i = 0; i < values.size(); ++i)
    scene.iso.push_back({finiteNumber(values[i], elementPath(valuesPath, i)), paletteColour(i)});
  if (const json* v = o.find("method")) {
    auto method = parseIsoMethod(stringValue(*v, o.path("method")));
    if (!method.ok()) fail(o.path("method") + ": " + method.error().message);
    scene.isoMethod = *method;
  }
  if (const json* v = o.find("tolerance")) scene.isoTolerance = numberIn(*v, o.path("tolerance"), 1e-9, 0.5);
  // One entry per iso-value: colours [r, g, b], opacities in [0, 1].
  auto perValue = [&](const char* key, const char* what, const char* noun, auto&& each) {
    const json* v = o.find(key);
    if (!v) return;
    const std::string path = o.path(key);
    if (!v->is_array()) wrongType(*v, path, what);
    if (v->size() != values.size())
      fail(path + ": expected one " + noun + " per entry of " + valuesPath + " (" + std::to_string(values.size()) +
           "), got " + std::to_string(v->size()));
    for (size_t i = 0; i < v->size(); ++i) each(scene.iso[i], (*v)[i], elementPath(path, i));
  };
  perValue("colors", "an array of [r, g, b] colours", "colour",
           [](IsoSurfaceDesc& d, const json& c, const std::string& p) { d.color = colour(c, p); });
  perValue("opacities", "an array of numbers in [0, 1]", "opacity", [](IsoSurfaceDesc& d, const json& c, const std::string& p) {
    d.opacity = float(numberIn(c, p, 0.0, 1.0));
  });
}

// A sample spacing in voxels.
double stepValue(const json& j, const std::string& path) { return numberIn(j, path, 1.0 / 1024.0, 64.0); }

void parseDvr(const json& j, DvrOptions& d) {
  const Object o(j, "render.dvr", {"step", "ertThreshold", "jitter"});
  if (const json* v = o.find("step")) d.step = stepValue(*v, o.path("step"));
  if (const json* v = o.find("ertThreshold")) {
    d.ertThreshold = finiteNumber(*v, o.path("ertThreshold"));
    if (!(d.ertThreshold > 0.0 && d.ertThreshold <= 1.0))
      fail(o.path("ertThreshold") + ": must be in (0, 1] (1 disables early ray termination), got " +
           fmt(d.ertThreshold));
  }
  if (const json* v = o.find("jitter")) d.jitter = boolean(*v, o.path("jitter"));
}

void parseMip(const json& j, MipOptions& m) {
  const Object o(j, "render.mip", {"step", "exact"});
  if (const json* v = o.find("step")) m.step = stepValue(*v, o.path("step"));
  if (const json* v = o.find("exact")) m.exact = boolean(*v, o.path("exact"));
}

void parseXray(const json* j, XrayOptions& x, bool required) {
  if (!j) {
    if (required) fail("missing required key 'render.xray.muScale' (render.mode 'xray')");
    return;
  }
  const Object o(*j, "render.xray", {"step", "muScale", "valueOffset"});
  if (const json* v = o.find("step")) x.step = stepValue(*v, o.path("step"));
  if (const json* v = o.find("muScale")) {
    x.muScale = finiteNumber(*v, o.path("muScale"));
  } else if (required) {
    fail("missing required key 'render.xray.muScale' (render.mode 'xray')");
  }
  if (const json* v = o.find("valueOffset")) x.valueOffset = finiteNumber(*v, o.path("valueOffset"));
}

void parseLod(const json& j, LodOptions& l) {
  const Object o(j, "render.lod", {"mode", "level", "footprint", "wait"});
  if (const json* v = o.find("mode")) {
    const std::string m = stringValue(*v, o.path("mode"));
    if (m == "auto") l.mode = LodMode::kAuto;
    else if (m == "full") l.mode = LodMode::kFull;
    else if (m == "level") l.mode = LodMode::kLevel;
    else fail(o.path("mode") + ": unknown mode '" + m + "' (accepted: auto, full, level)");
  }
  if (const json* v = o.find("level")) {
    l.level = int(numberIn(*v, o.path("level"), 0, 30));
    if (double(l.level) != v->get<double>()) fail(o.path("level") + ": must be an integer level, got " + v->dump());
    if (!o.find("mode")) l.mode = LodMode::kLevel;
    else if (l.mode != LodMode::kLevel) fail(o.path("level") + ": needs render.lod.mode 'level'");
  } else if (l.mode == LodMode::kLevel) {
    fail("missing required key 'render.lod.level' (render.lod.mode 'level')");
  }
  if (const json* v = o.find("footprint")) l.footprint = numberIn(*v, o.path("footprint"), 1.0 / 64.0, 64.0);
  if (const json* v = o.find("wait")) {
    const std::string w = stringValue(*v, o.path("wait"));
    if (w == "exact") l.wait = LodWait::kExact;
    else if (w == "resident") l.wait = LodWait::kResident;
    else fail(o.path("wait") + ": unknown value '" + w + "' (accepted: exact, resident)");
  }
}

void parseSlices(const json& j, std::vector<SliceDesc>& slices) {
  const std::string path = "render.slices";
  arrayOf(j, path, 1, 64, "an array of 1 to 64 slice objects");
  for (size_t i = 0; i < j.size(); ++i) {
    const std::string p = elementPath(path, i);
    const Object o(j[i], p, {"axis", "index", "point", "normal", "opacity"});
    SliceDesc s;
    if (const json* a = o.find("axis")) {
      const std::string name = stringValue(*a, o.path("axis"));
      static const char* kAxes[] = {"i", "j", "k"};
      static const char* kXyz[] = {"x", "y", "z"};
      for (int k = 0; k < 3; ++k)
        if (name == kAxes[k] || name == kXyz[k]) s.axis = k;
      if (s.axis < 0) fail(o.path("axis") + ": unknown axis '" + name + "' (accepted: x, y, z or i, j, k)");
      if (o.find("point") || o.find("normal"))
        fail(p + ": give either axis and index or point and normal, not both");
      s.index = finiteNumber(o.require("index", "a slice by axis"), o.path("index"));
    } else {
      if (o.find("index")) fail(o.path("index") + ": needs " + o.path("axis"));
      s.point = finiteVec3(o.require("point", "a slice without axis"), o.path("point"));
      s.normal = finiteVec3(o.require("normal", "a slice without axis"), o.path("normal"));
      const double len = length(s.normal);
      if (!(len > 0.0)) fail(o.path("normal") + ": must not be the zero vector");
      s.normal = s.normal / len;
    }
    if (const json* v = o.find("opacity")) s.opacity = float(numberIn(*v, o.path("opacity"), 0.0, 1.0));
    slices.push_back(s);
  }
}

void parseQuality(const json& j, QualityTarget& q) {
  const Object o(j, "render.quality", {"target"});
  const Object t(o.require("target"), "render.quality.target", {"psnr", "depthError"});
  const json* psnr = t.find("psnr");
  const json* depth = t.find("depthError");
  if (psnr && depth) fail("render.quality.target: give one of psnr and depthError, not both");
  if (psnr) {
    q.metric = QualityTarget::Metric::kPsnr;
    q.value = numberIn(*psnr, t.path("psnr"), 1.0, 200.0);
  } else if (depth) {
    q.metric = QualityTarget::Metric::kDepthError;
    q.value = numberIn(*depth, t.path("depthError"), 1e-9, 1e3);
  } else {
    fail("render.quality.target: needs psnr (dB) or depthError (cells)");
  }
}

void parseRender(const json* j, Scene& scene) {
  const json empty = json::object();
  const Object o(j ? *j : empty, "render",
                 {"mode", "iso", "shading", "dvr", "mip", "xray", "slices", "lod", "filter", "gradient", "quality"});
  if (const json* v = o.find("mode")) {
    auto mode = parseRenderMode(stringValue(*v, o.path("mode")));
    if (!mode) fail(o.path("mode") + ": " + mode.error().message);
    scene.mode = *mode;
  }
  // Blocks of other modes may stay in a scene (a client switching modes keeps them); they are
  // checked all the same.
  if (scene.mode == RenderMode::kIso || o.find("iso")) parseIso(o.find("iso"), scene);
  scene.shading = scene.mode == RenderMode::kIso;
  if (const json* v = o.find("shading")) scene.shading = boolean(*v, o.path("shading"));
  if (const json* v = o.find("dvr")) parseDvr(*v, scene.dvr);
  if (const json* v = o.find("mip")) parseMip(*v, scene.mip);
  parseXray(o.find("xray"), scene.xray, scene.mode == RenderMode::kXray);
  if (const json* v = o.find("slices")) parseSlices(*v, scene.slices);
  if (const json* v = o.find("lod")) parseLod(*v, scene.lod);
  if (const json* v = o.find("filter")) {
    const std::string f = stringValue(*v, o.path("filter"));
    if (f == "trilinear") scene.filter = FilterMode::kTrilinear;
    else if (f == "tricubic") scene.filter = FilterMode::kTricubic;
    else if (f == "tricubic-prefiltered") scene.filter = FilterMode::kTricubicPrefiltered;
    else fail(o.path("filter") + ": unknown filter '" + f + "' (accepted: trilinear, tricubic, tricubic-prefiltered)");
  }
  if (const json* v = o.find("gradient")) {
    const std::string g = stringValue(*v, o.path("gradient"));
    if (g == "cell") scene.gradient = GradientMode::kCell;
    else if (g == "central") scene.gradient = GradientMode::kCentral;
    else if (g == "filter") scene.gradient = GradientMode::kFilter;
    else fail(o.path("gradient") + ": unknown gradient '" + g + "' (accepted: cell, central, filter)");
  }
  if (const json* v = o.find("quality")) parseQuality(*v, scene.quality);
  if (scene.quality.metric == QualityTarget::Metric::kDepthError && scene.mode != RenderMode::kIso)
    fail("render.quality.target.depthError applies to render.mode 'iso' only; use psnr");
  if (isTricubic(scene.filter) && scene.mip.exact &&
      (scene.mode == RenderMode::kMip || scene.mode == RenderMode::kMinIp))
    fail("render.mip.exact: the exact extremum is that of the trilinear cells; it needs render.filter 'trilinear' "
         "(tricubic samples at render.mip.step)");
  if (scene.mode == RenderMode::kSlice && scene.slices.empty())
    fail("missing required key 'render.slices' (render.mode 'slice')");
}

// [[value, c1, ...], ...]: an array of points of n numbers each.
std::vector<std::vector<double>> pointList(const json& j, const std::string& path, size_t n, const char* what) {
  if (!j.is_array()) wrongType(j, path, what);
  if (j.empty()) fail(path + ": needs at least one point");
  std::vector<std::vector<double>> pts;
  for (size_t i = 0; i < j.size(); ++i) {
    const std::string p = elementPath(path, i);
    arrayOf(j[i], p, n, n, n == 4 ? "[value, r, g, b]" : "[value, alpha]");
    std::vector<double> pt;
    for (size_t c = 0; c < n; ++c) pt.push_back(finiteNumber(j[i][c], elementPath(p, c)));
    pts.push_back(std::move(pt));
  }
  return pts;
}

std::string readTextFile(const std::string& path, const std::string& key) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) fail(key + ": cannot open '" + path + "': " + std::strerror(errno), ErrorCode::kNotFound);
  std::string text;
  char buf[1 << 14];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) text.append(buf, n);
  const bool failed = std::ferror(f);
  std::fclose(f);
  if (failed) fail(key + ": cannot read '" + path + "'");
  return text;
}

void parseTransferFunction(const json& j, const std::string& baseDir, SceneFiles files, TransferFunctionDesc& tf) {
  const std::string where = "transferFunction";
  const Object o(j, where, {"colormap", "colors", "range", "opacity", "preset", "presetName"});
  tf.given = true;
  const int colourSources = int(o.find("colormap") != nullptr) + int(o.find("colors") != nullptr) +
                            int(o.find("preset") != nullptr);
  if (colourSources > 1) fail(where + ": give one of colormap, colors and preset");
  if (o.find("presetName") && !o.find("preset")) fail(o.path("presetName") + ": needs " + o.path("preset"));
  if (const json* v = o.find("preset")) {
    // A ParaView preset file (a path), or its content inline (the JSON array or object).
    std::string name;
    if (const json* n = o.find("presetName")) name = stringValue(*n, o.path("presetName"));
    std::string text, source = o.path("preset");
    if (v->is_array() || v->is_object()) {
      text = v->dump();
    } else {
      std::string path = stringValue(*v, o.path("preset"));
      if (files == SceneFiles::kNone)
        fail(o.path("preset") + ": this server reads no file a client names; send the preset's content (the "
             "ParaView JSON array or object) instead of a path (brickray client does so for a scene file's preset)",
             ErrorCode::kPermissionDenied);
      if (!baseDir.empty() && std::filesystem::path(path).is_relative())
        path = (std::filesystem::path(baseDir) / path).string();
      text = readTextFile(path, o.path("preset"));
      source = path;
    }
    auto preset = TransferFunction::fromParaViewPreset(text, name, source);
    if (!preset.ok()) fail(o.path("preset") + ": " + preset.error().message, preset.error().code);
    tf.colors = preset->colorPoints();
    tf.opacity = preset->opacityPoints();
  }
  if (const json* v = o.find("colormap")) {
    tf.colormap = stringValue(*v, o.path("colormap"));
    auto check = TransferFunction::builtinColormap(tf.colormap, 0.0, 1.0, o.path("colormap"));
    if (!check.ok()) fail(check.error().message);
  }
  if (const json* v = o.find("range")) {
    if (!o.find("colormap")) fail(o.path("range") + ": applies to " + o.path("colormap") + " only");
    arrayOf(*v, o.path("range"), 2, 2, "[lo, hi]");
    tf.rangeLo = finiteNumber((*v)[0], elementPath(o.path("range"), 0));
    tf.rangeHi = finiteNumber((*v)[1], elementPath(o.path("range"), 1));
    if (!(tf.rangeLo < tf.rangeHi))
      fail(o.path("range") + ": lo must be below hi, got [" + fmt(tf.rangeLo) + ", " + fmt(tf.rangeHi) + "]");
    tf.hasRange = true;
  }
  if (const json* v = o.find("colors")) {
    tf.colors.clear();
    for (const auto& p : pointList(*v, o.path("colors"), 4, "an array of [value, r, g, b] points"))
      tf.colors.push_back({p[0], Vec3f(float(p[1]), float(p[2]), float(p[3]))});
  }
  if (const json* v = o.find("opacity")) {
    tf.opacity.clear();
    for (const auto& p : pointList(*v, o.path("opacity"), 2, "an array of [value, alpha] points"))
      tf.opacity.push_back({p[0], float(p[1])});
  }
  // Order and ranges are checked by the transfer function itself (errors name the point).
  const std::vector<TfColorPoint> anyColour{{0.0, Vec3f(0, 0, 0)}};
  const std::vector<TfOpacityPoint> anyOpacity{{0.0, 1.0f}};
  auto check = TransferFunction::create(tf.colors.empty() ? anyColour : tf.colors,
                                        tf.opacity.empty() ? anyOpacity : tf.opacity, where);
  if (!check.ok()) fail(check.error().message);
}

// The most vertices and triangles a scene may give inline (larger meshes come as files).
constexpr size_t kMaxInlineElements = 1u << 20;

void parseSurfaces(const json& j, const std::string& baseDir, std::vector<SurfaceDesc>& surfaces) {
  const std::string path = "surfaces";
  arrayOf(j, path, 0, 256, "an array of at most 256 surface objects");
  for (size_t i = 0; i < j.size(); ++i) {
    const std::string p = elementPath(path, i);
    const Object o(j[i], p, {"path", "vertices", "triangles", "points", "curves", "radius", "color", "opacity", "transform"});
    SurfaceDesc s;
    const int kinds = int(o.find("path") != nullptr) + int(o.find("vertices") || o.find("triangles")) +
                      int(o.find("points") != nullptr) + int(o.find("curves") != nullptr);
    if (kinds > 1) fail(p + ": give one of path, vertices and triangles, points, or curves");
    double radius = -1.0;
    if (const json* v = o.find("radius")) {
      if (!o.find("points") && !o.find("curves")) fail(o.path("radius") + ": only for points or curves");
      radius = positiveNumber(*v, o.path("radius"));
    }
    // A point [x, y, z] (the surface's radius) or [x, y, z, r].
    auto point = [&](const json& e, const std::string& ep) {
      arrayOf(e, ep, 3, 4, "an array of 3 or 4 numbers ([x, y, z] or [x, y, z, radius])");
      for (size_t c = 0; c < 3; ++c) {
        const double x = finiteNumber(e[c], elementPath(ep, c));
        if (std::abs(x) > 3.0e38) fail(elementPath(ep, c) + ": outside float's range");
        s.points.push_back(float(x));
      }
      if (e.size() == 4) s.points.push_back(float(positiveNumber(e[3], elementPath(ep, 3))));
      else if (radius > 0.0) s.points.push_back(float(radius));
      else fail(ep + ": no radius (give [x, y, z, r] or " + o.path("radius") + ")");
    };
    if (const json* v = o.find("points")) {
      s.kind = SurfaceDesc::Kind::kSpheres;
      const json& ps = arrayOf(*v, o.path("points"), 1, kMaxInlineElements, "an array of at least one point");
      for (size_t k = 0; k < ps.size(); ++k) point(ps[k], elementPath(o.path("points"), k));
    } else if (const json* v = o.find("curves")) {
      s.kind = SurfaceDesc::Kind::kCurves;
      const json& cs = arrayOf(*v, o.path("curves"), 1, kMaxInlineElements, "an array of at least one polyline");
      size_t total = 0;
      for (size_t k = 0; k < cs.size(); ++k) {
        const std::string cp = elementPath(o.path("curves"), k);
        const json& c = arrayOf(cs[k], cp, 2, kMaxInlineElements, "a polyline of at least 2 points");
        if ((total += c.size()) > kMaxInlineElements) fail(o.path("curves") + ": more than 2^20 points");
        const uint32_t first = uint32_t(s.points.size() / 4);
        for (size_t q = 0; q < c.size(); ++q) point(c[q], elementPath(cp, q));
        for (size_t q = 0; q + 1 < c.size(); ++q) {
          s.segments.push_back(first + uint32_t(q));
          // Neighbour flags: joints between segments get no second cap.
          s.segmentFlags.push_back(uint8_t((q > 0 ? 1 : 0) | (q + 2 < c.size() ? 2 : 0)));
        }
      }
    } else if (const json* v = o.find("path")) {
      if (o.find("vertices") || o.find("triangles")) fail(p + ": give either path or vertices and triangles, not both");
      std::string f = stringValue(*v, o.path("path"));
      if (f.empty()) fail(o.path("path") + ": must not be empty");
      if (!isMeshFileName(f)) fail(o.path("path") + ": '" + std::filesystem::path(f).filename().string() +
                                   "' is not a PLY or OBJ file (the name must end in .ply or .obj)");
      if (!baseDir.empty() && std::filesystem::path(f).is_relative()) f = (std::filesystem::path(baseDir) / f).string();
      s.path = f;
    } else {
      const json& vs = arrayOf(o.require("vertices", "an inline surface"), o.path("vertices"), 3, kMaxInlineElements,
                               "an array of at least 3 [x, y, z] vertices");
      for (size_t k = 0; k < vs.size(); ++k) {
        const Vec3d v = finiteVec3(vs[k], elementPath(o.path("vertices"), k));
        for (int c = 0; c < 3; ++c) {
          if (std::abs(v[c]) > 3.0e38) fail(elementPath(o.path("vertices"), k) + ": outside float's range");
          s.vertices.push_back(float(v[c]));
        }
      }
      const json& ts = arrayOf(o.require("triangles", "an inline surface"), o.path("triangles"), 1, kMaxInlineElements,
                               "an array of at least one [a, b, c] triangle");
      for (size_t k = 0; k < ts.size(); ++k) {
        const std::string tp = elementPath(o.path("triangles"), k);
        arrayOf(ts[k], tp, 3, 3, "an array of 3 vertex indices");
        for (size_t c = 0; c < 3; ++c)
          s.triangles.push_back(uint32_t(integerIn(ts[k][c], elementPath(tp, c), 0, int64_t(vs.size()) - 1)));
      }
    }
    if (const json* v = o.find("color")) s.color = colour(*v, o.path("color"));
    if (const json* v = o.find("opacity")) s.opacity = float(numberIn(*v, o.path("opacity"), 0.0, 1.0));
    if (const json* v = o.find("transform")) {
      const std::string tp = o.path("transform");
      arrayOf(*v, tp, 16, 16, "an array of 16 numbers (a row-major 4x4 matrix)");
      for (size_t k = 0; k < 16; ++k) s.transform[k] = finiteNumber((*v)[k], elementPath(tp, k));
      if (s.transform[12] != 0.0 || s.transform[13] != 0.0 || s.transform[14] != 0.0 || s.transform[15] != 1.0)
        fail(tp + ": must be affine (its last row 0, 0, 0, 1)");
      const double* m = s.transform;
      const double det = m[0] * (m[5] * m[10] - m[6] * m[9]) - m[1] * (m[4] * m[10] - m[6] * m[8]) +
                         m[2] * (m[4] * m[9] - m[5] * m[8]);
      if (!(std::abs(det) > 1e-300) || !std::isfinite(det)) fail(tp + ": must be invertible (its 3x3 part is singular)");
      s.hasTransform = true;
    }
    surfaces.push_back(std::move(s));
  }
}

void parseBackground(const json& j, Scene& scene) {
  arrayOf(j, "background", 3, 4, "an array of 3 or 4 numbers");
  for (size_t i = 0; i < 4; ++i)
    scene.background[i] = i < j.size() ? float(numberIn(j[i], elementPath("background", i), 0.0, 1.0)) : 1.0f;
}

// nlohmann keeps the last of duplicate keys silently; a strict scene format reports them.
// The parser callback sees every key with its nesting, so it can name the full path. It also
// refuses nesting deeper than any scene has: each open container keeps its path, so memory
// and time grow with the square of the depth (a 200 KB scene of nested arrays took 3 GB).
class DuplicateKeyFinder {
 public:
  static constexpr int kMaxDepth = 64;

  bool operator()(int depth, json::parse_event_t event, json& parsed) {
    switch (event) {
      case json::parse_event_t::object_start:
      case json::parse_event_t::array_start:
        if (depth >= kMaxDepth)
          fail("invalid JSON: nested deeper than " + std::to_string(kMaxDepth) + " levels at '" + currentPath() + "'");
        stack_.push_back({event == json::parse_event_t::array_start, 0, {}, {}, currentPath()});
        break;
      case json::parse_event_t::key:
        if (!stack_.empty()) {
          Frame& f = stack_.back();
          f.key = parsed.get<std::string>();
          if (!f.keys.insert(f.key).second && !duplicate_) duplicate_ = childPath(f.path, f.key);
        }
        break;
      case json::parse_event_t::object_end:
      case json::parse_event_t::array_end:
        if (!stack_.empty()) stack_.pop_back();
        advance();
        break;
      case json::parse_event_t::value:
        advance();
        break;
    }
    return true;
  }
  const std::optional<std::string>& duplicate() const { return duplicate_; }

 private:
  struct Frame {
    bool array;
    size_t index;
    std::string key;
    std::set<std::string> keys;
    std::string path;
  };
  std::string currentPath() const {
    if (stack_.empty()) return {};
    const Frame& f = stack_.back();
    return f.array ? elementPath(f.path, f.index) : childPath(f.path, f.key);
  }
  void advance() {
    if (!stack_.empty() && stack_.back().array) ++stack_.back().index;
  }
  std::vector<Frame> stack_;
  std::optional<std::string> duplicate_;
};

Scene parseSceneOrThrow(const std::string& jsonText, const std::string& baseDir, SceneFiles files) {
  json root;
  auto finder = std::make_shared<DuplicateKeyFinder>();
  try {
    root = json::parse(jsonText, [finder](int d, json::parse_event_t e, json& p) { return (*finder)(d, e, p); });
  } catch (const json::exception& e) {
    // what() is "[json.exception.parse_error.101] parse error at line 3, column 7: ..."
    std::string msg = e.what();
    if (auto pos = msg.find("] "); msg.rfind("[json.exception.", 0) == 0 && pos != std::string::npos)
      msg = msg.substr(pos + 2);
    fail("invalid JSON: " + msg);
  }
  if (finder->duplicate()) fail("duplicate key '" + *finder->duplicate() + "'");

  Scene scene;
  const Object top(root, "", {"volume", "camera", "image", "render", "transferFunction", "surfaces", "background"});
  parseVolume(top.require("volume"), baseDir, scene);
  parseCamera(top.require("camera"), scene.camera);
  if (const json* v = top.find("image")) parseImage(*v, scene);
  parseRender(top.find("render"), scene);
  if (const json* v = top.find("transferFunction")) parseTransferFunction(*v, baseDir, files, scene.transferFunction);
  if (scene.mode == RenderMode::kDvr && scene.transferFunction.opacity.empty())
    fail("missing required key 'transferFunction.opacity' (render.mode 'dvr')");
  if (const json* v = top.find("surfaces")) parseSurfaces(*v, baseDir, scene.surfaces);
  if (const json* v = top.find("background")) parseBackground(*v, scene);

  // The frame checks (eye == lookAt, up parallel to the view) need the whole camera.
  auto camera = Camera::create(scene.camera, scene.width, scene.height);
  if (!camera.ok()) throw SceneError{camera.error()};
  return scene;
}

}  // namespace

namespace {

constexpr std::pair<RenderMode, const char*> kModeNames[] = {
    {RenderMode::kIso, "iso"},     {RenderMode::kDvr, "dvr"},   {RenderMode::kMip, "mip"},
    {RenderMode::kMinIp, "minip"}, {RenderMode::kXray, "xray"}, {RenderMode::kSlice, "slice"},
};

}  // namespace

const char* renderModeName(RenderMode m) {
  for (const auto& [mode, name] : kModeNames)
    if (mode == m) return name;
  return "?";
}

Result<RenderMode> parseRenderMode(const std::string& name) {
  for (const auto& [mode, n] : kModeNames)
    if (name == n) return mode;
  std::string list;
  for (const auto& n : renderModeNames()) list += (list.empty() ? "" : ", ") + n;
  return invalidArgument("unknown mode '" + name + "' (accepted: " + list + ")");
}

const std::vector<std::string>& renderModeNames() {
  static const std::vector<std::string> kNames = [] {
    std::vector<std::string> v;
    for (const auto& [mode, name] : kModeNames) v.push_back(name);
    return v;
  }();
  return kNames;
}

Result<TransferFunction> resolveTransferFunction(const TransferFunctionDesc& desc, double valueMin, double valueMax) {
  const std::string where = "transferFunction";
  if (!(valueMin <= valueMax)) valueMin = valueMax = 0.0;  // no finite value: any range will do
  std::vector<TfOpacityPoint> opacity = desc.opacity;
  if (opacity.empty()) opacity = {{valueMin, 1.0f}};
  std::vector<TfColorPoint> colors = desc.colors;
  if (colors.empty()) {
    double lo = valueMin, hi = valueMax;
    if (desc.hasRange) {
      lo = desc.rangeLo;
      hi = desc.rangeHi;
    } else if (!desc.opacity.empty() && desc.opacity.back().value > desc.opacity.front().value) {
      lo = desc.opacity.front().value;
      hi = desc.opacity.back().value;
    }
    auto map = TransferFunction::builtinColormap(desc.colormap.empty() ? "grayscale" : desc.colormap, lo, hi,
                                                 where + ".colormap");
    if (!map.ok()) return map.error();
    colors = std::move(map).value();
  }
  return TransferFunction::create(std::move(colors), std::move(opacity), where);
}

Result<Scene> parseScene(const std::string& jsonText, const std::string& baseDir, SceneFiles files) {
  try {
    return parseSceneOrThrow(jsonText, baseDir, files);
  } catch (const SceneError& e) {
    return e.error;
  } catch (const std::exception& e) {
    return internalError(std::string("scene parsing failed: ") + e.what());
  } catch (...) {
    return internalError("scene parsing failed: unknown exception");
  }
}

Result<Scene> loadScene(const std::string& path) {
  std::string text;
  {
    std::FILE* f = std::fopen(path.c_str(), "rb");
    if (!f) {
      const int err = errno;
      return Error{err == ENOENT || err == ENOTDIR ? ErrorCode::kNotFound
                   : err == EACCES                 ? ErrorCode::kPermissionDenied
                                                   : ErrorCode::kInvalidArgument,
                   "cannot open scene file '" + path + "': " + std::strerror(err)};
    }
    char buf[1 << 14];
    size_t n;
    while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) text.append(buf, n);
    const bool failed = std::ferror(f);
    const int err = errno;
    std::fclose(f);
    if (failed) return invalidArgument("cannot read scene file '" + path + "': " + std::strerror(err ? err : EIO));
  }
  std::string baseDir;
  try {
    baseDir = std::filesystem::path(path).parent_path().string();
  } catch (const std::exception&) {
  }
  auto scene = parseScene(text, baseDir);
  if (!scene.ok()) return Error{scene.error().code, "scene file '" + path + "': " + scene.error().message};
  return scene;
}

}  // namespace brickray

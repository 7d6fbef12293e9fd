#include "common/multiscale.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <type_traits>

#include "common/json_depth.h"

namespace brickray::zarr {

namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {

Result<std::string> readText(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return notFound("cannot open '" + path + "'");
  std::ostringstream s;
  s << f.rdbuf();
  return s.str();
}

// One OME coordinateTransformations list: scale (required) then an optional translation, per
// axis of the array.
Status parseTransforms(const json& list, size_t rank, const std::string& where, std::vector<double>& scale,
                       std::vector<double>& translation) {
  scale.assign(rank, 1.0);
  translation.assign(rank, 0.0);
  if (!list.is_array() || list.empty()) return invalidArgument(where + ": must be a non-empty array");
  bool haveScale = false;
  for (size_t i = 0; i < list.size(); ++i) {
    const std::string at = where + "[" + std::to_string(i) + "]";
    const json& t = list[i];
    if (!t.is_object() || !t.contains("type") || !t["type"].is_string())
      return invalidArgument(at + ": must be an object with a \"type\"");
    const std::string type = t["type"];
    if (type == "identity") continue;
    if (type != "scale" && type != "translation")
      return invalidArgument(at + ": type '" + type + "' is not supported (scale, translation)");
    if (t.contains("path")) return invalidArgument(at + ": transformations stored in a path are not supported");
    const json& v = t.value(type, json());
    if (!v.is_array() || v.size() != rank)
      return invalidArgument(at + "." + type + ": must be " + std::to_string(rank) + " numbers (one per axis)");
    for (size_t a = 0; a < rank; ++a) {
      if (!v[a].is_number()) return invalidArgument(at + "." + type + "[" + std::to_string(a) + "]: must be a number");
      const double x = v[a].get<double>();
      if (!std::isfinite(x) || (type == "scale" && !(x > 0.0)))
        return invalidArgument(at + "." + type + "[" + std::to_string(a) + "]: " + std::to_string(x) +
                               (type == "scale" ? " is not a positive finite number" : " is not finite"));
      // scale then translation, in the order given: x → s·x + t.
      if (type == "scale") {
        scale[a] *= x;
        translation[a] *= x;
      } else {
        translation[a] += x;
      }
    }
    if (type == "scale") haveScale = true;
  }
  if (!haveScale) return invalidArgument(where + ": needs a scale transformation");
  return okStatus();
}

}  // namespace

namespace {

Result<Multiscale> describeMultiscaleChecked(const std::string& root, const std::string& groupAttributesJson,
                                             const std::vector<std::pair<std::string, ArrayMeta>>& datasets) {
  const std::string where = (fs::path(root) / "zarr.json").string();
  bool tooDeep = false;
  const json attrs = parseJsonWithin(groupAttributesJson, tooDeep);
  if (tooDeep) return invalidArgument(where + ": attributes: nested deeper than " + std::to_string(kMaxJsonDepth) + " levels");
  if (!attrs.is_object()) return invalidArgument(where + ": attributes: not a JSON object");
  // OME-Zarr 0.5 keeps its metadata under attributes.ome; 0.4-style groups at the top.
  const json* ome = nullptr;
  std::string omeField = "attributes.ome";
  if (attrs.contains("ome") && attrs["ome"].is_object()) {
    ome = &attrs["ome"];
  } else if (attrs.contains("multiscales")) {
    ome = &attrs;
    omeField = "attributes";
  }
  if (!ome || !ome->contains("multiscales"))
    return invalidArgument(where + ": a Zarr group without attributes.ome.multiscales (not an OME-Zarr image)");
  const json& mss = (*ome)["multiscales"];
  if (!mss.is_array() || mss.empty()) return invalidArgument(where + ": " + omeField + ".multiscales: must be a non-empty array");
  const std::string msField = omeField + ".multiscales[0]";
  const json& ms = mss[0];
  if (!ms.is_object()) return invalidArgument(where + ": " + msField + ": must be an object");
  // Axes: an optional time axis first, then three space axes (z, y, x in array order).
  const json axes = ms.value("axes", json());
  if (!axes.is_array() || (axes.size() != 3 && axes.size() != 4))
    return invalidArgument(where + ": " + msField + ".axes: brickray renders 3 space axes with an optional time axis "
                           "first (t, z, y, x); this image has " +
                           std::to_string(axes.is_array() ? axes.size() : 0) + " axes");
  const size_t rank = axes.size();
  for (size_t a = 0; a < rank; ++a) {
    const json& ax = axes[a];
    const std::string at = where + ": " + msField + ".axes[" + std::to_string(a) + "]";
    if (!ax.is_object() || !ax.contains("name") || !ax["name"].is_string())
      return invalidArgument(at + ": must be an object with a \"name\"");
    const std::string type = ax.value("type", "");
    const bool wantTime = rank == 4 && a == 0;
    if (wantTime && type != "time")
      return invalidArgument(at + ": the first of 4 axes must be of type \"time\" (channel axes are not supported), "
                             "not '" + type + "'");
    if (!wantTime && type != "space")
      return invalidArgument(at + ": axis '" + ax["name"].get<std::string>() + "' must be of type \"space\", not '" +
                             type + "'");
  }
  std::vector<double> gScale(rank, 1.0), gTrans(rank, 0.0);
  if (ms.contains("coordinateTransformations"))
    if (auto st = parseTransforms(ms["coordinateTransformations"], rank, where + ": " + msField + ".coordinateTransformations",
                                  gScale, gTrans);
        !st)
      return st.error();
  const json ds = ms.value("datasets", json());
  if (!ds.is_array() || ds.empty()) return invalidArgument(where + ": " + msField + ".datasets: must be a non-empty array");
  if (ds.size() != datasets.size())
    return internalError(where + ": " + std::to_string(datasets.size()) + " dataset arrays for " +
                         std::to_string(ds.size()) + " datasets");
  Multiscale out;
  out.root = root;
  out.group = true;
  out.groupAttributesJson = groupAttributesJson;
  for (size_t i = 0; i < ds.size(); ++i) {
    const std::string at = where + ": " + msField + ".datasets[" + std::to_string(i) + "]";
    LevelRef l;
    l.name = datasets[i].first;
    l.path = (fs::path(root) / l.name).string();
    l.meta = datasets[i].second;
    if (l.meta.shape.size() != rank)
      return invalidArgument(l.path + "/zarr.json: shape has " + std::to_string(l.meta.shape.size()) + " dimensions, the "
                             "multiscale's axes " + std::to_string(rank));
    std::vector<double> s, t;
    if (auto st = parseTransforms(ds[i].value("coordinateTransformations", json()), rank, at + ".coordinateTransformations",
                                  s, t);
        !st)
      return st.error();
    const size_t o = rank - 3;
    // Array order (.., z, y, x) to x, y, z; the multiscale's transformations after the level's.
    for (int a = 0; a < 3; ++a) {
      const size_t k = o + size_t(2 - a);
      l.scale[a] = gScale[k] * s[k];
      l.translation[a] = gScale[k] * t[k] + gTrans[k];
    }
    l.hasOmePlacement = true;
    if (i > 0) {
      const auto& prev = out.levels.back().meta.shape;
      for (size_t a = o; a < rank; ++a)
        if (l.meta.shape[a] > prev[a])
          return invalidArgument(at + ": level " + std::to_string(i) + " ('" + l.name + "') is larger than level " +
                                 std::to_string(i - 1) + " along axis " + std::to_string(a) +
                                 " (datasets must go from the finest to the coarsest)");
      if (o == 1 && l.meta.shape[0] != prev[0])
        return invalidArgument(at + ": level " + std::to_string(i) + " has " + std::to_string(l.meta.shape[0]) +
                               " time steps, level 0 has " + std::to_string(prev[0]));
    }
    out.levels.push_back(std::move(l));
  }
  return out;
}

}  // namespace

// Members are type-checked where they are read; the catch keeps a case missed there (a member
// of an unexpected JSON type) an error naming the file instead of an abort.
Result<Multiscale> describeMultiscale(const std::string& root, const std::string& groupAttributesJson,
                                      const std::vector<std::pair<std::string, ArrayMeta>>& datasets) {
  try {
    return describeMultiscaleChecked(root, groupAttributesJson, datasets);
  } catch (const json::exception& e) {
    return invalidArgument((fs::path(root) / "zarr.json").string() + ": attributes.ome: " + e.what());
  }
}

namespace {
Result<Multiscale> openMultiscaleChecked(const std::string& root);
}  // namespace

Result<Multiscale> openMultiscale(const std::string& root) {
  try {
    return openMultiscaleChecked(root);
  } catch (const json::exception& e) {
    return invalidArgument((fs::path(root) / "zarr.json").string() + ": " + e.what());
  }
}

namespace {

Result<Multiscale> openMultiscaleChecked(const std::string& root) {
  const std::string metaPath = (fs::path(root) / "zarr.json").string();
  auto text = readText(metaPath);
  if (!text) return notFound("store '" + root + "' has no zarr.json (not a Zarr v3 store, or an unfinished write)");
  bool tooDeep = false;
  const json j = parseJsonWithin(*text, tooDeep);
  if (tooDeep) return invalidArgument(metaPath + ": nested deeper than " + std::to_string(kMaxJsonDepth) + " levels");
  if (!j.is_object()) return invalidArgument(metaPath + ": not a JSON object");
  if (j.value("node_type", "") != "group") {
    auto r = ArrayReader::open(root);
    if (!r) return r.error();
    Multiscale m;
    m.root = root;
    m.levels.push_back({"", root, r->meta(), false, {1, 1, 1}, {0, 0, 0}});
    return m;
  }
  if (j.value("zarr_format", 0) != 3) return invalidArgument(metaPath + ": zarr_format: must be 3 (a Zarr v3 group)");
  const json attrs = j.value("attributes", json::object());
  // The datasets' paths, then each array's metadata.
  const json* ome = attrs.contains("ome") ? &attrs["ome"] : &attrs;
  std::vector<std::pair<std::string, ArrayMeta>> datasets;
  if (ome->is_object() && ome->contains("multiscales") && (*ome)["multiscales"].is_array() &&
      !(*ome)["multiscales"].empty() && (*ome)["multiscales"][0].is_object()) {
    const json ds = (*ome)["multiscales"][0].value("datasets", json());
    if (ds.is_array())
      for (size_t i = 0; i < ds.size(); ++i) {
        const json p = ds[i].is_object() ? ds[i].value("path", json()) : json();
        if (!p.is_string() || p.get<std::string>().empty() || p.get<std::string>().find("..") != std::string::npos ||
            p.get<std::string>()[0] == '/')
          return invalidArgument(metaPath + ": attributes.ome.multiscales[0].datasets[" + std::to_string(i) +
                                 "].path: must be a relative path inside the group");
        auto r = ArrayReader::open((fs::path(root) / p.get<std::string>()).string());
        if (!r) return r.error();
        datasets.emplace_back(p.get<std::string>(), r->meta());
      }
  }
  return describeMultiscale(root, attrs.dump(), datasets);
}

}  // namespace

std::string omeAttributes(int levels, const Vec3d& spacing, const Vec3d& origin, bool hasTime, const std::string& name) {
  json axes = json::array();
  if (hasTime) axes.push_back({{"name", "t"}, {"type", "time"}});
  for (const char* n : {"z", "y", "x"}) axes.push_back({{"name", n}, {"type", "space"}});
  json datasets = json::array();
  for (int k = 0; k < levels; ++k) {
    const double f = std::ldexp(1.0, k), half = (f - 1.0) / 2.0;
    json scale = json::array(), trans = json::array();
    if (hasTime) {
      scale.push_back(1.0);
      trans.push_back(0.0);
    }
    for (int a = 2; a >= 0; --a) {
      scale.push_back(spacing[a] * f);
      trans.push_back(origin[a] + spacing[a] * half);
    }
    datasets.push_back({{"path", std::to_string(k)},
                        {"coordinateTransformations",
                         json::array({{{"type", "scale"}, {"scale", scale}}, {{"type", "translation"}, {"translation", trans}}})}});
  }
  json ms = {{"name", name},
             {"axes", axes},
             {"datasets", datasets},
             {"type", "mean"},
             {"metadata",
              {{"description", "each level the mean of 2x2x2 voxels of the level below (an odd far edge averages the "
                               "voxels it has); integers rounded half up"},
               {"method", "brickray ingest"}}}};
  return json{{"version", "0.5"}, {"multiscales", json::array({ms})}}.dump();
}

Status writeGroupMeta(const std::string& path, const std::string& attributesJson) {
  json j;
  j["zarr_format"] = 3;
  j["node_type"] = "group";
  j["attributes"] = json::parse(attributesJson.empty() ? "{}" : attributesJson);
  const std::string text = j.dump(2) + "\n";
  std::error_code ec;
  fs::create_directories(path, ec);
  if (ec) return invalidArgument("cannot create store folder '" + path + "': " + ec.message());
  return writeFileAtomically((fs::path(path) / "zarr.json").string(), text.data(), text.size());
}

namespace {

template <class T>
void downsampleTyped(const T* a, const T* b, const Vec3l& d, T* out) {
  const int64_t ox = (d.x + 1) / 2, oy = (d.y + 1) / 2;
  for (int64_t y = 0; y < oy; ++y)
    for (int64_t x = 0; x < ox; ++x) {
      const int64_t x0 = 2 * x, y0 = 2 * y;
      const int64_t nx = std::min<int64_t>(2, d.x - x0), ny = std::min<int64_t>(2, d.y - y0);
      if constexpr (std::is_floating_point_v<T>) {
        double sum = 0.0;
        int n = 0;
        for (const T* s : {a, b}) {
          if (!s) continue;
          for (int64_t j = 0; j < ny; ++j)
            for (int64_t i = 0; i < nx; ++i, ++n) sum += double(s[(y0 + j) * d.x + x0 + i]);
        }
        out[y * ox + x] = T(sum / double(n));
      } else {
        int64_t sum = 0, n = 0;
        for (const T* s : {a, b}) {
          if (!s) continue;
          for (int64_t j = 0; j < ny; ++j)
            for (int64_t i = 0; i < nx; ++i, ++n) sum += int64_t(s[(y0 + j) * d.x + x0 + i]);
        }
        // floor((2·sum + n) / (2n)): the mean rounded half up, for negative sums too.
        const int64_t num = 2 * sum + n, den = 2 * n;
        int64_t q = num / den;
        if ((num % den != 0) && ((num < 0) != (den < 0))) --q;
        out[y * ox + x] = T(q);
      }
    }
}

}  // namespace

void downsampleSlices(VoxelType type, const void* slice, const void* next, const Vec3l& dims, void* out) {
  dispatchVoxelType(type, [&](auto zero) {
    using T = decltype(zero);
    downsampleTyped<T>(static_cast<const T*>(slice), static_cast<const T*>(next), dims, static_cast<T*>(out));
    return 0;
  });
}

int autoLevels(const Vec3l& dims, int64_t b) {
  int levels = 1;
  Vec3l d = dims;
  while (std::max({d.x, d.y, d.z}) > b) {
    d = {(d.x + 1) / 2, (d.y + 1) / 2, (d.z + 1) / 2};
    ++levels;
  }
  return levels;
}

Vec3l levelDims(const Vec3l& dims, int level) {
  Vec3l d = dims;
  for (int k = 0; k < level; ++k) d = {(d.x + 1) / 2, (d.y + 1) / 2, (d.z + 1) / 2};
  return d;
}

VolumeInfo levelInfo(const VolumeInfo& base, int k) {
  VolumeInfo v = base;
  v.dims = levelDims(base.dims, k);
  const double f = std::ldexp(1.0, k), half = (f - 1.0) / 2.0;
  v.axes = Mat3d::fromColumns(base.axes.column(0) * f, base.axes.column(1) * f, base.axes.column(2) * f);
  v.origin = base.origin + base.axes * Vec3d{half, half, half};
  return v;
}

}  // namespace brickray::zarr

#include "master/session.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "common/camera.h"
#include "common/json_depth.h"
#include "common/mesh.h"
#include "common/quality_model.h"

namespace brickray::master {
namespace {

using json = nlohmann::json;

std::string vecText(const Vec3d& v) {
  return "[" + std::to_string(v.x) + ", " + std::to_string(v.y) + ", " + std::to_string(v.z) + "]";
}

bool finite(const Vec3d& v) { return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z); }

// The mesh files of a dataset: STORE/surfaces/*.ply|*.obj, by name.
std::vector<std::string> surfaceNames(const std::string& store) {
  std::vector<std::string> names;
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator(std::filesystem::path(store) / "surfaces", ec)) {
    const std::string n = e.path().filename().string();
    if (isMeshFileName(n) && e.is_regular_file(ec)) names.push_back(n);
  }
  std::sort(names.begin(), names.end());
  return names;
}

}  // namespace

// A client's scene names a surface by the file name of one of the dataset's meshes (in
// STORE/surfaces/); workers are sent its path there. A path, or a name the dataset does not
// have, is refused naming the dataset and its surfaces, never a server path.
Status SessionScene::resolveSurfaces(json& j, const DatasetDesc& ds) const {
  auto it = j.find("surfaces");
  if (it == j.end() || !it->is_array()) return okStatus();  // the parser reports a wrong type
  for (size_t i = 0; i < it->size(); ++i) {
    json& s = (*it)[i];
    if (!s.is_object() || !s.contains("path") || !s["path"].is_string()) continue;
    const std::string name = s["path"].get<std::string>();
    const std::string key = "surfaces[" + std::to_string(i) + "].path";
    auto listing = [&] {
      std::string list;
      for (const std::string& n : surfaceNames(ds.store)) list += (list.empty() ? "" : ", ") + n;
      return list.empty() ? std::string("it has none") : "its surfaces: " + list;
    };
    const bool plain = !name.empty() && name.find('/') == std::string::npos && name.find('\\') == std::string::npos &&
                       name[0] != '.' && name.find('\0') == std::string::npos;
    if (!plain)
      return Error{ErrorCode::kPermissionDenied, key + ": a master reads only its datasets' files: name one of dataset '" +
                                                     ds.name + "' surfaces by its file name (" + listing() + ")"};
    const std::filesystem::path file = std::filesystem::path(ds.store) / "surfaces" / name;
    std::error_code ec;
    if (!isMeshFileName(name) || !std::filesystem::is_regular_file(file, ec))
      return invalidArgument(key + ": dataset '" + ds.name + "' has no surface '" + name + "' (" + listing() + ")");
    s["path"] = file.string();
  }
  return okStatus();
}

std::string datasetName(const std::string& storePath) {
  std::filesystem::path p = std::filesystem::absolute(storePath).lexically_normal();  // "." and "a/b/" too
  while (p.has_relative_path() && p.filename().empty()) p = p.parent_path();           // trailing '/'
  std::string name = p.filename().string();
  if (name.size() > 5 && name.compare(name.size() - 5, 5, ".zarr") == 0) name.resize(name.size() - 5);
  return name;
}

Result<uint64_t> SessionScene::adopt(json j, int d) {
  // The store is the dataset's, whatever path the client's scene file had.
  if (!j.contains("volume") || !j["volume"].is_object()) j["volume"] = json::object();
  j["volume"]["path"] = datasets_[size_t(d)].store;
  const std::string text = j.dump();  // the client's scene (surfaces by name), which patches apply to
  json resolved = j;
  if (auto st = resolveSurfaces(resolved, datasets_[size_t(d)]); !st) return st.error();
  auto scene = parseScene(resolved.dump(), "", SceneFiles::kNone);
  if (!scene)  // a bad scene, or a file named that a server does not read (PERMISSION_DENIED)
    return Error{scene.error().code == ErrorCode::kPermissionDenied ? ErrorCode::kPermissionDenied
                                                                   : ErrorCode::kInvalidArgument,
                 scene.error().message};
  std::string renderJson = resolved.dump(), choice;
  if (scene->quality.given()) {
    auto chosen = chooseForTarget(j, *scene, d);
    if (!chosen) return chosen.error();
    json chosenJson = json::parse(chosen->first);
    if (auto st = resolveSurfaces(chosenJson, datasets_[size_t(d)]); !st) return st.error();
    renderJson = chosenJson.dump();
    auto withSettings = parseScene(renderJson, "", SceneFiles::kNone);
    if (!withSettings) return invalidArgument("render.quality.target: the chosen settings: " + withSettings.error().message);
    scene = std::move(withSettings);
    choice = chosen->second;
  }
  const DatasetDesc& ds = datasets_[size_t(d)];
  if (scene->timestep >= ds.timesteps)
    return invalidArgument("volume.timestep: " + std::to_string(scene->timestep) + " is outside dataset '" + ds.name +
                           "' (" + std::to_string(ds.timesteps) + " time step(s))");
  const int64_t pixels = int64_t(scene->width) * int64_t(scene->height);
  if (pixels > limits_.maxPixels)
    return invalidArgument("image.width x image.height: " + std::to_string(scene->width) + "x" +
                           std::to_string(scene->height) + " = " + std::to_string(pixels) +
                           " pixels is over this master's limit of " + std::to_string(limits_.maxPixels) +
                           " (brickray-master --max-pixels)");
  if (auto cam = Camera::create(scene->camera, scene->width, scene->height); !cam)
    return invalidArgument("camera: " + cam.error().message);
  scene_ = std::move(scene).value();
  json_ = text;
  renderJson_ = renderJson;
  qualityChoice_ = choice;
  dataset_ = d;
  return ++version_;
}

Result<std::pair<std::string, std::string>> SessionScene::chooseForTarget(const json& j, const Scene& scene, int d) {
  const DatasetDesc& ds = datasets_[size_t(d)];
  // The choice depends on the dataset, the scene's fingerprint, its mode and the target: a
  // camera move keeps them, and reuses the last choice instead of reading the model again.
  const std::string fingerprint = sceneFingerprint(j);
  char target[64];
  std::snprintf(target, sizeof target, " %d %d %a", int(scene.mode), int(scene.quality.metric), scene.quality.value);
  const std::string key = std::to_string(d) + target + " " + fingerprint;
  if (choice_ && choiceKey_ == key)
    return std::make_pair(withChoice(j, *choice_).dump(), choice_->summary(scene.quality));
  // Errors name the dataset, never the store's path.
  auto model = loadModel(modelPathFor(ds.store), fingerprint, scene.mode);
  if (!model) {
    if (model.error().code == ErrorCode::kNotFound)
      return invalidArgument("render.quality.target: dataset '" + ds.name + "' has no quality model for this scene (mode " +
                             renderModeName(scene.mode) + ", this transfer function and settings); its operator makes one "
                             "with `brickray study SCENE --save-model` on the store");
    return invalidArgument("render.quality.target: dataset '" + ds.name + "': its quality model cannot be read");
  }
  model->origin = "dataset '" + ds.name + "'";
  auto c = choose(*model, scene.quality);
  if (!c) return invalidArgument("render.quality.target: " + c.error().message);
  choice_ = *c;
  choiceKey_ = key;
  return std::make_pair(withChoice(j, *c).dump(), c->summary(scene.quality));
}

Result<uint64_t> SessionScene::applyPatch(const std::string& dataset, const std::string& patch) {
  int d = dataset_;
  if (!dataset.empty()) {
    d = -1;
    std::string names;
    for (size_t i = 0; i < datasets_.size(); ++i) {
      if (datasets_[i].name == dataset) d = int(i);
      names += (i ? ", " : "") + datasets_[i].name;
    }
    if (d < 0) return invalidArgument("dataset: unknown dataset '" + dataset + "' (this master serves: " + names + ")");
  } else if (d < 0) {
    if (datasets_.size() != 1)
      return invalidArgument("dataset: the first scene update must name a dataset (this master serves " +
                             std::to_string(datasets_.size()) + ")");
    d = 0;
  }
  // Depth-limited: merging and copying a value recurse once per level (a client's deeply
  // nested patch would overflow the master's stack).
  bool tooDeep = false;
  json p = parseJsonWithin(patch, tooDeep);
  if (tooDeep) return invalidArgument("patch: nested deeper than " + std::to_string(kMaxJsonDepth) + " levels");
  if (p.is_discarded()) {
    try {
      (void)json::parse(patch);  // for the parser's own words on where the text is not JSON
    } catch (const json::exception& e) {
      return invalidArgument(std::string("patch: not JSON: ") + e.what());
    }
    return invalidArgument("patch: not JSON");
  }
  if (!p.is_object()) return invalidArgument("patch: must be a JSON object (a merge patch of the scene)");
  json current = json::parse(json_);
  current.merge_patch(p);
  return adopt(std::move(current), d);
}

Result<uint64_t> SessionScene::applyView(const ViewChange& view) {
  if (!hasScene()) return invalidArgument("view: no scene yet (send a scene update first)");
  json j = json::parse(json_);
  json& cam = j["camera"];
  auto setVec = [&](const char* key, const std::optional<Vec3d>& v) -> Status {
    if (!v) return okStatus();
    if (!finite(*v)) return invalidArgument(std::string("view.") + key + ": not finite " + vecText(*v));
    cam[key] = {v->x, v->y, v->z};
    return okStatus();
  };
  if (auto s = setVec("eye", view.eye); !s) return s.error();
  if (auto s = setVec("lookAt", view.lookAt); !s) return s.error();
  if (auto s = setVec("up", view.up); !s) return s.error();
  if (view.fovy) {
    if (!std::isfinite(*view.fovy) || *view.fovy <= 0.0 || *view.fovy >= 180.0)
      return invalidArgument("view.fovy: " + std::to_string(*view.fovy) + " is outside (0, 180) degrees");
    cam["fovy"] = *view.fovy;
  }
  if (view.height) {
    if (!std::isfinite(*view.height) || *view.height <= 0.0)
      return invalidArgument("view.height: " + std::to_string(*view.height) + " must be a positive number");
    cam["height"] = *view.height;
  }
  if (view.timestep) {
    if (*view.timestep < 0) return invalidArgument("view.timestep: " + std::to_string(*view.timestep) + " is negative");
    j["volume"]["timestep"] = *view.timestep;
  }
  return adopt(std::move(j), dataset_);
}

}  // namespace brickray::master

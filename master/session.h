// One client session's scene (DESIGN.md: master "Session"): the scene JSON the client built up
// with merge patches and view changes, its version, and validation against the dataset and
// the master's limits. No gRPC: master_service.cpp converts messages into these calls.
//
// Every change is checked before it is applied: a bad one returns INVALID_ARGUMENT naming the
// field and leaves the scene and its version as they were.
#pragma once

#include <nlohmann/json_fwd.hpp>

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/quality_model.h"
#include "common/scene.h"
#include "common/vec.h"

namespace brickray::master {

// A dataset the master serves: a store that every node's DataServer serves.
struct DatasetDesc {
  std::string name;   // the store folder's name without ".zarr"
  std::string store;  // its path
  Vec3l dims{0, 0, 0};
  int64_t timesteps = 1;
  std::string type;
  // The world-space box of its voxel centres (for a viewer's first camera).
  Vec3d worldLo{0, 0, 0}, worldHi{0, 0, 0};
};

struct SessionLimits {
  int64_t maxPixels = 4096LL * 4096LL;  // width · height of one frame
};

// A camera move without JSON; unset fields keep their value.
struct ViewChange {
  std::optional<Vec3d> eye, lookAt, up;
  std::optional<double> fovy, height;
  std::optional<int64_t> timestep;
};

// The dataset's name for a store path ("/data/embryo.zarr/" → "embryo").
std::string datasetName(const std::string& storePath);

class SessionScene {
 public:
  SessionScene(std::vector<DatasetDesc> datasets, SessionLimits limits)
      : datasets_(std::move(datasets)), limits_(limits) {}

  // Applies a JSON merge patch (RFC 7386) to the scene (the whole scene the first time).
  // `dataset` "" keeps the current one; the first change must name one unless the master
  // serves exactly one. Returns the new version.
  Result<uint64_t> applyPatch(const std::string& dataset, const std::string& patch);
  Result<uint64_t> applyView(const ViewChange& view);

  bool hasScene() const { return version_ > 0; }
  uint64_t version() const { return version_; }
  const Scene& scene() const { return scene_; }
  // The scene as JSON, volume.path set to the dataset's store, as workers receive it: with
  // render.quality.target, the settings chosen for it instead (common/quality_model.h).
  const std::string& sceneJson() const { return renderJson_; }
  // With render.quality.target: the settings chosen and their estimated error ("" without).
  const std::string& qualityChoice() const { return qualityChoice_; }
  const DatasetDesc& dataset() const { return datasets_[size_t(dataset_)]; }

 private:
  // Checks `candidate` (the scene as a JSON object) for dataset d; on success it becomes the
  // scene.
  Result<uint64_t> adopt(nlohmann::json candidate, int d);
  // render.quality.target: the scene JSON with the settings the dataset's quality model
  // (STORE.quality.json) chooses, and the choice's summary.
  Result<std::pair<std::string, std::string>> chooseForTarget(const nlohmann::json& j, const Scene& scene, int d);
  // surfaces[i].path: a file name of the dataset's STORE/surfaces/, replaced by its path there.
  Status resolveSurfaces(nlohmann::json& j, const DatasetDesc& ds) const;

  std::vector<DatasetDesc> datasets_;
  SessionLimits limits_;
  int dataset_ = -1;
  uint64_t version_ = 0;
  std::string json_ = "{}";        // the client's scene (patches apply to it)
  std::string renderJson_ = "{}";  // what workers render (json_, or the choice for its target)
  std::string qualityChoice_;
  // The last render.quality choice and what it was for (chooseForTarget).
  std::optional<QualityChoice> choice_;
  std::string choiceKey_;
  Scene scene_;
};

}  // namespace brickray::master

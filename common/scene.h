// Scene description: what to render, parsed from the scene JSON (README.md documents the keys).
// Parsing is strict: unknown keys, wrong types and out-of-range values are errors that name
// the key by its JSON path (e.g. "render.iso.values[2]").
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "common/camera.h"
#include "common/error.h"
#include "common/importer.h"
#include "common/vec.h"

namespace brickray {

enum class IsoMethod { kMarmitt, kNeubauer, kCardano };
const char* isoMethodName(IsoMethod m);
Result<IsoMethod> parseIsoMethod(const std::string& name);

struct IsoSurfaceDesc {
  double value = 0.0;
  Vec3f color{0.9f, 0.9f, 0.9f};  // linear RGB
};

struct Scene {
  // volume
  std::string volumePath;  // resolved against the scene file's folder when relative
  int64_t timestep = 0;
  ImportOptions import;    // volume.dims / volume.type / volume.spacing for raw files

  CameraDesc camera;
  int width = 512;
  int height = 512;

  // render
  std::string mode = "iso";
  std::vector<IsoSurfaceDesc> iso;
  IsoMethod isoMethod = IsoMethod::kMarmitt;
  bool shading = true;  // render.shading: Blinn–Phong with a headlight

  float background[4] = {0.0f, 0.0f, 0.0f, 1.0f};  // linear RGBA
};

// Parses scene JSON text. baseDir resolves a relative volume.path ("" leaves it as is).
Result<Scene> parseScene(const std::string& jsonText, const std::string& baseDir);
// Reads and parses a scene file; errors name the file.
Result<Scene> loadScene(const std::string& path);

}  // namespace brickray

// Scene JSON as a client sends it: parseScene with SceneFiles::kNone (what the master and the
// workers run on every client's scene), then what a worker does next with a parsed scene
// (its camera and its transfer function).
#include <cstddef>
#include <cstdint>
#include <string>

#include "common/camera.h"
#include "common/scene.h"
#include "tests/fuzz/fuzz_support.h"

using namespace brickray;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  auto scene = parseScene(text, "", SceneFiles::kNone);
  fuzz::note("parseScene", scene);
  if (!scene) {
    fuzz::check(!scene.error().message.empty(), "a scene error has a message");
    return 0;
  }
  (void)Camera::create(scene->camera, scene->width, scene->height);
  (void)resolveTransferFunction(scene->transferFunction, 0.0, 255.0);
  (void)resolveTransferFunction(scene->transferFunction, -1.0, 1.0);
  return 0;
}

#include "tests/support/test_support.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>

namespace brickray::test {

std::string dataDir() {
  namespace fs = std::filesystem;
  if (const char* env = std::getenv("BRICKRAY_DATA_DIR"); env && *env) {
    return fs::is_directory(env) ? std::string(env) : std::string();
  }
  return fs::is_directory(BRICKRAY_DATA_DIR) ? fs::path(BRICKRAY_DATA_DIR).lexically_normal().string()
                                             : std::string();
}

std::string dataPath(const std::string& relative) { return dataDir() + "/" + relative; }

std::string tempDir() {
  namespace fs = std::filesystem;
  static const std::string base = [] {
    fs::path p = fs::temp_directory_path() / ("brickray-test-" + std::to_string(::getpid()));
    fs::remove_all(p);
    fs::create_directories(p);
    return p.string();
  }();
  static int counter = 0;
  fs::path p = fs::path(base) / std::to_string(counter++);
  fs::create_directories(p);
  return p.string();
}

std::string sourceDir() { return BRICKRAY_SOURCE_DIR; }

Scene perspectiveView(const VolumeInfo& info, const std::string& mode, int size) {
  Scene s;
  s.mode = mode;
  Vec3d c[8];
  info.indexBoxCorners({0, 0, 0}, Vec3d(info.dims - Vec3l(1, 1, 1)), c);
  const Vec3d centre = (c[0] + c[7]) * 0.5;
  const double r = length(c[7] - c[0]) * 0.5;
  s.camera.eye = centre + Vec3d(1.7, -1.1, 1.3) * r;
  s.camera.lookAt = centre;
  s.camera.up = {0, 0, 1};
  s.camera.fovy = 40;
  s.width = s.height = size;
  return s;
}

Scene orthographicView(const Vec3d& eye, const Vec3d& lookAt, double height, int size) {
  Scene s;
  s.camera.type = CameraDesc::Type::kOrthographic;
  s.camera.eye = eye;
  s.camera.lookAt = lookAt;
  s.camera.up = {0, 1, 0};
  s.camera.height = height;
  s.width = s.height = size;
  return s;
}

}  // namespace brickray::test

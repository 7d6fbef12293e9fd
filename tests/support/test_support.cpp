#include "tests/support/test_support.h"

#include <gtest/gtest.h>
#include <signal.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <set>
#include <thread>
#include <tuple>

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

namespace {

namespace fs = std::filesystem;
constexpr const char* kTempPrefix = "brickray-test-";

// Removes $TMPDIR/brickray-test-PID folders whose process is gone (a crash or a timeout
// skipped their cleanup). A pid that runs again belongs to someone else: its folder stays.
void sweepDeadTempDirs() {
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(fs::temp_directory_path(), ec)) {
    const std::string name = e.path().filename().string();
    if (name.rfind(kTempPrefix, 0) != 0) continue;
    char* end = nullptr;
    const long pid = std::strtol(name.c_str() + std::strlen(kTempPrefix), &end, 10);
    if (pid <= 0 || *end != '\0' || pid == long(::getpid())) continue;
    if (::kill(pid_t(pid), 0) != 0 && errno == ESRCH) fs::remove_all(e.path(), ec);
  }
}

// This process's temp folder; removed with everything in it at exit.
struct TempBase {
  fs::path path;
  TempBase() {
    sweepDeadTempDirs();
    path = fs::temp_directory_path() / (kTempPrefix + std::to_string(::getpid()));
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~TempBase() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
};

}  // namespace

std::string tempDir() {
  static TempBase base;
  static int counter = 0;
  fs::path p = base.path / std::to_string(counter++);
  fs::create_directories(p);
  return p.string();
}

std::string sourceDir() { return BRICKRAY_SOURCE_DIR; }

bool waitUntil(const std::function<bool()>& condition, std::chrono::milliseconds timeout) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    if (condition()) return true;
    if (std::chrono::steady_clock::now() >= end) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

void expectSameImage(const Image& actual, const Image& expected, const std::string& what) {
  ASSERT_EQ(actual.width, expected.width) << what << ": width";
  ASSERT_EQ(actual.height, expected.height) << what << ": height";
  const std::tuple<const char*, const std::vector<float>*, const std::vector<float>*, size_t> planes[] = {
      {"colour", &actual.rgba, &expected.rgba, 4},
      {"depth", &actual.depth, &expected.depth, 1},
      {"value", &actual.value, &expected.value, 1}};
  for (const auto& [name, a, e, perPixel] : planes) {
    ASSERT_EQ(a->size(), e->size()) << what << ": " << name << " plane size";
    if (a->empty() || std::memcmp(a->data(), e->data(), a->size() * sizeof(float)) == 0) continue;
    size_t differing = 0, first = 0;
    for (size_t i = 0; i < a->size(); ++i)
      if (std::memcmp(&(*a)[i], &(*e)[i], sizeof(float)) != 0 && differing++ == 0) first = i;
    const size_t pixel = first / perPixel;
    ADD_FAILURE() << what << ": " << name << " differs in " << differing << " of " << a->size()
                  << " floats; first at pixel (" << pixel % size_t(actual.width) << ", "
                  << pixel / size_t(actual.width) << "): " << (*a)[first] << " instead of " << (*e)[first];
  }
}

void expectNonTrivial(const Image& image, const std::string& what, double minShare, int minColours) {
  ASSERT_GT(image.pixelCount(), 0u) << what << ": an empty image";
  const float* bg = image.pixel(0, 0);
  size_t differing = 0;
  std::set<std::tuple<float, float, float, float>> colours;
  for (int y = 0; y < image.height; ++y)
    for (int x = 0; x < image.width; ++x) {
      const float* p = image.pixel(x, y);
      if (std::memcmp(p, bg, 4 * sizeof(float)) == 0) continue;
      ++differing;
      if (colours.size() < size_t(minColours)) colours.insert({p[0], p[1], p[2], p[3]});
    }
  EXPECT_GE(double(differing), minShare * double(image.pixelCount()))
      << what << ": only " << differing << " of " << image.pixelCount() << " pixels differ from the background";
  EXPECT_GE(colours.size(), size_t(minColours)) << what << ": only " << colours.size() << " distinct colours";
}

std::shared_ptr<Volume> volumeOf(const Vec3l& dims, const Vec3d& origin, const Vec3d& spacing,
                                 const std::function<float(int64_t, int64_t, int64_t)>& value) {
  VolumeInfo info;
  info.dims = dims;
  info.origin = origin;
  info.axes = Mat3d::diagonal(spacing);
  std::vector<float> v(size_t(dims.x * dims.y * dims.z));
  for (int64_t k = 0; k < dims.z; ++k)
    for (int64_t j = 0; j < dims.y; ++j)
      for (int64_t i = 0; i < dims.x; ++i) v[size_t(i + dims.x * (j + dims.y * k))] = value(i, j, k);
  return std::make_shared<Volume>(std::move(info), std::vector<std::vector<float>>{std::move(v)});
}

Scene perspectiveView(const VolumeInfo& info, RenderMode mode, int size) {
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

Scene perspectiveView(const VolumeInfo& info, const std::string& mode, int size) {
  return perspectiveView(info, modeNamed(mode), size);
}

RenderMode modeNamed(const std::string& name) {
  auto m = parseRenderMode(name);
  if (!m) {
    ADD_FAILURE() << m.error().message;
    return RenderMode::kIso;
  }
  return *m;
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

// Helpers shared by the test binaries: where the real data lives, temp folders.
#pragma once

#include <string>

#include "common/scene.h"
#include "common/volume.h"

namespace brickray::test {

// ../shared/data (or $BRICKRAY_DATA_DIR). Empty when the folder is absent.
std::string dataDir();
// Path of a file under the data folder; the caller skips when dataDir() is empty.
std::string dataPath(const std::string& relative);
// A fresh, empty temp folder unique to this test process.
std::string tempDir();
// The source tree root (for golden baselines).
std::string sourceDir();

// A scene of `mode` looking at the whole volume from a 3/4 view above it (perspective, fovy
// 40, up +z), size x size pixels; the other keys at their defaults.
Scene perspectiveView(const VolumeInfo& info, const std::string& mode, int size);
// An orthographic scene looking from eye to lookAt, up +y, image-plane height `height`,
// size x size pixels; the other keys at their defaults.
Scene orthographicView(const Vec3d& eye, const Vec3d& lookAt, double height, int size);

}  // namespace brickray::test

// Skips the current test with a clear message when ../shared/data is absent.
#define BRICKRAY_REQUIRE_DATA()                                                                 \
  do {                                                                                          \
    if (::brickray::test::dataDir().empty())                                                    \
      GTEST_SKIP() << "real data folder not found (../shared/data or $BRICKRAY_DATA_DIR): skipped"; \
  } while (0)

// Helpers shared by the test binaries: where the real data lives, temp folders, image
// comparisons.
#pragma once

#include <chrono>
#include <functional>
#include <memory>
#include <string>

#include "common/image.h"

#include "common/scene.h"
#include "common/volume.h"

namespace brickray::test {

// ../shared/data (or $BRICKRAY_DATA_DIR). Empty when the folder is absent.
std::string dataDir();
// Path of a file under the data folder; the caller skips when dataDir() is empty.
std::string dataPath(const std::string& relative);
// A fresh, empty temp folder unique to this test process, under $TMPDIR/brickray-test-PID,
// which is removed when the process exits normally; folders of test processes that died
// (their pid no longer runs) are removed when the next test process makes its first one.
std::string tempDir();
// The source tree root (for golden baselines).
std::string sourceDir();

// A one-time-step volume of dims voxels placed at origin + spacing·(i, j, k), voxel (i, j, k)
// = value(i, j, k).
std::shared_ptr<Volume> volumeOf(const Vec3l& dims, const Vec3d& origin, const Vec3d& spacing,
                                 const std::function<float(int64_t, int64_t, int64_t)>& value);

// A scene of `mode` looking at the whole volume from a 3/4 view above it (perspective, fovy
// 40, up +z), size x size pixels; the other keys at their defaults.
Scene perspectiveView(const VolumeInfo& info, RenderMode mode, int size);
Scene perspectiveView(const VolumeInfo& info, const std::string& mode, int size);
// The render mode of a name ("dvr", ...); a test failure (and iso) for an unknown one.
RenderMode modeNamed(const std::string& name);
// An orthographic scene looking from eye to lookAt, up +y, image-plane height `height`,
// size x size pixels; the other keys at their defaults.
Scene orthographicView(const Vec3d& eye, const Vec3d& lookAt, double height, int size);

// Waits until `condition` holds (true) or `timeout` passes (false), checking it every 10 ms:
// for states a process or a service exposes (a status call, a file), never a guess at how long
// something takes.
bool waitUntil(const std::function<bool()>& condition, std::chrono::milliseconds timeout);

// Bit-for-bit equality of colour, depth and value planes (NaNs compare by their bits), as
// gtest failures naming `what` and the first differing pixel.
void expectSameImage(const Image& actual, const Image& expected, const std::string& what);

// Fails unless `image` shows something: at least `minShare` of its pixels differ in colour
// from the top-left pixel (the background in every test view) and the differing pixels take
// at least `minColours` distinct colours. Guards comparisons against two blank frames, which
// are equal too.
void expectNonTrivial(const Image& image, const std::string& what, double minShare = 0.05, int minColours = 16);

}  // namespace brickray::test

// Skips the current test with a clear message when ../shared/data is absent.
#define BRICKRAY_REQUIRE_DATA()                                                                 \
  do {                                                                                          \
    if (::brickray::test::dataDir().empty())                                                    \
      GTEST_SKIP() << "real data folder not found (../shared/data or $BRICKRAY_DATA_DIR): skipped"; \
  } while (0)

// Helpers shared by the test binaries: where the real data lives, temp folders.
#pragma once

#include <string>

namespace brickray::test {

// ../shared/data (or $BRICKRAY_DATA_DIR). Empty when the folder is absent.
std::string dataDir();
// Path of a file under the data folder; the caller skips when dataDir() is empty.
std::string dataPath(const std::string& relative);
// A fresh, empty temp folder unique to this test process.
std::string tempDir();
// The source tree root (for golden baselines).
std::string sourceDir();

}  // namespace brickray::test

// Skips the current test with a clear message when ../shared/data is absent.
#define BRICKRAY_REQUIRE_DATA()                                                                 \
  do {                                                                                          \
    if (::brickray::test::dataDir().empty())                                                    \
      GTEST_SKIP() << "real data folder not found (../shared/data or $BRICKRAY_DATA_DIR): skipped"; \
  } while (0)

// What the CLI tests share: running `brickray` as a real process, scene files in the test's
// folder, files read back whole.
#pragma once

#include <nlohmann/json.hpp>

#include <chrono>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "tests/support/process.h"
#include "tests/support/test_support.h"

namespace brickray::test {

struct CliRun {
  int status = -1;
  std::string output;  // stdout and stderr
};

// Runs `brickray ARGS...` to completion.
inline CliRun brickray(const std::vector<std::string>& args) {
  static int serial = 0;
  const std::string log = tempDir() + "/run" + std::to_string(serial++) + ".log";
  Process p(binaryPath("brickray"), args, log);
  CliRun r;
  r.status = p.wait(std::chrono::seconds(300));
  r.output = p.output();
  return r;
}

inline std::string writeScene(const std::string& name, const nlohmann::json& scene) {
  const std::string path = tempDir() + "/" + name;
  std::ofstream(path) << scene.dump(2);
  return path;
}

inline std::string readBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

}  // namespace brickray::test

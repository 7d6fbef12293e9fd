// What each module adds to the `brickray` command line: a subcommand (CLI11) and the function
// that runs it once parsed. worker/cli/brickray_main.cpp only collects them and dispatches.
#pragma once

#include <CLI/CLI.hpp>

#include <chrono>
#include <cstdio>
#include <functional>

#include "common/error.h"

namespace brickray::cli {

struct Command {
  CLI::App* command = nullptr;
  std::function<int()> run;  // the exit status (0 ok, 1 an error already printed)
};

// Prints "brickray: error: MESSAGE" and returns 1: how every command ends on bad input.
inline int fail(const Error& e) {
  std::fprintf(stderr, "brickray: error: %s\n", e.message.c_str());
  return 1;
}

inline double secondsSince(std::chrono::steady_clock::time_point t) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t).count();
}

}  // namespace brickray::cli

// `brickray render | tf | compare`: the render core from the command line (one process, no
// cluster), and image comparison.
#pragma once

#include <vector>

#include "common/cli_command.h"

namespace brickray::cli {

std::vector<Command> addRenderCommands(CLI::App& app);

}  // namespace brickray::cli

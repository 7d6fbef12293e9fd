// `brickray study`: the speed/accuracy trade of a scene's knobs, measured (worker/study/).
#pragma once

#include "common/cli_command.h"

namespace brickray::cli {

Command addStudyCommand(CLI::App& app);

}  // namespace brickray::cli

// `brickray extract`: the iso-surface of a volume as a PLY mesh (worker/render/extract.h).
#pragma once

#include "common/cli_command.h"

namespace brickray::cli {

Command addExtractCommand(CLI::App& app);

}  // namespace brickray::cli

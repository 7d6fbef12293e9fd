// `brickray ingest | index | info`: writing and indexing stores, describing volume files.
#pragma once

#include <vector>

#include "common/cli_command.h"

namespace brickray::cli {

std::vector<Command> addStoreCommands(CLI::App& app);

}  // namespace brickray::cli

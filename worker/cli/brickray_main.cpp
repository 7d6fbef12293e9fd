// brickray: the user-facing command line. This file only collects each module's commands and
// runs the one given:
//   brickray render | tf | compare        worker/cli/render_commands.h (the render core, one process)
//   brickray study                        worker/cli/study_command.h (the speed/accuracy trade)
//   brickray extract                      worker/cli/extract_command.h (an iso-surface as a PLY mesh)
//   brickray ingest | index | info        dataserver/cli/store_commands.h (stores and volume files)
//   brickray client | status              master/cli/client_command.h (a running master)
//   brickray cluster up | down            deploy/local/cluster_command.h (the local launcher)
// Bad input ends the command with a message and exit status 1 (2 for usage errors); the
// libraries below never exit.
#include "common/last_resort.h"

#include <CLI/CLI.hpp>

#include <vector>

#include "common/cli_command.h"
#include "dataserver/cli/store_commands.h"
#include "deploy/local/cluster_command.h"
#include "master/cli/client_command.h"
#include "worker/cli/extract_command.h"
#include "worker/cli/render_commands.h"
#include "worker/cli/study_command.h"

static int run(int argc, char** argv) {
  using namespace brickray::cli;
  CLI::App app{"brickray: ray-traced iso-surfaces, volume rendering, MIP, X-ray and slices of large volumes"};
  app.require_subcommand(1);
  std::vector<Command> commands;
  for (auto add : {addRenderCommands, addStoreCommands, addClientCommands})
    for (Command& c : add(app)) commands.push_back(std::move(c));
  commands.push_back(addStudyCommand(app));
  commands.push_back(addExtractCommand(app));
  commands.push_back(addClusterCommand(app));
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);  // prints help (status 0) or the usage error
    return rc == 0 ? 0 : 2;
  }
  for (const Command& c : commands)
    if (c.command && c.command->parsed()) return c.run();
  return 2;
}

int main(int argc, char** argv) {
  return brickray::guardedMain("brickray", [&] { return run(argc, argv); });
}

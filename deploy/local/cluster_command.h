// `brickray cluster up|down`: the local multi-process launcher. `up` starts M DataServers, one
// master and N workers (the brickray-* binaries next to the running executable) on loopback and
// supervises them; `down` stops a cluster started with `up --background`.
//
// Contracts the rest of the system relies on:
// - RUN/cluster.json (written atomically) names the supervisor, the master address, the node
//   sockets, every child's name and pid and the shared-memory segments; it exists exactly while
//   a supervisor is running or died without cleaning up (then `down` or the next `up` cleans).
// - Every child gets SIGTERM when its supervisor dies (PR_SET_PDEATHSIG), so a SIGKILLed
//   launcher leaves no processes behind.
// - Stopping sends SIGTERM to workers, then the master, then the DataServers (SIGKILL after
//   5 s per group), reaps them all and unlinks every segment and socket of the cluster.
#pragma once

#include "common/cli_command.h"

namespace brickray::cli {

// Adds `cluster` with subcommands `up` and `down` to app. run() executes the parsed one and
// returns the exit status (0 ok; 1 a failed start, a crashed child or no recorded cluster). It
// never exits the process itself.
Command addClusterCommand(CLI::App& app);

}  // namespace brickray::cli

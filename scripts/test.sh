#!/usr/bin/env bash
# The README's test command: installs missing packages, configures and builds into build/,
# then runs the whole CTest suite (labels unit, golden, stability, integration, fuzz). Extra
# arguments go to ctest.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${BRICKRAY_BUILD_DIR:-$root/build}"
bash "$root/scripts/build.sh"
cd "$build"
ctest --output-on-failure -j 2 --timeout 900 "$@"

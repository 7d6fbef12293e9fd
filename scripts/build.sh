#!/usr/bin/env bash
# Configures (Release, Ninja) and builds brickray into build/ (or $BRICKRAY_BUILD_DIR).
# Executables land in build/bin/. Re-running rebuilds only what changed.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${BRICKRAY_BUILD_DIR:-$root/build}"
jobs="${BRICKRAY_JOBS:-$(nproc)}"
bash "$root/scripts/setup_deps.sh"
cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release "$@" >/dev/null
cmake --build "$build" -j "$jobs"

#!/usr/bin/env bash
# Regenerates the golden-image baselines in tests/golden/baselines/ from the scenes in
# tests/golden/scenes/.
#
#   scripts/regen_golden.sh [SCENE ...]      all scenes, or only the named ones (file stems)
#
# How: builds brickray_golden_tests and runs it with BRICKRAY_REGEN_GOLDEN=1, which makes each
# scene test write NAME.png (8-bit sRGB colour, as `brickray render` writes it) and
# NAME_depth.exr (depth Z) instead of comparing, and report itself skipped. The renders are
# the same in-process renderFrame calls the comparison makes, so a baseline is exactly what
# the test sees on this machine.
#
# A scene's volume.path is relative to the real-data folder (../shared/data, or
# $BRICKRAY_DATA_DIR), so baselines do not depend on where the checkout lives; without that
# folder nothing can be regenerated and the script fails.
#
# Before committing new baselines: look at every changed image (they must show the object:
# embryo, CT head skin/skull, fuel jet, filling most of the frame), and say in the commit
# why the pixels changed. Tolerances are in tests/golden/tolerances.h, not here.
#
# Environment: BRICKRAY_BUILD_DIR (default: build), BRICKRAY_DATA_DIR, BRICKRAY_JOBS (default: nproc).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(realpath -m "${BRICKRAY_BUILD_DIR:-$root/build}")"
jobs="${BRICKRAY_JOBS:-$(nproc)}"

if [[ ! -f "$build/build.ninja" && ! -f "$build/Makefile" ]]; then
  cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
fi
cmake --build "$build" -j"$jobs" --target brickray_golden_tests

filter="Scenes/GoldenTest.MatchesBaseline/*"
if (($# > 0)); then
  filter=""
  for scene in "$@"; do
    scene="$(basename "$scene" .json)"
    [[ -f "$root/tests/golden/scenes/$scene.json" ]] || { echo "regen_golden: no scene tests/golden/scenes/$scene.json" >&2; exit 2; }
    filter+="${filter:+:}Scenes/GoldenTest.MatchesBaseline/$scene"
  done
fi

log="$(mktemp)"
trap 'rm -f "$log"' EXIT
(cd "$build" && BRICKRAY_REGEN_GOLDEN=1 "$build/bin/brickray_golden_tests" --gtest_filter="$filter") >"$log" 2>&1 || {
  cat "$log"
  echo "regen_golden: the golden test binary failed" >&2
  exit 1
}
if ! grep -q "BRICKRAY_REGEN_GOLDEN: wrote" "$log"; then
  grep -E "Skipped|skipped|not found" "$log" | sort -u || true
  echo "regen_golden: no baseline written (is the real-data folder there?)" >&2
  exit 1
fi
grep "BRICKRAY_REGEN_GOLDEN: wrote" "$log" | sed 's/^BRICKRAY_REGEN_GOLDEN: /  /'
echo
echo "changed baselines (look at each before committing):"
git -C "$root" status --short -- tests/golden/baselines || true

#!/usr/bin/env bash
# The README's main command: builds brickray if needed and renders a real volume (the embryo
# scan from ../shared/data) with the single-process renderer: a shaded iso-surface and a direct
# volume rendering, printing where the images went. Without ../shared/data it renders the
# built-in Marschner–Lobb volume instead. Output: out/ (or $BRICKRAY_OUT).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${BRICKRAY_BUILD_DIR:-$root/build}"
out="${BRICKRAY_OUT:-$root/out}"
echo "demo: building brickray (the first run installs packages and compiles for a few minutes)" >&2
bash "$root/scripts/build.sh" >&2
mkdir -p "$out"
data="$root/../shared/data"
if [ -f "$data/embryo/embryo_256x256x256_uint8.nhdr" ]; then
  scene="$root/scripts/scenes/embryo_iso.json"
  dvr="$root/scripts/scenes/embryo_dvr.json"
  name=embryo
else
  echo "demo: $data not found; rendering the built-in Marschner–Lobb volume instead"
  scene="$root/scripts/scenes/marschner_lobb_iso.json"
  dvr="$root/scripts/scenes/marschner_lobb_dvr.json"
  name=marschner_lobb
fi
"$build/bin/brickray" render "$scene" -o "$out/$name.png" --exr "$out/$name.exr" --stats
"$build/bin/brickray" render "$dvr" -o "$out/${name}_dvr.png" --stats

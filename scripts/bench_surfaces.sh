#!/usr/bin/env bash
# Surfaces on Embree (issue 16's figures): extracts iso-surface meshes from real volumes with
# `brickray extract`, then reports per mesh its triangles, read time, BVH build time and the
# memory Embree holds, and the frame time (median of --repeat) of DVR and iso scenes without
# and with the meshes. 2 threads, 512x512 unless BRICKRAY_BENCH_SIZE. Images land in $OUT
# (default a temp folder, kept) so you can look at them.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${BRICKRAY_BUILD_DIR:-$root/build}"
data="${BRICKRAY_DATA_DIR:-$root/../shared/data}"
size="${BRICKRAY_BENCH_SIZE:-512}"
repeat="${BRICKRAY_BENCH_REPEAT:-5}"
out="${OUT:-$(mktemp -d)}"
br="$build/bin/brickray"
[[ -x "$br" ]] || bash "$root/scripts/build.sh" >&2
[[ -f "$data/embryo/embryo_256x256x256_uint8.nhdr" ]] ||
  { echo "bench_surfaces: $data/embryo not found (the embryo is the benchmark volume)" >&2; exit 1; }
mkdir -p "$out"
echo "host: $(nproc) CPU(s), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
echo "images and meshes in $out"

embryo="$data/embryo/embryo_256x256x256_uint8.nhdr"
cam='"camera": {"eye": [400.0, -110.0, 330.0], "lookAt": [127.5, 127.5, 120.0], "up": [0,0,1], "fovy": 30}'
tf='"transferFunction": {"colormap": "viridis", "range": [20.0, 160.0], "opacity": [[30.0, 0.0], [60.0, 0.05], [100.0, 0.2], [160.0, 0.6]]}'
zero='"transferFunction": {"colormap": "viridis", "opacity": [[0, 0], [255, 0]]}'

# Meshes: the embryo at three iso-values (from ~0.9 M triangles down), fuel's small one.
for v in 40 80 120; do
  "$br" extract "$embryo" --value "$v" -o "$out/embryo_$v.ply" --quiet | sed 's/^/  /'
done

scene() {  # NAME JSON
  printf '%s\n' "$2" > "$out/$1.json"
}
run() {  # NAME: the median trace time and the surfaces line
  local log
  log="$("$br" render "$out/$1.json" -o "$out/$1.png" --threads 2 --stats --repeat "$repeat")"
  local med surf
  med="$(sed -n 's/^repeat .*trace median \([0-9.]*\) ms.*/\1/p' <<<"$log")"
  surf="$(sed -n 's/^surfaces    \(embree: [^;]*\);.*/\1/p' <<<"$log")"
  printf '%-28s %9s ms   %s\n' "$1" "$med" "${surf:-no surfaces}"
}
img="\"image\": {\"width\": $size, \"height\": $size}"
echo
echo "frame times ($size x $size, 2 threads, median of $repeat after the first frame; the first frame reads and builds)"
scene dvr "{\"volume\": {\"path\": \"$embryo\"}, $cam, $img, $tf, \"render\": {\"mode\": \"dvr\"}}"
run dvr
for v in 40 80 120; do
  scene "dvr_mesh$v" "{\"volume\": {\"path\": \"$embryo\"}, $cam, $img, $tf, \"render\": {\"mode\": \"dvr\"}, \"surfaces\": [{\"path\": \"embryo_$v.ply\", \"color\": [0.9, 0.85, 0.7]}]}"
  run "dvr_mesh$v"
done
scene dvr_mesh120_transparent "{\"volume\": {\"path\": \"$embryo\"}, $cam, $img, $tf, \"render\": {\"mode\": \"dvr\"}, \"surfaces\": [{\"path\": \"embryo_120.ply\", \"color\": [0.9, 0.5, 0.3], \"opacity\": 0.5}]}"
run dvr_mesh120_transparent
scene iso40 "{\"volume\": {\"path\": \"$embryo\"}, $cam, $img, \"render\": {\"mode\": \"iso\", \"iso\": {\"values\": [40]}}}"
run iso40
scene mesh40_only "{\"volume\": {\"path\": \"$embryo\"}, $cam, $img, $zero, \"render\": {\"mode\": \"dvr\"}, \"surfaces\": [{\"path\": \"embryo_40.ply\", \"color\": [0.9, 0.9, 0.9]}]}"
run mesh40_only
scene iso40_transparent "{\"volume\": {\"path\": \"$embryo\"}, $cam, $img, \"render\": {\"mode\": \"iso\", \"iso\": {\"values\": [40], \"opacities\": [0.35]}}}"
run iso40_transparent
scene iso40_mesh120 "{\"volume\": {\"path\": \"$embryo\"}, $cam, $img, \"render\": {\"mode\": \"iso\", \"iso\": {\"values\": [40], \"opacities\": [0.35]}}, \"surfaces\": [{\"path\": \"embryo_120.ply\", \"color\": [0.9, 0.4, 0.2]}]}"
run iso40_mesh120

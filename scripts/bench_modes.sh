#!/usr/bin/env bash
# Samples per second per core of the volume modes, with space skipping on and off
# (--no-hierarchy), on the embryo (256³ uint8) at 512×512: dvr, mip (sampled and exact), minip
# and xray, 1 thread, median of --repeat frames. Prints ms per frame, samples taken and the rate.
#
#   scripts/bench_modes.sh [REPEAT]        (default 5)
#
# Environment: BRICKRAY_BUILD_DIR (default build), BENCH_THREADS (default 1).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(realpath -m "${BRICKRAY_BUILD_DIR:-$root/build}")"
repeat="${1:-5}"
threads="${BENCH_THREADS:-1}"
[[ -x "$build/bin/brickray" ]] || bash "$root/scripts/build.sh" >&2
data="$root/../shared/data/embryo/embryo_256x256x256_uint8.nhdr"
[[ -f "$data" ]] || { echo "bench_modes: $data not found (the embryo is the benchmark volume)" >&2; exit 1; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

# The DVR scene of scripts/scenes with the mode changed (python3's json, no other package).
variant() {  # name mode-json
  python3 - "$root/scripts/scenes/embryo_dvr.json" "$tmp/$1.json" "$2" <<'PY'
import json, sys
scene = json.load(open(sys.argv[1]))
scene["volume"]["path"] = sys.argv[4] if len(sys.argv) > 4 else scene["volume"]["path"]
render = json.loads(sys.argv[3])
scene["render"] = render
json.dump(scene, open(sys.argv[2], "w"))
PY
  # volume.path stays relative to scripts/scenes: copy the scene next to it
  cp "$tmp/$1.json" "$root/scripts/scenes/.bench_$1.json"
}
variant dvr '{"mode": "dvr"}'
variant mip '{"mode": "mip"}'
variant mip_exact '{"mode": "mip", "mip": {"exact": true}}'
variant minip '{"mode": "minip"}'
variant xray '{"mode": "xray", "xray": {"muScale": 0.0002, "valueOffset": 30}}'
trap 'rm -rf "$tmp"; rm -f "$root"/scripts/scenes/.bench_*.json' EXIT

echo "host: $(nproc) CPU(s), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
echo "embryo 256^3 uint8, 512x512, $threads thread(s), median of $repeat frames"
printf "%-10s %-9s %10s %14s %18s\n" mode skipping "ms/frame" "samples" "M samples/s/core"
for m in dvr mip mip_exact minip xray; do
  for flag in "" "--no-hierarchy"; do
    out="$("$build/bin/brickray" render "$root/scripts/scenes/.bench_$m.json" -o "$tmp/$m.png" --stats \
      --repeat "$repeat" --threads "$threads" $flag)"
    ms="$(sed -n 's/^repeat .*trace median \([0-9.]*\) ms.*/\1/p' <<<"$out")"
    samples="$(sed -n 's/^samples *\([0-9]*\) taken.*/\1/p' <<<"$out")"
    rate="$(sed -n 's/^ *\([0-9.]*\) M samples\/s (\([0-9.]*\) M samples\/s per thread).*/\2/p' <<<"$out")"
    printf "%-10s %-9s %10s %14s %18s\n" "$m" "$([[ -z $flag ]] && echo on || echo off)" "$ms" "$samples" "$rate"
  done
done

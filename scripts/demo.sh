#!/usr/bin/env bash
# The README's main command: builds brickray if needed, ingests a real volume once (the 4D
# arterial-spin-labelling MRI asl_mpld_4d from ../shared/data, 64x64x24 x 25 time steps) into
# a bricked Zarr store, starts a local cluster of 2 nodes (DataServers) and 2 workers with one
# master on loopback, streams a 36-frame orbit and the 25-step time series to a client, writes
# the frames and a summary, checks frame 0 against the single-process renderer, and stops the
# cluster. Without ../shared/data it uses a built-in volume (Marschner–Lobb) and says so.
# Output: out/ (or $BRICKRAY_OUT).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${BRICKRAY_BUILD_DIR:-$root/build}"
out="${BRICKRAY_OUT:-$root/out}"
bin="$build/bin"
echo "demo: building brickray (the first run installs packages and compiles for a few minutes)" >&2
bash "$root/scripts/build.sh" >&2
mkdir -p "$out"
data="$root/../shared/data"
if [ -f "$data/asl_mpld_4d/mpld_asl.nii.gz" ]; then
  input="$data/asl_mpld_4d/mpld_asl.nii.gz"
  store="$out/asl_mpld_4d.zarr"
  scene_src="$root/scripts/scenes/asl_dvr.json"
  timesteps="0:25"
else
  echo "demo: $data not found; using the built-in Marschner–Lobb volume (one time step) instead"
  input="procedural:marschner-lobb:128:float32"
  store="$out/marschner_lobb.zarr"
  scene_src="$root/scripts/scenes/marschner_lobb_dvr.json"
  timesteps=""
fi
if [ ! -f "$store/zarr.json" ]; then
  "$bin/brickray" ingest "$input" -o "$store" --brick 32
else
  echo "demo: $store already ingested"
fi
# The scene on the store (the cluster reads the store; the single-process check reads it too).
scene="$out/demo_scene.json"
sed "s|\"path\": *\"[^\"]*\"|\"path\": \"$store\"|" "$scene_src" > "$scene"

run="$out/cluster"
cleanup() { "$bin/brickray" cluster down --run-dir "$run" >/dev/null 2>&1 || true; }
trap cleanup EXIT
up="$("$bin/brickray" cluster up --background --nodes 2 --workers 2 --threads 1 --cache-bytes 256M --data "$store" --run-dir "$run")"
echo "$up"
master="$(sed -n 's/^cluster up: master \([^,]*\),.*/\1/p' <<<"$up")"
args=(--master "$master" --token-file "$run/token" "$scene" -o "$out/frames" --orbit 36)
[ -n "$timesteps" ] && args+=(--timesteps "$timesteps")
"$bin/brickray" client "${args[@]}"
"$bin/brickray" cluster down --run-dir "$run"
trap - EXIT

# The cluster's first orbit frame against the single-process renderer (the same PNG bytes).
"$bin/brickray" render "$scene" -o "$out/single_process.png" >/dev/null
if cmp -s "$out/frames/orbit_000.png" "$out/single_process.png"; then
  echo "demo: cluster frame orbit_000.png equals the single-process render, bit for bit"
else
  echo "demo: cluster frame orbit_000.png DIFFERS from the single-process render" >&2
  exit 1
fi
echo "demo: frames in $out/frames (orbit_NNN.png, time_NNN.png), summary in $out/frames/summary.json"

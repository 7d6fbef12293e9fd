#!/usr/bin/env bash
# Ingest throughput and memory: MB/s and peak RSS of `brickray ingest` on the embryo (256³ uint8,
# real), on the other real formats of ../shared/data, and on a generated volume (default
# procedural:sphere:2048, 8.6 GB uint8: far larger than one slab, to show memory stays at a
# slab). Stores go to a temporary folder and are removed.
#
#   scripts/bench_ingest.sh [GENERATED_SPEC]     e.g. procedural:marschner-lobb:1024
#
# Environment: BRICKRAY_BUILD_DIR (default build), BENCH_TMP (default a mktemp folder; needs
# room for the compressed stores, ~0.3 GB for the default).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(realpath -m "${BRICKRAY_BUILD_DIR:-$root/build}")"
generated="${1:-procedural:sphere:2048}"
[[ -x "$build/bin/brickray" ]] || bash "$root/scripts/build.sh" >&2
tmp="${BENCH_TMP:-$(mktemp -d)}"
trap 'rm -rf "$tmp"' EXIT
data="$root/../shared/data"
echo "host: $(nproc) CPU(s), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
printf "%-48s %10s %10s %8s %9s %12s\n" input "MB in" "MB out" ratio "MB/s" "peak RSS MB"
run() {  # input
  local out="$tmp/store.zarr"
  rm -rf "$out"
  local log
  log="$( { /usr/bin/time -v "$build/bin/brickray" ingest "$1" -o "$out" 2>&1 1>&3; } 3>&1 )"
  local line rss
  line="$(grep '^ingested' <<<"$log")"
  rss="$(sed -n 's/.*Maximum resident set size (kbytes): \([0-9]*\).*/\1/p' <<<"$log")"
  sed -nE 's/.*chunks of [0-9^]+, ([0-9.]+) MB in, ([0-9.]+) MB out \(ratio ([0-9.]+)\), [0-9.]+ s, ([0-9.]+) MB\/s.*/\1 \2 \3 \4/p' <<<"$line" |
    while read -r in out ratio rate; do
      printf "%-48s %10s %10s %8s %9s %12d\n" "$(basename "$1")" "$in" "$out" "$ratio" "$rate" "$((rss / 1024))"
    done
}
if [[ -d "$data" ]]; then
  for f in embryo/embryo_256x256x256_uint8.nhdr embryo/embryo_256x256x256_uint8.raw fuel/fuel_64x64x64_uint8.raw \
           headsq_ct/quarter.nhdr asl_mpld_4d/mpld_asl.nii.gz vdb_smoke/smoke.vdb vdb_levelset/res.vdb; do
    run "$data/$f"
  done
else
  echo "($data not found: real formats skipped)"
fi
run "$generated"

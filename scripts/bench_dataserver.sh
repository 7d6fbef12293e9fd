#!/usr/bin/env bash
# DataServer figures: brick access latency (brickray_dataserver_bench: shared-memory hit,
# store read + decode, local miss, peer fetch over loopback; medians of 5 repetitions) and the
# cache over a 36-frame 512×512 DVR orbit of the embryo (256³ uint8, 32³ chunks) with the
# cache at 10%, 25% and 100% of the dataset's bricks: shared-memory hit ratio per brick
# acquisition, chunk loads per frame, frame median against the in-memory renderer.
#
#   scripts/bench_dataserver.sh
#
# Environment: BRICKRAY_BUILD_DIR (default build), BENCH_TMP (default a mktemp folder).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(realpath -m "${BRICKRAY_BUILD_DIR:-$root/build}")"
[[ -x "$build/bin/brickray_dataserver_bench" && -x "$build/bin/brickray-dataserver" ]] || bash "$root/scripts/build.sh" >&2
tmp="${BENCH_TMP:-$(mktemp -d)}"
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; rm -rf "$tmp"; }
trap cleanup EXIT
echo "host: $(nproc) CPU(s), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"

echo "== brick access latency (median of 5) =="
"$build/bin/brickray_dataserver_bench" --benchmark_min_time=0.2 --benchmark_repetitions=5 \
  --benchmark_report_aggregates_only=true 2>&1 | grep -E '^(Benchmark|-+$|.*_median)'

data="$root/../shared/data/embryo/embryo_256x256x256_uint8.nhdr"
if [[ ! -f "$data" ]]; then
  echo "($data not found: orbit skipped)"
  exit 0
fi
echo "== 36-frame DVR orbit, embryo 256^3 uint8, 512x512, 2 threads, 32^3 chunks =="
"$build/bin/brickray" ingest "$data" -o "$tmp/embryo.zarr" --brick 32 | tail -1
sed "s|\"path\": *\"[^\"]*\"|\"path\": \"$tmp/embryo.zarr\"|" "$root/scripts/scenes/embryo_dvr.json" > "$tmp/scene.json"
mkdir -p "$tmp/frames"
ref="$("$build/bin/brickray" render "$tmp/scene.json" -o "$tmp/frames/ref.png" --orbit 36 | sed -n 's/^median //p')"
echo "in-memory (store source) frame median: $ref ms"
brick_bytes=$((512 * 36864))  # 512 bricks, 33^3 voxels in 36 KiB slots
printf "%-8s %6s %14s %12s %10s %12s %12s\n" cache slots "hit ratio" "loads/frame" "store MB" "median ms" "vs in-memory"
for pct in 10 25 100; do
  bytes=$((brick_bytes * pct / 100))
  sock="$tmp/ds$pct.sock"
  "$build/bin/brickray-dataserver" --store "$tmp/embryo.zarr" --socket "$sock" --cache-bytes "$bytes" > "$tmp/ds$pct.log" 2>&1 &
  pids+=($!)
  for _ in $(seq 100); do grep -q ' ready: ' "$tmp/ds$pct.log" && break; sleep 0.1; done
  out="$("$build/bin/brickray" render "$tmp/scene.json" -o "$tmp/frames/f$pct.png" --orbit 36 --dataserver "$sock" --stats)"
  cmp -s "$tmp/frames/ref_035.png" "$tmp/frames/f${pct}_035.png" || echo "warning: frame 35 differs from the in-memory render"
  med="$(sed -n 's/^median //p' <<<"$out")"
  line="$(grep '^dataserver' <<<"$out")"
  hits="$(sed -E 's/.*hits ([0-9]+),.*/\1/' <<<"$line")"
  misses="$(sed -E 's/.*misses ([0-9]+),.*/\1/' <<<"$line")"
  loads="$(sed -E 's/.*misses [0-9]+, loads ([0-9]+),.*/\1/' <<<"$line")"
  sbytes="$(sed -E 's/.*store reads [0-9]+ \(([0-9]+) B\).*/\1/' <<<"$line")"
  slots="$(sed -E 's/.*slots [0-9]+\/([0-9]+) .*/\1/' <<<"$line")"
  awk -v p="$pct%" -v s="$slots" -v h="$hits" -v m="$misses" -v l="$loads" -v b="$sbytes" -v med="$med" -v ref="$ref" \
    'BEGIN { printf "%-8s %6d %13.4f%% %12.1f %10.1f %12.1f %11.2fx\n", p, s, 100*h/(h+m), l/37, b/1e6, med, med/ref }'
done
echo "(hit ratio: share of brick acquisitions by render threads served from shared memory without an RPC;"
echo " loads/frame: chunks decoded into slots per frame, over 37 frames incl. the warm-up; the dataset has 512)"

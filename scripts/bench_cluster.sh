#!/usr/bin/env bash
# The cluster across worker counts: a 36-frame 512x512 DVR orbit of the embryo (256³ uint8,
# 32³ bricks) streamed by `brickray client` from local clusters of 1..4 single-threaded
# workers (1 node for one worker, 2 nodes from two on), against the single-process renderer.
# Prints fps, parallel efficiency fps(N)/(N·fps(1)), the bricks moved between nodes per frame,
# and the distributed overhead 1 − t_single/t_cluster (scheduling, gRPC, tile and frame
# encoding, compositing); writes a table (bench_cluster.tsv) and a plot (bench_cluster.png).
#
#   scripts/bench_cluster.sh [OUT_DIR]        (default out/bench_cluster)
#
# Environment: BRICKRAY_BUILD_DIR (default build), BENCH_FRAMES (default 36), BENCH_WORKERS
# (default "1 2 3 4"), BENCH_ENCODING (default raw: zstd float frames; png is what the client
# writes by default and costs the master ~50 ms per frame on this machine).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(realpath -m "${BRICKRAY_BUILD_DIR:-$root/build}")"
out="$(realpath -m "${1:-$root/out/bench_cluster}")"
frames="${BENCH_FRAMES:-36}"
workers_list="${BENCH_WORKERS:-1 2 3 4}"
encoding="${BENCH_ENCODING:-raw}"
bin="$build/bin"
[[ -x "$bin/brickray" && -x "$bin/brickray-master" && -x "$bin/brickray-worker" ]] || bash "$root/scripts/build.sh" >&2
data="$root/../shared/data/embryo/embryo_256x256x256_uint8.nhdr"
if [[ ! -f "$data" ]]; then
  echo "bench_cluster: $data not found (../shared/data): nothing to measure" >&2
  exit 0
fi
mkdir -p "$out"
run="$out/run"
trap '"$bin/brickray" cluster down --run-dir "$run" >/dev/null 2>&1 || true' EXIT
echo "host: $(nproc) CPU(s), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
store="$out/embryo.zarr"
[[ -f "$store/zarr.json" ]] || "$bin/brickray" ingest "$data" -o "$store" --brick 32 | tail -1
scene="$out/scene.json"
sed "s|\"path\": *\"[^\"]*\"|\"path\": \"$store\"|" "$root/scripts/scenes/embryo_dvr.json" > "$scene"

single() {  # threads → median ms of the orbit (after an untimed warm-up frame)
  "$bin/brickray" render "$scene" -o "$out/single/f.png" --orbit "$frames" --threads "$1" | sed -n 's/^median //p'
}
mkdir -p "$out/single"
s1="$(single 1)"
s2="$(single 2)"
echo "single process: 1 thread ${s1} ms/frame, 2 threads ${s2} ms/frame (median of $frames)"
# The machine's own ceiling for two workers: two single-threaded renders at the same time.
mkdir -p "$out/pair"
"$bin/brickray" render "$scene" -o "$out/pair/a.png" --orbit "$frames" --threads 1 > "$out/pair/a.log" &
pa=$!
"$bin/brickray" render "$scene" -o "$out/pair/b.png" --orbit "$frames" --threads 1 > "$out/pair/b.log"
wait "$pa"
pair="$(cat "$out/pair/a.log" "$out/pair/b.log" | sed -n 's/^median //p' | awk '{s += $1} END {print s / NR}')"
awk -v p="$pair" -v s="$s1" 'BEGIN { printf "two single-thread renders at once: %.1f ms/frame each, i.e. this machine scales 1 -> 2 cores with %.1f%% efficiency (the ceiling for 2 workers)\n", p, 100 * s / p }'

# cluster N THREADS → "fps median_latency_ms peer_MB_per_frame render_ms encode_ms"
cluster() {
  local n="$1" threads="$2" nodes=1
  ((n >= 2)) && nodes=2
  local up master
  up="$("$bin/brickray" cluster up --background --nodes "$nodes" --workers "$n" --threads "$threads" \
          --cache-bytes 256M --data "$store" --run-dir "$run")"
  master="$(sed -n 's/^cluster up: master \([^,]*\),.*/\1/p' <<<"$up")"
  # Warm-up: bricks into the nodes' caches, traversal data into the workers'.
  # Its frame (the orbit's first view) must equal the single-process render.
  local warm="$out/warm_w${n}_t${threads}"
  "$bin/brickray" client --master "$master" --token-file "$run/token" "$scene" --frames 2 --encoding "$encoding" -o "$warm" > "$warm.log"
  cmp -s "$warm/frame_000.png" "$out/single/f_000.png" ||
    echo "warning: $n worker(s): frame 0 differs from the single-process render" >&2
  # The timed orbit; the client receives every frame but writes none (its PNG writing would
  # compete with the workers for this machine's cores).
  local res
  res="$("$bin/brickray" client --master "$master" --token-file "$run/token" "$scene" --orbit "$frames" --encoding "$encoding" --discard \
           -o "$out/orbit_w${n}_t${threads}" | grep '^orbit: ')"
  "$bin/brickray" cluster down --run-dir "$run" >/dev/null
  sed -nE 's/.*bricks moved between nodes ([0-9.]+) MB.*/  (warm-up, 2 frames from cold caches: \1 MB of bricks moved between nodes)/p' "$warm.log" >&2
  sed -nE 's/.* ([0-9.]+) fps, latency median ([0-9.]+) ms.*, render ([0-9.]+) ms, encode ([0-9.]+) ms per frame; bricks moved between nodes [0-9.]+ MB \(([0-9.]+) MB per frame\).*/\1 \2 \5 \3 \4/p' <<<"$res"
}

tsv="$out/bench_cluster.tsv"
printf "workers\tthreads\tnodes\tfps\tms_per_frame\tefficiency\tpeer_MB_per_frame\tinflight_ms\tencode_ms\toverhead\n" > "$tsv"
printf "%-8s %-8s %-6s %8s %12s %11s %14s %12s %10s %10s\n" workers threads nodes fps "ms/frame" efficiency "peer MB/frame" "in-flight ms" "encode ms" overhead
fps1=""
for n in $workers_list; do
  read -r fps lat peer rms ems < <(cluster "$n" 1)
  [[ -z "$fps1" ]] && fps1="$fps"
  nodes=1
  ((n >= 2)) && nodes=2
  awk -v n="$n" -v no="$nodes" -v f="$fps" -v f1="$fps1" -v p="$peer" -v r="$rms" -v e="$ems" -v s1="$s1" -v tsv="$tsv" 'BEGIN {
    ms = 1000 / f; eff = f / (n * f1); ov = (n == 1) ? 1 - s1 / ms : -1
    printf "%-8d %-8d %-6d %8.2f %12.1f %10.1f%% %14.3f %12.1f %10.1f %10s\n", n, 1, no, f, ms, 100 * eff, p, r, e, (n == 1) ? sprintf("%.1f%%", 100 * ov) : "-"
    printf "%d\t1\t%d\t%.3f\t%.2f\t%.4f\t%.4f\t%.2f\t%.2f\t%s\n", n, no, f, ms, eff, p, r, e, (n == 1) ? sprintf("%.4f", ov) : "" >> tsv
  }'
done
# One worker with both cores, against the single process with both.
read -r fps lat peer rms ems < <(cluster 1 2)
awk -v f="$fps" -v p="$peer" -v r="$rms" -v e="$ems" -v s2="$s2" -v tsv="$tsv" 'BEGIN {
  ms = 1000 / f; ov = 1 - s2 / ms
  printf "%-8d %-8d %-6d %8.2f %12.1f %11s %14.3f %12.1f %10.1f %9.1f%%\n", 1, 2, 1, f, ms, "-", p, r, e, 100 * ov
  printf "1\t2\t1\t%.3f\t%.2f\t\t%.4f\t%.2f\t%.2f\t%.4f\n", f, ms, p, r, e, ov >> tsv
}'
echo "(efficiency: fps(N) / (N x fps(1 worker)); overhead: 1 - single-process ms / cluster ms at equal threads;"
echo " cluster ms = 1000 / fps of the streamed orbit, $encoding frames, 2 requests in flight)"

/usr/bin/python3 -c 'import matplotlib' 2>/dev/null || bash "$root/scripts/setup_deps.sh" python3-matplotlib >&2 || true
/usr/bin/python3 - "$tsv" "$out/bench_cluster.png" "$s1" <<'EOF' || echo "(no plot: /usr/bin/python3 with matplotlib not available)"
import csv, sys
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
rows = [r for r in csv.DictReader(open(sys.argv[1]), delimiter="\t") if r["threads"] == "1"]
n = [int(r["workers"]) for r in rows]
fps = [float(r["fps"]) for r in rows]
eff = [100 * float(r["efficiency"]) for r in rows]
fig, ax = plt.subplots(figsize=(6, 4))
ax.plot(n, fps, "o-", label="cluster fps")
ax.plot(n, [fps[0] * k for k in n], "--", color="gray", label="linear from 1 worker")
ax.axhline(1000 / float(sys.argv[3]), color="C2", ls=":", label="single process, 1 thread")
ax.set_xlabel("workers (1 thread each; 2 cores)")
ax.set_ylabel("frames per second")
ax.set_xticks(n)
ax2 = ax.twinx()
ax2.plot(n, eff, "s-", color="C3", label="efficiency")
ax2.set_ylabel("parallel efficiency (%)")
ax2.set_ylim(0, 110)
h1, l1 = ax.get_legend_handles_labels()
h2, l2 = ax2.get_legend_handles_labels()
ax.legend(h1 + h2, l1 + l2, loc="lower right", fontsize=8)
ax.set_title("embryo 256³ DVR orbit, 512×512")
fig.tight_layout()
fig.savefig(sys.argv[2], dpi=100)
print("plot:", sys.argv[2])
EOF
echo "table: $tsv"

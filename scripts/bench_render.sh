#!/usr/bin/env bash
# Render-core benchmark figures: primary rays/s per iso method and thread count (embryo 256³,
# real data; Marschner–Lobb 256³, procedural) at 512x512, min/max grid build time and size,
# and iso-value change to a finished frame; then one `brickray render --stats` of the embryo
# benchmark view.
#
#   scripts/bench_render.sh [extra Google Benchmark flags, e.g. --benchmark_filter=render/]
#
# Builds brickray and brickray_render_bench if needed (BRICKRAY_BUILD_BENCHMARKS=ON, the
# default), runs the benchmark with 3 repetitions and prints a table of the fastest repetition
# (the one least disturbed by other load on the machine) and the median; the full JSON goes
# to $BRICKRAY_BUILD_DIR/bench/render_bench.json. The benchmark source
# (tests/bench/render_bench.cpp) says what each figure measures.
#
# Environment: BRICKRAY_BUILD_DIR (default: build), BRICKRAY_BENCH_THREADS (arena sizes, default
# "1,2"), BRICKRAY_BENCH_MIN_TIME (seconds per repetition, default 0.5),
# BRICKRAY_BENCH_REPETITIONS (default 3),
# BRICKRAY_DATA_DIR (the real-data folder, default ../shared/data), BRICKRAY_JOBS (default: nproc).
# The numbers are only comparable on the same machine, build type and load: the script
# prints the CPU and the load average with them.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(realpath -m "${BRICKRAY_BUILD_DIR:-$root/build}")"
jobs="${BRICKRAY_JOBS:-$(nproc)}"
export BRICKRAY_BENCH_THREADS="${BRICKRAY_BENCH_THREADS:-1,2}"
data="${BRICKRAY_DATA_DIR:-$root/../shared/data}"

if [[ ! -f "$build/build.ninja" && ! -f "$build/Makefile" ]]; then
  cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DBRICKRAY_BUILD_BENCHMARKS=ON >/dev/null
fi
cmake --build "$build" -j"$jobs" --target brickray brickray_render_bench || {
  echo "bench_render: build failed (the benchmark needs BRICKRAY_BUILD_BENCHMARKS=ON and tests/bench added by tests/CMakeLists.txt)" >&2
  exit 1
}

mkdir -p "$build/bench"
json="$build/bench/render_bench.json"
"$build/bin/brickray_render_bench" \
  --benchmark_min_time="${BRICKRAY_BENCH_MIN_TIME:-0.5}" \
  --benchmark_repetitions="${BRICKRAY_BENCH_REPETITIONS:-3}" \
  --benchmark_out="$json" --benchmark_out_format=json \
  --benchmark_format=console "$@" >"$build/bench/render_bench.txt" 2>&1 || {
  cat "$build/bench/render_bench.txt"
  exit 1
}

python3 - "$json" <<'EOF'
import json, statistics, sys
doc = json.load(open(sys.argv[1]))
ctx = doc["context"]
# Repetitions of one benchmark, grouped; on a shared machine the fastest one is the figure
# least disturbed by other load, the median says how noisy the run was.
runs, errors = {}, []
for b in doc["benchmarks"]:
    name = b.get("run_name", b["name"]).replace("/real_time", "")
    if b.get("error_occurred"):
        errors.append(f"{name}: {b.get('error_message')}")
    elif b.get("run_type", "iteration") == "iteration":
        runs.setdefault(name, []).append(b)
nrep = max((len(v) for v in runs.values()), default=0)
print(f"host: {ctx.get('num_cpus')} CPU(s) at {ctx.get('mhz_per_cpu')} MHz, load average "
      f"{' '.join(f'{x:.2f}' for x in ctx.get('load_avg', []))}; best and median of {nrep} repetition(s)")
for key in ("embryo", "ml256", "frame"):
    if key in ctx:
        print(f"  {key}: {ctx[key]}")


def ms(b):
    return b["real_time"] * {"ns": 1e-6, "us": 1e-3, "ms": 1.0, "s": 1e3}[b["time_unit"]]


def best(name):
    return min(runs[name], key=ms)


def median_ms(name):
    return statistics.median(ms(b) for b in runs[name])


print("\nprimary rays, 512x512 frame (rates of the best repetition)")
print(f"  {'volume':8} {'method':9} {'threads':>7} {'best ms':>8} {'median':>7} {'Mrays/s':>8} {'Mrays/s/thread':>15} {'hit share':>9}")
for name in runs:
    if name.startswith("render/"):
        _, vol, method, th = name.split("/")
        b = best(name)
        print(f"  {vol:8} {method:9} {th.split(':')[1]:>7} {ms(b):8.1f} {median_ms(name):7.1f} "
              f"{b['items_per_second'] * 1e-6:8.2f} {b['Mrays/s/thread']:15.2f} {b['hit_share']:9.3f}")
print("\nmin/max grid build (MinMaxGrid::build, whole 256^3 time step)")
print(f"  {'volume':8} {'threads':>7} {'best ms':>8} {'median':>7} {'grid bytes':>10} {'share of voxel bytes':>21}")
for name in runs:
    if name.startswith("grid_build/"):
        _, vol, th = name.split("/")
        b = best(name)
        print(f"  {vol:8} {th.split(':')[1]:>7} {ms(b):8.1f} {median_ms(name):7.1f} {int(b['grid_bytes']):10d} "
              f"{b['grid_share_%']:19.3f} %  ({b.get('label', '')})")
print("\niso-value change to finished 512x512 frame (grid reused)")
print(f"  {'volume':8} {'threads':>7} {'best ms':>8} {'median':>7}")
for name in runs:
    if name.startswith("iso_change/"):
        _, vol, th = name.split("/")
        per = [b["time/change"] * 1e3 for b in runs[name]]
        print(f"  {vol:8} {th.split(':')[1]:>7} {min(per):8.1f} {statistics.median(per):7.1f}   ({runs[name][0].get('label', '')})")
for e in sorted(set(errors)):
    print(f"skipped: {e}")
EOF

# One CLI render of the embryo benchmark view (the golden scene at 512x512), with its figures.
scene_src="$root/tests/golden/scenes/embryo_marmitt.json"
if [[ -d "$data" ]]; then
  tmp="$(mktemp -d)"
  trap 'rm -rf "$tmp"' EXIT
  python3 - "$scene_src" "$(cd "$data" && pwd)" "$tmp/embryo_bench.json" <<'EOF'
import json, os, sys
scene = json.load(open(sys.argv[1]))
scene["volume"]["path"] = os.path.join(sys.argv[2], scene["volume"]["path"])
scene["image"] = {"width": 512, "height": 512}
json.dump(scene, open(sys.argv[3], "w"), indent=2)
EOF
  threads="${BRICKRAY_BENCH_THREADS##*,}"
  echo
  echo "brickray render --stats --threads $threads (embryo benchmark view, 512x512, one cold run: includes the grid build)"
  "$build/bin/brickray" render "$tmp/embryo_bench.json" -o "$tmp/embryo_bench.png" --threads "$threads" --stats |
    grep -v '^wrote' | sed 's/^/  /'
else
  echo "real data folder $data not found: the embryo figures and the CLI run are skipped"
fi
echo
echo "full results: $json"

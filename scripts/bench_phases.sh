#!/usr/bin/env bash
# Where a frame's time goes, per render mode: the share of CPU samples (Linux perf, cpu-clock,
# 1 thread) in traversal, in sampling + compositing, and in the rest, on the embryo benchmark
# scenes (scripts/scenes/embryo_{iso,dvr,mip}.json, 512x512), over --repeat frames.
#
#   scripts/bench_phases.sh [REPEAT]        (default 8)
#
# Categories, by function (the render core's own names; see the table below):
# - traversal: the segment iterator and the DDAs over leaves and cells, sample ranges and
#   cell-box clipping, MIP's leaf ordering, the per-ray set-up (index-space ray, start bounds);
# - sampling + compositing: the per-sample work: the SIMD kernels (interpolation, transfer
#   function, compositing / extremum / optical depth are one fused loop per sample, so a
#   profiler cannot split them), the one-sample loops, iso's per-cell range tests and root
#   finding, shading;
# - frame and other: tile loop, pixel writing, camera rays, volume load, grid build, PNG.
# Shares are of the whole process, so the load and grid build (once per run) are in "other";
# the "of trace" column leaves them out. Builds before the segment iterator (commit 00f0382 and
# older) walked each leaf's cells inside leafSamples: there the cell walk counts as sampling.
#
# Environment: BRICKRAY_BUILD_DIR (default build; point it at an older build to compare),
# BRICKRAY_DATA_DIR (default ../shared/data). Needs `perf` (Debian: linux-perf) with access
# to cpu-clock events (perf_event_paranoid <= 2 or root).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(realpath -m "${BRICKRAY_BUILD_DIR:-$root/build}")"
data="$(realpath -m "${BRICKRAY_DATA_DIR:-$root/../shared/data}")"
repeat="${1:-8}"
command -v perf >/dev/null || { echo "bench_phases: perf not found (apt-get install linux-perf)" >&2; exit 1; }
[[ -x "$build/bin/brickray" ]] || bash "$root/scripts/build.sh" >&2
[[ -f "$data/embryo/embryo_256x256x256_uint8.nhdr" ]] ||
  { echo "bench_phases: $data/embryo not found (the embryo is the benchmark volume)" >&2; exit 1; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

echo "host: $(nproc) CPU(s), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
src="$(sed -n 's/^CMAKE_HOME_DIRECTORY:INTERNAL=//p' "$build/CMakeCache.txt" 2>/dev/null)"
echo "build: $build (sources ${src:-?} at $(git -C "${src:-$root}" rev-parse --short HEAD 2>/dev/null || echo '?'))"
echo "embryo 256^3 uint8, 512x512, 1 thread, $repeat frames per mode"
printf "%-5s %10s %12s %24s %14s %18s\n" mode "ms/frame" "traversal" "sampling+compositing" "other" "of trace: trav/samp"
for mode in iso dvr mip; do
  python3 - "$root/scripts/scenes/embryo_$mode.json" "$data" "$tmp/$mode.json" <<'PY'
import json, os, sys
scene = json.load(open(sys.argv[1]))
scene["volume"]["path"] = os.path.join(sys.argv[2], "embryo/embryo_256x256x256_uint8.nhdr")
json.dump(scene, open(sys.argv[3], "w"))
PY
  perf record -q -e cpu-clock -o "$tmp/$mode.data" -- \
    "$build/bin/brickray" render "$tmp/$mode.json" -o "$tmp/$mode.png" --threads 1 --stats --repeat "$repeat" \
    >"$tmp/$mode.stats" 2>/dev/null
  ms="$(sed -n 's/^repeat .*trace median \([0-9.]*\) ms.*/\1/p' "$tmp/$mode.stats")"
  perf report -q -i "$tmp/$mode.data" --no-children --sort symbol --stdio 2>/dev/null >"$tmp/$mode.report"
  python3 - "$tmp/$mode.report" "$mode" "$ms" <<'PY'
import re, sys
traversal = re.compile(r"SegmentIterator|Dda<|dda|clipToCellBox|sampleRange|walkInOrder|walkOrdered|walkSegments|"
                       r"walkCells|integrateStream|integratePacket|adjust_heap|pop_heap|make_heap|push_heap|"
                       r"__introsort|prepare|makeIndexRay|IndexRay|startBounds|leafStartBounds|nodeMax|nodeMin|"
                       r"LeafFlags|leafFlags|TraversalData|traverse|IsoTracer::trace|leafRange|nextLeaf|"
                       r"VolumeTracer::integrate\b|BrickCursor|InMemoryBrickSource::brick\b|walkLeaves|walkLevel|readySlot|"
                       r"__insertion_sort|cellCannotContribute|cannotContribute|blockCells|ValueSelector")
sampling = re.compile(r"DvrStream|extremumRun|dvrRun|xrayRun|fillRun|kernelLeaf|DvrPacket|DvrRun|DvrSamples|ExtremumRun|Extremum|XrayRun|Xray|SampleBatch|"
                      r"leafSamples|exactCells|trilinear|loadCorners|corners|classify|Classifier|visitCell|"
                      r"intersect|marmitt|neubauer|cardano|Marmitt|Neubauer|Cardano|cellCubic|shade|cellNormal|"
                      r"cellGradient|TransferFunction::|isoHit|refine")
frame = re.compile(r"renderTile|renderPixel|PixelWriter|generateRay|Camera::")
tot = {"traversal": 0.0, "sampling": 0.0, "other": 0.0}
top = {"traversal": [], "sampling": [], "other": []}
for line in open(sys.argv[1]):
    m = re.match(r"\s*([0-9.]+)%\s+\[\.\]\s+(.*)$", line)
    if not m:
        continue
    pct, sym = float(m.group(1)), m.group(2)
    if sampling.search(sym):
        k = "sampling"
    elif traversal.search(sym) and not frame.search(sym):
        k = "traversal"
    else:
        k = "other"
    tot[k] += pct
    if k in top:
        top[k].append((pct, sym))
trace = tot["traversal"] + tot["sampling"]
print(f"{sys.argv[2]:5} {sys.argv[3]:>10} {tot['traversal']:11.1f}% {tot['sampling']:23.1f}% {tot['other']:13.1f}% "
      f"{100 * tot['traversal'] / max(trace, 1e-9):10.0f}% / {100 * tot['sampling'] / max(trace, 1e-9):.0f}%")
for k in ("traversal", "sampling", "other"):
    for pct, sym in sorted(top[k], reverse=True)[:4 if k != "other" else 6]:
        name = re.sub(r"\(.*", "", sym)
        name = re.sub(r"<[^<>]*(<[^<>]*>[^<>]*)*>", "<>", name)[:90]
        print(f"        {k[:4]} {pct:5.1f}%  {name}")
PY
done

#!/usr/bin/env bash
# The render engine against the machine's ceiling, per mode: the cycle accounting of issue 26.
#
#   scripts/bench_modes.sh [REPEAT]        (default 7)
#
# 1. The ceiling (brickray_render_bench ceiling/*): the best trilinear sample loop we can write on
#    this CPU (sample_ceiling.h: an in-cache 65³ brick, 16 rays in SIMD lanes, positions stepped
#    in float, 8 corners gathered, 7 lerps; Highway's best target), for uint8 and float32 voxels;
#    and the DVR sample loop on the same brick and rays (dvr_loop/*: the real stream kernel with
#    classification and compositing, no traversal).
# 2. Per mode, the embryo (256³ uint8) at 512x512, 1 thread, median of REPEAT frames
#    (`brickray render --stats`), with space skipping on and off: ms per frame, samples taken,
#    M samples/s per core, TSC cycles per sample, per node (leaf) visit and per ray entering the
#    volume — all of a frame's cycles divided by each count — and the share of the ceiling
#    (samples/s over the uint8 ceiling's).
# 3. Where `perf` works, where each mode's time goes (perf record, cpu-clock): the kernels
#    (sampling, classification and compositing, fused in one loop: the dvr_loop/ceiling ratio of
#    step 1 splits them), traversal (the leaf and cell walks, clipping, run set-up), iso
#    intersection, per-ray set-up (rays, start bounds, pixel batches, writing pixels), encode
#    (sRGB conversion, PNG) and the rest; process start-up (the dynamic loader, reading the
#    volume, building the grid) is left out.
#
# TSC cycles are the time-stamp counter's (its rate, printed, is not the core's clock under
# turbo or throttling). The host is shared: the load average is printed; compare figures of one
# run, or medians of several.
#
# Environment: BRICKRAY_BUILD_DIR (default build), BENCH_THREADS (default 1), BENCH_MODES (default
# "dvr mip mip_exact minip xray iso"), BENCH_PROFILE (default 1: the perf step).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(realpath -m "${BRICKRAY_BUILD_DIR:-$root/build}")"
repeat="${1:-7}"
threads="${BENCH_THREADS:-1}"
modes="${BENCH_MODES:-dvr mip mip_exact minip xray iso}"
profile="${BENCH_PROFILE:-1}"
[[ -x "$build/bin/brickray" && -x "$build/bin/brickray_render_bench" ]] || bash "$root/scripts/build.sh" >&2
data="$root/../shared/data/embryo/embryo_256x256x256_uint8.nhdr"
[[ -f "$data" ]] || { echo "bench_modes: $data not found (the embryo is the benchmark volume)" >&2; exit 1; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"; rm -f "$root"/scripts/scenes/.bench_*.json' EXIT

# The DVR scene of scripts/scenes with the render block replaced (volume.path stays relative to
# scripts/scenes: the variant is written next to it).
variant() {  # name render-json [base scene]
  python3 - "$root/scripts/scenes/${3:-embryo_dvr}.json" "$root/scripts/scenes/.bench_$1.json" "$2" <<'PY'
import json, sys
scene = json.load(open(sys.argv[1]))
scene["render"] = json.loads(sys.argv[3])
json.dump(scene, open(sys.argv[2], "w"))
PY
}
variant dvr '{"mode": "dvr", "dvr": {"step": 0.5, "ertThreshold": 0.99}}'
variant mip '{"mode": "mip", "mip": {"step": 0.5}}'
variant mip_exact '{"mode": "mip", "mip": {"exact": true}}'
variant minip '{"mode": "minip", "mip": {"step": 0.5}}'
variant xray '{"mode": "xray", "xray": {"step": 0.5, "muScale": 0.0002, "valueOffset": 30}}'
variant iso '{"mode": "iso", "iso": {"values": [40.0], "method": "marmitt", "colors": [[0.9, 0.85, 0.7]]}, "shading": true}' embryo_iso

echo "host: $(nproc) CPU(s), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
echo "commit: $(git -C "$root" rev-parse --short HEAD 2>/dev/null || echo '?')$(git -C "$root" diff --quiet 2>/dev/null || echo ' + local changes')"

# --- 1. the ceiling ------------------------------------------------------------------------
"$build/bin/brickray_render_bench" --benchmark_filter='^(ceiling|dvr_loop)/' --benchmark_format=json \
  >"$tmp/ceiling.json" 2>/dev/null
python3 - "$tmp/ceiling.json" >"$tmp/ceiling.txt" <<'PY'
import json, sys
j = json.load(open(sys.argv[1]))
rows = {}
for b in j["benchmarks"]:
    name = b["name"].split("/iterations")[0]
    rows[name] = (b["Msamples/s"], b["tsc_cycles/sample"], b.get("label", ""))
print("ceiling and the DVR sample loop (in-cache brick, one core):")
for kind in ("uint8", "uint16", "float32"):
    c, d = rows.get("ceiling/" + kind), rows.get("dvr_loop/" + kind)
    if not c:
        continue
    line = f"  {kind:8} ceiling {c[0]:7.1f} M samples/s ({c[1]:5.2f} TSC cycles/sample)"
    if d:
        line += f"   dvr loop {d[0]:7.1f} M samples/s ({d[1]:5.2f} cycles/sample, {100 * d[0] / c[0]:4.1f}% of the ceiling)"
    print(line)
print("  target:", rows["ceiling/uint8"][2])
print("CEILING_UINT8", rows["ceiling/uint8"][0])
PY
grep -v '^CEILING_UINT8' "$tmp/ceiling.txt"
ceiling="$(sed -n 's/^CEILING_UINT8 //p' "$tmp/ceiling.txt")"

# --- 2. per mode -----------------------------------------------------------------------------
echo
echo "embryo 256^3 uint8, 512x512, $threads thread(s), median of $repeat frames"
printf "%-9s %-5s %9s %11s %9s %8s %8s %8s %7s %8s\n" mode skip "ms/frame" samples "Msmp/s/c" "cyc/smp" "cyc/vst" "cyc/ray" "%ceil" "lanes"
for m in $modes; do
  for flag in "" "--no-hierarchy"; do
    [[ $m == iso && -n $flag ]] && continue  # the brute-force cell walk: minutes, and no samples
    out="$("$build/bin/brickray" render "$root/scripts/scenes/.bench_$m.json" -o "$tmp/$m.png" --stats \
      --repeat "$repeat" --threads "$threads" $flag)"
    python3 - "$m" "$([[ -z $flag ]] && echo on || echo off)" "$ceiling" "$threads" <<PY
import re, sys
out = """$out"""
m, skip, ceiling, threads = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
def grab(p, d=0.0):
    r = re.search(p, out)
    return float(r.group(1)) if r else d
ms = grab(r"trace median ([0-9.]+) ms")
r = re.search(r"(?m)^samples +([0-9]+)", out)
samples = float(r.group(1)) if r else 0.0
cs = grab(r"cost +([0-9.]+) TSC cycles per sample")
cv = grab(r"(?m)^cost .* ([0-9.]+) per node visit")
cr = grab(r"(?m)^cost .* ([0-9.]+) per ray entering")
mrays = grab(r"rate +([0-9.]+) M rays/s")
lanes = re.search(r"packet lanes ([0-9.]+)% busy", out)
rate = samples / (ms * 1e-3) * 1e-6 / threads if ms > 0 else 0.0
share = 100 * rate / ceiling if ceiling > 0 and samples > 0 else 0.0
if samples > 0:
    print(f"{m:9} {skip:5} {ms:9.1f} {int(samples):11d} {rate:9.1f} {cs:8.1f} {cv:8.1f} {cr:8.0f} {share:6.1f}% {(lanes.group(1) + '%') if lanes else '-':>8}")
else:  # iso: no samples; rays per second instead
    print(f"{m:9} {skip:5} {ms:9.1f} {'-':>11} {'-':>9} {'-':>8} {cv:8.1f} {cr:8.0f} {'-':>7} {'-':>8}   {mrays / threads:.2f} M primary rays/s per core")
PY
  done
done

# --- 3. profile shares -----------------------------------------------------------------------
if [[ $profile == 1 ]] && command -v perf >/dev/null && perf record -e cpu-clock -o "$tmp/probe.data" true >/dev/null 2>&1; then
  echo
  echo "where the time goes (perf record, cpu-clock; % of the frames' samples, start-up left out):"
  cat >"$tmp/classify.py" <<'PY'
import re, sys
m = sys.argv[1]
cats = {"kernels": 0.0, "traversal": 0.0, "intersect": 0.0, "set-up": 0.0, "encode": 0.0, "other": 0.0, "startup": 0.0}
rules = [
    ("kernels", r"N_[A-Z0-9_]+::(DvrStream|DvrRun|ExtremumRun|XrayRun|Dvr|Extremum|Xray)|dvrStream|extremumRun|xrayRun|dvrRun"),
    ("intersect", r"visitCell|visitCubic|intersect(Marmitt|Neubauer|Cardano)|cellCubic|hitNormal|exactCells"),
    ("traversal", r"SegmentIterator|Dda<|nextStretch|walkOrdered|walkInOrder|walkCells|walkSegments|walkLeaf|leap|startInterval|"
                  r"clipToCellBox|clipSides|clipToContributing|firstSample|sampleRange|boxRay|clampBox|boxVoxels|integrateStream|"
                  r"runSamples|leafSamples|BrickCursor|BrickSource::brick\b|kernelLeaf|blockCells|__adjust_heap|__push_heap|__pop_heap|"
                  r"IsoTracer::trace|LeafGeometry"),
    ("set-up", r"prepare|generateRay|renderTile|renderPixel|PixelWriter|leafStartBounds|startBounds|FrameRenderer|"
               r"VolumeModeBase|begin\(|memset|operator new|malloc|free"),
    ("encode", r"linearToSrgb|png|deflate|adler32|crc32|Png|longest_match|compress_block|encodePng"),
    ("startup", r"do_lookup|_dl_|dl_main|InMemoryBrickSource::InMemoryBrickSource|MinMaxGrid::build|importer|loadVolume|"
                r"nrrd|inflate|page|clear_page|\[k\]|Nrrd|teem|_int_malloc|computeBlock|cannotContribute|mayContribute|"
                r"ValueSelector::build|fillBlocks|Builder|parallel_for_body|start_for"),
]
for line in sys.stdin:
    r = re.match(r"\s*([0-9.]+)%\s+(\S+)\s+(.*)", line)
    if not r:
        continue
    pct, sym = float(r.group(1)), r.group(3)
    for cat, pat in [("startup", rules[-1][1])] + rules[:-1]:
        if re.search(pat, sym):
            cats[cat] += pct
            break
    else:
        cats["other"] += pct
total = sum(v for k, v in cats.items() if k != "startup")
if total <= 0:
    sys.exit(0)
s = {k: 100 * v / total for k, v in cats.items()}
print(f"{m:9} {s['kernels']:7.1f}% {s['traversal']:9.1f}% {s['intersect']:9.1f}% {s['set-up']:7.1f}% {s['encode']:7.1f}% {s['other']:6.1f}%")
PY
  printf "%-9s %8s %10s %10s %8s %8s %7s\n" mode kernels traversal intersect set-up encode other
  for m in $modes; do
    perf record -q -e cpu-clock -o "$tmp/$m.data" "$build/bin/brickray" render "$root/scripts/scenes/.bench_$m.json" \
      -o "$tmp/$m.png" --repeat "$repeat" --threads "$threads" >/dev/null 2>&1 || continue
    perf report -i "$tmp/$m.data" --no-children --sort symbol --stdio 2>/dev/null | python3 "$tmp/classify.py" "$m"
  done
fi

#!/usr/bin/env bash
# Levels of detail on a large volume: a 36-frame 512x512 orbit (the embryo views of
# scripts/scenes, scaled to the volume) streamed by `brickray client` from a local cluster of
# 2 nodes x 1 single-threaded worker with --cache-bytes 256M per node, after two warm-up
# frames, for DVR and iso at render.lod auto; then the error against full resolution on 6
# views of the same orbit (frames 0, 6, …, 30), for footprint 0.5, 1 and 2: PSNR (brickray's: 8-bit sRGB)
# for DVR, hit/miss agreement and depth error for iso (`brickray compare`), with the time per
# frame of each setting, full included.
#
#   scripts/bench_lod.sh STORE [OUT_DIR]        (default out/bench_lod)
#
# STORE: a pyramid written by `brickray ingest --levels auto` (the issue's volume:
#   python3 ../shared/tools/make_large_volume.py 8 DIR   (2048³ uint8, 8 GiB; needs numpy)
#   brickray ingest DIR/embryo_x8_2048x2048x2048_uint8.raw -o STORE --levels auto)
# Also: the cold start (the first frame's latency from a fresh cluster), and with BENCH_COLD=1
# (the default) the cold start of each mode from a fresh cluster with the store's files
# dropped from the OS page cache (posix_fadvise, these files only): at wait exact the exact
# frame's latency, at wait resident the first progressive frame's and the exact frame's; and, with
# BENCH_PLAYBACK_STORE (a multi-step pyramid, e.g. make_large_volume.py 4 DIR --steps 8), the
# DVR playback of its time steps at lod auto with loading ahead on (--prefetch-share 0.5) and
# off (0), with the prefetch hits.
# Environment: BRICKRAY_BUILD_DIR (default build), BENCH_FRAMES (default 36), BENCH_MODES
# (default "dvr iso"), BENCH_ERROR_VIEWS (default 6; 0 skips the error runs),
# BENCH_PLAYBACK_STORE (default none), BENCH_COLD (default 1; 0 skips the cold starts).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(realpath -m "${BRICKRAY_BUILD_DIR:-$root/build}")"
[[ $# -ge 1 ]] || { sed -n '2,17p' "$0" >&2; exit 2; }
store="$(realpath -m "$1")"
out="$(realpath -m "${2:-$root/out/bench_lod}")"
frames="${BENCH_FRAMES:-36}"
modes="${BENCH_MODES:-dvr iso}"
views="${BENCH_ERROR_VIEWS:-6}"
bin="$build/bin"
[[ -x "$bin/brickray" && -x "$bin/brickray-master" && -x "$bin/brickray-worker" ]] || bash "$root/scripts/build.sh" >&2
[[ -f "$store/zarr.json" ]] || { echo "bench_lod: $store/zarr.json not found (see --help above)" >&2; exit 1; }
mkdir -p "$out/scenes"
run="$out/run"
trap '"$bin/brickray" cluster down --run-dir "$run" >/dev/null 2>&1 || true' EXIT
echo "host: $(nproc) CPU(s), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"

# scale_scenes STORE DIR: scripts/scenes/embryo_MODE.json with the camera scaled from the
# embryo's 256³ to the store's level-0 dims, DIR/MODE_SETTING.json per LOD setting (auto,
# fp0.5, fp2, full); prints the store's time steps.
scale_scenes() {
  mkdir -p "$2"
  python3 - "$root" "$1" "$2" <<'PY'
import json, sys
root, store, outdir = sys.argv[1:]
meta = json.load(open(f"{store}/zarr.json"))
if meta.get("node_type") == "group":
    level0 = meta["attributes"]["ome"]["multiscales"][0]["datasets"][0]["path"]
    meta = json.load(open(f"{store}/{level0}/zarr.json"))
n = meta["shape"][-1]
f = (n - 1) / 255.0
settings = {"auto": {"mode": "auto"}, "fp0.5": {"mode": "auto", "footprint": 0.5},
            "fp2": {"mode": "auto", "footprint": 2}, "full": {"mode": "full"},
            "resident": {"mode": "auto", "wait": "resident"}}
for mode in ("dvr", "iso"):
    j = json.load(open(f"{root}/scripts/scenes/embryo_{mode}.json"))
    j["volume"]["path"] = store
    for k in ("eye", "lookAt"):
        j["camera"][k] = [v * f for v in j["camera"][k]]
    for name, lod in settings.items():
        j["render"]["lod"] = lod
        json.dump(j, open(f"{outdir}/{mode}_{name}.json", "w"), indent=1)
print(meta["shape"][0] if len(meta["shape"]) == 4 else 1)
PY
}
scale_scenes "$store" "$out/scenes" > /dev/null
echo "scenes: the embryo views scaled to the store's level 0"

up="$("$bin/brickray" cluster up --background --nodes 2 --workers 2 --threads 1 --cache-bytes 256M --data "$store" \
        --run-dir "$run")"
master="$(sed -n 's/^cluster up: master \([^,]*\),.*/\1/p' <<<"$up")"
echo "$up"
first=1

# client SCENE DIR ARGS… → the client's totals line ("orbit: N frame(s) in …")
client() {
  local scene="$1" dir="$2"
  shift 2
  "$bin/brickray" client --master "$master" --token-file "$run/token" "$scene" -o "$dir" "$@" > "$dir.log"
  grep -E '^(orbit|frames|time): [0-9]+ frame' "$dir.log" | tail -1
}

summary="$out/bench_lod.tsv"
printf "mode\tsetting\tframes\tfps\tlatency_median_ms\tpeer_MB_per_frame\tstore_MB_per_frame\n" > "$summary"
record() {  # mode setting totals-line
  sed -nE 's/^[a-z]+: ([0-9]+) frame\(s\) in [0-9.]+ s, ([0-9.]+) fps, latency median ([0-9.]+) ms.*\(([0-9.]+) MB per frame\), read from the store ([0-9.]+) MB.*/\1 \2 \3 \4 \5/p' <<<"$3" |
    awk -v m="$1" -v s="$2" '{printf "%s\t%s\t%d\t%s\t%s\t%s\t%.2f\n", m, s, $1, $2, $3, $4, $5 / $1}' >> "$summary"
}

for mode in $modes; do
  # Two warm-up frames of the first view, then the timed orbit (frames received, not written).
  mkdir -p "$out/$mode"
  client "$out/scenes/${mode}_auto.json" "$out/$mode/warm" --frames 2 --discard > /dev/null
  if ((first)); then
    sed -nE 's/^frames frame +0: +([0-9.]+) ms latency.*/cold start: the first frame ('"$mode"' auto, exact) from fresh DataServer and worker caches (the OS page cache may hold the files) in \1 ms/p' "$out/$mode/warm.log"
    first=0
  fi
  t="$(client "$out/scenes/${mode}_auto.json" "$out/$mode/auto_orbit" --orbit "$frames" --discard)"
  echo "$mode auto, $frames-frame orbit: $t"
  { grep -m1 'levels ' "$out/$mode/auto_orbit.log" || true; } | sed 's/.*\(levels .*\)/  frame 0: \1/'
  record "$mode" auto "$t"
done

if ((views > 0)); then
  cmpfile="$out/bench_lod_error.tsv"
  printf "mode\tsetting\tview\tpsnr_db\thit_miss_agreement\tdepth_error_median\tdepth_error_max\n" > "$cmpfile"
  for mode in $modes; do
    for s in full auto fp0.5 fp2; do
      t="$(client "$out/scenes/${mode}_$s.json" "$out/$mode/err_$s" --orbit "$views" --encoding raw --exr)"
      echo "$mode $s, $views views (raw frames + EXR): $t"
      record "$mode" "$s ($views views, raw+exr)" "$t"
    done
    for s in auto fp0.5 fp2; do
      for ((i = 0; i < views; i++)); do
        f="$(printf 'orbit_%03d.exr' "$i")"
        "$bin/brickray" compare "$out/$mode/err_full/$f" "$out/$mode/err_$s/$f" --json |
          python3 -c 'import json,sys; j=json.load(sys.stdin); print("\t".join([sys.argv[1], sys.argv[2], sys.argv[3], str(j["psnr"]), "%.5f" % j["hitMissAgreement"], "%.4g" % j["depthErrorMedian"], "%.4g" % j["depthErrorMax"]]))' \
            "$mode" "$s" "$i" >> "$cmpfile"
      done
    done
  done
  python3 - "$cmpfile" <<'PY'
import csv, statistics, sys
rows = list(csv.DictReader(open(sys.argv[1]), delimiter="\t"))
print("error against lod full (median over the views; min in brackets):")
print(f"{'mode':5} {'setting':8} {'PSNR dB':>16} {'hit/miss agree':>20} {'depth err median':>17} {'depth err max':>14}")
for mode in sorted({r["mode"] for r in rows}):
    for s in ("fp0.5", "auto", "fp2"):
        rs = [r for r in rows if r["mode"] == mode and r["setting"] == s]
        if not rs:
            continue
        p = [float(r["psnr_db"]) for r in rs]
        a = [100 * float(r["hit_miss_agreement"]) for r in rs]
        dm = [float(r["depth_error_median"]) for r in rs]
        dx = [float(r["depth_error_max"]) for r in rs]
        print(f"{mode:5} {s:8} {statistics.median(p):8.2f} ({min(p):6.2f}) {statistics.median(a):11.3f}% ({min(a):6.3f}%)"
              f" {statistics.median(dm):17.4g} {max(dx):14.4g}")
PY
fi
if [[ "${BENCH_COLD:-1}" != 0 ]]; then
  # A fresh cluster per run: empty DataServer caches, fresh workers, the store not in the
  # page cache.
  for mode in $modes; do
    for wait in auto resident; do
      "$bin/brickray" cluster down --run-dir "$run" > /dev/null
      up="$("$bin/brickray" cluster up --background --nodes 2 --workers 2 --threads 1 --cache-bytes 256M --data "$store" \
              --run-dir "$run")"
      master="$(sed -n 's/^cluster up: master \([^,]*\),.*/\1/p' <<<"$up")"
      python3 - "$store" <<'PY'
import os, sys
for top, _, files in os.walk(sys.argv[1]):
    for f in files:
        fd = os.open(os.path.join(top, f), os.O_RDONLY)
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        os.close(fd)
PY
      client "$out/scenes/${mode}_$wait.json" "$out/$mode/cold_$wait" --frames 1 --discard > /dev/null
      log="$out/$mode/cold_$wait.log"
      exact="$(sed -nE 's/^frames frame +0: +([0-9.]+) ms latency \(render.*/\1/p' "$log")"
      if [[ $wait == resident ]]; then
        firstp="$(sed -nE 's/^frames frame +0: +([0-9.]+) ms latency, progressive: ([0-9.]+)%.*/\1 ms (\2% of rays at their level)/p' "$log" | head -1)"
        n="$(grep -c 'progressive:' "$log" || true)"
        echo "cold start, $mode auto, wait resident: first progressive frame after ${firstp:-none}, $n progressive frame(s), the exact frame after $exact ms"
      else
        echo "cold start, $mode auto, wait exact: the exact frame after $exact ms"
      fi
    done
  done
fi
if [[ -n "${BENCH_PLAYBACK_STORE:-}" ]]; then
  pstore="$(realpath -m "$BENCH_PLAYBACK_STORE")"
  "$bin/brickray" cluster down --run-dir "$run" > /dev/null
  steps="$(scale_scenes "$pstore" "$out/scenes_playback")"
  mkdir -p "$out/playback"
  for share in 0.5 0; do
    up="$("$bin/brickray" cluster up --background --nodes 2 --workers 2 --threads 1 --cache-bytes 256M --data "$pstore" \
            --run-dir "$run" --prefetch-share "$share")"
    master="$(sed -n 's/^cluster up: master \([^,]*\),.*/\1/p' <<<"$up")"
    client "$out/scenes_playback/dvr_auto.json" "$out/playback/warm_$share" --frames 2 --discard > /dev/null
    t="$(client "$out/scenes_playback/dvr_auto.json" "$out/playback/play_$share" --timesteps "0:$steps" --discard)"
    echo "playback of $steps time steps (dvr auto), prefetch share $share: $t"
    grep -h 'prefetch:' "$out/playback/play_$share.log" || true
    record dvr "playback, prefetch share $share" "$t"
    "$bin/brickray" cluster down --run-dir "$run" > /dev/null
  done
fi
echo "tables: $summary${views:+ and $out/bench_lod_error.tsv}"
column -t -s $'\t' "$summary"

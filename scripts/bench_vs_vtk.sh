#!/usr/bin/env bash
# brickray vs VTK's CPU volume ray caster (vtkFixedPointVolumeRayCastMapper): time per frame and
# image error of both over the same 36-frame orbit of the embryo (256³ uint8) at the scenes'
# image size, for DVR and MIP at 1 and 2 threads.
#
#   scripts/bench_vs_vtk.sh [--vtk-only]
#
# For each mode (dvr: scripts/scenes/embryo_dvr.json, mip: scripts/scenes/embryo_mip.json):
# - the transfer function brickray resolves (`brickray tf SCENE`) is handed to VTK
#   (scripts/vtk_render.py, which documents how brickray's conventions are mapped onto VTK);
# - a reference orbit is rendered by brickray with the scene changed to render.dvr.step =
#   1/32 and render.dvr.ertThreshold = 1.0 (DVR) or render.mip.exact = true (MIP): the
#   converged reference `brickray study` measures against;
# - for each thread count, brickray (`render --orbit N --threads T`) and VTK render the orbit;
#   each prints `frame I MS` per frame and `median MS` (both after one untimed warm-up frame;
#   VTK's figure is renWin.Render()). VTK runs in the configurations BENCH_VTK_CONFIGS
#   (default all three): "vtk": sample distance render.<mode>.step (default 0.5 voxels), colours
#   given in sRGB and the frame read from the render window, as a VTK user would; "vtk-lin":
#   the same sampling, colours given in linear RGB and the frame built from the mapper's own
#   15-bit ray-cast image composited over the background in linear RGB (brickray's colour
#   convention: isolates the ray casting's error); "vtk-sd1": as vtk-lin at VTK's default
#   sample distance 1.0.
# - "brickray-q" (BENCH_EQUAL_PSNR=1, the default): brickray at equal quality, with the setting
#   render.quality.target chooses for the PSNR that vtk-sd1 (VTK's default sample distance)
#   reaches on this orbit: `brickray study` fits the volume's quality model (4 views of its own,
#   the knobs BENCH_DVR_KNOBS / BENCH_MIP_KNOBS) beside a symbolic link to the volume in the
#   output folder (the data folder is not written), then the scene with
#   render.quality.target.psnr renders the orbit;
# - PSNR (brickray's: the 8-bit sRGB RGB channels, peak 255; worker/study/metrics.h) of every
#   frame against the reference frame of the same view;
#   the table gives the median over the views. ratio = VTK ms / brickray ms, of the medians
#   and the median of the per-view ratios.
#
# Everything goes to out/bench_vs_vtk/ (ignored by git: /out/ in .gitignore): the scenes and
# transfer functions used, every frame, the logs, table.txt and results.json.
#
# Environment: BENCH_FRAMES (default 36), BENCH_THREADS (default "1 2"), BENCH_MODES (default
# "dvr mip"), BENCH_DVR_SCENE / BENCH_MIP_SCENE (scene files), BENCH_REF_THREADS (reference
# render threads, default nproc), BENCH_VTK_CONFIGS, BENCH_OUT (output folder),
# BRICKRAY_BUILD_DIR (default build). Timings are only comparable on the same machine and load:
# the host's CPU and load average are printed with them (on a shared machine, other jobs show
# up as spread between the frames; the per-frame times are in the logs).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(realpath -m "${BRICKRAY_BUILD_DIR:-$root/build}")"
brickray="$build/bin/brickray"
out="$(realpath -m "${BENCH_OUT:-$root/out/bench_vs_vtk}")"
frames="${BENCH_FRAMES:-36}"
threads_list="${BENCH_THREADS:-1 2}"
modes="${BENCH_MODES:-dvr mip}"
ref_threads="${BENCH_REF_THREADS:-$(nproc)}"
vtk_configs="${BENCH_VTK_CONFIGS:-vtk vtk-lin vtk-sd1}"
equal_psnr="${BENCH_EQUAL_PSNR:-1}"
dvr_knobs="${BENCH_DVR_KNOBS:-dvr.step=2,1.5,1.25,1,0.75,0.5 dvr.ertThreshold=0.95,0.99,1}"
mip_knobs="${BENCH_MIP_KNOBS:-mip.step=3,2,1.5,1.25,1,0.75,0.5}"
py=/usr/bin/python3
vtk_only=0
[[ "${1:-}" == "--vtk-only" ]] && vtk_only=1

declare -A scene
scene[dvr]="$(realpath -m "${BENCH_DVR_SCENE:-$root/scripts/scenes/embryo_dvr.json}")"
scene[mip]="$(realpath -m "${BENCH_MIP_SCENE:-$root/scripts/scenes/embryo_mip.json}")"

say() { echo "bench_vs_vtk: $*" >&2; }

apt_install() {
  local cmd=(apt-get install -y --no-install-recommends "$@")
  if [[ $(id -u) -ne 0 ]]; then
    command -v sudo >/dev/null || { say "need $* (not root, no sudo)"; exit 1; }
    cmd=(sudo "${cmd[@]}")
  fi
  say "installing $*"
  "${cmd[@]}" >/dev/null 2>&1 || {
    if [[ $(id -u) -ne 0 ]]; then sudo apt-get update >/dev/null 2>&1 || true; else apt-get update >/dev/null 2>&1 || true; fi
    "${cmd[@]}" >/dev/null || { say "apt-get install $* failed"; exit 1; }
  }
}

# --- dependencies ----------------------------------------------------------------------------
pkgs=()
$py -c 'import numpy' 2>/dev/null || pkgs+=(python3-numpy)
$py -c 'import vtkmodules.vtkRenderingVolume' 2>/dev/null || pkgs+=(python3-vtk9)
# Debian's VTK renders through X only; without a display vtk_render.py runs under xvfb-run.
[[ -z "${DISPLAY:-}" ]] && ! command -v xvfb-run >/dev/null && pkgs+=(xvfb xauth)
((${#pkgs[@]})) && apt_install "${pkgs[@]}"

if ((!vtk_only)); then
  if [[ ! -x "$brickray" ]]; then
    say "building brickray (scripts/build.sh)"
    BRICKRAY_BUILD_DIR="$build" bash "$root/scripts/build.sh"
  fi
  "$brickray" render --help 2>&1 | grep -q -- '--orbit' || {
    say "$brickray render has no --orbit (needed: writes OUT/frame_NNN.png, prints 'frame I MS' and 'median MS')"
    exit 1
  }
fi
for m in $modes; do
  [[ -f "${scene[$m]}" ]] || { say "scene for $m missing: ${scene[$m]} (set BENCH_${m^^}_SCENE)"; exit 1; }
done

mkdir -p "$out/scenes"
rm -rf "$out/dvr" "$out/mip"
{
  echo "host: $(nproc) CPU(s), $(lscpu 2>/dev/null | sed -n 's/^Model name: *//p' | head -1)"
  echo "load before: $(cut -d' ' -f1-3 /proc/loadavg) ($(uptime | sed 's/^ *//'))"
  if ((!vtk_only)); then echo "brickray: $brickray ($(git -C "$root" rev-parse --short HEAD 2>/dev/null || echo '?')$(git -C "$root" diff --quiet 2>/dev/null || echo '+local changes'))"; fi
  echo "frames per orbit: $frames; reference threads: $ref_threads"
} | tee "$out/host.txt"

# --- per mode: transfer function, reference, timed runs -------------------------------------
for m in $modes; do
  s="${scene[$m]}"
  echo "== $m: $s" >&2
  tfargs=()
  if ((!vtk_only)); then
    if "$brickray" tf "$s" >"$out/scenes/tf_$m.json" 2>"$out/scenes/tf_$m.err"; then
      tfargs=(--tf "$out/scenes/tf_$m.json")
    else
      say "'brickray tf $s' failed ($(head -c 300 "$out/scenes/tf_$m.err")); VTK uses its fallback transfer function"
    fi
    # Reference scene: same scene, volume path made absolute, finest sampling / exact MIP.
    $py - "$s" "$out/scenes/ref_$m.json" "$m" <<'EOF'
import json, os, sys
src, dst, mode = sys.argv[1:4]
sc = json.load(open(src))
vol = sc["volume"]["path"]
if not os.path.isabs(vol):
    sc["volume"]["path"] = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(src)), vol))
r = sc.setdefault("render", {})
if mode == "dvr":
    r.setdefault("dvr", {}).update({"step": 1.0 / 32.0, "ertThreshold": 1.0})
else:
    r.setdefault("mip", {})["exact"] = True
json.dump(sc, open(dst, "w"), indent=2)
EOF
    echo "  reference (brickray, $ref_threads threads)" >&2
    mkdir -p "$out/$m/ref"
    "$brickray" render "$out/scenes/ref_$m.json" -o "$out/$m/ref/frame.png" --orbit "$frames" \
      --threads "$ref_threads" >"$out/$m/ref/log.txt" 2>&1 || { cat "$out/$m/ref/log.txt" >&2; exit 1; }
  fi
  for t in $threads_list; do
    if ((!vtk_only)); then
      echo "  brickray, $t thread(s)" >&2
      mkdir -p "$out/$m/t$t/brickray"
      "$brickray" render "$s" -o "$out/$m/t$t/brickray/frame.png" --orbit "$frames" --threads "$t" \
        >"$out/$m/t$t/brickray/log.txt" 2>&1 || { cat "$out/$m/t$t/brickray/log.txt" >&2; exit 1; }
    fi
    [[ $equal_psnr == 1 && $vtk_only == 0 && " $vtk_configs " != *" vtk-sd1 "* ]] && vtk_configs="$vtk_configs vtk-sd1"
    for cfg in $vtk_configs; do
      case "$cfg" in
        vtk) extra=() ;;                          # sRGB colours, window read-back: as a VTK user would
        vtk-lin) extra=(--linear) ;;              # brickray's colour convention (see vtk_render.py)
        vtk-sd1) extra=(--linear --step 1.0) ;;   # VTK's default sample distance 1.0
        *) say "unknown VTK configuration $cfg"; exit 1 ;;
      esac
      echo "  $cfg, $t thread(s)" >&2
      mkdir -p "$out/$m/t$t/$cfg"
      $py "$root/scripts/vtk_render.py" "$s" --orbit "$frames" --threads "$t" -o "$out/$m/t$t/$cfg" "${tfargs[@]}" \
        "${extra[@]}" >"$out/$m/t$t/$cfg/log.txt" 2>&1 || { cat "$out/$m/t$t/$cfg/log.txt" >&2; exit 1; }
    done
    if [[ $equal_psnr == 1 && $vtk_only == 0 ]]; then
      # The PSNR VTK reaches at its default sample distance: the target.
      target="$($py "$root/scripts/vtk_psnr.py" "$out/$m/ref" "$out/$m/t$t/vtk-sd1" "$frames")"
      echo "  brickray-q: render.quality.target psnr $target dB (vtk-sd1's), $t thread(s)" >&2
      q="$out/$m/t$t/brickray-q"
      mkdir -p "$q/volume"
      # The volume by symbolic links (its model is written beside them, not in the data folder).
      $py - "$s" "$q" "$target" <<'PYEOF'
import json, os, sys
src, q, target = sys.argv[1:4]
sc = json.load(open(src))
vol = sc["volume"]["path"]
if not os.path.isabs(vol):
    vol = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(src)), vol))
folder = os.path.dirname(vol)
for f in os.listdir(folder):  # the header and the data files it names
    link = os.path.join(q, "volume", f)
    if not os.path.lexists(link):
        os.symlink(os.path.join(folder, f), link)
sc["volume"]["path"] = os.path.join(q, "volume", os.path.basename(vol))
json.dump(sc, open(os.path.join(q, "scene.json"), "w"), indent=2)
sc.setdefault("render", {})["quality"] = {"target": {"psnr": float(target)}}
json.dump(sc, open(os.path.join(q, "scene_target.json"), "w"), indent=2)
PYEOF
      rm -f "$q"/volume/*.quality.json
      knobs=$([[ $m == dvr ]] && echo "$dvr_knobs" || echo "$mip_knobs")
      study_args=()
      names=""
      for kv in $knobs; do study_args+=(--values "$kv"); names+="${names:+,}${kv%%=*}"; done
      "$brickray" study "$q/scene.json" -o "$q/study" --knobs "$names" "${study_args[@]}" --views 4 --size scene \
        --threads "$t" --save-model >"$q/study.log" 2>&1 || { cat "$q/study.log" >&2; exit 1; }
      "$brickray" render "$q/scene_target.json" -o "$q/frame.png" --orbit "$frames" --threads "$t" \
        >"$q/log.txt" 2>&1 || { cat "$q/log.txt" >&2; exit 1; }
      grep -m1 '^quality' "$q/log.txt" >&2 || true
    fi
  done
done
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)" | tee -a "$out/host.txt"

# --- table ------------------------------------------------------------------------------------
$py - "$out" "$frames" "$modes" "$threads_list" "$vtk_only" "$vtk_configs" "$root/scripts" <<'EOF' | tee "$out/table.txt"
import json, math, os, re, statistics, sys
sys.path.insert(0, sys.argv[7])
from vtk_psnr import psnr, rgb  # brickray's PSNR of two PNGs' RGB

out, frames, modes, threads = sys.argv[1], int(sys.argv[2]), sys.argv[3].split(), sys.argv[4].split()
vtk_only, configs = sys.argv[5] == "1", sys.argv[6].split()


def times(log):
    per, med = {}, None
    for line in open(log):
        m = re.match(r"^frame\s+(\d+)\s+([0-9.eE+-]+)", line)
        if m:
            per[int(m.group(1))] = float(m.group(2))
        m = re.match(r"^median\s+([0-9.eE+-]+)", line)
        if m:
            med = float(m.group(1))
    if med is None and per:
        med = statistics.median(per.values())
    return per, med


def med_psnr(dirname, m):
    if vtk_only:
        return float("nan")
    vals = []
    for i in range(frames):
        ref, img = f"{out}/{m}/ref/frame_{i:03d}.png", f"{dirname}/frame_{i:03d}.png"
        if os.path.exists(ref) and os.path.exists(img):
            vals.append(psnr(rgb(ref), rgb(img)))
    return statistics.median(vals) if vals else float("nan")


rows, results = [], []
for m in modes:
    for t in threads:
        base = f"{out}/{m}/t{t}"
        br_per, br_med = times(f"{base}/brickray/log.txt") if not vtk_only else ({}, None)
        br_psnr = med_psnr(f"{base}/brickray", m)
        if os.path.exists(f"{base}/brickray-q/log.txt"):
            q_per, q_med = times(f"{base}/brickray-q/log.txt")
            v_per, v_med = times(f"{base}/vtk-sd1/log.txt")
            ratios = [v_per[i] / q_per[i] for i in v_per if i in q_per and q_per[i] > 0]
            chosen = ""
            for line in open(f"{base}/brickray-q/log.txt"):
                if line.startswith("quality"):
                    chosen = line.split(None, 1)[1].strip()
                    break
            results.append({"mode": m, "threads": int(t), "vtk_config": "vtk-sd1", "brickray": "brickray-q",
                            "brickray_median_ms": q_med, "vtk_median_ms": v_med,
                            "brickray_min_ms": min(q_per.values()) if q_per else None,
                            "vtk_min_ms": min(v_per.values()) if v_per else None,
                            "ratio_of_medians": v_med / q_med if q_med and v_med else None,
                            "median_ratio": statistics.median(ratios) if ratios else None,
                            "psnr_brickray": med_psnr(f"{base}/brickray-q", m), "psnr_vtk": med_psnr(f"{base}/vtk-sd1", m),
                            "chosen": chosen,
                            "brickray_frames_ms": [q_per[i] for i in sorted(q_per)],
                            "vtk_frames_ms": [v_per[i] for i in sorted(v_per)]})
        for vname in configs:
            if not os.path.exists(f"{base}/{vname}/log.txt"):
                continue
            v_per, v_med = times(f"{base}/{vname}/log.txt")
            ratios = [v_per[i] / br_per[i] for i in v_per if i in br_per and br_per[i] > 0]
            r = {"mode": m, "threads": int(t), "vtk_config": vname,
                 "brickray_median_ms": br_med, "vtk_median_ms": v_med,
                 "brickray_min_ms": min(br_per.values()) if br_per else None,
                 "vtk_min_ms": min(v_per.values()) if v_per else None,
                 "ratio_of_medians": v_med / br_med if br_med and v_med else None,
                 "median_ratio": statistics.median(ratios) if ratios else None,
                 "psnr_brickray": br_psnr, "psnr_vtk": med_psnr(f"{base}/{vname}", m),
                 "brickray_frames_ms": [br_per[i] for i in sorted(br_per)],
                 "vtk_frames_ms": [v_per[i] for i in sorted(v_per)]}
            results.append(r)


def f(x, fmt):
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


hdr = ("mode", "thr", "brickray", "vtk cfg", "brickray ms", "vtk ms", "vtk/br (med)", "med(vtk/br)", "br min", "vtk min",
       "PSNR br", "PSNR vtk")
print("{:<5} {:>3} {:<10} {:<8} {:>11} {:>8} {:>12} {:>11} {:>8} {:>8} {:>8} {:>8}".format(*hdr))
for r in results:
    print("{:<5} {:>3} {:<10} {:<8} {:>11} {:>8} {:>12} {:>11} {:>8} {:>8} {:>8} {:>8}".format(
        r["mode"], r["threads"], r.get("brickray", "brickray"), r["vtk_config"], f(r["brickray_median_ms"], ".1f"),
        f(r["vtk_median_ms"], ".1f"), f(r["ratio_of_medians"], ".2f"), f(r["median_ratio"], ".2f"),
        f(r["brickray_min_ms"], ".1f"), f(r["vtk_min_ms"], ".1f"), f(r["psnr_brickray"], ".2f"), f(r["psnr_vtk"], ".2f")))
for r in results:
    if r.get("chosen"):
        print(f"brickray-q {r['mode']} {r['threads']} thread(s): {r['chosen']}")
print("ms: median per frame over the orbit (min: fastest frame); PSNR: dB, brickray's (8-bit sRGB RGB, peak 255)\n"
      "against brickray's converged reference, median over the views. brickray: the scene's settings; brickray-q:\n"
      "the setting render.quality.target chooses for vtk-sd1's PSNR (from a `brickray study` of 4 other views).\n"
      "vtk: VTK given sRGB colours, image read from the render window (VTK composites display values); vtk-lin:\n"
      "linear colours, image from the mapper's own ray-cast image composited in linear RGB (brickray's\n"
      "convention); both at sample distance render.<mode>.step; vtk-sd1: as vtk-lin at VTK's default sample\n"
      "distance 1.0.")
json.dump(results, open(f"{out}/results.json", "w"), indent=1)
EOF

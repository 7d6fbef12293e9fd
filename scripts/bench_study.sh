#!/usr/bin/env bash
# The speed/accuracy trade measured (`brickray study`) on real data and on analytic fields, and
# error-budgeted rendering checked on held-out views.
#
#   bash scripts/bench_study.sh [OUT]           (default OUT: out/study)
#
# For each case it runs `brickray study` (4 views a golden angle apart, at the case's size)
# into OUT/NAME/ (study.tsv, study.json, pareto_*.png, verdict.txt) and prints the verdict.
# Then, for the quality targets, it studies 20 held-out views of the same orbit (frames 1..20 of
# 21, none at the fitted views) and reports, per target, the setting the 4-view model chooses
# (scripts/quality_check.py: the rule of common/quality_model.cpp), the share of held-out frames
# meeting the target with it, and its time against the fastest setting that meets the target in
# at least 95% of the held-out frames (the issue asks for >= 95% and <= 1.5x).
# Real data from ../shared/data (those cases are skipped without it); the multiresolution case
# ingests embryo resampled 2x (512^3, ../shared/tools/make_large_volume.py; BRICKRAY_STUDY_LARGE=4
# or 8 for 1024^3 or 2048^3) with levels, once, into OUT/. BRICKRAY_STUDY_CASES="name ..." runs
# only those cases.
# Knobs swept per case are listed below; `brickray study SCENE --list-knobs` shows all.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${1:-$root/out/study}"
data="${BRICKRAY_DATA_DIR:-$root/../shared/data}"
bash "$root/scripts/build.sh" >/dev/null
br="$root/build/bin/brickray"
mkdir -p "$out/scenes"

# scene NAME JSON: writes OUT/scenes/NAME.json.
scene() { printf '%s\n' "$2" > "$out/scenes/$1.json"; }

cases=()
# name|knobs|size|targets (psnr dB or depth cells, for the held-out check)
scene ml_iso '{"volume": {"path": "procedural:marschner-lobb:41"}, "camera": {"eye": [2.2, 1.6, 2.6], "lookAt": [0,0,0], "up": [0,0,1], "fovy": 40}, "render": {"mode": "iso", "iso": {"values": [0.5]}}}'
cases+=("ml_iso|filter,iso.method,iso.tolerance,gradient|256x256|depth:1")
scene ml_dvr '{"volume": {"path": "procedural:marschner-lobb:41"}, "camera": {"eye": [2.2, 1.6, 2.6], "lookAt": [0,0,0], "up": [0,0,1], "fovy": 40}, "transferFunction": {"colormap": "viridis", "opacity": [[0.0, 0.0], [0.45, 0.0], [0.55, 0.08], [1.0, 0.15]]}, "render": {"mode": "dvr"}}'
cases+=("ml_dvr|dvr.step,dvr.ertThreshold,filter|128x128|psnr:30,psnr:35,psnr:40")
scene sphere_iso '{"volume": {"path": "procedural:sphere:33"}, "camera": {"eye": [2.2, 1.6, 2.6], "lookAt": [0,0,0], "up": [0,0,1], "fovy": 40}, "render": {"mode": "iso", "iso": {"values": [0.6]}}}'
cases+=("sphere_iso|filter,iso.method,iso.tolerance,gradient|256x256|depth:0.2,depth:0.02")
scene ml_mip '{"volume": {"path": "procedural:marschner-lobb:41"}, "camera": {"eye": [2.2, 1.6, 2.6], "lookAt": [0,0,0], "up": [0,0,1], "fovy": 40}, "transferFunction": {"colormap": "grayscale", "range": [0.5, 1.0]}, "render": {"mode": "mip"}}'
cases+=("ml_mip|filter,mip.exact,mip.step|128x128|psnr:40")
scene slab_iso '{"volume": {"path": "procedural:slab:33"}, "camera": {"eye": [2.5, 1.2, 1.4], "lookAt": [0,0,0], "up": [0,0,1], "fovy": 40}, "render": {"mode": "iso", "iso": {"values": [0.55]}}}'
cases+=("slab_iso|iso.method,iso.tolerance,gradient|256x256|depth:0.01")
scene slab_dvr '{"volume": {"path": "procedural:slab:33"}, "camera": {"eye": [2.5, 1.2, 1.4], "lookAt": [0,0,0], "up": [0,0,1], "fovy": 40}, "transferFunction": {"colormap": "viridis", "opacity": [[0.3, 0.0], [0.6, 0.05], [1.0, 0.2]]}, "render": {"mode": "dvr"}}'
cases+=("slab_dvr|dvr.step,dvr.ertThreshold,filter|128x128|psnr:40,psnr:50")
scene ramp_xray '{"volume": {"path": "procedural:ramp:33"}, "camera": {"eye": [2.2, 1.6, 2.6], "lookAt": [0,0,0], "up": [0,0,1], "fovy": 40}, "render": {"mode": "xray", "xray": {"muScale": 0.6, "valueOffset": -0.5}}}'
cases+=("ramp_xray|xray.step,filter|256x256|psnr:50")

real() {  # real NAME GOLDEN_SCENE KNOBS TARGETS: the golden scene with its volume under $data
  local name="$1" golden="$root/tests/golden/scenes/$2.json"
  python3 - "$golden" "$data" > "$out/scenes/$name.json" <<'EOF'
import json, os, sys
s = json.load(open(sys.argv[1]))
s["volume"]["path"] = os.path.join(os.path.abspath(sys.argv[2]), s["volume"]["path"])
s.pop("image", None)
print(json.dumps(s))
EOF
  cases+=("$name|$3|256x256|$4")
}
if [ -d "$data/embryo" ]; then
  # Real data has no closed form: the reference is its own trilinear field at the accurate
  # settings, so the filter and gradient knobs (which change the field, not how well it is
  # sampled) are measured on the analytic fields above, not here.
  real embryo_dvr embryo_dvr "dvr.step,dvr.ertThreshold,dvr.jitter" "psnr:30,psnr:40,psnr:50"
  real headsq_iso headsq_bone_marmitt "iso.method,iso.tolerance" "depth:0.1,depth:0.01"
  real hydrogen_dvr hydrogen_dvr "dvr.step,dvr.ertThreshold" "psnr:30,psnr:40,psnr:50"
  real asl_dvr asl_dvr_t0 "dvr.step,dvr.ertThreshold,dvr.jitter" "psnr:30,psnr:40,psnr:50"
  # The multiresolution case: embryo xF (F = $BRICKRAY_STUDY_LARGE, default 2: 512^3 uint8; 4:
  # 1024^3, 1 GiB; 8: 2048^3, 8 GiB) ingested with levels, DVR over the lod knob.
  f="${BRICKRAY_STUDY_LARGE:-2}"
  n=$((256 * f))
  big="$out/embryo_x${f}_${n}x${n}x${n}_uint8.raw"
  store="$out/embryo_x${f}.zarr"
  if [ ! -d "$store" ]; then
    if [ ! -f "$big" ]; then
      # make_large_volume.py needs numpy: the first python3 that has it (Debian's python3-numpy).
      py=""
      for p in python3 /usr/bin/python3; do "$p" -c 'import numpy' 2>/dev/null && { py="$p"; break; }; done
      if [ -z "$py" ]; then
        ${SUDO:-$( [ "$(id -u)" = 0 ] || echo sudo )} apt-get install -y python3-numpy >/dev/null
        py=/usr/bin/python3
      fi
      "$py" "$root/../shared/tools/make_large_volume.py" "$f" "$out"
    fi
    "$br" ingest "$big" -o "$store" --levels auto
  fi
  scene "embryo_x${f}_lod" "{\"volume\": {\"path\": \"$store\"}, \"camera\": {\"eye\": [$((540 * f)).0, -$((260 * f)).0, $((420 * f)).0], \"lookAt\": [$((121 * f)).0, $((112 * f)).0, $((121 * f)).0], \"up\": [0,0,1], \"fovy\": 22}, \"transferFunction\": {\"colormap\": \"viridis\", \"range\": [20, 160], \"opacity\": [[30, 0.0], [60, 0.05], [100, 0.2], [160, 0.6]]}, \"render\": {\"mode\": \"dvr\"}}"
  cases+=("embryo_x${f}_lod|lod,dvr.step|256x256|psnr:30,psnr:40,psnr:50")
else
  echo "bench_study: $data not found: real-data cases skipped (analytic fields only)"
fi

for c in "${cases[@]}"; do
  IFS='|' read -r name knobs size targets <<< "$c"
  if [ -n "${BRICKRAY_STUDY_CASES:-}" ] && [[ " $BRICKRAY_STUDY_CASES " != *" $name "* ]]; then continue; fi
  echo "== $name (knobs $knobs, $size)"
  "$br" study "$out/scenes/$name.json" --knobs "$knobs" --views 4 --size "$size" -o "$out/$name" 2>"$out/$name.log" \
    | grep -v '^wrote '
  # Held-out views for the quality check.
  "$br" study "$out/scenes/$name.json" --knobs "$knobs" --views 20 --orbit 21 --first-view 1 --size "$size" \
    -o "$out/$name/heldout" 2>>"$out/$name.log" > /dev/null
  python3 "$root/scripts/quality_check.py" "$out/$name/study.json" "$out/$name/heldout/study.json" "$targets"
done
echo "results in $out/<case>/ (study.tsv, study.json, pareto_*.png, verdict.txt; heldout/)"

#!/usr/bin/env bash
# OpenVDB grids in place against their densified stores (issue 16's figures): for each .vdb
# of ../shared/data, ingest it (one level, 32³ chunks), then render an iso and a DVR view of
# the file in place and of the store with `brickray render --stats --repeat`, printing the
# median frame time, the load (open + grid) time and the memory: the VDB tree, the voxel
# bricks made in place, and the dense float box. 2 threads, 256x256.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${BRICKRAY_BUILD_DIR:-$root/build}"
data="${BRICKRAY_DATA_DIR:-$root/../shared/data}"
repeat="${BRICKRAY_BENCH_REPEAT:-9}"
br="$build/bin/brickray"
[[ -x "$br" ]] || bash "$root/scripts/build.sh" >&2
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
echo "host: $(nproc) CPU(s), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
run() {  # LABEL SCENE
  local log med load vdb
  log="$("$br" render "$2" -o "$tmp/out.png" --threads 2 --stats --repeat "$repeat")"
  med="$(sed -n 's/^repeat .*trace median \([0-9.]*\) ms.*/\1/p' <<<"$log")"
  load="$(sed -n 's/^time .*load \([0-9.]*\) ms, grid build \([0-9.]*\) ms.*/\1 + \2/p' <<<"$log")"
  vdb="$(sed -n 's/^ *OpenVDB in place: //p' <<<"$log")"
  printf '  %-26s frame %8s ms   load+grid %-16s %s\n' "$1" "$med" "$load ms" "$vdb"
}
for f in vdb_smoke/smoke.vdb vdb_levelset/sphere.vdb vdb_levelset/res.vdb; do
  [[ -f "$data/$f" ]] || { echo "bench_vdb: $data/$f not found" >&2; exit 1; }
  name="$(basename "$f" .vdb)"
  "$br" ingest "$data/$f" -o "$tmp/$name.zarr" --brick 32 --levels 1 >/dev/null
  case "$name" in
    smoke) iso=0.5; tf='[[0, 0], [0.2, 0.05], [1, 0.6]]'; lo=0; hi=1 ;;
    *) iso=0; tf='[[-0.12, 0], [0, 0.4], [0.12, 0]]'; lo=-0.12; hi=0.12 ;;  # the narrow band (background 4 voxels)
  esac
  # The camera from the grid's placement (brickray info prints its world bounds).
  read -r cx cy cz r < <("$br" info "$data/$f" | sed -n 's/^bounds *\([-0-9.e]*\) \([-0-9.e]*\) \([-0-9.e]*\) \.\. \([-0-9.e]*\) \([-0-9.e]*\) \([-0-9.e]*\) .*/\1 \2 \3 \4 \5 \6/p' |
    awk '{printf "%g %g %g %g\n", ($1+$4)/2, ($2+$5)/2, ($3+$6)/2, sqrt(($4-$1)^2+($5-$2)^2+($6-$3)^2)/2}')
  cam="\"camera\": {\"eye\": [$(awk -v c="$cx" -v r="$r" 'BEGIN{print c+1.7*r}'), $(awk -v c="$cy" -v r="$r" 'BEGIN{print c-1.1*r}'), $(awk -v c="$cz" -v r="$r" 'BEGIN{print c+1.3*r}')], \"lookAt\": [$cx, $cy, $cz], \"up\": [0,0,1], \"fovy\": 40}"
  echo "$f:"
  for src in "$data/$f" "$tmp/$name.zarr"; do
    kind=$([[ "$src" == *.vdb ]] && echo "in place" || echo "store")
    printf '{"volume": {"path": "%s"}, %s, "image": {"width": 256, "height": 256}, "render": {"mode": "iso", "iso": {"values": [%s]}}}\n' "$src" "$cam" "$iso" > "$tmp/iso.json"
    printf '{"volume": {"path": "%s"}, %s, "image": {"width": 256, "height": 256}, "transferFunction": {"colormap": "viridis", "range": [%s, %s], "opacity": %s}, "render": {"mode": "dvr"}}\n' "$src" "$cam" "$lo" "$hi" "$tf" > "$tmp/dvr.json"
    run "iso, $kind" "$tmp/iso.json"
    run "dvr, $kind" "$tmp/dvr.json"
  done
done

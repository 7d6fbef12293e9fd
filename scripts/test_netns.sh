#!/usr/bin/env bash
# The emulated-hosts test of the README test command: a built-in volume through
# scripts/netns_cluster.sh on the 1 Gb/s profile, with node 1's link cut for 2 s mid-orbit; passes
# when every frame arrives and equals the single-process render. Needs root (exit 77 without).
#   scripts/test_netns.sh [BUILD_DIR]
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${1:-${BRICKRAY_BUILD_DIR:-$root/build}}"
[[ $(id -u) -eq 0 ]] || { echo "test_netns: SKIPPED: needs root (ip netns, tc)"; exit 77; }
command -v ip > /dev/null && command -v tc > /dev/null || { echo "test_netns: SKIPPED: no ip/tc (iproute2)"; exit 77; }
dir=$(mktemp -d /tmp/brickray-netns-test.XXXXXX)
trap 'rm -rf "$dir"' EXIT
"$build/bin/brickray" ingest procedural:sphere:96 -o "$dir/vol.zarr" --brick 32 > "$dir/ingest.log" 2>&1 ||
  { cat "$dir/ingest.log"; exit 1; }
cat > "$dir/scene.json" << SCENE
{"volume": {"path": "$dir/vol.zarr"}, "camera": {"eye": [3, 2.5, 2], "lookAt": [0, 0, 0], "up": [0, 0, 1]},
 "image": {"width": 128, "height": 96}, "render": {"mode": "xray", "xray": {"muScale": 0.02}}}
SCENE
BRICKRAY_BIN=$build/bin bash "$root/scripts/netns_cluster.sh" "$dir/scene.json" "$dir/vol.zarr" --profiles gbe \
  --fetch peer --frames 12 --cache-bytes 64M --link-cut -o "$dir/out"

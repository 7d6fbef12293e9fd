#!/usr/bin/env bash
# Frame rate of the Python client (proto/python) against `brickray client` on the same cluster
# and orbit: PNG frames, one request out at a time (the Python session's render()) and, for
# brickray client, also two (its default pipeline). Prints frames per second, median of 3 runs.
#   scripts/bench_clients.sh [STORE] [FRAMES] [SIZE]
# Default STORE: the embryo ingested into out/embryo.zarr from ../shared/data (else a 128³
# Marschner-Lobb volume), 36 frames at 512x512 DVR; 2 nodes, 2 workers. Needs the virtual
# environment scripts/test_python.sh makes (build/python-venv).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin=$root/build/bin
py=$root/build/python-venv/bin/python
[[ -x $py ]] || { echo "bench_clients: run scripts/test_python.sh first (it makes build/python-venv)" >&2; exit 2; }
frames=${2:-36}
size=${3:-512}
store=${1:-}
mkdir -p "$root/out"
if [[ -z $store ]]; then
  if [[ -f $root/../shared/data/embryo/embryo_256x256x256_uint8.nhdr ]]; then
    store=$root/out/embryo.zarr
    [[ -d $store ]] || "$bin/brickray" ingest "$root/../shared/data/embryo/embryo_256x256x256_uint8.nhdr" -o "$store" > /dev/null
  else
    store=$root/out/ml128.zarr
    [[ -d $store ]] || "$bin/brickray" ingest procedural:marschner-lobb:128 -o "$store" > /dev/null
  fi
fi
run=$(mktemp -d)
trap 'kill $up 2>/dev/null; wait $up 2>/dev/null; rm -rf "$run"' EXIT
"$bin/brickray" cluster up --nodes 2 --workers 2 --data "$store" --run-dir "$run/run" > "$run/up.log" 2>&1 &
up=$!
for _ in $(seq 600); do grep -q "cluster up:" "$run/up.log" && break; sleep 0.1; done
master=$(sed -nE 's/.*cluster up: master ([^,]+),.*/\1/p' "$run/up.log")
[[ -n $master ]] || { cat "$run/up.log"; exit 1; }
"$py" - "$master" "$run/run/token" "$store" "$frames" "$size" "$bin/brickray" "$run" <<'PY'
import json, statistics, subprocess, sys, time
import numpy as np
import brickray
master, token_file, store, frames, size, brickray_bin, tmp = sys.argv[1:]
frames, size = int(frames), int(size)
token = open(token_file).read().strip()
c = brickray.connect(master, token=token)
d = c.datasets()[0]
lo, hi = np.array(d["bounds"][0]), np.array(d["bounds"][1])
centre = (lo + hi) / 2
eye = centre + np.array([1.0, -1.2, 0.8]) / np.linalg.norm([1.0, -1.2, 0.8]) * np.linalg.norm(hi - lo) * 1.9
scene = {"volume": {"path": store}, "camera": {"eye": eye.tolist(), "lookAt": centre.tolist(), "up": [0, 0, 1], "fovy": 30},
         "image": {"width": size, "height": size},
         "transferFunction": {"colormap": "viridis", "opacity": [[40, 0.0], [120, 0.1], [255, 0.6]]},
         "render": {"mode": "dvr"}}
path = f"{tmp}/scene.json"
open(path, "w").write(json.dumps(scene))
def python_fps():
    with c.session(scene) as s:
        s.render()  # warm
        t = time.perf_counter()
        for _ in s.orbit(frames):
            pass
        return frames / (time.perf_counter() - t)
def cli_fps(pipeline):
    t = time.perf_counter()
    subprocess.run([brickray_bin, "client", "--master", master, "--token-file", token_file, path, "--orbit", str(frames),
                    "--pipeline", str(pipeline), "-o", f"{tmp}/frames"], check=True, capture_output=True)
    return frames / (time.perf_counter() - t)
cli_fps(1)  # warm the caches
rows = {"python render() (1 out)": [python_fps() for _ in range(3)],
        "brickray client --pipeline 1": [cli_fps(1) for _ in range(3)],
        "brickray client --pipeline 2": [cli_fps(2) for _ in range(3)]}
print(f"{frames}-frame orbit, {size}x{size} DVR PNG, {store}:")
for k, v in rows.items():
    print(f"  {k:32s} {statistics.median(v):6.2f} fps  (runs: {', '.join(f'{x:.2f}' for x in v)})")
PY

"""The local cluster the Python tests share (`brickray cluster up`, real gRPC, real processes)
and the single-process references they compare with. BRICKRAY_BUILD_DIR names the build with
the binaries (default: ../../build)."""
import json
import os
import pathlib
import re
import subprocess
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[3]
BIN = pathlib.Path(os.environ.get("BRICKRAY_BUILD_DIR", ROOT / "build")) / "bin"


@pytest.fixture(scope="session")
def cluster(tmp_path_factory):
    d = tmp_path_factory.mktemp("cluster")
    store = d / "ball.zarr"
    subprocess.run([BIN / "brickray", "ingest", "procedural:sphere:64", "-o", store, "--brick", "32"], check=True,
                   capture_output=True)
    run = d / "run"
    up = subprocess.Popen([BIN / "brickray", "cluster", "up", "--nodes", "2", "--workers", "2", "--threads", "1",
                           "--cache-bytes", "32M", "--data", store, "--run-dir", run],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    master = None
    deadline = time.time() + 120
    while time.time() < deadline:
        line = up.stdout.readline()
        m = re.search(r"cluster up: master (\S+),", line)
        if m:
            master = m.group(1)
            break
        if not line and up.poll() is not None:
            break
    if master is None:
        up.kill()
        pytest.fail("the cluster did not come up")
    scene = {"volume": {"path": str(store)}, "camera": {"eye": [3, 2.5, 2], "lookAt": [0, 0, 0], "up": [0, 0, 1]},
             "image": {"width": 96, "height": 64},
             "transferFunction": {"colormap": "viridis", "range": [0, 1.2], "opacity": [[0, 0.0], [1.2, 0.4]]},
             "render": {"mode": "dvr", "dvr": {"step": 0.5}}}
    yield {"master": master, "token": (run / "token").read_text().strip(), "scene": scene, "dir": d}
    up.terminate()
    up.wait(60)


def reference(cluster, scene, name, orbit=None):
    """The single-process render (`brickray render`) of the scene: PNG bytes (a list for orbits)."""
    d = cluster["dir"]
    path = d / f"{name}.json"
    path.write_text(json.dumps(scene))
    args = [BIN / "brickray", "render", path, "-o", d / f"{name}.png"] + (["--orbit", str(orbit)] if orbit else [])
    subprocess.run(args, check=True, capture_output=True)
    if orbit:
        return [(d / f"{name}_{i:03d}.png").read_bytes() for i in range(orbit)]
    return (d / f"{name}.png").read_bytes()



"""The local cluster the viewer and metrics tests share: `brickray cluster up --http 0 --metrics`
on a two-time-step store of procedural volumes."""
import os
import pathlib
import re
import subprocess
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
BUILD = pathlib.Path(os.environ.get("BRICKRAY_BUILD_DIR", ROOT / "build"))
BIN = BUILD / "bin"
OUT = pathlib.Path(os.environ.get("BRICKRAY_VIEWER_OUT", BUILD / "viewer-test"))


@pytest.fixture(scope="session")
def cluster(tmp_path_factory):
    d = tmp_path_factory.mktemp("viewer")
    store = d / "shapes.zarr"
    # Two time steps that differ: a sphere's distance field, then a ramp.
    subprocess.run([BIN / "brickray", "ingest", "procedural:sphere:48", "procedural:ramp:48", "-o", store,
                    "--brick", "16"], check=True, capture_output=True)
    run = d / "run"
    up = subprocess.Popen([BIN / "brickray", "cluster", "up", "--nodes", "2", "--workers", "2", "--threads", "1",
                           "--cache-bytes", "32M", "--data", store, "--run-dir", run, "--http", "0", "--metrics"],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    viewer = None
    lines = []
    deadline = time.time() + 120
    while time.time() < deadline:
        line = up.stdout.readline()
        lines.append(line)
        m = re.search(r"viewer: (http://[^\s,]+)", line)
        if m:
            viewer = m.group(1)
            break
        if not line and up.poll() is not None:
            break
    if viewer is None:
        up.kill()
        pytest.fail("the cluster did not come up with a viewer:\n" + "".join(lines))
    OUT.mkdir(parents=True, exist_ok=True)
    metrics = re.search(r"node metrics: (.*)$", line).group(1).split()
    yield {"viewer": viewer, "store": store, "dir": d, "token": (run / "token").read_text().strip(),
           "secret": (run / "secret").read_text().strip(), "node_metrics": metrics, "master": up_master(line)}
    up.terminate()
    up.wait(60)




def up_master(line):
    return re.search(r"cluster up: master (\S+),", line).group(1)

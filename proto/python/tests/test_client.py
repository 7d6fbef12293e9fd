"""The Python client against a real local cluster (`brickray cluster up`, real gRPC, real
processes): frames equal the single-process render; errors are Python exceptions naming the field.
BRICKRAY_BUILD_DIR names the build with the binaries (default: ../../build)."""
import json
import os
import pathlib
import re
import subprocess
import time

import numpy as np
import pytest
from PIL import Image

import brickray

ROOT = pathlib.Path(__file__).resolve().parents[3]
BIN = pathlib.Path(os.environ.get("BRICKRAY_BUILD_DIR", ROOT / "build")) / "bin"


@pytest.fixture(scope="module")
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


def test_datasets_give_names_not_paths(cluster):
    c = brickray.connect(cluster["master"], token=cluster["token"])
    ds = c.datasets()
    assert [d["name"] for d in ds] == ["ball"]
    assert ds[0]["dims"] == [64, 64, 64]
    assert "store" not in ds[0]


def test_a_frame_equals_the_single_process_render(cluster):
    c = brickray.connect(cluster["master"], token=cluster["token"])
    with c.session(cluster["scene"]) as s:
        f = s.render()
        assert f.encoded == reference(cluster, cluster["scene"], "one")
        assert f.image.shape == (64, 96, 4) and f.image.dtype == np.uint8
        assert f.image[..., 3].max() > 0, "the frame shows something"
        assert f.stats["workers"] >= 1


def test_patches_views_and_orbits_follow_the_scene(cluster):
    c = brickray.connect(cluster["master"], token=cluster["token"])
    with c.session(cluster["scene"]) as s:
        v = s.patch({"render": {"mode": "mip"}})
        assert v >= 2
        mip = dict(cluster["scene"], render={"mode": "mip"})
        assert s.render().encoded == reference(cluster, mip, "mip")
        got = [f.encoded for f in s.orbit(3)]
        assert got == reference(cluster, mip, "mip_orbit", orbit=3)
        s.set_view(eye=[0, 3.5, 0.5])
        moved = s.render()
        assert moved.encoded != got[0]


def test_raw_frames_carry_float_rgba_depth_and_value(cluster):
    c = brickray.connect(cluster["master"], token=cluster["token"])
    with c.session(dict(cluster["scene"], render={"mode": "mip"}), encoding="raw") as s:
        f = s.render()
        assert f.image.shape == (64, 96, 4) and f.image.dtype == np.float32
        assert f.depth.shape == (64, 96) and f.value is not None
        # Rays that meet the volume carry its maximum; the others NaN (and a black background).
        hit = np.isfinite(f.value)
        assert 0.1 < hit.mean() < 0.9
        assert np.isfinite(f.depth[hit]).all()
        assert (f.image[~hit][:, :3] == 0).all()
        # The PNG frame of the same view shows the same pixels, black where no ray met the volume.
        s.set_quality("png")
        png = np.asarray(Image.open(__import__("io").BytesIO(s.render().encoded)))
        assert (png[~hit][:, :3] == 0).all() and (png[hit][:, :3].max(axis=1) > 0).mean() > 0.9


def test_errors_are_exceptions_naming_the_field(cluster):
    c = brickray.connect(cluster["master"], token=cluster["token"])
    with c.session(cluster["scene"]) as s:
        with pytest.raises(brickray.InvalidArgument, match="render.dvr.step"):
            s.patch({"render": {"dvr": {"step": -1}}})
        with pytest.raises(brickray.InvalidArgument, match="image.width"):
            s.patch({"image": {"width": 0}})
        assert s.render().encoded == reference(cluster, cluster["scene"], "after_errors"), "the session goes on"
    with pytest.raises(brickray.BrickrayError, match="UNAUTHENTICATED"):
        brickray.connect(cluster["master"], token="not-the-token").datasets()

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


from conftest import reference  # noqa: E402  (the shared cluster fixture and references)


def test_datasets_give_names_not_paths(cluster):
    c = brickray.connect(cluster["master"], token=cluster["token"])
    ds = c.datasets()
    assert [d["name"] for d in ds] == ["ball"]
    assert ds[0]["dims"] == [64, 64, 64]
    assert "store" not in ds[0]
    lo, hi = ds[0]["bounds"]
    assert len(lo) == 3 and all(a < b for a, b in zip(lo, hi)), "the world box of the voxel centres"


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

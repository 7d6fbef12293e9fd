"""The notebook side: the jupyter_rfb viewer's mouse handling moves the session's camera and its
frames equal the single-process render of the view it shows; the example notebook runs
top to bottom (nbclient, a real kernel) against the cluster, and is kept without outputs."""
import io
import json
import os
import pathlib

import nbformat
import numpy as np
from nbclient import NotebookClient
from PIL import Image

import brickray
from brickray.jupyter import Viewer
from conftest import reference

NOTEBOOK = pathlib.Path(__file__).resolve().parents[1] / "examples" / "tour.ipynb"


def event(kind, x=0, y=0, **kw):
    e = {"event_type": kind, "x": x, "y": y, "button": 1, "buttons": [1], "modifiers": [], "time_stamp": 0}
    e.update(kw)
    return e


def test_the_viewer_orbits_pans_and_zooms_and_shows_exact_frames(cluster):
    c = brickray.connect(cluster["master"], token=cluster["token"])
    with c.session(cluster["scene"]) as s:
        v = Viewer(s)
        first = v.get_frame()
        eye0, look0 = v.eye.copy(), v.look_at.copy()
        for e in [event("pointer_down", 50, 40), event("pointer_move", 90, 55), event("pointer_up", 90, 55)]:
            v.handle_event(e)
        assert not np.allclose(v.eye, eye0) and np.allclose(v.look_at, look0), "an orbit keeps lookAt"
        assert np.isclose(np.linalg.norm(v.eye - v.look_at), np.linalg.norm(eye0 - look0))
        orbited = v.get_frame()
        ref = np.asarray(Image.open(io.BytesIO(reference(cluster, s.scene, "jupyter_orbit"))))
        assert np.array_equal(orbited, ref)
        assert not np.array_equal(orbited, first)
        v.handle_event(event("pointer_down", 50, 40, modifiers=["Shift"]))
        v.handle_event(event("pointer_move", 60, 40))
        v.handle_event(event("pointer_up", 60, 40))
        assert not np.allclose(v.look_at, look0), "shift-drag pans"
        d0 = np.linalg.norm(v.eye - v.look_at)
        v.handle_event(event("wheel", 50, 40, dx=0, dy=200))
        assert np.isclose(np.linalg.norm(v.eye - v.look_at), d0 * np.exp(0.2))
        zoomed = v.get_frame()
        ref = np.asarray(Image.open(io.BytesIO(reference(cluster, s.scene, "jupyter_zoom"))))
        assert np.array_equal(zoomed, ref)


def test_the_example_notebook_runs_against_the_cluster(cluster, monkeypatch):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, "the notebook is kept without outputs"
    monkeypatch.setenv("BRICKRAY_MASTER", cluster["master"])
    monkeypatch.setenv("BRICKRAY_TOKEN", cluster["token"])
    NotebookClient(nb, timeout=300, kernel_name="python3").execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    errors = [o for o in outputs if o.output_type == "error"]
    assert not errors, errors
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3, "the DVR frame, the edited one and the MIP profile are plotted"
    widgets = [o for o in outputs if "application/vnd.jupyter.widget-view+json" in o.get("data", {})]
    assert widgets, "the last cell shows the interactive viewer"

"""The browser viewer (master/web/, brickray-master --http) in a real browser: Playwright driving
Debian's chromium against a real local cluster (`brickray cluster up --http`). Every lossless
frame the page shows is compared, byte for byte, with `brickray render` of the scene the page
says it shows. Screenshots of each step and the measured figures go to BRICKRAY_VIEWER_OUT
(default BUILD/viewer-test). BRICKRAY_BUILD_DIR names the build (default ../../build)."""
import base64
import json
import os
import pathlib
import re
import statistics
import subprocess
import time
import urllib.request

import pytest
from playwright.sync_api import sync_playwright

ROOT = pathlib.Path(__file__).resolve().parents[2]
BUILD = pathlib.Path(os.environ.get("BRICKRAY_BUILD_DIR", ROOT / "build"))
BIN = BUILD / "bin"
OUT = pathlib.Path(os.environ.get("BRICKRAY_VIEWER_OUT", BUILD / "viewer-test"))
CHROMIUM = os.environ.get("BRICKRAY_CHROMIUM", "/usr/bin/chromium")
TIMEOUT_MS = 60000


@pytest.fixture(scope="module")
def chromium():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        yield b
        b.close()


@pytest.fixture
def browser(chromium):
    """The browser; the pages a test opens are closed after it (each holds a session, and the
    master serves at most 8 at once to one client host)."""
    pages = []

    class Opener:
        def __init__(self):
            self.pages = pages

        def __getattr__(self, name):
            return getattr(chromium, name)

    yield Opener()
    for p in pages:
        p.context.close()


def open_viewer(browser, cluster):
    # bypass_csp: the page's Content-Security-Policy forbids eval, which wait_for_function uses.
    page = browser.new_context(viewport={"width": 1100, "height": 700}, bypass_csp=True).new_page()
    browser.pages.append(page)
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(cluster["viewer"])
    page.wait_for_function("window.brickray && window.brickray.state.lastPng !== null", timeout=TIMEOUT_MS)
    page.errors = errors
    return page


def settled(page):
    """The first lossless frame showing every change made so far: (PNG bytes, the scene, header)."""
    header = page.evaluate("async () => (await window.brickray.settledFrame()).header")
    png = base64.b64decode(page.evaluate("window.brickray.lastPngBase64()"))
    scene = page.evaluate("window.brickray.scene()")
    return png, scene, header


def reference(cluster, scene, name):
    """`brickray render` of the scene the page shows, with the store as its volume."""
    s = json.loads(json.dumps(scene))
    s["volume"]["path"] = str(cluster["store"])
    path = cluster["dir"] / f"{name}.json"
    path.write_text(json.dumps(s))
    out = cluster["dir"] / f"{name}.png"
    subprocess.run([BIN / "brickray", "render", path, "-o", out], check=True, capture_output=True)
    return out.read_bytes()


def shot(page, name):
    page.screenshot(path=str(OUT / f"{name}.png"))


def test_the_page_loads_and_its_lossless_frame_equals_the_single_process_render(browser, cluster):
    page = open_viewer(browser, cluster)
    png, scene, header = settled(page)
    shot(page, "1_loaded")
    assert header["encoding"] == "png" and header["width"] == 640 and header["height"] == 480
    assert png == reference(cluster, scene, "loaded")
    assert page.errors == []


def drag(page, selector, dx, dy, steps=10, start=None):
    box = page.locator(selector).bounding_box()
    x, y = start if start else (box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + dx, y + dy, steps=steps)
    page.mouse.up()


def test_dragging_orbits_the_view(browser, cluster):
    page = open_viewer(browser, cluster)
    before, scene0, _ = settled(page)
    drag(page, "#frame", 120, 40)
    after, scene1, _ = settled(page)
    shot(page, "2_dragged")
    assert scene1["camera"]["eye"] != scene0["camera"]["eye"]
    assert scene1["camera"]["lookAt"] == scene0["camera"]["lookAt"], "an orbit keeps the point looked at"
    assert after != before
    assert after == reference(cluster, scene1, "dragged")


def test_moving_an_opacity_point_changes_the_frame(browser, cluster):
    page = open_viewer(browser, cluster)
    before, scene0, _ = settled(page)
    # The last opacity point, on the editor's canvas (its x from the value, its y from the alpha).
    tf = page.locator("#tf").bounding_box()
    (v, a) = scene0["transferFunction"]["opacity"][-1]
    lo, hi = scene0["transferFunction"]["range"]
    canvas_w, canvas_h = 300, 120
    plot_h = canvas_h - 12
    x = tf["x"] + (v - lo) / (hi - lo) * canvas_w * tf["width"] / canvas_w
    y = tf["y"] + (plot_h - a * plot_h) * tf["height"] / canvas_h
    drag(page, "#tf", -60, 40, start=(x - 1, y))
    after, scene1, _ = settled(page)
    shot(page, "3_opacity_moved")
    assert scene1["transferFunction"]["opacity"] != scene0["transferFunction"]["opacity"]
    assert scene1["transferFunction"]["opacity"][-1][1] < a
    assert after != before
    assert after == reference(cluster, scene1, "opacity")


def test_the_time_slider_changes_the_time_step(browser, cluster):
    page = open_viewer(browser, cluster)
    before, scene0, _ = settled(page)
    assert scene0["volume"]["timestep"] == 0
    page.locator("#time").fill("1")
    after, scene1, _ = settled(page)
    shot(page, "4_timestep_1")
    assert scene1["volume"]["timestep"] == 1
    assert after != before
    assert after == reference(cluster, scene1, "timestep1")


def test_modes_switch_and_each_frame_is_exact(browser, cluster):
    page = open_viewer(browser, cluster)
    for mode in ["iso", "mip", "slice", "dvr"]:
        page.select_option("#mode", mode)
        png, scene, _ = settled(page)
        shot(page, f"5_mode_{mode}")
        assert scene["render"]["mode"] == mode
        assert png == reference(cluster, scene, f"mode_{mode}"), mode
    assert page.errors == []


def test_progressive_frames_refine_to_the_exact_frame(browser, cluster):
    page = open_viewer(browser, cluster)
    settled(page)
    page.locator("#progressive").check()
    drag(page, "#frame", 60, 20)
    png, scene, header = settled(page)
    shot(page, "5_progressive")
    assert scene["render"]["lod"] == {"wait": "resident"}
    assert not header["refining"]
    assert png == reference(cluster, scene, "progressive")


def test_two_browsers_each_see_their_own_session(browser, cluster):
    a = open_viewer(browser, cluster)
    b = open_viewer(browser, cluster)
    drag(a, "#frame", 150, 0)
    drag(b, "#frame", -80, 60)
    png_a, scene_a, _ = settled(a)
    png_b, scene_b, _ = settled(b)
    shot(a, "6_browser_a")
    shot(b, "6_browser_b")
    assert scene_a["camera"]["eye"] != scene_b["camera"]["eye"]
    assert png_a == reference(cluster, scene_a, "browser_a")
    assert png_b == reference(cluster, scene_b, "browser_b")
    status = json.load(urllib.request.urlopen(cluster["viewer"].split("?")[0] + "api/status?token=" + cluster["token"]))
    assert status["sessions"] >= 2


def test_a_session_over_the_limit_is_told_why_in_the_page(browser, cluster):
    pages = [open_viewer(browser, cluster) for _ in range(8)]  # the master's per-host limit
    extra = browser.new_context(bypass_csp=True).new_page()
    browser.pages.append(extra)
    extra.goto(cluster["viewer"])
    extra.wait_for_function("!document.getElementById('message').hidden", timeout=TIMEOUT_MS)
    text = extra.locator("#message").inner_text()
    shot(extra, "7_session_limit")
    assert "--max-sessions-per-client" in text, text
    pages[0].context.close()
    browser.pages.remove(pages[0])
    # A session ended: the page gets one on its next try (10 s later).
    extra.wait_for_function("window.brickray.state.lastPng !== null", timeout=TIMEOUT_MS)


def test_the_data_paths_need_the_token(cluster):
    base = cluster["viewer"].split("?")[0]
    for path in ["api/datasets", "api/histogram", "metrics"]:
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(base + path)
        assert e.value.code == 401, path
    listing = json.load(urllib.request.urlopen(base + "api/datasets?token=" + cluster["token"]))
    assert listing["datasets"][0]["name"] == "shapes"
    assert str(cluster["dir"]) not in json.dumps(listing), "no server path in what the viewer is told"


def test_figures_latency_fps_and_bytes(browser, cluster):
    """Measured, printed and kept in OUT/figures.json (not asserted beyond sanity: machines vary)."""
    page = open_viewer(browser, cluster)
    settled(page)
    box = page.locator("#frame").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    # Latency: a mouse move to the frame it caused on screen (drawn on the canvas).
    latencies = []
    page.mouse.move(x, y)
    page.mouse.down()
    for i in range(20):
        # Wait until nothing is out, so each move's frame is its own.
        page.wait_for_function("window.brickray.state.outstanding.size === 0", timeout=TIMEOUT_MS)
        t0 = page.evaluate("performance.now()")
        page.mouse.move(x + 6 * (i + 1), y)
        page.wait_for_function(f"window.brickray.state.lastFrame.at > {t0}", timeout=TIMEOUT_MS)
        latencies.append(page.evaluate("window.brickray.state.lastFrame.at") - t0)
    # Frames per second while dragging continuously for 3 s.
    f0 = page.evaluate("window.brickray.state.frames")
    t_end = time.time() + 3
    i = 0
    while time.time() < t_end:
        i += 1
        page.mouse.move(x + 120 + 40 * ((i % 20) / 20), y + 10 * ((i % 7) / 7))
        page.wait_for_timeout(16)
    fps = (page.evaluate("window.brickray.state.frames") - f0) / 3.0
    jpeg_bytes = page.evaluate("window.brickray.state.lastFrame.bytes.length")
    jpeg_encoding = page.evaluate("window.brickray.state.lastFrame.header.encoding")
    page.mouse.up()
    png, _, _ = settled(page)
    figures = {"move_to_frame_ms_median": statistics.median(latencies), "move_to_frame_ms": latencies,
               "fps_while_dragging": fps, "jpeg_bytes": jpeg_bytes, "png_bytes": len(png), "size": "640x480"}
    (OUT / "figures.json").write_text(json.dumps(figures, indent=1))
    print("viewer figures:", json.dumps(figures))
    assert jpeg_encoding == "jpeg", "frames while dragging are JPEG"
    assert fps > 0 and jpeg_bytes < len(png)


def test_an_orbit_records_as_a_webm_movie(browser, cluster):
    page = open_viewer(browser, cluster)
    settled(page)
    size = page.evaluate("async () => (await window.brickray.recordOrbit(4)).size")
    assert size > 1000, "a WebM of four frames"
    head = page.evaluate("""async () => {
        const a = document.getElementById('download');
        const b = new Uint8Array(await (await fetch(a.href)).arrayBuffer());
        return Array.from(b.slice(0, 4));
    }""")
    assert head == [0x1A, 0x45, 0xDF, 0xA3], "an EBML (WebM) header"
    assert page.locator("#download").get_attribute("download").endswith("-orbit.webm")

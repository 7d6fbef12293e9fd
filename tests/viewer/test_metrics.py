"""/metrics of the master (on its --http port) and of every DataServer (--metrics-listen), parsed
with prometheus-client's own text parser, after a real session rendered frames."""
import json
import os
import pathlib
import subprocess
import urllib.error
import urllib.request

import pytest
from prometheus_client.parser import text_string_to_metric_families

ROOT = pathlib.Path(__file__).resolve().parents[2]
BIN = pathlib.Path(os.environ.get("BRICKRAY_BUILD_DIR", ROOT / "build")) / "bin"


def scrape(url, bearer):
    req = urllib.request.Request(url, headers={"Authorization": "Bearer " + bearer})
    with urllib.request.urlopen(req) as r:
        assert r.headers["Content-Type"].startswith("text/plain; version=0.0.4")
        text = r.read().decode()
    return {f.name: f for f in text_string_to_metric_families(text)}


def value(families, family, name=None, **labels):
    for s in families[family].samples:
        if (name is None or s.name == name) and all(s.labels.get(k) == v for k, v in labels.items()):
            return s.value
    raise KeyError((family, name, labels))


def render_frames(cluster, n):
    scene = {"volume": {"path": "shapes"}, "camera": {"eye": [3, 2.5, 2], "lookAt": [0, 0, 0], "up": [0, 0, 1]},
             "image": {"width": 64, "height": 48},
             "transferFunction": {"colormap": "viridis", "range": [0, 1.2], "opacity": [[0, 0.0], [1.2, 0.4]]},
             "render": {"mode": "dvr", "dvr": {"step": 0.5}}}
    path = cluster["dir"] / "metrics_scene.json"
    path.write_text(json.dumps(scene))
    out = cluster["dir"] / "metrics_frames"
    subprocess.run([BIN / "brickray", "client", "--master", cluster["master"], "--token-file",
                    str(cluster["dir"] / "run" / "token"), str(path), "--orbit", str(n), "-o", str(out)],
                   check=True, capture_output=True)


def test_the_master_counts_frames_tiles_sessions_and_workers(cluster):
    url = cluster["viewer"].split("?")[0] + "metrics"
    before = scrape(url, cluster["token"])
    render_frames(cluster, 3)
    m = scrape(url, cluster["token"])
    # Names follow the conventions: counters end in _total, durations are _seconds, sizes _bytes.
    assert m["brickray_master_frames"].type == "counter"  # the parser strips _total from the family
    rendered = value(m, "brickray_master_frames", "brickray_master_frames_total", outcome="rendered")
    assert rendered - value(before, "brickray_master_frames", "brickray_master_frames_total", outcome="rendered") >= 3
    assert value(m, "brickray_master_tiles", "brickray_master_tiles_total", outcome="done") >= 3
    h = m["brickray_master_frame_latency_seconds"]
    assert h.type == "histogram"
    count = value(m, "brickray_master_frame_latency_seconds", "brickray_master_frame_latency_seconds_count")
    assert count == rendered
    assert value(m, "brickray_master_frame_latency_seconds", "brickray_master_frame_latency_seconds_bucket",
                 le="+Inf") == count
    assert value(m, "brickray_master_workers") == 2
    assert m["brickray_master_sessions"].type == "gauge"
    assert value(m, "brickray_master_frame_memory_limit_bytes") > 0


def test_every_dataserver_counts_its_cache_and_traffic(cluster):
    render_frames(cluster, 2)
    total_loads = 0
    for node, url in enumerate(cluster["node_metrics"]):
        m = scrape(url, cluster["secret"])
        assert value(m, "brickray_dataserver_cache_size_bytes", node=str(node)) == 32 * 1024 * 1024
        assert m["brickray_dataserver_cache_hits"].type == "counter"
        total_loads += value(m, "brickray_dataserver_cache_loads", "brickray_dataserver_cache_loads_total")
        value(m, "brickray_dataserver_peer_received_bytes", "brickray_dataserver_peer_received_bytes_total")
        value(m, "brickray_dataserver_store_read_bytes", "brickray_dataserver_store_read_bytes_total")
        value(m, "brickray_dataserver_prefetch_hits", "brickray_dataserver_prefetch_hits_total")
        assert value(m, "brickray_dataserver_clients") == 1  # one worker per node
        # By level of detail: every level of the store (48³ in 16³ bricks: 3), summing to the totals.
        for family, total in [("hits", "cache_hits"), ("misses", "cache_misses"), ("loads", "cache_loads"),
                              ("evictions", "cache_evictions")]:
            per = {s.labels["level"]: s.value for s in m[f"brickray_dataserver_level_cache_{family}"].samples
                   if s.name.endswith("_total")}
            assert sorted(per) == ["0", "1", "2"], (family, per)
            assert sum(per.values()) == value(m, f"brickray_dataserver_{total}", f"brickray_dataserver_{total}_total")
        resident = sum(s.value for s in m["brickray_dataserver_level_cache_bytes"].samples)
        assert 0 < resident <= 32 * 1024 * 1024
    assert total_loads > 0, "the frames loaded bricks"


@pytest.mark.parametrize("which", ["master", "node"])
def test_metrics_need_their_bearer_token(cluster, which):
    url = cluster["viewer"].split("?")[0] + "metrics" if which == "master" else cluster["node_metrics"][0]
    for headers in [{}, {"Authorization": "Bearer wrong"}]:
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(urllib.request.Request(url, headers=headers))
        assert e.value.code == 401

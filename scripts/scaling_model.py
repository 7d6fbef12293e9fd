#!/usr/bin/env python3
"""A model of brickray's fps beyond this 2-core machine, from measured inputs.

    python3 scripts/scaling_model.py OUT/netns [--nodes 8 32 128] [--threads 1]

Reads what scripts/netns_cluster.sh measured per profile (OUT/netns/<profile>-<fetch>/):
summary.json (per frame: the workers' summed tile time, tiles, the master's encode time, peer
bytes) and cpu.txt (the master's and workers' CPU seconds over the orbit). Per profile and
fetch mode it prints the inputs and the predicted fps for N nodes of T render threads:

    frame time(N) = max( compute / (N * T) + tile latency,        (the workers)
                         master CPU per frame,                     (one master, serial)
                         bytes into the master per frame / link,   (its one link)
                         peer bytes per node per frame / link )    (each node's link)

  compute        the workers' summed tile time per frame (measured, median of warm frames);
  tile latency   one round trip and one tile's time: the last tile cannot be split;
  master CPU     its CPU time per frame over the orbit (decode and compose the tiles, encode
                 the frame, the sessions), measured: it does not shrink with N;
  bytes in       the tiles' zstd float planes, 20 bytes a pixel before compression (an upper
                 bound; the measured frame is smaller), plus the encoded frame out;
  peer bytes     a node fetches from owners the share (N-1)/N of the bricks its tiles need
                 and it does not hold: measured at N=2 and scaled by ((N-1)/N) / (1/2).

It is a model: it assumes the per-frame costs measured on 2 nodes stay per frame (the tile
count does not change with N), perfect tile balance, and one link per host.
"""
import argparse
import json
import pathlib
import statistics

RATES = {"gbe": 1e9, "tengbe": 10e9, "wan": 100e6}  # bits per second per link
RTT = {"gbe": 0.2e-3, "tengbe": 0.1e-3, "wan": 20e-3}  # the profiles' round trips (not emulated without netem)


def load(d):
    s = json.load(open(d / "frames" / "summary.json"))
    frames = [f for f in s["frames"] if f.get("sequence") == "orbit"] or s["frames"]
    warm = frames[len(frames) // 3:] or frames  # past the cold start
    cpu = {}
    if (d / "cpu.txt").exists():
        for line in open(d / "cpu.txt"):
            k, v = line.split()
            cpu[k] = float(v)
    return frames, warm, cpu


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("netns", type=pathlib.Path)
    ap.add_argument("--nodes", type=int, nargs="+", default=[2, 8, 32, 128])
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    rows = []
    for d in sorted(p for p in a.netns.iterdir() if (p / "frames" / "summary.json").exists()):
        profile, _, fetch = d.name.partition("-")
        if profile not in RATES:
            continue
        frames, warm, cpu = load(d)
        n = len(frames)
        compute = statistics.median(f["workerMs"] for f in warm) / 1e3
        tiles = statistics.median(f["tiles"] for f in warm)
        encode = statistics.median(f["encodeMs"] for f in warm) / 1e3
        master = cpu.get("master", encode * n) / n
        pixels = json.load(open(d / "scene.json"))["image"] if (d / "scene.json").exists() else None
        px = pixels["width"] * pixels["height"] if pixels else 0
        frame_bytes = statistics.median(f["bytes"] for f in warm)
        into_master = 20 * px + frame_bytes
        peer2 = statistics.mean(f["peerBytes"] for f in frames) / 2  # per node, at N = 2, whole orbit
        link = RATES[profile] / 8
        print(f"{profile}/{fetch}: compute {compute*1e3:.0f} ms/frame over {tiles:.0f} tiles, master CPU "
              f"{master*1e3:.1f} ms/frame (encode {encode*1e3:.1f}), into the master {into_master/1e6:.2f} MB/frame, "
              f"peer {peer2/1e6:.2f} MB/node/frame at N=2")
        for N in a.nodes:
            t_workers = compute / (N * a.threads) + RTT[profile] + compute / tiles
            t_master = master
            t_mlink = into_master / link
            t_peer = (peer2 * ((N - 1) / N) / 0.5) / link if fetch == "peer" else 0.0
            t = max(t_workers, t_master, t_mlink, t_peer)
            bound = {t_workers: "workers", t_master: "master CPU", t_mlink: "master link", t_peer: "peer links"}[t]
            rows.append((profile, fetch, N, 1 / t, bound))
            print(f"  N={N:4d}: {1/t:7.1f} fps (workers {t_workers*1e3:6.1f} ms, master CPU {t_master*1e3:5.1f}, "
                  f"master link {t_mlink*1e3:5.1f}, peer links {t_peer*1e3:5.1f}) -> bound by {bound}")
    if not rows:
        raise SystemExit(f"no netns_cluster.sh results under {a.netns}")


if __name__ == "__main__":
    main()

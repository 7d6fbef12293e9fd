#!/usr/bin/env python3
"""Mutation check of the test suite: does each named mutant make some test fail?

    python3 scripts/mutate.py [--work DIR] [--only NAME ...] [--list] [--skip-baseline] [--jobs N]

What it does, for a copy of the tree (the tracked and untracked-but-not-ignored files, never
the checkout itself):
  1. copies the tree to WORK/src and configures a Release build in WORK/build (the real data
     folder of this checkout passed in as BRICKRAY_DATA_DIR);
  2. builds the test binaries once and runs every mutant's tests on the unmutated copy (they
     must pass, or a "killed" would mean nothing);
  3. for each mutant: replaces one exact piece of source (which must occur exactly once),
     builds only the targets that mutant affects, runs the CTest labels/tests relevant to it,
     records which tests failed, and restores the file;
  4. prints a table: mutant, where, tests run, tests failed, KILLED or SURVIVED.
Exit status 0 when every mutant was killed, 1 when one survived, 2 on a setup failure.

WORK defaults to build-mutants/ in the checkout (ignored by git); the copy is refreshed from
the checkout on every run, so incremental builds stay cheap. One full run takes about
20-40 minutes on 2 cores.
"""
import argparse
import os
import re
import shutil
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Targets and tests per area of the code.
RENDER_TARGETS = ["brickray_render_tests", "brickray_stability_tests", "brickray_golden_tests",
                  "brickray_cli_tests", "brickray"]
RENDER_TESTS = {"labels": "unit|stability|golden", "exclude": "Interop"}
MASTER_TARGETS = ["brickray_master_tests", "brickray-master", "brickray_integration_tests"]
MASTER_TESTS = {"labels": "unit|integration", "regex": "FrameScheduler|MasterCore|Session|Cluster\\."}

# name, file, original text, replacement, what it breaks, targets, tests
MUTANTS = [
    ("marmitt-no-first-extremum", "worker/render/iso_intersect.h",
     "      if (r0 > 0.0f && r0 < len) split[n++] = r0;\n",
     "",
     "marmitt: the first extremum of the cubic no longer splits the cell (two crossings before it are lost)",
     RENDER_TARGETS, RENDER_TESTS),
    ("neubauer-one-step", "worker/render/iso_intersect.h",
     "  for (int it = 0; it < 3; ++it) {\n    const float s = std::min(std::max((s0 * f1 - s1 * f0) / (f1 - f0), s0), s1);",
     "  for (int it = 0; it < 1; ++it) {\n    const float s = std::min(std::max((s0 * f1 - s1 * f0) / (f1 - f0), s0), s1);",
     "neubauer: one linear-interpolation step instead of three",
     RENDER_TARGETS, RENDER_TESTS),
    ("cardano-unsorted-roots", "worker/render/iso_intersect.cpp",
     "  std::sort(roots, roots + n);\n",
     "",
     "cardano: roots left unsorted, so the first root found in the cell need not be the nearest",
     RENDER_TARGETS, RENDER_TESTS),
    ("grid-leaf-misses-far-layer", "common/minmax_grid.cpp",
     "        const int64_t x1 = lx + 1 == leafDims.x ? dims.x - 1 : x0 + kLeafCells;\n",
     "        const int64_t x1 = lx + 1 == leafDims.x ? dims.x - 1 : x0 + kLeafCells - 1;\n",
     "min/max grid: a leaf's range leaves out its far voxel layer along x (9 voxels per axis -> 8)",
     RENDER_TARGETS, RENDER_TESTS),
    ("leaf-distance-too-far", "worker/render/value_selector.cpp",
     "                best = std::min(best, at(nx, ny, nz) + 1);\n",
     "                best = std::min(best, at(nx, ny, nz) + 2);\n",
     "proximity leaps: the chessboard distance to the nearest active leaf overestimated",
     RENDER_TARGETS, RENDER_TESTS),
    ("block-box-one-short", "worker/render/value_selector.cpp",
     "          bh[a] = std::max(bh[a], off[a] + 1);\n",
     "          bh[a] = std::max(bh[a], off[a]);\n",
     "iso block box: the box of a block's candidate cells is one cell short on each axis",
     RENDER_TARGETS, RENDER_TESTS),
    ("block-bits-offset", "worker/render/iso_tracer.cpp",
     "        candidate = ValueSelector::bitSet(bits, {c.x & 7, c.y & 7, c.z & 7});\n",
     "        candidate = ValueSelector::bitSet(bits, {(c.x + 1) & 7, c.y & 7, c.z & 7});\n",
     "iso block bits: a cell reads its x neighbour's candidate bit",
     RENDER_TARGETS, RENDER_TESTS),
    ("segment-leap-too-far", "worker/render/dda.h",
     "      const int64_t b = r->step[a] > 0 ? std::min(idx[a] + k, hi[a]) : std::max(idx[a] - k + 1, lo[a]);\n",
     "      const int64_t b = r->step[a] > 0 ? std::min(idx[a] + k + 1, hi[a]) : std::max(idx[a] - k, lo[a]);\n",
     "segment iterator: a proximity leap lands one leaf beyond the uninteresting cube",
     RENDER_TARGETS, RENDER_TESTS),
    ("start-bounds-centre-depth", "worker/render/start_bounds.cpp",
     "    tLow = std::max(0.0, zmin);\n",
     "    tLow = std::max(0.0, 0.5 * (zmin + zmax));\n",
     "start bounds: a leaf's depth bound taken at its centre, not its nearest corner (walks start late)",
     RENDER_TARGETS, RENDER_TESTS),
    ("dvr-leaf-flags-low-end", "worker/render/volume_tracer.cpp",
     "tfp->maxOpacity(lo, hi) > 0.0f",
     "tfp->maxOpacity(lo, lo) > 0.0f",
     "dvr leaf flags: a leaf contributes only if the opacity at its minimum does",
     RENDER_TARGETS, RENDER_TESTS),
    ("mip-prunes-ties", "worker/render/volume_tracer.cpp",
     "        if (b == acc.extremum && rc.tEntry + seg.s0 >= acc.depth) {\n",
     "        if (b == acc.extremum) {\n",
     "mip leaf pruning: a leaf that can only tie the extremum is dropped even when it lies in front",
     RENDER_TARGETS, RENDER_TESTS),
    ("dvr-composite-transmittance", "worker/render/sample_kernels.cpp",
     "      trans *= 1.0f - a;\n",
     "      trans *= 1.0f - 0.5f * a;\n",
     "dvr compositing: a sample absorbs half the light it should",
     RENDER_TARGETS, RENDER_TESTS),
    ("kernel-lerp-fused", "worker/render/sample_kernels.cpp",
     "  return hn::Add(a, hn::Mul(hn::Sub(b, a), t));  // a + (b − a)·t, rounded twice like lerpf\n",
     "  return hn::MulAdd(hn::Sub(b, a), t, a);\n",
     "SIMD kernels: the interpolation fused (FMA), so a lane no longer rounds like the scalar formula",
     RENDER_TARGETS, RENDER_TESTS),
    ("packet-no-termination", "worker/render/sample_kernels.cpp",
     "    if (sl.early) done = hn::Or(done, hn::RebindMask(dpi, hn::And(take, hn::Le(trans, ertT))));\n",
     "    (void)ertT;\n",
     "dvr ray streams: lanes never stop at early ray termination",
     RENDER_TARGETS, RENDER_TESTS),
    ("stream-ray-depth-lost", "worker/render/volume_tracer.cpp",
     "      a.depth = sl.depth[i];\n      a.done = a.done || (sl.done >> i & 1);\n",
     "      a.done = a.done || (sl.done >> i & 1);\n",
     "dvr ray streams: a ray's depth of first contribution is not handed back when its lane lets it go",
     RENDER_TARGETS, RENDER_TESTS),
    ("tile-placement-last-row", "common/tile_planes.cpp",
     "  for (int j = 0; j < p.height; ++j) {\n    const size_t row = size_t(y + j)",
     "  for (int j = 0; j + 1 < p.height; ++j) {\n    const size_t row = size_t(y + j)",
     "frame compositing: a tile's last row is not placed in the frame",
     MASTER_TARGETS, MASTER_TESTS),
    ("reissue-on-disconnect-off", "master/frame_scheduler.cpp",
     "    if (Frame* fr = liveFrame(s.frame)) requeued += requeueIfLost(*fr, s.tile) ? 1 : 0;\n",
     "    (void)s;\n",
     "scheduler: the tiles of a worker that disconnects are not re-issued",
     MASTER_TARGETS, MASTER_TESTS),
    ("reissue-on-deadline-off", "master/frame_scheduler.cpp",
     "      if (s.expired || s.issuedAt > cutoff) continue;\n",
     "      continue;\n",
     "scheduler: tiles past their deadline are not re-issued",
     MASTER_TARGETS, MASTER_TESTS),
]


def log(msg):
    print(msg, flush=True)


def run(cmd, cwd, logfile=None, timeout=None):
    with open(logfile, "w") if logfile else open(os.devnull, "w") as out:
        p = subprocess.run(cmd, cwd=cwd, stdout=out, stderr=subprocess.STDOUT, timeout=timeout)
    return p.returncode


def copy_tree(src, dst):
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=src, check=True,
                           stdout=subprocess.PIPE).stdout.decode().split("\0")
    keep = set()
    for f in files:
        if not f or not os.path.isfile(os.path.join(src, f)):
            continue
        keep.add(f)
        s, d = os.path.join(src, f), os.path.join(dst, f)
        os.makedirs(os.path.dirname(d), exist_ok=True)
        # Copy only what changed, so the mutant build directory stays incremental.
        if not os.path.exists(d) or open(s, "rb").read() != open(d, "rb").read():
            shutil.copy2(s, d)
    for dirpath, _, names in os.walk(dst):
        for n in names:
            rel = os.path.relpath(os.path.join(dirpath, n), dst)
            if rel not in keep:
                os.remove(os.path.join(dirpath, n))


def ctest(build, tests, jobs, logfile):
    cmd = ["ctest", "-j", str(jobs), "--timeout", "600", "-L", tests["labels"]]
    if "regex" in tests:
        cmd += ["-R", tests["regex"]]
    if "exclude" in tests:
        cmd += ["-E", tests["exclude"]]
    rc = run(cmd, build, logfile)
    text = open(logfile).read()
    m = re.search(r"(\d+)% tests passed, (\d+) tests failed out of (\d+)", text)
    total = int(m.group(3)) if m else 0
    failed = re.findall(r"^\s*\d+ - (\S+)", text.split("The following tests FAILED:")[-1], re.M) \
        if "The following tests FAILED:" in text else []
    return rc, total, failed


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", default=os.path.join(ROOT, "build-mutants"), help="work folder (default build-mutants/)")
    ap.add_argument("--only", nargs="*", help="run only these mutants")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--skip-baseline", action="store_true", help="do not run the tests on the unmutated copy")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 2)
    a = ap.parse_args()

    mutants = [m for m in MUTANTS if not a.only or m[0] in a.only]
    if a.list:
        for m in MUTANTS:
            log(f"{m[0]:32s} {m[1]}: {m[4]}")
        return 0
    unknown = set(a.only or []) - {m[0] for m in MUTANTS}
    if unknown:
        log(f"mutate: unknown mutant(s): {', '.join(sorted(unknown))} (see --list)")
        return 2

    src, build = os.path.join(a.work, "src"), os.path.join(a.work, "build")
    os.makedirs(src, exist_ok=True)
    log(f"mutate: copying the tree to {src}")
    copy_tree(ROOT, src)
    for name, path, old, new, *_ in mutants:
        text = open(os.path.join(src, path)).read()
        if text.count(old) != 1:
            log(f"mutate: mutant {name}: its original text occurs {text.count(old)} times in {path} (must be once)")
            return 2
    data = os.environ.get("BRICKRAY_DATA_DIR", os.path.normpath(os.path.join(ROOT, "..", "shared", "data")))
    if run(["cmake", "-S", src, "-B", build, "-G", "Ninja", "-DCMAKE_BUILD_TYPE=Release",
            f"-DBRICKRAY_DATA_DIR={data}"], ROOT, os.path.join(a.work, "configure.log")) != 0:
        log(f"mutate: configure failed, see {a.work}/configure.log")
        return 2
    targets = sorted({t for m in mutants for t in m[5]})
    log(f"mutate: building {len(targets)} targets once")
    if run(["cmake", "--build", build, "-j", str(a.jobs), "--target"] + targets, ROOT,
           os.path.join(a.work, "build.log")) != 0:
        log(f"mutate: the unmutated build failed, see {a.work}/build.log")
        return 2
    if not a.skip_baseline:
        for tests in {repr(m[6]): m[6] for m in mutants}.values():
            t0 = time.time()
            rc, total, failed = ctest(build, tests, a.jobs, os.path.join(a.work, "baseline.log"))
            log(f"mutate: baseline {tests}: {total} tests, {len(failed)} failed ({time.time() - t0:.0f} s)")
            if rc != 0 or total == 0:
                log(f"mutate: the unmutated tests do not pass ({', '.join(failed)}); see {a.work}/baseline.log")
                return 2

    rows = []
    for name, path, old, new, what, tgts, tests in mutants:
        f = os.path.join(src, path)
        original = open(f).read()
        t0 = time.time()
        try:
            open(f, "w").write(original.replace(old, new, 1))
            blog = os.path.join(a.work, f"{name}.build.log")
            if run(["cmake", "--build", build, "-j", str(a.jobs), "--target"] + tgts, ROOT, blog) != 0:
                rows.append((name, path, 0, ["(does not build)"], "KILLED (build)", time.time() - t0, what))
                log(f"mutate: {name}: does not build ({blog})")
                continue
            rc, total, failed = ctest(build, tests, a.jobs, os.path.join(a.work, f"{name}.test.log"))
            verdict = "KILLED" if rc != 0 and failed else "SURVIVED"
            rows.append((name, path, total, failed, verdict, time.time() - t0, what))
            log(f"mutate: {name}: {verdict}, {len(failed)} of {total} tests failed ({time.time() - t0:.0f} s)")
        finally:
            open(f, "w").write(original)

    log("")
    log(f"{'mutant':32s} {'file':34s} {'tests':>5s} {'failed':>6s}  verdict   first failing tests")
    for name, path, total, failed, verdict, secs, what in rows:
        shown = ", ".join(failed[:3]) + (f", ... (+{len(failed) - 3})" if len(failed) > 3 else "")
        log(f"{name:32s} {path:34s} {total:5d} {len(failed):6d}  {verdict:8s}  {shown}")
    survived = [r for r in rows if r[4] == "SURVIVED"]
    log(f"\n{len(rows) - len(survived)} of {len(rows)} mutants killed" +
        (f"; SURVIVED: {', '.join(r[0] for r in survived)}" if survived else ""))
    # The last build is of a mutant: rebuild the restored tree so WORK/build is clean.
    run(["cmake", "--build", build, "-j", str(a.jobs), "--target"] + targets, ROOT, os.path.join(a.work, "build.log"))
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())

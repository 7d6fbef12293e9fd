#!/usr/bin/env python3
"""The error-budget check of scripts/bench_study.sh on two studies of one scene:

    python3 scripts/quality_check.py FIT/study.json HELD/study.json psnr:40,depth:0.1

FIT is the study a quality model is fitted on (`brickray study --views 4`), HELD a study of
held-out views of the same knobs (`--views 20 --orbit 21 --first-view 1`). For each target it
makes the choice `brickray render` makes (common/quality_model.cpp: the fastest setting whose
one-sided 95% prediction bound over the fitted views, mean -/+ t*sd*sqrt(1 + 1/n), never
better than the worst fitted view, meets the target), and prints the share of held-out frames
that meet the target with it, and its held-out time against the fastest setting that meets
the target in at least 95% of the held-out frames (the issue asks for >= 95% and <= 1.5x).
"""
import json, math, sys

T95 = [0, 6.314, 2.920, 2.353, 2.132, 2.015, 1.943, 1.895, 1.860, 1.833, 1.812, 1.796, 1.782, 1.771, 1.761, 1.753,
       1.746, 1.740, 1.734, 1.729, 1.725, 1.721, 1.717, 1.714, 1.711, 1.708, 1.706, 1.703, 1.701, 1.699, 1.697]


def num(v):
    return math.inf if v == "inf" else (-math.inf if v == "-inf" else (math.nan if v is None else float(v)))


def bound(values, higher):
    """predictedBound() of common/quality_model.cpp."""
    fin = [v for v in values if math.isfinite(v)]
    if not fin:
        return next((v for v in values if not math.isnan(v)), math.nan)
    best = max(fin) if higher else min(fin)
    v = fin + [best] * (len(values) - len(fin))
    n = len(v)
    mean = sum(v) / n
    worst = min(v) if higher else max(v)
    if n < 2:
        return worst
    sd = math.sqrt(sum((x - mean) ** 2 for x in v) / (n - 1))
    margin = (T95[n - 1] if n - 1 <= 30 else 1.645) * sd * math.sqrt(1 + 1 / n)
    return min(worst, mean - margin) if higher else max(worst, mean + margin)


fit, held = json.load(open(sys.argv[1])), json.load(open(sys.argv[2]))
key = lambda s: json.dumps(s["knobs"], sort_keys=True)
h = {key(s): s for s in held["settings"]}
for t in sys.argv[3].split(","):
    metric, value = t.split(":")
    value = float(value)
    psnr = metric == "psnr"
    per = "psnr" if psnr else "depthP99"
    ok = (lambda v: v >= value) if psnr else (lambda v: v <= value)
    meeting = [s for s in fit["settings"] if ok(bound([num(x) for x in s["perView"][per]], psnr))]
    if not meeting:
        best = max if psnr else min
        closest = best(bound([num(x) for x in s["perView"][per]], psnr) for s in fit["settings"])
        print(f"   target {metric} {value:g}: no setting is predicted to meet it (best prediction {closest:.3g})")
        continue
    chosen = min(meeting, key=lambda s: s["ms"])
    hc = h[key(chosen)]
    views = [num(v) for v in hc["perView"][per]]
    share = sum(ok(v) for v in views) / len(views)
    good = [s for s in held["settings"]
            if sum(ok(num(v)) for v in s["perView"][per]) >= 0.95 * len(s["perView"][per])]
    best = min(good, key=lambda s: s["ms"]) if good else None
    ratio = hc["ms"] / best["ms"] if best else math.nan
    print(f"   target {metric} {value:g}: chose {chosen['label']} ({hc['ms']:.1f} ms on held-out views); "
          f"{100 * share:.0f}% of {len(views)} held-out frames meet it; fastest meeting it in >=95%: "
          f"{best['label'] if best else '-'} ({best['ms'] if best else math.nan:.1f} ms); ratio {ratio:.2f}x")

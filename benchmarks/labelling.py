#!/usr/bin/env python
"""Labelling unlabelled captures, measured on the shared AnimFace takes.

    python benchmarks/labelling.py [--shared ../shared/data] [--seeds 2] [--quick]
                                   [--json benchmarks/results/labelling.json]

Each take is labelled with the other as the template (a labelled take of the same actor and
marker set). The corruption (jaxface.datasets.corrupt): 15 % occlusion in runs of 10-90 frames,
3 wandering ghost tracks and 3 reflections 3-6 mm off a marker in every frame, 0.5 mm noise,
point slots shuffled every frame. Reported: accuracy over the points (ghosts included: a ghost
left out is right), macro F1 over the markers, wrong labels, swaps per minute and frames/s,
against a naive tracker in the same run (given the true labels of frame 0, then a Hungarian
assignment to each marker's last position with a 5 mm gate). Then single frames 0.5 s apart,
each turned up to 30 deg and moved up to 50 mm (``--independent``). And the wall time of
``jaxface label`` (on every core, and with ``--workers 1``) against ``jaxface convert`` of the
same file, start-up included (median of 5, the commands alternating).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy.optimize import linear_sum_assignment

import jaxface
from jaxface.capture.label import build_template, label_take
from jaxface.datasets.corrupt import corrupt, label_scores
from jaxface.io import save_take

ROOT = pathlib.Path(__file__).resolve().parents[1]


def naive_tracker(raw, truth, gate_mm=5.0):
    """Frame 0's true labels, then each marker takes the nearest point to its last position
    (one-to-one, within the gate); a marker lost keeps its last position."""
    X = raw.markers.astype(np.float64)
    T, P, _ = X.shape
    M = int(truth.max()) + 1
    src = np.full((T, M), -1)
    last = np.full((M, 3), np.nan)
    for p in np.flatnonzero(truth[0] >= 0):
        src[0, truth[0, p]] = p
        last[truth[0, p]] = X[0, p]
    for f in range(1, T):
        ok = np.flatnonzero(np.isfinite(X[f]).all(1))
        have = np.flatnonzero(np.isfinite(last).all(1))
        if not len(ok) or not len(have):
            continue
        D = np.linalg.norm(last[have][:, None] - X[f, ok][None], axis=2)
        C = np.where(D < gate_mm, D, 1e6)
        r, c = linear_sum_assignment(C)
        good = C[r, c] < gate_mm
        src[f, have[r[good]]] = ok[c[good]]
        last[have[r[good]]] = X[f, ok[c[good]]]
    return src


def _row(label, s, fps_=None):
    return {"method": label, **s, **({"frames_per_s": fps_} if fps_ else {})}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--json", default="benchmarks/results/labelling.json")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="600 frames, one seed, no CLI timing")
    a = ap.parse_args(argv)
    anim = pathlib.Path(a.shared) / "animface"
    paths = sorted(anim.glob("*.trc"))
    if len(paths) < 2:
        print("labelling: needs two takes of one actor in ../shared/data/animface", file=sys.stderr)
        return 2
    takes = {p.stem: jaxface.load_take(p) for p in paths}
    names = next(iter(takes.values())).names
    takes = {k: v.select(names) for k, v in takes.items()}
    if a.quick:
        takes = {k: v.frames(0, 600) for k, v in takes.items()}
    rows, single, timing = [], [], []
    for name, take in takes.items():
        others = [v for k, v in takes.items() if k != name]
        template = build_template(others[0])
        for seed in range(1 if a.quick else a.seeds):
            raw, truth = corrupt(take, seed=seed)
            t0 = time.perf_counter()
            _, rep = label_take(raw, template)
            dt = time.perf_counter() - t0
            rows.append({"take": name, "seed": seed, **_row(
                "jaxface label", label_scores(rep["source"], truth, raw.fps), take.n_frames / dt)})
            _, rep = label_take(raw, template, keep_uncertain=True)
            rows.append({"take": name, "seed": seed, **_row(
                "jaxface label --keep-uncertain", label_scores(rep["source"], truth, raw.fps))})
            t0 = time.perf_counter()
            src = naive_tracker(raw, truth)
            dt = time.perf_counter() - t0
            rows.append({"take": name, "seed": seed, **_row(
                "naive tracker (true frame 0)", label_scores(src, truth, raw.fps),
                take.n_frames / dt)})
        step = int(round(take.fps / 2))  # single frames 0.5 s apart, turned and moved
        frames = take.frames(0, None, step)
        raw, truth = corrupt(frames, seed=7, turn_deg=30.0, move_mm=50.0,
                             per_frame_pose=True, run_frames=(1, 1))
        _, rep = label_take(raw, template, independent=True)
        single.append({"take": name, "frames": frames.n_frames,
                       **label_scores(rep["source"], truth, raw.fps)})
        if not a.quick:
            with tempfile.TemporaryDirectory() as tmp:
                raw, _ = corrupt(take, seed=0)
                rp, tp = os.path.join(tmp, "raw.c3d"), os.path.join(tmp, "template.trc")
                save_take(rp, raw)
                save_take(tp, others[0])
                def once(cmd, exe=(sys.executable, "-m", "jaxface.cli")):
                    t0 = time.perf_counter()
                    subprocess.run([*exe, *cmd], check=True, capture_output=True)
                    return time.perf_counter() - t0

                # the two commands alternate, so that the machine's load changes both alike
                lab = ["label", rp, "--template", tp, "-o", os.path.join(tmp, "l.trc")]
                runs = [(once(lab), once([*lab, "--workers", "1"]),
                         once(["convert", rp, os.path.join(tmp, "c.trc")])) for _ in range(5)]
                lab, one, conv = (float(np.median(x)) for x in zip(*runs, strict=True))
                timing.append({"take": name, "frames": take.n_frames, "label_s": lab,
                               "label_one_worker_s": one, "convert_s": conv,
                               "ratio": lab / conv, "ratio_one_worker": one / conv,
                               "cores": os.cpu_count()})
    print("### The take setting (15 % occlusion in runs, ~6 ghosts a frame, 0.5 mm noise)\n")
    print("| take | seed | method | accuracy | macro F1 | wrong labels | ghosts labelled | "
          "swaps / min | frames/s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        fs = f"{r['frames_per_s']:,.0f}" if "frames_per_s" in r else ""
        print(f"| {r['take']} | {r['seed']} | {r['method']} | {r['accuracy']:.4f} | "
              f"{r['macro_f1']:.4f} | {r['wrong_labels']} ({100 * r['wrong_fraction']:.2f} %) | "
              f"{r['ghosts_labelled']} | {r['swaps_per_min']:.1f} | {fs} |")
    print("\n### Single frames 0.5 s apart, turned up to 30 deg, moved up to 50 mm\n")
    print("| take | frames | accuracy | macro F1 | wrong labels |")
    print("|---|---|---|---|---|")
    for r in single:
        print(f"| {r['take']} | {r['frames']} | {r['accuracy']:.4f} | {r['macro_f1']:.4f} | "
              f"{r['wrong_labels']} |")
    if timing:
        print(f"\n### Wall time, start-up included (median of 5, alternating; "
              f"{os.cpu_count()} cores)\n")
        print("| take | frames | jaxface label (s) | label --workers 1 (s) | "
              "jaxface convert (s) | ratio | ratio, one worker |")
        print("|---|---|---|---|---|---|---|")
        for r in timing:
            print(f"| {r['take']} | {r['frames']} | {r['label_s']:.2f} | "
                  f"{r['label_one_worker_s']:.2f} | {r['convert_s']:.2f} | {r['ratio']:.2f} | "
                  f"{r['ratio_one_worker']:.2f} |")
    os.makedirs(os.path.dirname(a.json) or ".", exist_ok=True)
    with open(a.json, "w") as fh:
        json.dump({"take": rows, "single": single, "timing": timing}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python
"""What ``method="surface"`` costs against plain RBF: operator build and apply, in one run.

    python benchmarks/experiments/surface_cost.py [--sizes 11000,25000] [--frames 3600]
                                      [--json benchmarks/results/surface_cost.json]

For each size (procedural face, M = 60 markers, the same scene as benchmarks/throughput.py):
the operator build time of ``rbf`` and ``surface`` (the default thin plate in tension and the
pure biharmonic energy; medians of 3 builds), and the apply of a T-frame take through each,
timed in pairs against ``rbf`` (the median of the per-pair ratios; the VM's speed drifts):
``reconstruct(take, out=)`` into one array, and ``reconstruct_device`` into a donated buffer.
Both methods are one dense (V, M) operator, so the apply ratio should be 1. The first call
(compile + run) is reported separately; the methods share one compiled function per shape, so
only the first method of a size pays the compile. Prints markdown, writes JSON.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
import warnings

import numpy as np

import jaxface

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # benchmarks/
from throughput import paired, scene  # noqa: E402

METHODS = {"rbf": dict(method="rbf"), "surface": dict(method="surface"),
           "surface biharmonic": dict(method="surface", tension_mm=None)}


def bench(V_target, T):
    mesh, rig, take = scene(V_target, T)
    recs, build = {}, {}
    for label, kw in METHODS.items():
        ts = []
        for _ in range(3):
            t = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                recs[label] = jaxface.Reconstructor(mesh, rig, **kw)
            ts.append(time.perf_counter() - t)
        build[label] = float(np.median(ts))
    out = np.empty((T, mesh.n_vertices, 3), np.float32)
    compile_s, apply_out, apply_dev = {}, {}, {}
    bufs = {}
    for label, rec in recs.items():
        t = time.perf_counter()
        rec.reconstruct(take, out=out)
        bufs[label] = rec.reconstruct_device(take)
        bufs[label].block_until_ready()
        compile_s[label] = time.perf_counter() - t

    def dev(label):
        def run():
            bufs[label] = recs[label].reconstruct_device(take, bufs[label])
            bufs[label].block_until_ready()
        return run

    base_out = lambda: recs["rbf"].reconstruct(take, out=out)  # noqa: E731
    for label, rec in recs.items():
        if label == "rbf":
            continue
        apply_out[label] = paired(base_out, lambda rec=rec: rec.reconstruct(take, out=out))
        apply_dev[label] = paired(dev("rbf"), dev(label))
    t = time.perf_counter()
    recs["rbf"].reconstruct(take, out=out)
    rbf_s = time.perf_counter() - t
    return {"V": mesh.n_vertices, "M": rig.n_markers, "T": T, "build_s": build,
            "first_call_s": compile_s, "rbf_apply_s": rbf_s,
            "apply_ratio_out": apply_out, "apply_ratio_device": apply_dev,
            "native": recs["rbf"].native}


def sizes(text):
    try:
        out = [int(v) for v in text.split(",")]
    except ValueError:
        out = []
    if not out or min(out) < 100:
        raise argparse.ArgumentTypeError(f"expected vertex counts >= 100 like 11000,25000, "
                                         f"got {text!r}")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=sizes, default="11000,25000",
                    help="comma-separated vertex counts")
    ap.add_argument("--frames", type=int, default=3600)
    ap.add_argument("--json", default="benchmarks/results/surface_cost.json")
    a = ap.parse_args(argv)
    rows = [bench(v, a.frames) for v in a.sizes]
    print(f"\nsurface vs rbf, M = 60, T = {a.frames} (apply: "
          f"{'native kernel' if rows[0]['native'] else 'XLA'}); build: medians of 3; apply: "
          "median of 7 paired ratios against rbf (1.00 = the same speed)\n")
    print("| V | build rbf s | build surface s | build surface biharmonic s | rbf apply s | "
          "surface / rbf apply (out=) | surface / rbf apply (device buffer) | "
          "biharmonic / rbf apply (out=) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        b = r["build_s"]
        print(f"| {r['V']} | {b['rbf']:.2f} | {b['surface']:.2f} | {b['surface biharmonic']:.2f} "
              f"| {r['rbf_apply_s']:.3f} | {r['apply_ratio_out']['surface']:.2f} | "
              f"{r['apply_ratio_device']['surface']:.2f} | "
              f"{r['apply_ratio_out']['surface biharmonic']:.2f} |")
    print("\nfirst call (compile + run) s: " + "; ".join(
        f"V={r['V']}: " + ", ".join(f"{k} {v:.2f}" for k, v in r["first_call_s"].items())
        for r in rows))
    if a.json:
        p = pathlib.Path(a.json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

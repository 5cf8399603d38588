#!/usr/bin/env python
"""Apply and HDF5-streaming throughput of two checkouts of jaxface, measured in alternating
pairs on this machine (a change must not slow the apply down).

    python benchmarks/paired_versions.py OLD_CHECKOUT [NEW_CHECKOUT] [--pairs 3]
        [--json benchmarks/results/paired_versions.json]

Each measurement runs in a fresh child process importing jaxface from the checkout: a
procedural face of V vertices, M = 60 markers, T = 3,600 frames with 2 % of the samples
missing; (d) ``Reconstructor.reconstruct`` into a reused ``out=`` array, (e) streamed to HDF5
(``reconstruct_to_h5``, after ``os.sync()``). Medians over repeats inside a child; ratios are
medians of the per-pair ratios new / old (> 1: the new checkout is slower). Compile and build
time are excluded (one warm-up call).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, os, sys, tempfile, time
sys.path.insert(0, sys.argv[1])
import numpy as np
import jaxface
V, T = int(sys.argv[2]), int(sys.argv[3])
from jaxface.synth import procedural_face, procedural_rig
mesh = procedural_face(0.3 * np.sqrt(3054 / V))  # the meshes of benchmarks/throughput.py
rig = procedural_rig(mesh)
rng = np.random.default_rng(0)
cp = rig.control_points(mesh.vertices)
t = np.arange(T)[:, None, None] / 60.0
M = rig.n_markers
disp = 0.3 * np.sin(2 * np.pi * rng.uniform(0.2, 2.0, (1, M, 3)) * t
                    + rng.uniform(0, 2 * np.pi, (1, M, 3)))
disp[0] = 0
m = jaxface.synth.to_capture((cp[None] + disp).reshape(-1, 3)).reshape(T, M, 3)
m[rng.random(m.shape[:2]) < 0.02] = np.nan  # 2 % gaps
m[0] = jaxface.synth.to_capture(cp)
take = jaxface.Take(m.astype(np.float32), rig.marker_names, 60.0, "mm")
rec = jaxface.Reconstructor(mesh, rig, method="rbf")
out = np.empty((T, mesh.n_vertices, 3), np.float32)
rec.reconstruct(take, out=out)  # compile
d = []
for _ in range(5):
    t0 = time.perf_counter(); rec.reconstruct(take, out=out); d.append(time.perf_counter() - t0)
e = []
with tempfile.TemporaryDirectory(dir=sys.argv[4]) as tmp:
    for i in range(3):
        p = os.path.join(tmp, f"o{i}.h5")
        os.sync()
        t0 = time.perf_counter(); rec.reconstruct_to_h5(take, p, progress=False)
        e.append(time.perf_counter() - t0)
        os.remove(p)
print(json.dumps({"V": mesh.n_vertices, "T": T, "apply_s": float(np.median(d)),
                  "stream_s": float(np.median(e))}))
"""


def run(checkout, V, T, tmp):
    p = subprocess.run([sys.executable, "-c", CHILD, os.path.abspath(checkout), str(V), str(T),
                        tmp], capture_output=True, text=True, check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new", nargs="?", default=os.path.dirname(os.path.dirname(
        os.path.abspath(__file__))))
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--T", type=int, default=3600)
    ap.add_argument("--V", type=int, nargs="+", default=[5000, 25000])
    ap.add_argument("--json", default="benchmarks/results/paired_versions.json")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(dir=os.environ.get("JAXFACE_BENCH_TMP")) as tmp:
        pairs = []
        for i in range(a.pairs):
            order = [("old", a.old), ("new", a.new)] if i % 2 == 0 else \
                [("new", a.new), ("old", a.old)]
            pairs.append({V: {k: run(path, V, a.T, tmp) for k, path in order}
                          for V in a.V})
        import statistics

        for V in a.V:
            for key in ("apply_s", "stream_s"):
                ps = [p[V] for p in pairs]
                ratios = [p["new"][key] / p["old"][key] for p in ps]
                rows.append({"what": key, "V": ps[0]["new"]["V"], "T": a.T,
                             "old_s": statistics.median(p["old"][key] for p in ps),
                             "new_s": statistics.median(p["new"][key] for p in ps),
                             "new_over_old_paired": statistics.median(ratios)})
    print("| measure | V | T | old (s) | new (s) | new / old (median of pairs) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['what']} | {r['V']} | {r['T']} | {r['old_s']:.3f} | {r['new_s']:.3f} | "
              f"{r['new_over_old_paired']:.3f} |")
    os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
    with open(a.json, "w") as fh:
        json.dump({"old": os.path.abspath(a.old), "new": os.path.abspath(a.new),
                   "pairs": a.pairs, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())

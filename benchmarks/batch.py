#!/usr/bin/env python
"""Capture-day batch throughput: 1 worker vs the local process pool vs a Dask LocalCluster.

    python benchmarks/batch.py [--takes 50] [--minutes 1,3] [--vertices 10000] [--workers 2]
                               [--json benchmarks/results/batch.json]

Generates N synthetic takes (lengths uniform in the minute range, 60 fps, 60 markers, stored as
jaxface HDF5 takes) for the procedural face at about V vertices, then runs the same manifest
three ways (each into a fresh output folder, deleted afterwards to bound disk use), and finally
kills a pool run half-way and times the resume. Prints a markdown table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np


def make_day(folder, n_takes, minutes, V, seed=0):
    import jaxface
    from jaxface.datasets.synth import procedural_face, procedural_rig, to_capture
    from jaxface.face.mesh import save_obj
    from jaxface.io.h5 import write_take

    mesh = procedural_face(0.3 * np.sqrt(3054 / V))
    rig = procedural_rig(mesh)
    save_obj(os.path.join(folder, "face.obj"), mesh.vertices, mesh.faces)
    with open(os.path.join(folder, "rig.json"), "w") as fh:
        json.dump(rig.to_dict(), fh)
    os.makedirs(os.path.join(folder, "takes"), exist_ok=True)
    rng = np.random.default_rng(seed)
    cp = rig.control_points(mesh.vertices)
    frames = 0
    for i in range(n_takes):
        T = int(rng.uniform(*minutes) * 60 * 60)
        t = np.arange(T)[:, None, None] / 60.0
        ph = rng.uniform(0, 2 * np.pi, (1, rig.n_markers, 3))
        fr = rng.uniform(0.2, 2.0, (1, rig.n_markers, 3))
        disp = 0.3 * np.sin(2 * np.pi * fr * t + ph)
        disp[0] = 0
        m = to_capture((cp[None] + disp).reshape(-1, 3)).reshape(T, rig.n_markers, 3)
        write_take(os.path.join(folder, "takes", f"take{i:03d}.h5"),
                   jaxface.Take(m.astype(np.float32), rig.marker_names, 60.0, "mm"))
        frames += T
    with open(os.path.join(folder, "day.toml"), "w") as fh:
        fh.write('mesh = "face.obj"\nrig = "rig.json"\nmethod = "rbf"\n'
                 'takes = ["takes/*.h5"]\n[params]\nkernel = "linear"\n')
    return mesh.n_vertices, frames


def timed(fn):
    t = time.perf_counter()
    r = fn()
    return time.perf_counter() - t, r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--takes", type=int, default=50)
    ap.add_argument("--minutes", default="1,3")
    ap.add_argument("--vertices", type=int, default=10000)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--json", default="benchmarks/results/batch.json")
    ap.add_argument("--tmp", default=os.environ.get("JAXFACE_BENCH_TMP"))
    a = ap.parse_args(argv)
    from jaxface.batch.runner import run_batch

    minutes = tuple(float(x) for x in a.minutes.split(","))
    rows = []
    with tempfile.TemporaryDirectory(dir=a.tmp) as tmp:
        V, frames = make_day(tmp, a.takes, minutes, a.vertices)
        man = os.path.join(tmp, "day.toml")
        gb = frames * V * 12 / 1e9
        print(f"{a.takes} takes, {frames:,} frames, V={V}, output {gb:.1f} GB per run",
              file=sys.stderr)
        run_batch(man, os.path.join(tmp, "warm"), workers=1, progress=False)  # build cache
        shutil.rmtree(os.path.join(tmp, "warm"))
        for label, kw in [("1 worker", {"workers": 1}),
                          (f"process pool x{a.workers}", {"workers": a.workers}),
                          (f"dask LocalCluster x{a.workers}", {"dask": True})]:
            out = os.path.join(tmp, "out")
            if kw.get("dask"):
                from dask.distributed import LocalCluster

                with LocalCluster(n_workers=a.workers, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cl:
                    wall, s = timed(lambda cl=cl, out=out: run_batch(man, out, cluster=cl,
                                                            progress=False))
            else:
                wall, s = timed(lambda kw=kw, out=out: run_batch(man, out, progress=False,
                                                                 **kw))
            rows.append({"mode": label, "wall_s": wall, "takes": s["done"],
                         "failed": s["failed"], "frames": s["frames"],
                         "takes_per_min": 60 * s["done"] / wall,
                         "frames_per_s": s["frames"] / wall})
            print(f"  {label}: {wall:.1f} s", file=sys.stderr)
            shutil.rmtree(out)
        # kill a pool run half-way, then resume
        out = os.path.join(tmp, "out")
        cmd = [sys.executable, "-m", "jaxface.cli", "batch", man, "-o", out, "--workers",
               str(a.workers), "--no-progress"]
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < 3600:
            n = len([f for f in os.listdir(out) if f.endswith(".h5")]) if os.path.isdir(
                out) else 0
            if n >= a.takes // 2 or p.poll() is not None:
                break
            time.sleep(0.2)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        killed_at = len([f for f in os.listdir(out) if f.endswith(".h5")])
        partial = len([f for f in os.listdir(out) if ".partial" in f])
        wall, s = timed(lambda: run_batch(man, out, workers=a.workers, progress=False))
        rows.append({"mode": f"resume after kill ({killed_at} done, {partial} partial)",
                     "wall_s": wall, "takes": s["done"], "skipped": s["skipped"],
                     "failed": s["failed"], "frames": s["frames"],
                     "takes_per_min": 60 * s["done"] / wall, "frames_per_s": s["frames"] / wall})
        shutil.rmtree(out)
    print(f"\n{a.takes} synthetic takes of {minutes[0]:g}-{minutes[1]:g} min "
          f"({frames:,} frames), V = {V}, M = 60, {os.cpu_count()} CPUs\n")
    print("| mode | wall (s) | takes done | takes/min | frames/s | vs 1 worker |")
    print("|---|---|---|---|---|---|")
    base = rows[0]["wall_s"]
    for r in rows:
        print(f"| {r['mode']} | {r['wall_s']:.1f} | {r['takes']} | {r['takes_per_min']:.1f} | "
              f"{r['frames_per_s']:,.0f} | {base / r['wall_s']:.2f}x |")
    os.makedirs(os.path.dirname(a.json) or ".", exist_ok=True)
    with open(a.json, "w") as fh:
        json.dump({"takes": a.takes, "minutes": minutes, "vertices": V, "frames": frames,
                   "rows": rows}, fh, indent=1)
    print(f"\nwrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

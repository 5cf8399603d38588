"""Sizes and times of every export format for a 3,600-frame take on the ICT face.

The take: the AnimFace JawMoCap markers (1,590 frames at 60 Hz, 41 markers) played forward,
backward and forward again up to 3,600 frames (60 s), reconstructed with ``--method surface
--stabilize auto`` on the full ICT-FaceKit mesh (11,248 vertices, cm). Every format of
``jaxface export`` is written from the result file (median of ``--repeat`` runs, each a
fresh write after os.sync) and its size on disk reported beside the result's own. Prints a
markdown table and writes JSON (default benchmarks/results/exports.json). Needs
../shared/data (or $JAXFACE_SHARED/data); usd-core for the USD row.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)


def size_of(path: str) -> int:
    if os.path.isdir(path):
        return sum(os.path.getsize(os.path.join(path, n)) for n in os.listdir(path))
    extra = os.path.splitext(path)[0] + ".bin" if path.endswith(".gltf") else None
    return os.path.getsize(path) + (os.path.getsize(extra) if extra else 0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=3600)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", default=os.path.join(HERE, "results", "exports.json"))
    a = ap.parse_args(argv)
    from startup import shared

    import jaxface
    from jaxface.cli import main as cli
    from jaxface.io.export import export
    from jaxface.io.trc import write_trc

    data = shared()
    work = tempfile.mkdtemp(prefix="jaxface-exports-")
    take = jaxface.load_take(os.path.join(data, "animface", "JawMoCap.trc"))
    idx = np.concatenate([np.arange(take.n_frames), np.arange(take.n_frames)[::-1]])
    idx = np.resize(idx, a.frames)
    long = jaxface.Take(take.markers[idx], take.names, take.fps, take.units)
    write_trc(os.path.join(work, "long.trc"), long)
    mesh = os.path.join(data, "ict", "ict_face_neutral.obj")
    rig = os.path.join(work, "rig.json")
    assert cli(["rig", "fit", "--mesh", mesh, "--take", os.path.join(work, "long.trc"),
                "--landmarks", os.path.join(ROOT, "docs", "examples", "animface_landmarks.json"),
                "-o", rig]) == 0
    result = os.path.join(work, "long.h5")
    t = time.perf_counter()
    assert cli(["reconstruct", os.path.join(work, "long.trc"), "--mesh", mesh, "--rig", rig,
                "-o", result, "--method", "surface", "--stabilize", "auto",
                "--no-progress"]) == 0
    recon_s = time.perf_counter() - t
    with jaxface.open_result(result) as r:
        T, V = r.vertices.shape[:2]
    targets = [("pc2", "t.pc2"), ("mdd", "t.mdd"), ("gltf", "t.glb"), ("gltf", "t.gltf"),
               ("usd", "t.usd"), ("usd", "t.usda"), ("obj-mesh", "t.obj"), ("obj", "objs"),
               ("vtk", "vtks")]
    rows = []
    for fmt, name in targets:
        if fmt == "usd":
            try:
                import pxr  # noqa: F401
            except ImportError:
                rows.append({"format": fmt, "file": name, "skipped": "usd-core not installed"})
                continue
        times, info = [], {}
        for _ in range(a.repeat):
            out = os.path.join(work, name)
            if os.path.isdir(out):
                shutil.rmtree(out)
            os.sync()
            t = time.perf_counter()
            info = export(result, fmt, out)
            times.append(time.perf_counter() - t)
        rows.append({"format": fmt, "file": name, "seconds": float(np.median(times)),
                     "bytes": size_of(os.path.join(work, name)),
                     **{k: info[k] for k in ("targets", "max_abs_error") if k in info}})
    h5_bytes = os.path.getsize(result)
    print(f"{T} frames x {V} vertices (JawMoCap looped, surface, stabilised); reconstruct "
          f"{recon_s:.1f} s; result file {h5_bytes / 1e6:.0f} MB; medians of {a.repeat}\n")
    print("| format | file | export (s) | size (MB) | size / result | note |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        if "skipped" in r:
            print(f"| {r['format']} | {r['file']} | — | — | — | {r['skipped']} |")
            continue
        note = (f"{r['targets']} morph targets, max error {r['max_abs_error']:.1e} cm"
                if "targets" in r else "")
        print(f"| {r['format']} | {r['file']} | {r['seconds']:.2f} | {r['bytes'] / 1e6:.1f} | "
              f"{r['bytes'] / h5_bytes:.2f} | {note} |")
    os.makedirs(os.path.dirname(a.json), exist_ok=True)
    with open(a.json, "w") as fh:
        json.dump({"frames": T, "vertices": V, "result_bytes": h5_bytes,
                   "reconstruct_s": recon_s, "rows": rows}, fh, indent=1)
    print(f"\nwrote {a.json}")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

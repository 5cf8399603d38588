#!/usr/bin/env python
"""The real AnimFace takes on the ICT face, end to end, with leave-one-marker-out error.

    python benchmarks/real_takes.py [--shared ../shared/data] [--out benchmarks/results]
                                    [--methods rbf,surface] [--quick]

For JawMoCap and CheeksMoCap (41 markers, 60 Hz, mm, head not stabilised): rig fit from the
landmarks in docs/examples/animface_landmarks.json, automatic head stabilisation, then for each
method and each marker in turn a reconstruction without that marker, and the distance between the
marker's true position (stabilised, mapped to mesh space by the cross map of all markers) and the
reconstructed surface point where the rig anchors it; per marker and mean, in mm. Then the same
after dropping 10 % and 30 % of the samples at random, and whole markers for 1 s stretches.
Writes a PNG strip and an MP4 of the JawMoCap reconstruction and a JSON of all numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time
import warnings

import numpy as np

import jaxface
from jaxface.rigfit import fit_rig
from jaxface.stabilize import auto_stabilizers, stabilize

ROOT = pathlib.Path(__file__).resolve().parents[1]

REGIONS = {
    "lower_lip": {"markers": ["Mouth_Down", "Mouth_DownL", "Mouth_DownR", "Mouth_Lend",
                              "Mouth_Rend", "Chin", "Chin_L1", "Chin_R1"],
                  "around": ["Mouth_Down", "Mouth_DownL", "Mouth_DownR"]},
    "left_eye": {"markers": "all", "around": ["Leye_Up", "Leye_Down", "Leye_Inside",
                                              "Leye_Outside"]},
    "right_eye": {"markers": "all", "around": ["Reye_Up", "Reye_Down", "Reye_Inside",
                                               "Reye_Outside"]},
    "upper_face": {"markers": "all"},
}


def loo(mesh, rig, take, kw, truth_take=None):
    """Per-marker leave-one-out distance (mm) between true and reconstructed marker points."""
    full = jaxface.Reconstructor(mesh, rig, **kw)
    pt = full.prepare(truth_take or take)
    sys_, coef = pt.cross
    A = pt.markers.astype(np.float64)
    T, M, _ = A.shape
    true_mesh = sys_.evaluate(A.reshape(-1, 3), coef).reshape(T, M, 3)
    out = {}
    for m, name in enumerate(rig.marker_names):
        keep = [n for n in rig.marker_names if n != name]
        sub = rig.subset(keep)
        if rig.regions:
            spec = {}
            for rn, r in rig.regions.items():
                r = dict(r)
                for key in ("markers", "around"):
                    if isinstance(r.get(key), list):
                        r[key] = [x for x in r[key] if x != name]
                spec[rn] = r
            sub = jaxface.Rig(sub.marker_names, sub.marker_vertices, sub.marker_weights,
                              units=sub.units, regions=spec)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rec = jaxface.Reconstructor(mesh, sub, **kw)
            P = rec.reconstruct(take)
        idx, w = rig.marker_vertices[m], rig.marker_weights[m]
        pos = np.einsum("k,tkd->td", w, P[:, idx].astype(np.float64))
        ok = ~np.isnan(true_mesh[:, m]).any(1)
        out[name] = float(np.linalg.norm(pos[ok] - true_mesh[ok, m], axis=1).mean() * 10.0)
    return out


def drop(take, frac, seed, stretch_s=None):
    rng = np.random.default_rng(seed)
    m = take.markers.copy()
    if stretch_s is None:
        gone = rng.uniform(size=m.shape[:2]) < frac
    else:
        gone = np.zeros(m.shape[:2], bool)
        n = int(stretch_s * take.fps)
        for j in range(m.shape[1]):
            for _ in range(3):  # three 1 s stretches per marker
                s = rng.integers(1, max(2, m.shape[0] - n))
                gone[s : s + n, j] = True
    gone[0] = False
    m[gone] = np.nan
    return jaxface.Take(m, take.names, take.fps, take.units, take.meta)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--methods", default="rbf,regions,onering,surface")
    ap.add_argument("--quick", action="store_true", help="JawMoCap only, no gap conditions")
    ap.add_argument("--pictures", default=None, metavar="DIR",
                    help="where the JawMoCap pictures go (default: --out)")
    ap.add_argument("--pictures-only", action="store_true",
                    help="only the pictures (no leave-one-marker-out runs)")
    a = ap.parse_args(argv)
    if a.pictures_only:
        a.quick, a.methods = True, ""
    shared = pathlib.Path(a.shared)
    npz = shared / "ict" / "ict_face.npz"
    if not npz.exists() or not (shared / "animface" / "JawMoCap.trc").exists():
        print("real_takes: ../shared/data (ict, animface) not found", file=sys.stderr)
        return 2
    os.makedirs(a.out, exist_ok=True)
    d = np.load(npz)
    nv, nf = int(d["face_region_nverts"]), int(d["face_region_nfaces"])
    mesh = jaxface.Mesh(d["neutral"][:nv], d["faces"][:nf])
    lm = json.loads((ROOT / "docs" / "examples" / "animface_landmarks.json").read_text())
    methods = {"rbf": {}, "regions": {"method": "regions"},
               "onering": {"method": "onering"}, "surface": {"method": "surface"}}
    methods = {k: v for k, v in methods.items() if k in a.methods.split(",")}
    results = {}
    for take_name in ["JawMoCap"] + ([] if a.quick else ["CheeksMoCap"]):
        take = jaxface.load_take(shared / "animface" / f"{take_name}.trc")
        rig, rep = fit_rig(mesh, take, lm["markers"])
        rig = jaxface.Rig(rig.marker_names, rig.marker_vertices, rig.marker_weights,
                          units="cm", regions=REGIONS)
        st_names = auto_stabilizers(take)
        st = stabilize(take, st_names)
        c = take.markers.astype(np.float64).mean(1)
        cs = st.take.markers.astype(np.float64).mean(1)
        motion = float(np.linalg.norm(c - c[0], axis=1).max())
        res = {"rig_fit": {k: rep[k] for k in ("scale", "mean_distance_mm", "max_distance_mm",
                                                "suspects")},
               "stabilizers": st_names, "stab_rms_mm": float(np.nanmean(st.rms)),
               "head_motion_centroid_mm": motion,
               "centroid_motion_after_mm": float(np.linalg.norm(cs - cs[0], axis=1).max()),
               "methods": {}}
        conds = {"clean": st.take}
        if not a.quick:
            conds["drop 10%"] = drop(st.take, 0.10, 1)
            conds["drop 30%"] = drop(st.take, 0.30, 2)
            conds["1 s stretches"] = drop(st.take, 0.0, 3, stretch_s=1.0)
        for mname, kw in methods.items():
            res["methods"][mname] = {}
            for cname, t in conds.items():
                if cname != "clean" and mname in ("regions", "onering"):
                    continue
                t0 = time.perf_counter()
                per = loo(mesh, rig, t, kw, truth_take=st.take)
                mean = float(np.mean(list(per.values())))
                res["methods"][mname][cname] = {"mean_mm": mean, "per_marker_mm": per,
                                                "seconds": time.perf_counter() - t0}
                print(f"  {take_name} {mname:8s} {cname:14s} LOO mean {mean:.2f} mm "
                      f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
        results[take_name] = res
        if take_name == "JawMoCap":
            pictures(mesh, rig, st, a.pictures or a.out)
    with open(os.path.join(a.out, "real_takes.json"), "w") as fh:
        json.dump(results, fh, indent=1)
    print("| take | stabilisers | head motion (mm) | rig fit mean / max (mm) | method | "
          "condition | LOO mean (mm) |")
    print("|---|---|---|---|---|---|---|")
    for tn, r in results.items():
        for mn, conds in r["methods"].items():
            for cn, v in conds.items():
                print(f"| {tn} | {', '.join(r['stabilizers'])} | "
                      f"{r['head_motion_centroid_mm']:.1f} | "
                      f"{r['rig_fit']['mean_distance_mm']:.2f} / "
                      f"{r['rig_fit']['max_distance_mm']:.2f} | {mn} | {cn} | "
                      f"{v['mean_mm']:.2f} |")
    return 0


def pictures(mesh, rig, st, out):
    """The README's pictures: the take's motion peaks with displacement maps and markers, a
    movie, and a screenshot of the take's HTML report (Debian's chromium, where installed)."""
    import shutil
    import subprocess
    import tempfile

    from jaxface.render import render_result
    from jaxface.report import build_report

    with tempfile.TemporaryDirectory() as tmp:
        res = os.path.join(tmp, "JawMoCap.h5")
        jaxface.Reconstructor(mesh, rig).reconstruct_to_h5(st.take, res, head=st,
                                                           progress=False)
        render_result(res, os.path.join(out, "jawmocap_strip.png"), markers=True,
                      size=(480, 540), progress=False, peaks=4, labels=False)
        try:
            render_result(res, os.path.join(out, "jawmocap.mp4"), "0::4", size=(384, 432),
                          progress=False)
        except Exception as exc:  # noqa: BLE001 - ffmpeg may be missing
            print(f"  mp4 skipped: {exc}", file=sys.stderr)
        page = os.path.join(tmp, "JawMoCap.html")
        build_report(res, page, title="JawMoCap")
        chromium = shutil.which("chromium")
        if chromium:
            subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu",
                            "--disable-background-networking", "--disable-component-update",
                            "--disable-sync", "--no-first-run", "--hide-scrollbars",
                            f"--user-data-dir={os.path.join(tmp, 'profile')}",
                            "--window-size=1100,2600",
                            f"--screenshot={os.path.join(out, 'report.png')}",
                            "file://" + page], capture_output=True, timeout=120)


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python
"""The real AnimFace takes on the ICT face, end to end, with leave-one-marker-out error.

    python benchmarks/real_takes.py [--shared ../shared/data] [--out benchmarks/results]
                                    [--methods rbf,surface] [--quick] [--takes PATH ...]

For JawMoCap and CheeksMoCap (41 markers, 60 Hz, mm, head not stabilised): rig fit from the
landmarks in docs/examples/animface_landmarks.json, automatic head stabilisation, then for each
method and each marker in turn a reconstruction without that marker, and the distance between the
marker's true position (stabilised, mapped to mesh space by the cross map of all markers) and the
reconstructed surface point where the rig anchors it; per marker, mean and p95, in mm (region
vertex sets fixed from the full rig). Then the same after dropping 30 % of the stabilised samples
at random (the neutral frame kept, then also dropped), and after dropping 30 % of the raw
samples (the neutral frame's too) and stabilising the gappy take. Also: the
largest frame-to-frame jump of the head transform and of the lower-face vertices against the raw
markers' own, with the old one-marker-left-out stabilisation as the baseline; and, on synthetic
ICT takes with head motion, the rigid motion left after stabilisation. Writes a PNG strip, an
MP4 and a report screenshot of JawMoCap and a JSON of all numbers.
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
from jaxface.capture.stabilize import auto_stabilizers, stabilize
from jaxface.face.rigfit import fit_rig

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


def loo(mesh, rig, take, kw, truth_take=None, reconstruct=None):
    """Per-marker leave-one-out distance (mm) between true and reconstructed marker points:
    (mean, p95) over the frames. ``reconstruct(sub_rig, take)`` -> (T, V, 3) makes the frames
    without the marker (default: a Reconstructor with ``kw``, which also maps the truth).

    Region vertex sets are fixed from the full rig (only the left-out marker leaves the lists
    of driving markers), so a lower-lip marker left out still has its region."""
    full = jaxface.Reconstructor(mesh, rig, **kw)
    pt = full.prepare(truth_take or take)
    sys_, coef = pt.cross
    A = pt.markers.astype(np.float64)
    T, M, _ = A.shape
    true_mesh = sys_.evaluate(A.reshape(-1, 3), coef).reshape(T, M, 3)
    fixed = None
    if rig.regions:
        from jaxface.face.regions import build_regions

        fixed = build_regions(mesh, rig)
    out = {}
    for m, name in enumerate(rig.marker_names):
        keep = [n for n in rig.marker_names if n != name]
        sub = rig.subset(keep)
        if fixed is not None:
            spec = {}
            for rn, r in fixed.items():
                ms = [x for x in r.markers if x != name]
                spec[rn] = {"markers": ms if len(ms) < len(keep) else "all"}
                if rn != "upper_face":
                    spec[rn]["vertices"] = r.vertices.tolist()
            sub = jaxface.Rig(sub.marker_names, sub.marker_vertices, sub.marker_weights,
                              units=sub.units, regions=spec)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            P = (reconstruct(sub, take) if reconstruct is not None else
                 jaxface.Reconstructor(mesh, sub, **kw).reconstruct(take))
        idx, w = rig.marker_vertices[m], rig.marker_weights[m]
        pos = np.einsum("k,tkd->td", w, P[:, idx].astype(np.float64))
        ok = ~np.isnan(true_mesh[:, m]).any(1)
        e = np.linalg.norm(pos[ok] - true_mesh[ok, m], axis=1) * 10.0
        out[name] = (float(e.mean()), float(np.percentile(e, 95)))
    return out


FILLED, RAW_FILLED = "fill", "raw fill"


def fill_for(kind, stabilizers):
    """``take -> filled take`` without the left-out marker: ``FILLED`` fills a stabilised take
    (``--fill auto``); ``RAW_FILLED`` stabilises a raw one on the stabilisers it still has and
    fills it (``--stabilize A,B,.. --fill auto``), as ``reconstruct`` does."""
    from jaxface.capture.gaps import fill_gaps
    from jaxface.capture.preprocess import preprocess

    def fill(t):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if kind == FILLED:
                return fill_gaps(t, "auto")[0]
            keep = ",".join(n for n in stabilizers if n in t.names)
            return preprocess(t, stabilize=keep, fill="auto").take
    return fill


def fill_reconstruct(mesh, kw, kind, stabilizers):
    """A ``reconstruct(sub_rig, take)`` for :func:`loo` that fills the take without the
    left-out marker first, so that its samples do not help fill the others."""
    fill = fill_for(kind, stabilizers)
    return lambda sub, t: jaxface.Reconstructor(mesh, sub, **kw).reconstruct(
        fill(t.select(sub.marker_names)))


def drop(take, frac, seed, neutral=False):
    """Drop a fraction of the samples at random (the neutral frame 0 too when ``neutral``)."""
    rng = np.random.default_rng(seed)
    m = take.markers.copy()
    gone = rng.uniform(size=m.shape[:2]) < frac
    if not neutral:
        gone[0] = False
    m[gone] = np.nan
    return jaxface.Take(m, take.names, take.fps, take.units, take.meta)


def old_stabilize(take, markers, outlier=3.0, floor=1.0):
    """The stabilisation jaxface had before: a plain fit, then one marker left out of a frame's
    fit when its residual stands out (switched on and off frame by frame). A baseline."""
    from jaxface.capture.stabilize import kabsch_batch

    idx = [take.names.index(n) for n in markers]
    P = take.markers.astype(np.float64)[:, idx]
    ref = np.broadcast_to(P[0], P.shape)
    w = np.ones(P.shape[:2])
    R, t = kabsch_batch(ref, P, w)
    r = np.linalg.norm(np.einsum("tij,tnj->tni", R, ref) + t[:, None] - P, axis=2)
    rows = np.arange(len(P))
    worst = np.argmax(r, axis=1)
    others = r.copy()
    others[rows, worst] = np.nan
    trig = (r[rows, worst] > outlier * np.nanmedian(others, axis=1)) & (r[rows, worst] > floor)
    w[trig, worst[trig]] = 0.0
    R2, t2 = kabsch_batch(ref, P, w)
    R[trig], t[trig] = R2[trig], t2[trig]
    return R, t


def jumps(R, t, A0, P=None, lower=None):
    """Largest frame-to-frame jump (mm) of the head transform (moving the neutral markers A0)
    and, with vertices P (T,V,3) cm, of the ``lower`` vertices."""
    X = np.einsum("tij,mj->tmi", R, A0) + t[:, None]
    head = float(np.linalg.norm(np.diff(X, axis=0), axis=-1).max())
    if P is None:
        return head, None
    d = np.linalg.norm(np.diff(P[:, lower].astype(np.float64), axis=0), axis=-1).max() * 10
    return head, float(d)


def synthetic_head_check(shared, seed=1):
    """Synthetic takes with head motion (ICT blendshapes, the studio layout of 60 markers with
    forehead, temple and nose-bridge markers, noise 0.2 mm): the rigid motion left after
    stabilisation, against the same take without head motion."""
    from jaxface.capture.preprocess import preprocess
    from jaxface.capture.stabilize import kabsch_batch
    from jaxface.solve.blendshapes import load_blendshapes, load_curves_arg, synthesize

    model = load_blendshapes(str(shared / "ict" / "ict_face.npz"))
    rig = jaxface.load_rig(ROOT / "docs" / "examples" / "ict_studio60.json", model.mesh)
    W, segs, fps = load_curves_arg(model, "preset:performance", 60.0)
    out = {}
    for drop_frac in (0.0, 0.3):
        kw = dict(fps=fps, noise_mm=0.2, drop=drop_frac, seed=seed, segments=segs)
        moved = synthesize(model, rig, W, head_deg=3.0, head_mm=10.0, **kw).take
        still = synthesize(model, rig, W, **kw).take
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            st, _, notes, _, _ = preprocess(moved, rig=rig, stabilize="auto")
        a, b = st.markers.astype(np.float64), still.markers.astype(np.float64)
        ok = np.isfinite(a).all(-1) & np.isfinite(b).all(-1)
        R, t = kabsch_batch(np.nan_to_num(b), np.nan_to_num(a), ok.astype(float))
        ang = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
        c = np.nanmean(np.where(ok[..., None], b, np.nan), axis=1)
        shift = np.linalg.norm(np.einsum("tij,tj->ti", R, c) + t - c, axis=1)
        out[f"drop {drop_frac:.0%}"] = {
            "stabilizers": notes[0], "residual_deg_mean": float(ang.mean()),
            "residual_deg_max": float(ang.max()), "residual_mm_mean": float(shift.mean()),
            "residual_mm_max": float(shift.max())}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--methods", default="rbf,regions,onering,surface",
                    help="comma-separated; also rbf-far-off, surface-far-off (no far field) and "
                         "NAME-far-MM (that far field, e.g. surface-far-90)")
    ap.add_argument("--full-mesh", action="store_true",
                    help="the whole ICT head (scalp, ears, neck) instead of its face region, with "
                         "a table of the far field's motion after stabilisation")
    ap.add_argument("--conditions", default=None,
                    help="comma-separated subset of: clean, drop 30%%, drop 30%% + neutral, raw "
                         "drop 30%% + neutral")
    ap.add_argument("--quick", action="store_true", help="JawMoCap only, no gap conditions")
    ap.add_argument("--takes", nargs="+", default=None, metavar="PATH",
                    help="any takes with the AnimFace marker names (default: JawMoCap and "
                         "CheeksMoCap from --shared)")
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
    if a.full_mesh:
        nv, nf = len(d["neutral"]), len(d["faces"])
    mesh = jaxface.Mesh(d["neutral"][:nv], d["faces"][:nf])
    lm = json.loads((ROOT / "docs" / "examples" / "animface_landmarks.json").read_text())
    methods = {"rbf": {"method": "rbf"}, "regions": {"method": "regions"},
               "onering": {"method": "onering"}, "surface": {"method": "surface"},
               "rbf-far-off": {"method": "rbf", "far_field_mm": None},
               "surface-far-off": {"method": "surface", "far_field_mm": None}}
    for spec in a.methods.split(","):  # NAME-far-MM: that method with that far field
        if "-far-" in spec and spec not in methods and spec.split("-far-")[1].isdigit():
            name, mm = spec.split("-far-")
            methods[spec] = {"method": name, "far_field_mm": float(mm)}
    methods = {k: v for k, v in methods.items() if k in a.methods.split(",")}
    results = {}
    takes = [pathlib.Path(p) for p in a.takes] if a.takes else [
        shared / "animface" / f"{n}.trc" for n in (["JawMoCap"] if a.quick else
                                                    ["JawMoCap", "CheeksMoCap"])]
    lower_face = mesh.vertices[:, 1] < np.percentile(mesh.vertices[:, 1], 35)
    for path in takes:
        take_name = path.stem
        take = jaxface.load_take(path)
        rig, rep = fit_rig(mesh, take, lm["markers"])
        rig = jaxface.Rig(rig.marker_names, rig.marker_vertices, rig.marker_weights,
                          units="cm", regions=REGIONS)
        take = take.select(rig.marker_names)
        st_names = auto_stabilizers(take)
        st = stabilize(take, st_names)
        c = take.markers.astype(np.float64).mean(1)
        cs = st.take.markers.astype(np.float64).mean(1)
        raw = take.markers.astype(np.float64)
        from jaxface.face.checks import rig_fit

        fit = rig_fit(take, rig, mesh, 0)  # the one rig fit (rig fit, report, check)
        res = {"rig_fit": {"scale": rep["scale"], "mean_distance_mm": fit["mean_mm"],
                           "max_distance_mm": fit["max_mm"], "suspects": rep["suspects"]},
               "stabilizers": list(st_names), "stab_rms_mm": float(np.nanmean(st.rms)),
               "head_motion_centroid_mm": float(np.linalg.norm(c - c[0], axis=1).max()),
               "centroid_motion_after_mm": float(np.linalg.norm(cs - cs[0], axis=1).max()),
               "raw_marker_jump_mm": float(np.linalg.norm(np.diff(raw, axis=0), axis=-1).max()),
               "methods": {}}
        if not a.pictures_only:  # jumps: the new stabilisation against the old one
            from jaxface.capture.take import Take

            Ro, to = old_stabilize(take, st_names)
            old = Take(np.einsum("tmj,tji->tmi", raw - to[:, None], Ro).astype(np.float32),
                       take.names, take.fps, take.units)
            for key, (R, t, tk) in {"": (st.rotation, st.translation, st.take),
                                    "old_": (Ro, to, old)}.items():
                P = jaxface.Reconstructor(mesh, rig, method="rbf").reconstruct(tk)
                hj, vj = jumps(R, t, raw[0], P, lower_face)
                res[f"{key}head_jump_mm"], res[f"{key}lower_face_jump_mm"] = hj, vj
        conds = {"clean": st.take}
        if not a.quick:
            conds["drop 30%"] = drop(st.take, 0.30, 2)
            conds["drop 30% + neutral"] = drop(st.take, 0.30, 2, neutral=True)
            with warnings.catch_warnings():  # the raw take dropped, then stabilised with gaps
                warnings.simplefilter("ignore")
                conds["raw drop 30% + neutral"] = stabilize(drop(take, 0.30, 2, neutral=True),
                                                            st_names).take
            conds["drop 30% + fill auto"] = FILLED, drop(st.take, 0.30, 2)
            conds["raw drop 30% + neutral + fill auto"] = (
                RAW_FILLED, drop(take, 0.30, 2, neutral=True))
        if a.conditions:
            conds = {k: v for k, v in conds.items() if k in a.conditions.split(",")}
        if a.full_mesh:
            res["far_motion"] = far_motion(mesh, rig, st.take, methods)
        for mname, kw in methods.items():
            res["methods"][mname] = {}
            for cname, t in conds.items():
                t0 = time.perf_counter()
                rec = None
                if isinstance(t, tuple):
                    rec, t = fill_reconstruct(mesh, kw, t[0], st_names), t[1]
                per = loo(mesh, rig, t, kw, truth_take=st.take, reconstruct=rec)
                mean = float(np.mean([v[0] for v in per.values()]))
                p95 = float(np.mean([v[1] for v in per.values()]))
                res["methods"][mname][cname] = {"mean_mm": mean, "p95_mm": p95,
                                                "per_marker_mm": per,
                                                "seconds": time.perf_counter() - t0}
                print(f"  {take_name} {mname:8s} {cname:20s} LOO mean {mean:.2f} mm, p95 "
                      f"{p95:.2f} mm ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
        results[take_name] = res
        if take_name == "JawMoCap" and not (a.full_mesh and a.pictures is None):
            pictures(mesh, rig, st, a.pictures or a.out)
    if not a.quick and not a.pictures_only:
        results["synthetic head motion"] = synthetic_head_check(shared)
    with open(os.path.join(a.out, "real_takes.json"), "w") as fh:
        json.dump(results, fh, indent=1)
    takes_r = {k: v for k, v in results.items() if "methods" in v}
    print("| take | method | condition | LOO mean (mm) | LOO p95 (mm) |")
    print("|---|---|---|---|---|")
    for tn, r in takes_r.items():
        for mn, conds in r["methods"].items():
            for cn, v in conds.items():
                print(f"| {tn} | {mn} | {cn} | {v['mean_mm']:.2f} | {v['p95_mm']:.2f} |")
    f = lambda v: "n/a" if v is None else f"{v:.2f}"  # noqa: E731
    print("\n| take | auto stabilisers | rig fit mean / max (mm) | stab. RMS (mm) | raw marker "
          "jump (mm) | head jump, old (mm) | lower-face jump, old (mm) |")
    print("|---|---|---|---|---|---|---|")
    for tn, r in takes_r.items():
        print(f"| {tn} | {', '.join(r['stabilizers'])} | "
              f"{r['rig_fit']['mean_distance_mm']:.2f} / {r['rig_fit']['max_distance_mm']:.2f} "
              f"| {r['stab_rms_mm']:.3f} | {r['raw_marker_jump_mm']:.2f} | "
              f"{f(r.get('head_jump_mm'))}, {f(r.get('old_head_jump_mm'))} | "
              f"{f(r.get('lower_face_jump_mm'))}, {f(r.get('old_lower_face_jump_mm'))} |")
    fm = {k: v["far_motion"] for k, v in takes_r.items() if "far_motion" in v}
    if fm:
        print("\n| take | method | far (> 30 mm) max / mean of frame max (mm) | back of head | "
              "crown | stab. RMS (mm) |")
        print("|---|---|---|---|---|---|")
        for tn, per in fm.items():
            for mn, v in per.items():
                cells = [f"{v[p]['max_mm']:.2f} / {v[p]['mean_frame_max_mm']:.2f}"
                         for p in ("far", "back", "crown")]
                print(f"| {tn} | {mn} | " + " | ".join(cells) +
                      f" | {takes_r[tn]['stab_rms_mm']:.3f} |")
    if "synthetic head motion" in results:
        print("\n| synthetic, 3 deg / 10 mm head motion | residual rotation mean / max (deg) | "
              "residual translation mean / max (mm) |")
        print("|---|---|---|")
        for k, v in results["synthetic head motion"].items():
            print(f"| {k} | {v['residual_deg_mean']:.3f} / {v['residual_deg_max']:.3f} | "
                  f"{v['residual_mm_mean']:.3f} / {v['residual_mm_max']:.3f} |")
    return 0

def far_motion(mesh, rig, take, methods):
    """How far the parts of the head that carry no marker move in the stabilised take, per
    method (mm): vertices > 30 mm from every marker, the back of the head (the rear quarter of
    the head's depth) and the crown (the top tenth of its height); max over the take and the
    mean of each frame's max."""
    from jaxface.evaluate.metrics import covered_mask

    X = mesh.vertices
    out = {}
    for mname, kw in methods.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rec = jaxface.Reconstructor(mesh, rig, **kw)
            P = rec.reconstruct(take)
        far = ~covered_mask(X, rec.control_points, 30.0, "cm")
        z, y = X[:, 2], X[:, 1]
        parts = {"far": far, "back": z < z.min() + 0.25 * np.ptp(z),
                 "crown": y > y.max() - 0.10 * np.ptp(y)}
        out[mname] = {}
        for pn, sel in parts.items():
            mv = np.linalg.norm(P[:, sel] - X[sel], axis=-1) * 10.0
            out[mname][pn] = {"max_mm": float(mv.max()),
                              "mean_frame_max_mm": float(mv.max(1).mean()),
                              "vertices": int(sel.sum())}
    return out


def pictures(mesh, rig, st, out):
    """The README's pictures: the take's motion peaks with displacement maps and markers, a
    movie, and a screenshot of the take's HTML report (Debian's chromium, where installed)."""
    import tempfile

    from jaxface.viz.render import render_result
    from jaxface.viz.report import build_report

    os.makedirs(out, exist_ok=True)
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
        from jaxface.viz.report import screenshot

        screenshot(page, os.path.join(out, "report.png"))


if __name__ == "__main__":
    sys.exit(main())

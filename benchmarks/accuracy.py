#!/usr/bin/env python
"""Accuracy of every method on the ICT-FaceKit face against dense blendshape truth.

    python benchmarks/accuracy.py [--ict ../shared/data/ict] [--quick]
                                  [--json benchmarks/results/accuracy.json]

Builds the "each" preset (every expression ramps 0 -> 1 -> 0 alone) on the ICT face region,
synthesises the take at the shipped layouts (docs/examples: 68 landmarks, the 66 without the
inner mouth corners, studio 60) at noise 0
and 0.2 mm, reconstructs it with every method (and kernels), and reports per expression the
error at its peak frame (weight 1) over the covered face (vertices within 15 mm of a marker):
mean / p95 / max in mm, plus the lip metrics over the whole take (upper-lip drag in the
lower-lip-only frames, lip gap error) and the largest step across region borders other than the
lips. Prints markdown, writes JSON. Also times each method's apply against plain RBF in the same
run, as the median of 5 paired ratios (a throughput check: every folded operator is one GEMM
like RBF).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import pathlib
import sys
import time

import numpy as np

import jaxface
from jaxface.evaluate.truth import evaluate_arrays
from jaxface.solve.blendshapes import load_blendshapes, preset_curves, synthesize

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from throughput import paired  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]

ANCHORS = """Anchors measured before the project had code (global linear RBF, 68 landmarks):
9,409-vertex face region: jawOpen mean 3.6 / p95 15.4 / max 34.7 mm, smile 1.2 / 4.2,
blink 0.6 / 2.1; covered face (4,880 vertices): jawOpen 1.8 / 9.4, smile 0.5 / 1.5,
blink 0.5 / 2.3, pucker 0.7 / 2.5.
Goal on the covered face: jawOpen mean <= 0.5 and p95 <= 1.5 mm, every preset mean <= 0.5 mm,
upper-lip drag <= 0.5 mm."""


def methods(layout_regions, names):
    lower = layout_regions["lower_lip"]["around"]
    best = copy.deepcopy(layout_regions)
    best["upper_face"] = {"markers": [n for n in names if n not in lower]}
    return {
        "rbf linear": dict(method="rbf", kernel="linear"),
        "rbf thin-plate": dict(method="rbf", kernel="thin_plate_spline"),
        # the best of eps in {0.1, 0.2, 0.3, 0.5, 1.0}/cm on jawOpen (a scan, see the note)
        "rbf gaussian eps=1/cm": dict(method="rbf", kernel="gaussian", epsilon=1.0),
        "rbf multiquadric eps=1/cm": dict(method="rbf", kernel="multiquadric", epsilon=1.0),
        "regions (paper)": dict(method="regions"),
        "regions (upper face w/o lower lip)": dict(method="regions", regions=best),
        "regions (w/o lower lip, blend 0.5 cm)": dict(method="regions", regions=best,
                                                      blend_width=0.5),
        "onering neutral": dict(method="onering", reading="neutral"),
        "onering current": dict(method="onering", reading="current"),
        "onering smooth k=1": dict(method="onering", reading="smooth", iterations=1),
        "onering smooth k=3": dict(method="onering", reading="smooth", iterations=3),
        "onering smooth k=3 (sparse apply)": dict(method="onering", reading="smooth",
                                                  iterations=3, apply="sparse"),
        "rbf linear (far field off)": dict(method="rbf", kernel="linear", far_field_mm=None),
        "rbf linear (far field 45 mm)": dict(method="rbf", kernel="linear", far_field_mm=45.0),
        "rbf linear (far field 90 mm)": dict(method="rbf", kernel="linear", far_field_mm=90.0),
        "surface": dict(method="surface"),  # thin plate in tension 10 mm, far field 75 mm
        "surface (far field off)": dict(method="surface", far_field_mm=None),
        "surface (far field 45 mm)": dict(method="surface", far_field_mm=45.0),
        "surface (far field 60 mm)": dict(method="surface", far_field_mm=60.0),
        "surface (far field 90 mm)": dict(method="surface", far_field_mm=90.0),
        "surface tension 6 mm": dict(method="surface", tension_mm=6.0),
        "surface tension 15 mm": dict(method="surface", tension_mm=15.0),
        "surface biharmonic (no tension)": dict(method="surface", tension_mm=None),
        "surface bdist (RBF on biharmonic distance)": dict(method="surface", variant="bdist"),
        "surface blend 0.3 biharmonic + 0.7 bdist": dict(method="surface", variant="blend",
                                                          blend=0.3, tension_mm=None),
        "surface blend 0.7 tension + 0.3 bdist": dict(method="surface", variant="blend",
                                                       blend=0.7),
    }


def mask_table(rows, exprs, mask, title):
    """A markdown table of one vertex set's mean / max error at each expression's peak."""
    print(f"\n### {title}, mean / max mm at each expression's peak\n")
    print("| method | " + " | ".join(exprs) + " |")
    print("|---|" + "---|" * len(exprs))
    for r in rows:
        cells = [f"{r['expressions'][x][mask]['mean']:.2f} / "
                 f"{r['expressions'][x][mask]['max']:.2f}" for x in exprs]
        print(f"| {r['method']} | " + " | ".join(cells) + " |")


def rest_row(mesh, rig, truth, segs, lay, far_mm, head, truth_p=None):
    """The rest mesh held still on every frame, as a method: its error is the truth's own
    motion, what a far field that never moves leaves wherever the face really moves."""
    cp = rig.resolve(mesh.faces).control_points(mesh.vertices)
    rest = np.broadcast_to(mesh.vertices.astype(np.float32), truth.shape)
    pf = evaluate_arrays(rest, truth, mesh, cp, "cm", far_mm=far_mm,
                         region_masks=head)["per_frame_mm"]
    per = {s["name"]: {k: {q: pf[k][q][s["peak"]] for q in ("mean", "rms", "p95", "max")}
                       for k in ("covered", "all", "far", "head") if k in pf and pf[k]["mean"]}
           for s in segs}
    perf = None
    if truth_p is not None:
        rp = evaluate_arrays(np.broadcast_to(mesh.vertices.astype(np.float32), truth_p.shape),
                             truth_p, mesh, cp, "cm", far_mm=far_mm,
                             region_masks=head)["per_frame_mm"]
        perf = {k: {"mean": float(np.mean(rp[k]["mean"])), "p95": float(np.mean(rp[k]["p95"])),
                    "max": float(np.max(rp[k]["max"]))}
                for k in ("covered", "far", "head") if k in rp and rp[k]["mean"]}
    return {"layout": lay, "noise_mm": 0.0, "method": "rest mesh (no motion: the truth's own)",
            "params": {}, "build_s": 0.0, "apply_s": 0.0, "apply_vs_rbf": None,
            "expressions": per, "performance": perf, "upper_lip_drag_mm": None,
            "lower_lip_follow_mm": None, "lip_gap_error_mm": None, "border_step_mm": {},
            "region_seam_step_mm": None, "covered_vertices": int(
                (np.linalg.norm(mesh.vertices[:, None] - cp[None], axis=-1).min(1)
                 <= 1.5).sum()), "far_vertices": None, "head_vertices": None}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ict", default=str(ROOT.parent / "shared" / "data" / "ict"))
    ap.add_argument("--json", default="benchmarks/results/accuracy.json")
    ap.add_argument("--quick", action="store_true", help="68 landmarks, noise 0, few methods")
    ap.add_argument("--only", default=None, help="comma-separated method labels")
    ap.add_argument("--full-mesh", action="store_true",
                    help="the whole ICT head (11,248 vertices: scalp, ears, neck), not only its "
                         "face region, with a far-field table (vertices > --far-mm from every "
                         "marker)")
    ap.add_argument("--far-mm", type=float, default=30.0)
    ap.add_argument("--performance", action="store_true",
                    help="also the mixed 'performance' preset: every frame's covered and far "
                         "error (mean over the take of each frame's mean, and the largest max)")
    a = ap.parse_args(argv)
    npz = pathlib.Path(a.ict) / "ict_face.npz"
    if not npz.exists():
        print(f"accuracy: {npz} not found (pass --ict)", file=sys.stderr)
        return 2
    model = load_blendshapes(npz, full_mesh=a.full_mesh)
    mesh = model.mesh
    head = None  # the ICT head outside its face region: scalp, back of the head, ears, neck
    if a.full_mesh:
        with np.load(npz) as d:
            if "face_region_nverts" in d.files:
                head = {"head": np.arange(int(d["face_region_nverts"]), mesh.n_vertices)}
    W, segs = preset_curves(model, "each")
    peaks = [s["peak"] for s in segs]
    truth = model.frames(W)
    if a.performance:
        Wp, _ = preset_curves(model, "performance")
        truth_p = model.frames(Wp)
    layouts = ["ict_landmarks68.json"] + ([] if a.quick else ["ict_landmarks66.json",
                                                               "ict_studio60.json"])
    noises = [0.0] + ([] if a.quick else [0.2])
    results, rests = [], []
    avail = set(jaxface.available_methods())
    for lay in layouts:
        rig = jaxface.load_rig(ROOT / "docs" / "examples" / lay, mesh)
        rig = jaxface.Rig(rig.marker_names, rig.marker_vertices, rig.marker_weights,
                          units="cm", regions=rig.regions)
        ms = methods(rig.regions, rig.marker_names)
        if a.only:
            keep = [k.strip() for k in a.only.split(",")]
            ms = {k: v for k, v in ms.items() if k in keep}
        elif a.quick:
            ms = {k: v for k, v in ms.items() if k in ("rbf linear", "regions (paper)",
                                                       "onering neutral", "surface")}
        for noise in noises:
            st = synthesize(model, rig, W, noise_mm=noise, seed=0, segments=segs)
            st_p = (synthesize(model, rig, Wp, noise_mm=noise, seed=0) if a.performance
                    else None)
            if a.full_mesh and noise == 0.0:  # the floor of a still far field: no motion at all
                rests.append(rest_row(mesh, rig, truth, segs, lay, a.far_mm, head,
                                      truth_p if a.performance else None))
            rbf_P = rbf_run = None
            for label, kw in ms.items():
                if kw["method"] not in avail:
                    continue
                t0 = time.perf_counter()
                try:
                    rec = jaxface.Reconstructor(mesh, rig, **kw)
                except jaxface.JaxfaceError as exc:
                    print(f"  {lay} {label}: {exc}", file=sys.stderr)
                    continue
                build = time.perf_counter() - t0
                P = rec.reconstruct(st.take)  # compile
                ts = []
                for _ in range(3):  # into the same array: no page faults of a fresh output
                    t0 = time.perf_counter()
                    rec.reconstruct(st.take, out=P)
                    ts.append(time.perf_counter() - t0)
                apply_s = float(np.median(ts))
                vs_rbf = None
                if label == "rbf linear":
                    P_rbf = np.empty_like(P)
                    rbf_run = lambda rec=rec, P_rbf=P_rbf, tk=st.take: rec.reconstruct(  # noqa: E731
                        tk, out=P_rbf)
                    vs_rbf = 1.0
                elif rbf_run is not None:  # paired runs against rbf: the VM's speed drifts
                    vs_rbf = paired(rbf_run, lambda rec=rec, P=P, tk=st.take: rec.reconstruct(
                        tk, out=P), n=5, gap=0.1)
                cp = rec.control_points
                r_all = evaluate_arrays(P, truth, mesh, cp, "cm", far_mm=a.far_mm,
                                        region_masks=head)
                seam = None
                if kw["method"] == "regions":
                    # the largest step across each of the method's own region borders,
                    # relative to plain RBF (a smooth field), in mm
                    from jaxface.evaluate.metrics import border_steps
                    from jaxface.face.regions import REGION_NAMES, build_regions, region_labels

                    if rbf_P is not None:
                        lab = region_labels(mesh, build_regions(mesh, rig, kw.get("regions")))
                        st_ = border_steps(mesh.adjacency, lab, P - mesh.vertices[None],
                                           REGION_NAMES, reference=rbf_P - mesh.vertices[None])
                        seam = {k: v * 10.0 for k, v in st_.items() if k != "interior"}
                if label == "rbf linear":
                    rbf_P = P
                perf = None
                if st_p is not None:
                    rp = evaluate_arrays(rec.reconstruct(st_p.take), truth_p, mesh, cp, "cm",
                                         far_mm=a.far_mm, region_masks=head)["per_frame_mm"]
                    perf = {k: {"mean": float(np.mean(rp[k]["mean"])),
                                "p95": float(np.mean(rp[k]["p95"])),
                                "max": float(np.max(rp[k]["max"]))}
                            for k in ("covered", "far", "head") if k in rp and rp[k]["mean"]}
                per = {}
                # each expression at its peak frame: that frame's statistics from the one
                # evaluation of the whole take (no second pass over masks and frames)
                pf = r_all["per_frame_mm"]
                for s, p in zip(segs, peaks, strict=True):
                    per[s["name"]] = {k: {q: pf[k][q][p] for q in ("mean", "rms", "p95", "max")}
                                      for k in ("covered", "all", "far", "head")
                                      if k in pf and pf[k]["mean"]}
                results.append({
                    "layout": lay, "noise_mm": noise, "method": label, "params": {
                        k: v for k, v in kw.items() if k != "regions"},
                    "build_s": build, "apply_s": apply_s,
                    "apply_vs_rbf": vs_rbf,
                    "expressions": per,
                    "performance": perf,
                    "upper_lip_drag_mm": r_all["upper_lip_drag_mm"],
                    "lower_lip_follow_mm": r_all["lower_lip_follow_mm"],
                    "lip_gap_error_mm": r_all["lip_gap_error_mm"],
                    "border_step_mm": r_all["border_step_mm"],
                    "region_seam_step_mm": seam,
                    "covered_vertices": r_all["mask_sizes"]["covered"],
                    "far_vertices": r_all["mask_sizes"]["far"],
                    "head_vertices": r_all["mask_sizes"].get("head"),
                })
                e = per
                print(f"  {lay} noise {noise}: {label:40s} jawOpen "
                      f"{e['jawOpen']['covered']['mean']:.2f}/{e['jawOpen']['covered']['p95']:.2f}"
                      f" smile {e['smile']['covered']['mean']:.2f} "
                      f"drag {r_all['upper_lip_drag_mm'] or float('nan'):.2f} "
                      f"apply {apply_s * 1e3:.0f} ms", file=sys.stderr)
    results += rests  # after each layout's methods: the tables take their sizes from the first
    exprs = [s["name"] for s in segs]
    print("\n" + ANCHORS + "\n")
    for lay in layouts:
        for noise in noises:
            rows = [r for r in results if r["layout"] == lay and r["noise_mm"] == noise]
            if not rows:
                continue
            print(f"\n### {lay}, noise {noise} mm — covered face ({rows[0]['covered_vertices']} "
                  "vertices), mean / p95 / max mm at each expression's peak\n")
            print("| method | " + " | ".join(exprs) + " | upper-lip drag | lower-lip follow | "
                  "lip gap err (mean) | max step eyes | apply vs rbf |")
            print("|---|" + "---|" * (len(exprs) + 5))
            for r in rows:
                cells = []
                for x in exprs:
                    c = r["expressions"][x]["covered"]
                    cells.append(f"{c['mean']:.2f} / {c['p95']:.2f} / {c['max']:.1f}")
                g = r["lip_gap_error_mm"]
                st = max(r["border_step_mm"].values()) if r["border_step_mm"] else float("nan")
                f = lambda v: "n/a" if v is None else f"{v:.2f}"  # noqa: E731
                print(f"| {r['method']} | " + " | ".join(cells) +
                      f" | {f(r['upper_lip_drag_mm'])} | {f(r['lower_lip_follow_mm'])} | "
                      f"{f(g['mean'] if g else None)} | {st:.2f} | "
                      f"{f(r['apply_vs_rbf'])}x |")
            if rows[0]["far_vertices"]:
                mask_table(rows, exprs, "far", f"{lay}, noise {noise} mm — far field "
                           f"({rows[0]['far_vertices']} vertices > {a.far_mm:g} mm from every "
                           "marker)")
            if rows[0].get("head_vertices"):
                mask_table(rows, exprs, "head", f"{lay}, noise {noise} mm — the head outside "
                           f"the face region ({rows[0]['head_vertices']} vertices: scalp, back "
                           "of the head, ears, neck)")
    perf_rows = [r for r in results if r.get("performance")]
    if perf_rows:
        print("\n### mixed performance preset: covered face mean / p95 (mean over frames), far "
              "field mean / max (max over frames), mm\n")
        print("| layout | noise | method | covered | far | head outside the face region |")
        print("|---|---|---|---|---|---|")
        for r in perf_rows:
            c = r["performance"]["covered"]
            fs = [f"{r['performance'][k]['mean']:.2f} / {r['performance'][k]['max']:.2f}"
                  if k in r["performance"] else "n/a" for k in ("far", "head")]
            print(f"| {r['layout']} | {r['noise_mm']} | {r['method']} | {c['mean']:.2f} / "
                  f"{c['p95']:.2f} | {fs[0]} | {fs[1]} |")
    seams = [r for r in results if r.get("region_seam_step_mm")]
    if seams:
        print("\n### regions: largest step across each region border (mm, relative to plain "
              "RBF, whole take)\n")
        keys = sorted({k for r in seams for k in r["region_seam_step_mm"]})
        print("| layout | noise | method | " + " | ".join(keys) + " |")
        print("|---|---|---|" + "---|" * len(keys))
        for r in seams:
            print(f"| {r['layout']} | {r['noise_mm']} | {r['method']} | " + " | ".join(
                f"{r['region_seam_step_mm'].get(k, float('nan')):.2f}" for k in keys) + " |")
    whole = [r for r in results if r["layout"] == layouts[0] and r["noise_mm"] == 0.0]
    if whole:
        print(f"\n### whole face region ({mesh.n_vertices} vertices), {layouts[0]}, noise 0: "
              "mean / p95 / max mm\n")
        print("| method | " + " | ".join(exprs) + " |")
        print("|---|" + "---|" * len(exprs))
        for r in whole:
            cells = [f"{r['expressions'][x]['all']['mean']:.2f} / "
                     f"{r['expressions'][x]['all']['p95']:.2f} / "
                     f"{r['expressions'][x]['all']['max']:.1f}" for x in exprs]
            print(f"| {r['method']} | " + " | ".join(cells) + " |")
    os.makedirs(os.path.dirname(a.json) or ".", exist_ok=True)
    with open(a.json, "w") as fh:
        json.dump({"results": results, "expressions": exprs}, fh, indent=1)
    print(f"\nwrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

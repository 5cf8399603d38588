#!/usr/bin/env python
"""Blendshape solves measured: weight recovery, leave-one-blendshape-out, real takes, speed.

    python benchmarks/solve.py [--shared ../shared/data] [--json benchmarks/results/solve.json]
                               [--only recovery,lobo,real,speed,long,memory,residual] [--quick]

1. **Weight recovery** on synthetic ICT takes (the mixed performance; noise 0.2 mm, head motion
   3 deg / 10 mm removed by ``--stabilize auto``, 30 % of the samples dropped): RMS weight error
   per shape, with the default regularisation and without it, on the 68 landmarks and on the
   studio layout of 60 markers.
2. **Leave-one-blendshape-out**: for each expression preset the solve uses a model without
   that shape (and its mirror); dense error on the covered face (<= 15 mm from a marker) and the
   far field (> 30 mm) at the expression's peak, against ``surface`` and ``rbf``. Also the
   *prior's bound*: the best dense fit of the truth by any combination of the remaining shapes
   (unbounded least squares over every vertex: no solve from markers can do better).
3. **Real takes**: leave-one-marker-out on JawMoCap and CheeksMoCap (rig fit, stabilisation as
   in benchmarks/real_takes.py), the solve variants against ``surface`` and ``rbf``.
4. **Speed**: a 3,600-frame take (9,409 vertices, 68 markers, 57 shapes): the solve into memory
   and into HDF5 against the ``rbf`` reconstruction of the same take, in the same run; compile
   apart (first call), then the median of 9 rounds that run each once (interleaved).
5. **A long take** (with ``speed``, or ``long``): 10,800 frames without gaps to HDF5, the
   solve in windows (the default) and in one call against ``rbf``.
6. **Memory** (with ``speed``, or ``memory``): the peak RSS of a 36,000-frame take (10 minutes
   at 60 fps) with one marker missing in every frame, solved to HDF5 (in windows, and in one
   call) and reconstructed by ``rbf`` to HDF5, each in a fresh process (the same model, rig
   and take).
7. **The residual low-passed** (``residual``): ``residual_smooth_hz`` 3 and 6 Hz against the
   default and the model alone, in span and leave-one-blendshape-out.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time
import warnings

import numpy as np

import jaxface
from jaxface.evaluate.truth import evaluate_arrays
from jaxface.solve.blendshapes import PRESET_GROUPS, load_blendshapes, preset_curves, synthesize
from jaxface.solve.solver import Solver

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

VARIANTS = {  # label -> Solver keywords
    "solve (default: surface residual, gate 0.5 mm)": {},
    "solve, gate 1 mm": {"gate_mm": 1.0},
    "solve, no gate": {"gate_mm": None},
    "solve, model alone": {"residual": None},
}


def _rig(name, mesh):
    r = jaxface.load_rig(ROOT / "docs" / "examples" / name, mesh)
    return jaxface.Rig(r.marker_names, r.marker_vertices, r.marker_weights, units="cm")


def recovery(model, out, quick):
    from jaxface.capture.preprocess import preprocess

    W, _ = preset_curves(model, "performance")
    rows = []
    for lay in ["ict_landmarks68.json"] + ([] if quick else ["ict_studio60.json"]):
        rig = _rig(lay, model.mesh)
        for cond, hm in (("head motion 3 deg / 10 mm, stabilised", True),
                         ("no head motion", False)):
            st = synthesize(model, rig, W, noise_mm=0.2, head_deg=3.0 if hm else 0.0,
                            head_mm=10.0 if hm else 0.0, drop=0.3, seed=0)
            take, note = st.take, ""
            if hm:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    take, _, notes, nf, _ = preprocess(st.take, rig=rig, stabilize="auto")
                note = notes[0]
            for label, kw in (("default (smooth 2, sparsity 0.5)", {}),
                              ("no regularisation", {"smooth": 0.0, "sparsity": 0.0}),
                              ("smooth 20, sparsity 5", {"smooth": 20.0, "sparsity": 5.0})):
                s = Solver(model, rig, residual=None, **kw)
                sol = s.solve(take)
                err = np.sqrt(np.mean((sol.weights - W) ** 2, axis=0))
                used = np.abs(W).max(0) > 0
                row = {"layout": lay, "condition": cond, "setting": label,
                       "rms_all": float(np.sqrt(np.mean((sol.weights - W) ** 2))),
                       "rms_used": float(np.sqrt(np.mean((sol.weights[:, used]
                                                          - W[:, used]) ** 2))),
                       "per_shape": {n: float(e) for n, e in zip(model.names, err,
                                                                 strict=True)},
                       "marker_rms_mm": float(sol.marker_rms.mean()),
                       "iterations": sol.iterations, "stabilisation": note}
                rows.append(row)
                print(f"  recovery {lay} {cond} {label}: RMS {row['rms_all']:.4f} (shapes in "
                      f"the take {row['rms_used']:.4f}, {sol.iterations} iterations)",
                      file=sys.stderr)
    out["recovery"] = rows
    print("\n### Weight recovery (the mixed performance, noise 0.2 mm, 30 % of the samples "
          "dropped): RMS weight error\n")
    print("| layout | take | setting | all 57 shapes | the 11 shapes the take moves | worst "
          "shapes |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        worst = sorted(r["per_shape"].items(), key=lambda kv: -kv[1])[:3]
        print(f"| {r['layout']} | {r['condition']} | {r['setting']} | {r['rms_all']:.3f} | "
              f"{r['rms_used']:.3f} | " + ", ".join(f"{n} {e:.2f}" for n, e in worst) + " |")


def _peak_stats(P, truth, mesh, cp):
    r = evaluate_arrays(P[None].astype(np.float32), truth[None].astype(np.float32), mesh, cp,
                        "cm", far_mm=30.0)["per_frame_mm"]
    return {k: {q: float(r[k][q][0]) for q in ("mean", "p95", "max")} for k in ("covered", "far")}


def lobo(model, out, quick):
    W, segs = preset_curves(model, "each")
    layouts = ["ict_landmarks68.json"] + ([] if quick else ["ict_studio60.json"])
    res = {}
    for lay in layouts:
        rig = _rig(lay, model.mesh)
        cp = rig.resolve(model.mesh.faces).control_points(model.mesh.vertices)
        st = synthesize(model, rig, W, seed=0, segments=segs)
        peaks = [s["peak"] for s in segs]
        truth = model.frames(W[peaks]).astype(np.float64)
        table = {}
        for label, kw in (("rbf", {"method": "rbf"}), ("surface", {"method": "surface"})):
            P = jaxface.Reconstructor(model.mesh, rig, **kw).reconstruct(st.take)
            table[label] = {s["name"]: _peak_stats(P[s["peak"]], truth[i], model.mesh, cp)
                            for i, s in enumerate(segs)}
        variants = VARIANTS if not quick else {k: v for k, v in list(VARIANTS.items())[:1]}
        for label in variants:
            table[label] = {}
        table["prior's bound (best fit by the other shapes)"] = {}
        for i, s in enumerate(segs):
            sub = model.without(s["shapes"])
            for label, kw in variants.items():
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    sv = Solver(sub, rig, **kw)
                    sol = sv.solve(st.take)
                    P = sv.reconstruct(st.take, sol)
                table[label][s["name"]] = _peak_stats(P[s["peak"]], truth[i], model.mesh, cp)
                table[label][s["name"]]["marker_rms_mm"] = float(sol.marker_rms[s["peak"]])
                table[label][s["name"]]["confidence"] = float(sol.confidence[s["peak"]])
            B = sub.deltas.reshape(len(sub.names), -1).astype(np.float64)
            y = (truth[i] - model.mesh.vertices).reshape(-1)
            w = np.linalg.lstsq(B.T, y, rcond=None)[0]
            best = model.mesh.vertices + (w @ B).reshape(-1, 3)
            table["prior's bound (best fit by the other shapes)"][s["name"]] = _peak_stats(
                best, truth[i], model.mesh, cp)
            print(f"  lobo {lay} {s['name']}: surface "
                  f"{table['surface'][s['name']]['covered']['p95']:.2f}, solve "
                  f"{table[next(iter(variants))][s['name']]['covered']['p95']:.2f}",
                  file=sys.stderr)
        res[lay] = table
    out["lobo"] = res
    names = [s["name"] for s in segs]
    for lay, table in res.items():
        for mask in ("covered", "far"):
            q = "p95" if mask == "covered" else "max"
            print(f"\n### Leave-one-blendshape-out, {lay}: {mask} mean / {q} mm at each "
                  "expression's peak (the model lacks that shape and its mirror)\n")
            print("| method | " + " | ".join(names) + " |")
            print("|---|" + "---|" * len(names))
            for label, per in table.items():
                cells = [f"{per[n][mask]['mean']:.2f} / {per[n][mask][q]:.2f}" for n in names]
                print(f"| {label} | " + " | ".join(cells) + " |")


def real(model, shared, out, quick):
    from real_takes import FILLED, drop, fill_reconstruct, loo

    from jaxface.capture.stabilize import auto_stabilizers, stabilize
    from jaxface.face.rigfit import fit_rig

    mesh = model.mesh
    lm = json.loads((ROOT / "docs" / "examples" / "animface_landmarks.json").read_text())
    res = {}
    for name in ["JawMoCap"] + ([] if quick else ["CheeksMoCap"]):
        take = jaxface.load_take(shared / "animface" / f"{name}.trc")
        rig, _ = fit_rig(mesh, take, lm["markers"])
        rig = jaxface.Rig(rig.marker_names, rig.marker_vertices, rig.marker_weights, units="cm")
        take = take.select(rig.marker_names)
        st = stabilize(take, auto_stabilizers(take)).take
        conds = {"clean": st} if quick else {"clean": st, "drop 30%": drop(st, 0.30, 2),
                                             "drop 30% + fill auto": (FILLED, drop(st, 0.30, 2))}
        res[name] = {}
        for label, kw in (("rbf", {"method": "rbf"}), ("surface", {"method": "surface"})):
            for cn, t in conds.items():
                rec = None
                if isinstance(t, tuple):
                    rec, t = fill_reconstruct(mesh, kw, t[0], ()), t[1]
                per = loo(mesh, rig, t, kw, truth_take=st, reconstruct=rec)
                res[name].setdefault(label, {})[cn] = _loo_summary(per)
        for label, kw in VARIANTS.items():
            for cn, t in conds.items():
                t0 = time.perf_counter()
                per = loo_solve(model, rig, t, kw, st)
                res[name].setdefault(label, {})[cn] = _loo_summary(per)
                print(f"  real {name} {label} {cn}: {res[name][label][cn]} "
                      f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    out["real"] = res
    print("\n### Real takes: leave-one-marker-out error (mm), mean / p95 over the markers\n")
    print("| take | method | " + " | ".join(next(iter(next(iter(res.values())).values()))) +
          " |")
    print("|---|---|" + "---|" * len(next(iter(next(iter(res.values())).values()))))
    for tn, per in res.items():
        for label, cs in per.items():
            print(f"| {tn} | {label} | " + " | ".join(
                f"{v['mean_mm']:.3f} / {v['p95_mm']:.3f}" for v in cs.values()) + " |")


def _loo_summary(per):
    return {"mean_mm": float(np.mean([v[0] for v in per.values()])),
            "p95_mm": float(np.mean([v[1] for v in per.values()]))}


def loo_solve(model, rig, take, kw, truth_take):
    """Per-marker leave-one-out (mean, p95 mm) of a solve: the marker's true position (the
    cross map of all markers) against the surface point of the solve without it. ``take`` may
    be ``(real_takes.FILLED, take)``: filled by ``--fill auto`` without the left-out marker."""
    from real_takes import fill_for, loo

    fill = lambda t: t  # noqa: E731
    if isinstance(take, tuple):
        fill, take = fill_for(take[0], ()), take[1]
    return loo(model.mesh, rig, take, {"method": "rbf"}, truth_take=truth_take,
               reconstruct=lambda sub, t: Solver(model, sub, **kw).reconstruct(
                   fill(t.select(sub.marker_names))))


SMOOTHED = {  # label -> Solver keywords, for the low-passed residual's measurement
    "solve (default)": {},
    "residual low-passed 3 Hz": {"residual_smooth_hz": 3.0},
    "residual low-passed 6 Hz": {"residual_smooth_hz": 6.0},
    "model alone": {"residual": None},
}


def residual_smoothing(model, out, quick):
    """The low-passed residual against the default and the model alone: in span (a take made
    from the model itself, noise 0.2 mm) over every frame, and leave-one-blendshape-out (noise
    0.2 mm) at each expression's peak; covered-face mean / p95 mm."""
    rig = _rig("ict_landmarks68.json", model.mesh)
    cp = rig.resolve(model.mesh.faces).control_points(model.mesh.vertices)
    Wp, _ = preset_curves(model, "performance")
    st = synthesize(model, rig, Wp, noise_mm=0.2, seed=1)
    truth = model.frames(Wp)
    res = {"in span": {}, "lobo": {}}
    for label, kw in SMOOTHED.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            P = Solver(model, rig, **kw).reconstruct(st.take)
        e = evaluate_arrays(P, truth, model.mesh, cp, "cm", far_mm=30.0)["per_frame_mm"]
        res["in span"][label] = {q: float(np.mean(e["covered"][q])) for q in ("mean", "p95")}
    W, segs = preset_curves(model, "each")
    if quick:
        segs = segs[:3]
    sl = synthesize(model, rig, W, noise_mm=0.2, seed=0, segments=segs)
    for label in SMOOTHED:
        res["lobo"][label] = {}
    for s in segs:
        sub = model.without(s["shapes"])
        tr = model.frames(W[[s["peak"]]]).astype(np.float64)[0]
        for label, kw in SMOOTHED.items():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                P = Solver(sub, rig, **kw).reconstruct(sl.take)
            res["lobo"][label][s["name"]] = _peak_stats(P[s["peak"]], tr, model.mesh, cp)
        print(f"  residual smoothing lobo {s['name']}", file=sys.stderr)
    out["residual_smoothing"] = res
    print("\n### The residual low-passed: in span (the performance made from the model, noise "
          "0.2 mm), covered mean / p95 mm over the frames\n")
    print("| solve | in span |")
    print("|---|---|")
    for label, v in res["in span"].items():
        print(f"| {label} | {v['mean']:.3f} / {v['p95']:.3f} |")
    names = [s["name"] for s in segs]
    print("\n### The residual low-passed, leave-one-blendshape-out (noise 0.2 mm): covered "
          "mean / p95 mm at each expression's peak\n")
    print("| solve | " + " | ".join(names) + " | mean |")
    print("|---|" + "---|" * (len(names) + 1))
    for label, per in res["lobo"].items():
        cells = [f"{per[n]['covered']['mean']:.2f} / {per[n]['covered']['p95']:.2f}"
                 for n in names]
        avg = np.mean([per[n]["covered"]["mean"] for n in names])
        print(f"| {label} | " + " | ".join(cells) + f" | {avg:.3f} |")


#: interleaved rounds of the speed runs (each run once a round; the medians are reported)
ROUNDS = 9


def _rounds(runs: dict, rounds: int) -> dict:
    """Each run once (the first call: compile included), then ``rounds`` interleaved rounds
    that run every one once, so that the host's drift (page cache, other load) falls on the
    baselines as on the solves: {label: first_s, runs_s, median_s}."""
    row = {}
    for label, fn in runs.items():
        t0 = time.perf_counter()
        fn()
        row[label] = {"first_s": time.perf_counter() - t0, "runs_s": []}
    for _ in range(rounds):
        for label, fn in runs.items():
            t0 = time.perf_counter()
            fn()
            row[label]["runs_s"].append(time.perf_counter() - t0)
    for v in row.values():
        v["median_s"] = float(np.median(v["runs_s"]))
    return row


def speed(model, out, quick):
    import jax

    rig = _rig("ict_landmarks68.json", model.mesh)
    Wp, _ = preset_curves(model, "performance")
    W = np.tile(Wp, (-(-3600 // len(Wp)), 1))[:3600]
    res = {}
    tmpdir = tempfile.TemporaryDirectory(prefix="jaxface-solve-")  # 0.4 GB a file
    tmp = tmpdir.name
    for cond, dropf in (("no gaps", 0.0), ("1 % dropped", 0.01), ("2 % dropped", 0.02)):
        take = synthesize(model, rig, W, noise_mm=0.2, drop=dropf, seed=0).take
        rec = jaxface.Reconstructor(model.mesh, rig, method="rbf")
        runs = {"rbf reconstruct": lambda rec=rec, take=take: rec.reconstruct(take),
                "rbf reconstruct_to_h5": lambda rec=rec, take=take: rec.reconstruct_to_h5(
                    take, os.path.join(tmp, "r.h5"))}
        for label, kw in (("solve", {}), ("solve, model alone", {"residual": None})):
            s = Solver(model, rig, **kw)
            runs[f"{label}: weights only"] = lambda s=s, take=take: jax.block_until_ready(
                s.solve(take).weights)
            runs[f"{label}: weights + dense"] = lambda s=s, take=take: s.reconstruct(take)
            runs[f"{label}: solve_to_h5"] = lambda s=s, take=take: s.solve_to_h5(
                take, os.path.join(tmp, "s.h5"))
        row = _rounds(runs, ROUNDS)
        base_m, base_h = row["rbf reconstruct"]["median_s"], row["rbf reconstruct_to_h5"][
            "median_s"]
        for label, v in row.items():
            v["vs_rbf"] = v["median_s"] / (base_h if "h5" in label else base_m)
        pair = np.array(row["solve: solve_to_h5"]["runs_s"]) / np.array(
            row["rbf reconstruct_to_h5"]["runs_s"])
        row["solve: solve_to_h5"]["round_ratios"] = pair.round(3).tolist()
        row["solve: solve_to_h5"]["median_round_ratio"] = float(np.median(pair))
        res[cond] = row
    tmpdir.cleanup()
    out["speed"] = res
    print("\n### Speed: 3,600 frames, 9,409 vertices, 68 markers, 57 shapes (2-core CPU)\n")
    print(f"| take | run | first call (s, compile included) | median of {ROUNDS} interleaved "
          "rounds (s) | vs rbf (same output) |")
    print("|---|---|---|---|---|")
    for cond, row in res.items():
        for label, v in row.items():
            print(f"| {cond} | {label} | {v['first_s']:.2f} | {v['median_s']:.3f} | "
                  f"{v['vs_rbf']:.2f}x |")
    print("\nsolve_to_h5 / rbf reconstruct_to_h5: " + ", ".join(
        f"{cond} {row['solve: solve_to_h5']['vs_rbf']:.2f}x" for cond, row in res.items()))
    print("the median of each round's solve_to_h5 / rbf: " + ", ".join(
        f"{cond} {row['solve: solve_to_h5']['median_round_ratio']:.2f}x"
        for cond, row in res.items()))
    print("each round's ratio: " + "; ".join(
        f"{cond} " + ", ".join(f"{r:.2f}" for r in row["solve: solve_to_h5"]["round_ratios"])
        for cond, row in res.items()))


def long_take(model, out, T=10800):
    """A 3-minute take without gaps to HDF5: rbf, the solve in windows (the default: the first
    windows' frames written while the later ones are solved) and the whole take in one call."""
    rig = _rig("ict_landmarks68.json", model.mesh)
    Wp, _ = preset_curves(model, "performance")
    take = synthesize(model, rig, np.tile(Wp, (-(-T // len(Wp)), 1))[:T], noise_mm=0.2,
                      seed=0).take
    tmpdir = tempfile.TemporaryDirectory(prefix="jaxface-solve-")  # 1.2 GB a file
    tmp = tmpdir.name
    rec = jaxface.Reconstructor(model.mesh, rig, method="rbf")
    runs = {"rbf reconstruct_to_h5": lambda: rec.reconstruct_to_h5(take, os.path.join(tmp, "r.h5"))}
    for label, wf in (("solve_to_h5 (windows)", None), ("solve_to_h5 (whole take)", 0)):
        s = Solver(model, rig, window_frames=wf)
        runs[label] = lambda s=s: s.solve_to_h5(take, os.path.join(tmp, "s.h5"))
    row = _rounds(runs, 3)
    tmpdir.cleanup()
    base = row["rbf reconstruct_to_h5"]["median_s"]
    for v in row.values():
        v["vs_rbf"] = v["median_s"] / base
    out["long"] = {"frames": T, **row}
    print(f"\n### A long take: {T:,} frames without gaps, to HDF5 (median of 3 interleaved "
          "rounds)\n")
    print("| run | median (s) | vs rbf |")
    print("|---|---|---|")
    for label, v in row.items():
        print(f"| {label} | {v['median_s']:.2f} | {v['vs_rbf']:.2f}x |")


def _rss_probe(what: str, T: int, n_missing: int = 1) -> None:
    """In a fresh process: the peak RSS (MB, VmHWM: ru_maxrss would carry the parent's peak
    across the exec) of one run, printed as JSON."""

    def hwm():
        with open("/proc/self/status") as fh:
            return next(int(x.split()[1]) for x in fh if x.startswith("VmHWM")) / 1024

    model = load_blendshapes(ROOT.parent / "shared" / "data" / "ict" / "ict_face.npz"
                             if not os.environ.get("JAXFACE_ICT") else os.environ["JAXFACE_ICT"])
    rig = _rig("ict_landmarks68.json", model.mesh)
    Wp, _ = preset_curves(model, "performance")
    take = synthesize(model, rig, np.tile(Wp, (-(-T // len(Wp)), 1))[:T], noise_mm=0.2,
                      seed=0).take
    m = take.markers.copy()
    rng = np.random.default_rng(0)
    for t in range(1, T):  # n markers missing in every frame but the first
        m[t, rng.choice(m.shape[1], n_missing, replace=False)] = np.nan
    take = jaxface.Take(m, take.names, take.fps, take.units)
    before = hwm()
    tmpdir = tempfile.TemporaryDirectory(prefix="jaxface-solve-")
    out = os.path.join(tmpdir.name, "o.h5")
    t0 = time.perf_counter()
    if what == "rbf":
        jaxface.Reconstructor(model.mesh, rig, method="rbf").reconstruct_to_h5(take, out)
    else:  # "solve": in windows (the default); "solve-whole": the take in one call
        Solver(model, rig, window_frames=0 if what == "solve-whole" else None).solve_to_h5(
            take, out)
    wall = time.perf_counter() - t0
    tmpdir.cleanup()
    print(json.dumps({"peak_mb": hwm(),
                      "before_mb": before, "wall_s": wall}))


def memory(npz, out, T=36000, missing=(1, 12)):
    """Peak RSS of fresh processes: rbf, the solve in windows and in one call, for takes
    missing 1 marker in every frame (the low-rank correction) and 12 (a K x K inverse each)."""
    import subprocess

    runs = ("rbf", "solve", "solve-whole")
    res = {}
    for n in missing:
        r = {}
        for what in runs:
            p = subprocess.run([sys.executable, __file__, "--rss-probe", what, str(T), str(n)],
                               capture_output=True, text=True,
                               env={**os.environ, "JAXFACE_ICT": str(npz)})
            if p.returncode:
                raise RuntimeError(f"rss probe {what}: {p.stderr[-2000:]}")
            r[what] = json.loads(p.stdout.strip().splitlines()[-1])
        for what in runs[1:]:
            r[f"{what} / rbf"] = r[what]["peak_mb"] / r["rbf"]["peak_mb"]
        res[f"{n} missing"] = r
    out["memory"] = res
    print(f"\n### Memory: {T:,} frames to HDF5, markers missing in every frame (peak RSS of a "
          "fresh process, compile included)\n")
    print("| missing per frame | run | peak RSS (MB) | before the run (MB) | wall (s) | vs rbf |")
    print("|---|---|---|---|---|---|")
    for key, r in res.items():
        for what in runs:
            v = r[what]
            ratio = r.get(f"{what} / rbf", 1.0)
            print(f"| {key.split()[0]} | {what} | {v['peak_mb']:.0f} | {v['before_mb']:.0f} | "
                  f"{v['wall_s']:.1f} | {ratio:.2f}x |")


def main(argv=None):
    if argv is None and len(sys.argv) == 5 and sys.argv[1] == "--rss-probe":
        _rss_probe(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--json", default="benchmarks/results/solve.json")
    ap.add_argument("--only", default="recovery,lobo,real,speed,residual")
    ap.add_argument("--quick", action="store_true", help="68 landmarks, JawMoCap, clean only")
    a = ap.parse_args(argv)
    shared = pathlib.Path(a.shared)
    npz = shared / "ict" / "ict_face.npz"
    if not npz.exists():
        print(f"solve: {npz} not found (pass --shared)", file=sys.stderr)
        return 2
    model = load_blendshapes(npz)
    assert all(n in model.names for g in PRESET_GROUPS.values() for n in g)
    out = {"shapes": len(model.names), "vertices": model.mesh.n_vertices}
    parts = a.only.split(",")
    if "recovery" in parts:
        recovery(model, out, a.quick)
    if "lobo" in parts:
        lobo(model, out, a.quick)
    if "real" in parts:
        real(model, shared, out, a.quick)
    if "speed" in parts:
        speed(model, out, a.quick)
    if "speed" in parts or "long" in parts:
        long_take(model, out)
    if "speed" in parts or "memory" in parts:
        memory(npz, out)
    if "residual" in parts:
        residual_smoothing(model, out, a.quick)
    os.makedirs(os.path.dirname(a.json) or ".", exist_ok=True)
    with open(a.json, "w") as fh:
        json.dump(out, fh, indent=1)
    print(f"\nwrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

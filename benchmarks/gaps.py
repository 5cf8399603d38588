#!/usr/bin/env python
"""Gap fills on every real take in ../shared/data, against the published intercorrelation fill.

    python benchmarks/gaps.py [--shared ../shared/data] [--draws 6] [--json PATH] [--quick]
                              [--no-fills] [--no-stabilisation] [--long]

Each take (every ``*.trc`` under ``animface/``) is stabilised once, complete; the fills work in
that head frame, as ``reconstruct`` does. For each gap length (0.1, 0.5, 1, 2 and 5 s) and each
draw, three markers each lose one gap at a random place; then all 8 mouth markers lose the same
2 s. Every method fills the same gappy takes:

* ``linear``, ``cubic``, ``rigid``: jaxface's per-marker fills (``fill_gaps``);
* ``spatial``: a per-frame fit through the markers present (a linear RBF with an affine part on
  the displacements from the rest shape, as the reconstruction's own gap fill);
* ``R2``: Gløersen & Federolf 2016 (PLoS ONE 11(3) e0152616), method R2, implemented here from
  the paper: per missing marker, PCA of the frames without gaps with the columns normalised and
  weighted by exp(-d^2 / (2 * 200 mm^2)) of their distance to it (its own weight 0.02), the
  missing coordinates from the zeroed data's projection;
* ``model``: jaxface's marker-space model (probabilistic PCA learned from the gappy take by EM)
  with the edge correction (``model_fill``);
* ``auto``: cubic for gaps up to the switch, the model beyond (``fill_gaps(method="auto")``).

Error: the distance of every filled sample to the complete take, mean and p95 in mm; time per
fill in seconds.

Then the head (``--stabilisation``, on by default): each take on the ICT face (rig fitted from
docs/examples/animface_landmarks.json, the default method), reconstructed complete and with
30 % of its raw samples dropped (the neutral frame's too), both with ``--stabilize auto``; the
covered face's distance between the two (mean / p95 mm) without a fill and with
``--fill auto``, and on the complete take the largest frame-to-frame step of the covered face
beyond 1.5 x the raw markers' largest step at that frame (+ 0.5 mm), for the head's temporal
prior on and off. Prints markdown tables and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
import warnings

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxface.capture.gaps import fill_gaps  # noqa: E402
from jaxface.capture.model import fit_model, model_fill  # noqa: E402
from jaxface.capture.stabilize import auto_stabilizers, stabilize  # noqa: E402
from jaxface.capture.take import Take  # noqa: E402
from jaxface.io import load_take  # noqa: E402

LENGTHS = (0.1, 0.5, 1.0, 2.0, 5.0)
MOUTH = ("Mouth_Up", "Mouth_Down", "Mouth_UpL1", "Mouth_UpR1", "Mouth_Lend", "Mouth_Rend",
         "Mouth_DownL", "Mouth_DownR")


def r2_fill(X: np.ndarray, scale_mm: float = 200.0, own: float = 0.02,
            energy: float = 0.99) -> np.ndarray:
    """Gløersen & Federolf's R2 on X (T, M, 3) in mm with NaN gaps: each marker with a gap is
    reconstructed separately, its distance weights centred on it."""
    T, M, _ = X.shape
    miss = ~np.isfinite(X).all(2)
    out = X.copy()
    # the data are centred per frame on the mean of the markers without gaps (as the paper)
    full_markers = ~miss.any(0)
    centre = X[:, full_markers].mean(1, keepdims=True)
    D = (X - centre).reshape(T, 3 * M)
    complete = ~miss.any(1)
    ref = np.nanmean(X - centre, axis=0)
    for m in np.nonzero(miss.any(0))[0]:
        d = np.linalg.norm(ref - ref[m], axis=1)
        w = np.exp(-d**2 / (2 * scale_mm**2))
        w[m] = own
        cw = np.repeat(w, 3)
        rows = np.nonzero(miss[:, m])[0]
        # every marker missing in those frames is zeroed in the training data as in the query
        gone = np.repeat(miss[rows].any(0), 3)
        N = D[complete]
        Nz = N.copy()
        Nz[:, gone] = 0.0
        mu_n, mu_z = N.mean(0), Nz.mean(0)
        sd = N.std(0)
        sd[sd == 0] = 1.0
        Nn = (N - mu_n) / sd * cw
        Zn = (Nz - mu_z) / sd * cw
        _, s1, V1 = np.linalg.svd(Nn / np.sqrt(len(Nn) - 1), full_matrices=False)
        _, s2, V2 = np.linalg.svd(Zn / np.sqrt(len(Zn) - 1), full_matrices=False)

        def rank(s):
            e = np.cumsum(s**2) / np.sum(s**2)
            return int(np.searchsorted(e, energy) + 1)

        k = max(rank(s1), rank(s2))
        U1, U2 = V1[:k].T, V2[:k].T
        Mz = np.where(gone[None], 0.0, D[rows])
        Mn = (Mz - mu_z) / sd * cw
        rec = Mn @ U2 @ (U1.T @ U2).T @ U1.T
        rec = mu_n + rec * sd / cw
        out[rows, m] = rec[:, 3 * m:3 * m + 3] + centre[rows, 0]
    return out


def spatial_fill(X: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per frame, a linear RBF with an affine part through the present markers' displacements
    from the rest shape, at the missing ones."""
    from scipy.interpolate import RBFInterpolator

    out = X.copy()
    miss = ~np.isfinite(X).all(2)
    for t in np.nonzero(miss.any(1))[0]:
        ok = ~miss[t]
        f = RBFInterpolator(ref[ok], X[t, ok] - ref[ok], kernel="linear", degree=1)
        out[t, ~ok] = ref[~ok] + f(ref[~ok])
    return out


def draws(T, M, fps, length, n, rng, mouth=None):
    """Masks (T, M) of the gaps: three markers (or the mouth cluster) each losing one gap."""
    L = max(1, int(round(length * fps)))
    for _ in range(n):
        mask = np.zeros((T, M), bool)
        markers = mouth if mouth is not None else rng.choice(M, 3, replace=False)
        s0 = int(rng.integers(1, T - L - 1))
        for m in markers:
            s = s0 if mouth is not None else int(rng.integers(1, T - L - 1))
            mask[s:s + L, m] = True
        yield mask


def run_take(path, n_draws, seed, quick=False):
    take = load_take(path)
    st = stabilize(take, auto_stabilizers(take), 0).take  # the complete take's head frame
    truth = st.markers.astype(np.float64)
    T, M, _ = truth.shape
    ref = np.median(truth, axis=0)
    rng = np.random.default_rng(seed)
    cases = [(f"{L:g} s", L, None) for L in LENGTHS]
    mouth = [st.names.index(n) for n in MOUTH if n in st.names]
    if len(mouth) == len(MOUTH):
        cases.append(("mouth 2 s", 2.0, mouth))
    methods = ["linear", "cubic", "rigid", "spatial", "R2", "model", "auto"]
    if quick:
        methods = ["cubic", "R2", "model", "auto"]
    rows = {}
    for label, L, cl in cases:
        errs = {k: [] for k in methods}
        secs = {k: [] for k in methods}
        for mask in draws(T, M, take.fps, L, n_draws, rng, cl):
            X = truth.copy()
            X[mask] = np.nan
            gappy = Take(X.astype(np.float32), st.names, st.fps, st.units)
            for k in methods:
                t0 = time.perf_counter()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    if k in ("linear", "cubic", "rigid", "auto"):
                        Y = fill_gaps(gappy, k)[0].markers.astype(np.float64)
                    elif k == "spatial":
                        Y = spatial_fill(X, ref)
                    elif k == "R2":
                        Y = r2_fill(X)
                    else:
                        Y = model_fill(gappy, fit_model(gappy))[0].markers.astype(np.float64)
                secs[k].append(time.perf_counter() - t0)
                e = np.linalg.norm(Y[mask] - truth[mask], axis=1)
                errs[k].append(np.where(np.isfinite(e), e, np.nan))
        rows[label] = {k: {"mean": float(np.nanmean(np.concatenate(errs[k]))),
                           "p95": float(np.nanpercentile(np.concatenate(errs[k]), 95)),
                           "unfilled": int(np.isnan(np.concatenate(errs[k])).sum()),
                           "seconds": float(np.median(secs[k]))} for k in methods}
    return {"take": pathlib.Path(path).stem, "frames": T, "markers": M, "cases": rows}


def table(res) -> str:
    cases = list(res["cases"])
    methods = list(res["cases"][cases[0]])
    out = [f"### {res['take']} ({res['frames']} frames, {res['markers']} markers): mean / p95 mm",
           "", "| gap | " + " | ".join(methods) + " | auto / R2 |",
           "|---" * (len(methods) + 2) + "|"]
    for c in cases:
        r = res["cases"][c]
        cells = [f"{r[k]['mean']:.2f} / {r[k]['p95']:.2f}" for k in methods]
        ratio = r["auto"]["mean"] / r["R2"]["mean"] if "auto" in r else float("nan")
        out.append(f"| {c} | " + " | ".join(cells) + f" | {ratio:.2f} |")
    secs = {k: np.median([res["cases"][c][k]["seconds"] for c in cases]) for k in methods}
    out.append("")
    out.append("time per fill (s, median): " + ", ".join(f"{k} {v:.3f}" for k, v in
                                                        secs.items()))
    return "\n".join(out)


def _covered(mesh, rig, mm=15.0):
    cp = rig.control_points(mesh.vertices)
    d = np.linalg.norm(mesh.vertices[:, None] - cp[None], axis=-1).min(1) * 10.0  # cm -> mm
    return d <= mm


def stabilisation(path, shared, seed=0):
    """The head pose with and without gaps, and its steps (see the module's docstring)."""
    import jaxface
    import jaxface.capture.stabilize as S
    from jaxface.capture.preprocess import preprocess
    from jaxface.face.rigfit import fit_rig

    d = np.load(shared / "ict" / "ict_face.npz")
    nv, nf = int(d["face_region_nverts"]), int(d["face_region_nfaces"])
    mesh = jaxface.Mesh(d["neutral"][:nv], d["faces"][:nf])
    lm = json.loads((ROOT / "docs" / "examples" / "animface_landmarks.json").read_text())
    take = load_take(path)
    rig, _ = fit_rig(mesh, take, lm["markers"])
    take = take.select(rig.marker_names)
    rec = jaxface.Reconstructor(mesh, rig)
    cov = _covered(mesh, rig)
    rng = np.random.default_rng(seed)
    X = take.markers.copy()
    X[rng.uniform(size=X.shape[:2]) < 0.3] = np.nan
    gappy = Take(X, take.names, take.fps, take.units)
    out = {"take": pathlib.Path(path).stem}

    def run(tk, **kw):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pp = preprocess(tk, rig=rig, stabilize="auto", **kw)
            return rec.reconstruct(pp.take), pp

    default = S.stabilize.__defaults__
    for prior in (S.POSE_PRIOR, 0.0):
        names = list(S.stabilize.__code__.co_varnames[:S.stabilize.__code__.co_argcount])
        S.stabilize.__defaults__ = tuple(prior if n == "prior" else v for n, v in
                                         zip(names[-len(default):], default, strict=True))
        try:
            P0, pp0 = run(take)
            raw = take.markers.astype(np.float64)
            rs = np.linalg.norm(np.diff(raw, axis=0), axis=-1).max(1)  # raw markers' step
            fs = np.linalg.norm(np.diff(P0[:, cov].astype(np.float64), axis=0),
                                axis=-1).max(1) * 10.0
            key = "prior" if prior else "no prior"
            out[f"step beyond 1.5 raw + 0.5 mm ({key})"] = float(np.max(fs - 1.5 * rs - 0.5))
            out[f"largest face step where raw < 0.3 mm ({key})"] = float(
                np.max(np.where(rs < 0.3, fs, 0.0)))
            for label, kw in (("no fill", {}), ("fill auto", {"fill": "auto"})):
                P1, _ = run(gappy, **kw)
                e = np.linalg.norm(P1[:, cov] - P0[:, cov], axis=-1).ravel() * 10.0
                out[f"30 % dropped, {label} ({key})"] = {"mean": float(e.mean()),
                                                         "p95": float(np.percentile(e, 95))}
        finally:
            S.stabilize.__defaults__ = default
    return out


def long_take(path, repeats: int = 23, seed: int = 0) -> dict:
    """A 10-minute take (the stabilised take repeated) with 0.2 % of the samples starting a gap of
    0.2-2 s: the time of ``fill_gaps(auto)``, of the model's fit and of the model's fill."""
    from jaxface.capture.model import fit_model as fit

    take = load_take(path)
    st = stabilize(take, auto_stabilizers(take)).take
    X = np.concatenate([st.markers] * repeats)
    rng = np.random.default_rng(seed)
    for m in range(X.shape[1]):
        for s0 in rng.choice(len(X) - 130, int(len(X) * 0.002), replace=False):
            X[s0:s0 + rng.integers(12, 120), m] = np.nan
    g = Take(X, st.names, st.fps, st.units)
    t0 = time.perf_counter()
    fill_gaps(g, "auto")
    t1 = time.perf_counter()
    model = fit(g)
    t2 = time.perf_counter()
    model_fill(g, model)
    t3 = time.perf_counter()
    return {"frames": len(X), "missing": float(np.isnan(X[..., 0]).mean()),
            "auto_s": t1 - t0, "fit_s": t2 - t1, "model_fill_s": t3 - t2}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shared", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--draws", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="cubic, R2, model and auto only")
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "gaps.json"))
    ap.add_argument("--no-fills", action="store_true", help="only the stabilisation tables")
    ap.add_argument("--no-stabilisation", action="store_true", help="only the fill tables")
    ap.add_argument("--long", action="store_true",
                    help="also time the fill of a 10-minute take (JawMoCap repeated)")
    a = ap.parse_args(argv)
    takes = sorted(pathlib.Path(a.shared, "animface").glob("*.trc"))
    if not takes:
        print(f"no takes under {a.shared}/animface", file=sys.stderr)
        return 2
    results, heads = [], []
    for p in takes if not a.no_fills else []:
        r = run_take(p, a.draws, a.seed, a.quick)
        results.append(r)
        print(table(r), "\n", flush=True)
    ict = pathlib.Path(a.shared, "ict", "ict_face.npz")
    if not a.no_stabilisation and ict.exists():
        print("### The head pose on the ICT face (covered face, mm)\n")
        for p in takes:
            h = stabilisation(p, pathlib.Path(a.shared), a.seed)
            heads.append(h)
            for k, v in h.items():
                if k != "take":
                    val = f"{v['mean']:.2f} / {v['p95']:.2f}" if isinstance(v, dict) else f"{v:.2f}"
                    print(f"| {h['take']} | {k} | {val} |", flush=True)
    long = None
    if a.long:
        long = long_take(takes[-1])
        print(f"\n10-minute take ({long['frames']} frames, {long['missing']:.1%} missing): "
              f"auto fill {long['auto_s']:.1f} s (model fit {long['fit_s']:.1f} s, model fill "
              f"{long['model_fill_s']:.1f} s)")
    pathlib.Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(a.json).write_text(json.dumps({"fills": results, "head": heads,
                                                "long_take": long}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python
"""The jaw-skinned null-space experiment for ``method="surface"`` (docs/research.md).

    python benchmarks/experiments/surface_jaw.py [--ict ../shared/data/ict]
        [--layout ict_landmarks66.json]

The surface operator S (V, M) interpolates the marker motion d with the thin plate in tension.
Here it gets a null space of jaw-skinned affine fields: u = Phi a + S (d - Phi_m a), with
Phi = [w, w x, w y, w z] for a per-vertex jaw weight w and a fitted in the energy norm
(K = S^T Q S), so a rigid jaw motion skinned by w is reproduced exactly while the result stays one
dense (V, M) operator. It tries weight maps from the marker labels, the mouth slit, the
character's jaw side shapes and (as an oracle) the jawOpen truth, and prints mean / p95 mm per
expression (single blendshapes at weight 1) over the covered face.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import jaxface
from jaxface.deform.methods.surface import laplacian
from jaxface.evaluate.truth import covered_mask
from jaxface.solve.blendshapes import PRESET_GROUPS, load_blendshapes

ROOT = pathlib.Path(__file__).resolve().parents[2]
LOWER = ["LowerLipL2", "LowerLipL1", "LowerLipM", "LowerLipR1", "LowerLipR2", "InnerLowerL",
         "InnerLowerM", "InnerLowerR"]
CHIN = ["Jaw06", "Jaw07", "Jaw08", "Jaw09", "Jaw10"]


def rigid_field(X, D, frac=0.7):
    """The rigid motion (Kabsch) of the vertices that move most in D, as a field on X."""
    m = np.linalg.norm(D, axis=1) > frac * np.linalg.norm(D, axis=1).max()
    P0, P1 = X[m], X[m] + D[m]
    c0, c1 = P0.mean(0), P1.mean(0)
    U, _, Vt = np.linalg.svd((P0 - c0).T @ (P1 - c1))
    R = (U @ Vt).T
    return (X - c0) @ R.T + c1 - X


def weights_from(X, shapes, lo=0.0, hi=1.0):
    """Least-squares per-vertex weight of each shape's displacement along its rigid field."""
    num = np.zeros(len(X))
    den = np.zeros(len(X))
    for D in shapes:
        J = rigid_field(X, D)
        num += (D * J).sum(1)
        den += (J * J).sum(1)
    return np.clip(num / np.maximum(den, 1e-12), lo, hi)


def load_case(ict, layout):
    """The ICT face region, a shipped layout (units cm), the marker sampling matrix B (M, V),
    the covered face and the single-expression displacements; None (with a message) if the
    data is missing."""
    npz = pathlib.Path(ict) / "ict_face.npz"
    if not npz.exists():
        print(f"{pathlib.Path(sys.argv[0]).name}: {npz} not found (pass --ict)", file=sys.stderr)
        return None
    warnings.filterwarnings("ignore")
    model = load_blendshapes(npz)
    mesh = model.mesh
    X = mesh.vertices.astype(np.float64)
    lay = ROOT / "docs" / "examples" / layout
    if not lay.exists():
        shipped = ", ".join(sorted(p.name for p in lay.parent.glob("ict_*.json")))
        print(f"{pathlib.Path(sys.argv[0]).name}: --layout {layout!r} is not in docs/examples "
              f"(shipped: {shipped})", file=sys.stderr)
        return None
    rig = jaxface.load_rig(lay, mesh)
    rig = jaxface.Rig(rig.marker_names, rig.marker_vertices, rig.marker_weights, units="cm",
                      regions=rig.regions)
    names = list(rig.marker_names)
    B = np.zeros((rig.n_markers, mesh.n_vertices))
    for m in range(rig.n_markers):
        for v, wt in zip(rig.marker_vertices[m], rig.marker_weights[m], strict=True):
            B[m, v] += wt
    cov = covered_mask(mesh.vertices, B @ X, 15.0, "cm")
    expr = {g: sum(model.deltas[model.index(n)].astype(np.float64) for n in ns)
            for g, ns in PRESET_GROUPS.items()}
    return model, mesh, X, rig, names, B, cov, expr


def parse_case(doc, argv, json_default=None):
    """The command line shared by the surface experiments (--ict, --layout, [--json]), and the
    case it names (see load_case)."""
    ap = argparse.ArgumentParser(description=doc,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ict", default=str(ROOT.parent / "shared" / "data" / "ict"))
    ap.add_argument("--layout", default="ict_landmarks66.json")
    if json_default:
        ap.add_argument("--json", default=json_default)
    a = ap.parse_args(argv)
    return a, load_case(a.ict, a.layout)


def mouth_slit(mesh, X, B, names):
    """The mouth-slit boundary loop (the one nearest the inner lower lip, or the mouth
    markers) and its two corner vertices (its x extremes)."""
    il = (B @ X)[names.index("InnerLowerM")] if "InnerLowerM" in names else (B @ X).mean(0)
    loop = np.asarray(min(mesh.boundary_loops,
                          key=lambda lp: np.linalg.norm(X[lp] - il, axis=1).min()))
    return loop, loop[[int(np.argmin(X[loop, 0])), int(np.argmax(X[loop, 0]))]]


def main(argv=None):
    a, case = parse_case(__doc__, argv)
    if case is None:
        return 2
    model, mesh, X, rig, names, B, cov, expr = case
    S = jaxface.Reconstructor(mesh, rig, method="surface").W
    L, Mm = laplacian(mesh)
    Minv = sp.diags(1.0 / Mm.diagonal())
    Q = L @ Minv @ L + L  # the default energy (tension 10 mm = 1 cm)
    K = S.T @ (Q @ S)
    c = X.mean(0)
    Xn = (X - c) / np.abs(X - c).max()

    def skinned(w):
        Phi = np.stack([w, *(w[:, None] * Xn).T], 1)
        Pm = B @ Phi
        G = np.linalg.solve(Pm.T @ K @ Pm, Pm.T @ K)
        return Phi @ G + S @ (np.eye(len(names)) - Pm @ G)

    def label(ms):
        x = np.zeros(len(names))
        x[[names.index(n) for n in ms if n in names]] = 1.0
        return x

    # mouth slit halves: the boundary loop nearest the inner lower lip, split at its x extremes
    loop, _ = mouth_slit(mesh, X, B, names)
    i0, i1 = sorted((int(np.argmin(X[loop, 0])), int(np.argmax(X[loop, 0]))))
    arcs = [loop[i0 : i1 + 1], np.concatenate([loop[i1:], loop[: i0 + 1]])]
    lower, upper = sorted(arcs, key=lambda arc: X[arc, 1].mean())
    fixed = np.concatenate([lower, upper, [rig.marker_vertices[names.index(n), 0]
                                           for n in LOWER + CHIN if n in names]])
    vals = np.concatenate([np.ones(len(lower)), np.zeros(len(upper)),
                           np.ones(len(fixed) - len(lower) - len(upper))])
    fixed, ui = np.unique(fixed, return_index=True)
    vals = vals[ui]
    free = np.setdiff1d(np.arange(len(X)), fixed)
    Qb = (L @ Minv @ L).tocsr()
    w_slit = np.zeros(len(X))
    w_slit[fixed] = vals
    w_slit[free] = spla.spsolve(Qb[free][:, free].tocsc(), -Qb[free][:, fixed] @ vals)

    w_open = weights_from(X, [expr["jawOpen"]])
    maps = {
        "none (default surface)": None,
        "tension interpolation of lower-lip + chin labels": np.clip(S @ label(LOWER + CHIN), 0, 1),
        "interpolated true marker weights (oracle at markers)": np.clip(S @ (B @ w_open), 0, 1),
        "biharmonic, mouth slit lower = 1 / upper = 0": np.clip(w_slit, 0, 1),
        "fitted to jawLeft / jawRight / jawForward": weights_from(
            X, [model.deltas[model.index(n)].astype(np.float64)
                for n in ("jawLeft", "jawRight", "jawForward")]),
        "fitted to the jawOpen truth (oracle)": w_open,
        "fitted to the jawOpen truth, in [-0.2, 1.2] (oracle)": weights_from(
            X, [expr["jawOpen"]], -0.2, 1.2),
    }
    rows = [("rbf (linear)", jaxface.Reconstructor(mesh, rig, method="rbf").W)]
    rows += [(k, S if w is None else skinned(w)) for k, w in maps.items()]
    print(f"\n{a.layout}: covered face ({int(cov.sum())} vertices), mean / p95 mm\n")
    print("| jaw weight map | " + " | ".join(expr) + " |")
    print("|---|" + "---|" * len(expr))
    for label_, W in rows:
        cells = []
        for D in expr.values():
            e = np.linalg.norm(W @ (B @ D) - D, axis=1)[cov] * 10.0
            cells.append(f"{e.mean():.2f} / {np.percentile(e, 95):.2f}")
        print(f"| {label_} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

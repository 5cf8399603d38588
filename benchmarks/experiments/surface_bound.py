#!/usr/bin/env python
"""How close can a mask-free interpolant get to the jawOpen goal of ``method="surface"``?

    python benchmarks/experiments/surface_bound.py [--ict ../shared/data/ict]
        [--layout ict_landmarks66.json] [--json benchmarks/results/surface_bound.json]

Builds a pool of mask-free operators (Euclidean RBF, the surface energies from harmonic to pure
biharmonic, two energies with other boundary behaviour, RBF on biharmonic distance, a blend, and
an affine fit or a smoothed RBF plus the surface interpolant of its residual)
and, for the ICT jawOpen shape at weight 1, reports per operator the covered-face error
(mean / p95 mm), the motion of the two inner mouth corners (truth and result) and where the
vertices above 1.5 mm lie. Then two oracles that use the truth, per vertex:

* the best operator of the pool at each vertex;
* the best convex combination of the pool's results at each vertex.

Any method that picks or blends these operators per vertex (by geometry, by distance to the
mouth slit, by how much Euclidean and surface neighbourhoods disagree, ...) can do no better
than the oracles. The pool with masks (the paper's regions, and the upper face driven without the
lower-lip markers) is reported beside it. Prints markdown, writes JSON.

The two extra energies (not options of ``surface``; they lost):

* ``interior rows``: ``L_i^T M^-1 L_i + L / ell^2`` with the Laplacian rows of the border
  vertices dropped, the natural boundary conditions of the continuous thin plate (no flattening
  at the mouth slit, the eye holes and the outer border);
* ``ambient affine``: ``sum_edges w_ij (u_j - u_i - a_i . (x_j - x_i))^2 / h^2 +
  sum_edges w_ij |a_i - a_j|^2`` with a 3-D gradient ``a_i`` per vertex as auxiliary unknowns:
  its null space is exactly the affine functions of the 3-D position, so the motion of a rigid
  jaw (affine in x) is reproduced on the curved chin, where the Laplacian energies sag.
"""

from __future__ import annotations

import json
import pathlib
import sys
import time

import numpy as np
import scipy.sparse as sp
from scipy.optimize import nnls
from scipy.spatial import cKDTree

import jaxface
from jaxface.deform.methods.surface import constrained_minimiser, laplacian

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from surface_jaw import mouth_slit, parse_case  # noqa: E402


def interior_rows_energy(L, Minv, border, ell):
    Li = sp.diags((~border).astype(float)) @ L
    return Li.T @ Minv @ Li + L / ell**2


def ambient_affine_operator(X, L, B):
    """The ``ambient affine`` energy (module docstring), minimised with the markers fixed."""
    V = len(X)
    up = sp.triu(L, 1).tocoo()
    i = np.concatenate([up.row, up.col])
    j = np.concatenate([up.col, up.row])
    w = np.maximum(-np.concatenate([up.data, up.data]), 0.0) + 1e-3
    dX = X[j] - X[i]
    E = np.arange(len(i))
    # residual of the local affine fit along each directed edge; unknowns [u, a_x, a_y, a_z]
    G = sp.csr_matrix((np.concatenate([np.ones(len(i)), -np.ones(len(i)), *(-dX.T)]),
                       (np.tile(E, 5), np.concatenate([j, i, V + 3 * i, V + 3 * i + 1,
                                                       V + 3 * i + 2]))), shape=(len(i), 4 * V))
    h2 = float(np.mean((dX**2).sum(1)))
    Lg = sp.csr_matrix((w / 2, (i, j)), shape=(V, V))
    Lg = sp.diags(np.asarray(Lg.sum(1)).ravel()) - Lg
    Q = G.T @ sp.diags(w) @ G / h2
    for k in range(3):
        Pk = sp.csr_matrix((np.ones(V), (np.arange(V), V + 3 * np.arange(V) + k)),
                           shape=(V, 4 * V))
        Q = Q + Pk.T @ Lg @ Pk
    A = sp.hstack([sp.csr_matrix(B), sp.csr_matrix((B.shape[0], 3 * V))]).tocsr()
    return constrained_minimiser(Q.tocsr(), A, B.shape[0])[:V]


def pool(mesh, rig, X, B):
    """Mask-free operators (V, M), by label."""
    L, Mm = laplacian(mesh)
    Minv = sp.diags(1.0 / Mm.diagonal())
    border = np.zeros(len(X), bool)
    for lp in mesh.boundary_loops:
        border[lp] = True
    ops = {"rbf linear": dict(method="rbf", kernel="linear"),
           "surface harmonic (membrane)": dict(method="surface", alpha=0.0)}
    for ell in (3.0, 6.0, 10.0, 15.0, 30.0):
        ops[f"surface tension {ell:g} mm" + (" (default)" if ell == 10.0 else "")] = dict(
            method="surface", tension_mm=ell)
    ops["surface biharmonic"] = dict(method="surface", tension_mm=None)
    ops["surface bdist"] = dict(method="surface", variant="bdist")
    ops["blend 0.3 biharmonic + 0.7 bdist"] = dict(method="surface", variant="blend",
                                                   blend=0.3, tension_mm=None)
    out = {k: jaxface.Reconstructor(mesh, rig, **kw).W for k, kw in ops.items()}
    for ell_mm in (6.0, 10.0):
        Q = interior_rows_energy(L, Minv, border, ell_mm / 10.0)  # rig units: cm
        out[f"interior rows, tension {ell_mm:g} mm"] = constrained_minimiser(
            Q.tocsr(), sp.csr_matrix(B), B.shape[0])
    out["ambient affine (3-D linear precision)"] = ambient_affine_operator(X, L, B)
    # a global term plus the default surface interpolant of its residual at the markers
    S, eye = out["surface tension 10 mm (default)"], np.eye(B.shape[0])
    P = np.c_[np.ones(len(X)), X]
    Aff = P @ np.linalg.solve((B @ P).T @ (B @ P), (B @ P).T)
    out["affine fit + surface residual"] = Aff + S @ (eye - B @ Aff)
    R = jaxface.Reconstructor(mesh, rig, method="rbf", smoothing=1.0).W
    out["smoothed rbf (1.0) + surface residual"] = R + S @ (eye - B @ R)
    return out


def masked(mesh, rig):
    lower = rig.regions["lower_lip"]["around"]
    best = {**rig.regions, "upper_face": {"markers": [n for n in rig.marker_names
                                                       if n not in lower]}}
    return {"regions (paper)": jaxface.Reconstructor(mesh, rig, method="regions").W,
            "regions, upper face w/o lower lip": jaxface.Reconstructor(
                mesh, rig, method="regions", regions=best).W}


def oracles(results, truth):
    """Per-vertex best pick and best convex combination of the results (K, n, 3)."""
    err = np.linalg.norm(results - truth[None], axis=2)
    pick = err.min(0)
    comb = np.empty(truth.shape[0])
    for v in range(truth.shape[0]):
        A = results[:, v].T  # (3, K): convex weights via NNLS with a heavy sum-to-one row
        w, _ = nnls(np.vstack([A, 1e3 * np.ones((1, A.shape[1]))]),
                    np.concatenate([truth[v], [1e3]]))
        comb[v] = np.linalg.norm(A @ w - truth[v])
    return pick, comb


def main(argv=None):
    a, case = parse_case(__doc__, argv, "benchmarks/results/surface_bound.json")
    if case is None:
        return 2
    model, mesh, X, rig, names, B, cov, expr = case
    D = expr["jawOpen"]
    _, corners = mouth_slit(mesh, X, B, names)
    dc = cKDTree(X[corners]).query(X)[0] * 10.0  # mm to the nearest inner mouth corner
    near = cov & (dc < 5.0)
    t0 = time.perf_counter()
    mask_free = pool(mesh, rig, X, B)
    with_masks = masked(mesh, rig)
    build_s = time.perf_counter() - t0
    rows, res = [], {}
    tip_true = float(np.linalg.norm(D[corners], axis=1).mean() * 10)

    def row(label, U):
        e = np.linalg.norm(U - D, axis=1) * 10.0
        bad = cov & (e > 1.5)
        r = dict(label=label, mean=float(e[cov].mean()), p95=float(np.percentile(e[cov], 95)),
                 tip=float(np.linalg.norm(U[corners], axis=1).mean() * 10),
                 bad_near=int((bad & near).sum()), bad_far=int((bad & ~near).sum()))
        rows.append(r)
        return r

    for group in (mask_free, with_masks):
        for label, W in group.items():
            res[label] = W @ (B @ D)
            row(label, res[label])
    for pool_label, keys in (("mask-free pool", list(mask_free)),
                             ("pool with masks", list(mask_free) + list(with_masks))):
        R = np.stack([res[k] for k in keys])[:, cov]
        pick, comb = oracles(R, D[cov])
        for what, e in (("best operator per vertex", pick),
                        ("best convex combination per vertex", comb)):
            ecov = np.zeros(len(X))
            ecov[cov] = e * 10.0
            rows.append(dict(label=f"oracle: {what}, {pool_label} ({len(keys)})",
                             mean=float(ecov[cov].mean()),
                             p95=float(np.percentile(ecov[cov], 95)), tip=None,
                             bad_near=int((cov & near & (ecov > 1.5)).sum()),
                             bad_far=int((cov & ~near & (ecov > 1.5)).sum())))
    allowed = int(np.floor(0.05 * cov.sum()))
    print(f"\n{a.layout}: jawOpen at weight 1, covered face ({int(cov.sum())} vertices; the "
          f"p95 <= 1.5 mm goal allows {allowed} above 1.5 mm), {int(near.sum())} of them within "
          f"5 mm of the inner mouth corners; corner motion truth {tip_true:.1f} mm; "
          f"operators built in {build_s:.0f} s\n")
    print("| operator | mean / p95 mm | inner-corner motion mm | > 1.5 mm within 5 mm of the "
          "corners | > 1.5 mm elsewhere |")
    print("|---|---|---|---|---|")
    for r in rows:
        tip = "—" if r["tip"] is None else f"{r['tip']:.1f}"
        print(f"| {r['label']} | {r['mean']:.2f} / {r['p95']:.2f} | {tip} | {r['bad_near']} | "
              f"{r['bad_far']} |")
    if a.json:
        p = pathlib.Path(a.json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(dict(layout=a.layout, covered=int(cov.sum()), allowed=allowed,
                                     near_corners=int(near.sum()), corner_truth_mm=tip_true,
                                     rows=rows), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

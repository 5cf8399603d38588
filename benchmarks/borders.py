#!/usr/bin/env python
"""Mesh borders across the forehead: a face mesh that ends a little above the brows.

    python benchmarks/borders.py [--ict ../shared/data/ict] [--cut-mm 20]
                                 [--json benchmarks/results/borders.json]

The ICT face region cut --cut-mm above the highest brow landmark (a border across the
forehead, as on face meshes such as MediaPipe's canonical face), at full resolution and
decimated to about 1,400 and 670 vertices (VTK's decimate_pro, which keeps a subset of the
original vertices, so the blendshape truth carries over exactly). Markers: the 68 landmarks
(the nearest kept vertex; markers that fall on one vertex are merged). For a brow raise, a jaw
opening and a smile at weight 1, per method: the error on the forehead border vertices (mean /
max, mm) and its roughness, the largest |u_i - (u_prev + u_next)/2| along the border loop (mm),
beside the truth's own. Prints markdown, writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import warnings

import numpy as np
from scipy.spatial import cKDTree

import jaxface
from jaxface.deform.methods.surface import constraint_matrix
from jaxface.solve.blendshapes import load_blendshapes, preset_curves

ROOT = pathlib.Path(__file__).resolve().parents[1]
METHODS = {"rbf (far field off)": dict(method="rbf", far_field_mm=None),
           "rbf": dict(method="rbf"),
           "surface (far field off)": dict(method="surface", far_field_mm=None),
           "surface": dict(method="surface")}
EXPRS = ("browInnerUp", "jawOpen", "smile")


def cut_mesh(model, rig0, cut_mm):
    X0 = model.mesh.vertices
    idx0 = rig0.marker_vertices[:, 0]
    brows = [i for i, n in enumerate(rig0.marker_names) if n.startswith("Brow")]
    top = X0[idx0[brows], 1].max() + cut_mm / 10.0
    F = np.asarray(model.mesh.faces)
    keepf = (X0[F, 1] <= top).all(1)
    used = np.unique(F[keepf])
    remap = -np.ones(len(X0), np.int64)
    remap[used] = np.arange(len(used))
    return jaxface.Mesh(X0[used], remap[F[keepf]]), used, remap[idx0], top


def decimate(mesh, keep_idx, reduction):
    import pyvista as pv

    tri = mesh.triangles
    pd = pv.PolyData(mesh.vertices, np.c_[np.full(len(tri), 3), tri].ravel())
    dec = pd.decimate_pro(reduction, preserve_topology=True, boundary_vertex_deletion=True)
    Xd = np.asarray(dec.points, np.float64)
    d, near = cKDTree(mesh.vertices).query(Xd)
    assert d.max() < 1e-9, "decimate_pro moved a vertex"
    return jaxface.Mesh(Xd, dec.faces.reshape(-1, 4)[:, 1:]), near


def measure(mesh, names, marker_idx, truth, segs, top):
    mi = np.asarray(marker_idx)
    _, first = np.unique(mi, return_index=True)
    first = np.sort(first)
    rig = jaxface.Rig(tuple(names[i] for i in first), mi[first], units="cm")
    X = mesh.vertices
    outer = max(mesh.boundary_loops, key=len)
    on_top = np.nonzero(X[outer, 1] > top - 0.6)[0]
    border = outer[on_top]
    n = len(outer)

    def rough(U):
        a, c = outer[(on_top - 1) % n], outer[(on_top + 1) % n]
        return float(np.linalg.norm(U[border] - 0.5 * (U[a] + U[c]), axis=1).max() * 10.0)

    B = constraint_matrix(rig, mesh.n_vertices)
    out = {"vertices": mesh.n_vertices, "markers": rig.n_markers,
           "border_vertices": int(border.size), "methods": {}}
    for label, kw in METHODS.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rec = jaxface.Reconstructor(mesh, rig, cross_map=False, **kw)
        res = {}
        for s in segs:
            if s["name"] not in EXPRS:
                continue
            D = truth[s["peak"]] - X
            U = rec.W @ (B @ D)
            e = np.linalg.norm(U[border] - D[border], axis=1) * 10.0
            res[s["name"]] = {"mean_mm": float(e.mean()), "max_mm": float(e.max()),
                              "rough_mm": rough(U), "truth_rough_mm": rough(D)}
        out["methods"][label] = res
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ict", default=str(ROOT.parent / "shared" / "data" / "ict"))
    ap.add_argument("--cut-mm", type=float, default=20.0)
    ap.add_argument("--json", default="benchmarks/results/borders.json")
    a = ap.parse_args(argv)
    npz = pathlib.Path(a.ict) / "ict_face.npz"
    if not npz.exists():
        print(f"borders: {npz} not found (pass --ict)", file=sys.stderr)
        return 2
    model = load_blendshapes(npz)
    rig0 = jaxface.load_rig(ROOT / "docs" / "examples" / "ict_landmarks68.json", model.mesh)
    W, segs = preset_curves(model, "each")
    truth0 = model.frames(W)
    mesh, used, midx, top = cut_mesh(model, rig0, a.cut_mm)
    truth = truth0[:, used]
    results = {"full resolution": measure(mesh, rig0.marker_names, midx, truth, segs, top)}
    for red in (0.85, 0.93):
        dm, near = decimate(mesh, midx, red)
        mi = cKDTree(dm.vertices).query(mesh.vertices[midx])[1]
        results[f"decimated {red:.0%}"] = measure(dm, rig0.marker_names, mi, truth[:, near],
                                                  segs, top)
    print(f"\n### a face mesh cut {a.cut_mm:g} mm above the brows: the forehead border, error "
          "mean / max and roughness (truth's roughness), mm\n")
    print("| mesh | method | " + " | ".join(EXPRS) + " |")
    print("|---|---|" + "---|" * len(EXPRS))
    for mname, r in results.items():
        for label, res in r["methods"].items():
            cells = [f"{res[x]['mean_mm']:.2f} / {res[x]['max_mm']:.2f}, rough "
                     f"{res[x]['rough_mm']:.2f} ({res[x]['truth_rough_mm']:.2f})" for x in EXPRS]
            print(f"| {mname}: {r['vertices']} vertices, {r['border_vertices']} on the border | "
                  f"{label} | " + " | ".join(cells) + " |")
    os.makedirs(os.path.dirname(a.json) or ".", exist_ok=True)
    with open(a.json, "w") as fh:
        json.dump(results, fh, indent=1)
    print(f"\nwrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

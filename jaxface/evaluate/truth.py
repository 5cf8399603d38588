"""Accuracy of a result against dense ground truth (``jaxface evaluate``), in millimetres.

Masks: the whole mesh; the **covered face** (vertices within 15 mm of some control point: no
method can know what happens far from every marker); named regions. Regions come from
``--region-mask`` (JSON name -> vertex list) or are found from the mesh (Y up): the mouth slit is
the lowest boundary loop other than the widest (the face's outer border, or a head's neck
opening), the lips are the vertices within 12 mm of it over the surface
(upper/lower by side of the slit), the eyes within 12 mm of the other inner loops, the rest is
everything else.

Lip metrics: **upper-lip drag** (mean error of upper-lip vertices in frames where, in the truth,
only the lower lip / jaw moves: the lower lip moves > 1 mm on average and the upper lip less than
half of that), **lower-lip follow** (mean error
of lower-lip vertices in those frames), **lip gap error** (error of the distance between each
inner upper-lip vertex of the slit and the lower one facing it), and the largest **step across
region borders** other than the lips (relative to the truth's own motion across the edge).
"""

from __future__ import annotations

import numpy as np

from ..errors import JaxfaceError
from ..face.mesh import Mesh
from ..face.regions import geodesic_from, lower_side, mouth_frame
from ..io.h5 import finite_frames, open_result
from ..units import scale_factor
from .metrics import border_steps, covered_mask, edge_list


def auto_regions(mesh: Mesh, radius: float) -> dict[str, np.ndarray]:
    """Boolean masks upper_lip, lower_lip, lips, eyes, rest and the inner-lip pairs (K, 2)."""
    loops = mesh.boundary_loops
    V = mesh.n_vertices
    X = mesh.vertices
    out: dict[str, np.ndarray] = {}
    if len(loops) < 2:
        return out
    # the outer border is the widest loop (a face's edge; on a whole head the neck's opening,
    # which is the lowest loop and no mouth); the mouth the lowest of the others
    outer = max(range(len(loops)), key=lambda k: np.ptp(X[loops[k]], axis=0).max())
    inner = [lp for k, lp in enumerate(loops) if k != outer]
    mouth = min(inner, key=lambda lp: X[lp, 1].mean())
    d = geodesic_from(mesh, mouth, limit=radius * 1.01)
    lips = d <= radius
    frame = mouth_frame(mesh, X[mouth][X[mouth, 1] <= np.median(X[mouth, 1])])
    if frame.slit is not None and len(frame.slit) == len(mouth):
        below = lower_side(mesh, frame)
    else:
        below = X[:, 1] < X[mouth, 1].mean()
    out["lips"] = lips
    out["upper_lip"] = lips & ~below
    out["lower_lip"] = lips & below
    eyes = np.zeros(V, bool)
    for lp in inner:
        if lp is mouth:
            continue
        eyes |= geodesic_from(mesh, lp, limit=radius * 1.01) <= radius
    out["eyes"] = eyes & ~lips
    out["rest"] = ~lips & ~out["eyes"]
    # inner-lip pairs across the slit
    up = [v for v in mouth if not below[v]]
    lo = [v for v in mouth if below[v]]
    if up and lo:
        u = (X - frame.origin) @ frame.u
        lo_arr = np.asarray(lo)
        mid = np.abs(u[up]) < 0.8 * np.abs(u[mouth]).max()
        pairs = [(v, int(lo_arr[np.argmin(np.abs(u[lo_arr] - u[v]))]))
                 for v, keep in zip(up, mid, strict=True) if keep]
        out["lip_pairs"] = np.asarray(pairs, np.int64).reshape(-1, 2)
    return out


def _stats(e):
    if e.size == 0:
        return {"mean": None, "rms": None, "p95": None, "max": None}
    return {"mean": float(e.mean()), "rms": float(np.sqrt((e * e).mean())),
            "p95": float(np.percentile(e, 95)), "max": float(e.max())}


def evaluate(result_path, truth_path, region_masks: dict | None = None,
             covered_mm: float = 15.0, chunk: int = 64, frames=None,
             far_mm: float = 30.0) -> dict:
    """Metrics of a result file against a truth file (both jaxface HDF5). Masks: ``all``,
    ``covered`` (vertices within ``covered_mm`` of a marker's control point), ``far`` (farther
    than ``far_mm`` from every one: scalp, neck, back of the head, where a face mesh should
    hold still), the lips and eyes found on the mesh, and ``region_masks``."""
    with open_result(result_path) as R, open_result(truth_path) as G:
        Rv, Gv = R.vertices, G.vertices
        if "rig/control_points" in R.file:
            cp = R.file["rig/control_points"][()]
        elif "rig/control_points" in G.file:
            cp = G.file["rig/control_points"][()] * scale_factor(G.units, R.units)
        else:
            raise JaxfaceError(f"{result_path}: no /rig/control_points for the covered face")
        out = evaluate_arrays(Rv, Gv, Mesh(R.rest_vertices, R.faces), cp, R.units, G.units,
                              region_masks, covered_mm, chunk, frames, far_mm)
        out["result"], out["truth"] = str(result_path), str(truth_path)
        return out


def evaluate_arrays(Rv, Gv, mesh: Mesh, cp, units: str = "cm", truth_units: str | None = None,
                    region_masks: dict | None = None, covered_mm: float = 15.0, chunk: int = 64,
                    frames=None, far_mm: float = 30.0) -> dict:
    """Metrics of result frames ``Rv`` against truth ``Gv`` ((T,V,3) arrays or h5py datasets)."""
    if Rv.shape[1] != Gv.shape[1]:
        raise JaxfaceError(
            f"truth: the result has {Rv.shape[1]} vertices, the truth {Gv.shape[1]}; "
            "they must be the same mesh"
        )
    if Rv.shape[0] != Gv.shape[0]:
        raise JaxfaceError(
            f"truth: the result has {Rv.shape[0]} frames, the truth {Gv.shape[0]}"
        )
    s_mm = scale_factor(units, "mm")
    g_scale = scale_factor(truth_units or units, units)
    if not far_mm > covered_mm:
        raise JaxfaceError(f"far_mm: expected more than covered_mm ({covered_mm:g}), got "
                           f"{far_mm:g}")
    masks = {"all": np.ones(mesh.n_vertices, bool),
             "covered": covered_mask(mesh.vertices, cp, covered_mm, units),
             "far": ~covered_mask(mesh.vertices, cp, far_mm, units)}
    auto = auto_regions(mesh, 12.0 * scale_factor("mm", units))
    pairs = auto.pop("lip_pairs", None)
    if region_masks:
        for name, idx in region_masks.items():
            m = np.zeros(mesh.n_vertices, bool)
            idx = np.asarray(idx, np.int64)
            if idx.size and (idx.min() < 0 or idx.max() >= mesh.n_vertices):
                raise JaxfaceError(f"region-mask {name!r}: vertex index out of range")
            m[idx] = True
            auto[name] = m
    masks.update(auto)
    T = Rv.shape[0]
    sel = np.arange(T) if frames is None else np.asarray(frames)
    per_frame = {k: {"mean": [], "rms": [], "p95": [], "max": []} for k in masks}
    pooled = {k: [] for k in masks}
    drag_up, drag_lo, gap_err = [], [], []
    worst = (-1.0, 0)
    step = {}
    X = mesh.vertices
    lab = None
    if "eyes" in masks and "lips" in masks:
        lab = np.zeros(mesh.n_vertices, np.int64)
        lab[masks["eyes"]] = 1
        lab[masks["lips"]] = 2
        i, j = edge_list(mesh.adjacency)  # once, not per chunk: the rest|eyes border's alone
        cross = (lab[i] != lab[j]) & (lab[i] != 2) & (lab[j] != 2)  # (the only step reported)
        edges = (i[cross], j[cross])
    for s in range(0, sel.size, chunk):
        fr = sel[s : s + chunk]
        P = finite_frames(Rv[fr[0] : fr[-1] + 1][fr - fr[0]].astype(np.float64), fr,
                          "result")
        Q = finite_frames(Gv[fr[0] : fr[-1] + 1][fr - fr[0]].astype(np.float64), fr,
                          "truth") * g_scale
        e = np.linalg.norm(P - Q, axis=-1) * s_mm  # (n, V)
        for k, m in masks.items():
            em = e[:, m]
            pooled[k].append(em.astype(np.float32))
            if em.shape[1]:
                per_frame[k]["mean"] += em.mean(1).tolist()
                per_frame[k]["rms"] += np.sqrt((em**2).mean(1)).tolist()
                per_frame[k]["p95"] += np.percentile(em, 95, axis=1).tolist()
                per_frame[k]["max"] += em.max(1).tolist()
        cov = e[:, masks["covered"]].mean(1)
        j = int(np.argmax(cov))
        if cov[j] > worst[0]:
            worst = (float(cov[j]), int(fr[j]))
        if "upper_lip" in masks:
            mu = np.linalg.norm(Q[:, masks["upper_lip"]] - X[masks["upper_lip"]], axis=-1)
            ml = np.linalg.norm(Q[:, masks["lower_lip"]] - X[masks["lower_lip"]], axis=-1)
            only_lower = (mu.mean(1) < 0.5 * ml.mean(1)) & (ml.mean(1) * s_mm > 1.0)
            if only_lower.any():
                drag_up += e[only_lower][:, masks["upper_lip"]].mean(1).tolist()
                drag_lo += e[only_lower][:, masks["lower_lip"]].mean(1).tolist()
        if pairs is not None and len(pairs):
            gp = np.linalg.norm(P[:, pairs[:, 0]] - P[:, pairs[:, 1]], axis=-1)
            gq = np.linalg.norm(Q[:, pairs[:, 0]] - Q[:, pairs[:, 1]], axis=-1)
            gap_err.append(np.abs(gp - gq) * s_mm)
        if lab is not None:
            st = border_steps(edges, lab, P - X, ["rest", "eyes", "lips"],
                              reference=Q - X)
            for k, v in st.items():
                if k != "interior" and "lips" not in k:
                    step[k] = max(step.get(k, 0.0), v * s_mm)
    summary = {k: _stats(np.concatenate([p.ravel() for p in v])) for k, v in pooled.items()}
    out = {
        "result": "", "truth": "", "units": units,
        "frames": int(sel.size), "vertices": int(mesh.n_vertices),
        "mask_sizes": {k: int(m.sum()) for k, m in masks.items()},
        "summary_mm": summary, "per_frame_mm": per_frame,
        "worst_frame": worst[1], "worst_frame_covered_mean_mm": worst[0],
        "upper_lip_drag_mm": float(np.mean(drag_up)) if drag_up else None,
        "lower_lip_follow_mm": float(np.mean(drag_lo)) if drag_lo else None,
        "lip_only_frames": len(drag_up),
        "lip_gap_error_mm": _stats(np.concatenate(gap_err).ravel()) if gap_err else None,
        "border_step_mm": step, "covered_mm": float(covered_mm), "far_mm": float(far_mm),
    }
    return out


def format_summary(r: dict) -> str:
    lines = [f"{r['result']} vs {r['truth']}: {r['frames']} frames, {r['vertices']} vertices"]
    lines.append("| mask | vertices | mean | RMS | p95 | max (mm) |")
    lines.append("|---|---|---|---|---|---|")
    label = {"covered": f"covered (<= {r.get('covered_mm', 15):g} mm from a marker)",
             "far": f"far (> {r.get('far_mm', 30):g} mm from every marker)"}
    for k, s in r["summary_mm"].items():
        if s["mean"] is None:
            continue
        lines.append(f"| {label.get(k, k)} | {r['mask_sizes'][k]} | {s['mean']:.3f} | "
                     f"{s['rms']:.3f} | {s['p95']:.3f} | {s['max']:.3f} |")
    f = lambda v: "n/a" if v is None else f"{v:.3f} mm"  # noqa: E731
    lines.append(f"upper-lip drag {f(r['upper_lip_drag_mm'])}, lower-lip follow "
                 f"{f(r['lower_lip_follow_mm'])} ({r['lip_only_frames']} lower-lip-only frames)")
    if r["lip_gap_error_mm"]:
        g = r["lip_gap_error_mm"]
        lines.append(f"lip gap error mean {g['mean']:.3f} mm, max {g['max']:.3f} mm")
    for k, v in r["border_step_mm"].items():
        lines.append(f"largest step across {k}: {v:.3f} mm")
    lines.append(f"worst frame {r['worst_frame']} (covered mean "
                 f"{r['worst_frame_covered_mean_mm']:.3f} mm)")
    return "\n".join(lines)


def load_region_masks(path) -> dict:
    from ..utils.files import read_json

    d = read_json(path, "region-mask")
    if not isinstance(d, dict):
        raise JaxfaceError(f"region-mask: {path} must map region names to vertex lists")
    return d

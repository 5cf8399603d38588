"""The far field: what the head does where no marker is.

Markers cover the face; the scalp, the back of the head, the ears and the neck root carry none.
An interpolant extends the markers' motion there anyway (a plate or an RBF continues the jaw's
swing across the whole skull), so every method gets a far field that holds still with the head:

* vertices farther than ``far_mm`` from every control point are **held**: in the head frame
  (a stabilised take) they do not move. With ``method="surface"`` they are constraints of the
  energy minimisation, so the surface bends smoothly into them; with the other methods the
  operator's rows fade to zero between ``Rs = far_mm / 2`` and ``Rf = far_mm`` (a raised
  cosine of the distance, see :func:`falloff`, smoothed over the mesh: :func:`smooth_fade`).
* the head frame is the stabilised one: stabilise a take whose head moves (``--stabilize``),
  and its head motion is re-applied to the whole mesh, far field included, as a rigid motion.
* **rigid parts**: connected pieces of the mesh that carry no marker (eyeballs, teeth, a
  separate skull) are held with the head; the rig's ``rigid`` key declares parts that follow
  the rigid motion of named markers instead (lower teeth following the chin), as the affine
  least-squares fit of those markers' motion, which reproduces their rigid motion exactly.

Everything here is a fixed linear map of the control-point motion, so it folds into the one
(V, M) operator like the methods themselves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import JaxfaceError, RigError
from ..registry import FAR_FIELD_MM, far_field_default  # noqa: F401 - the defaults, re-exported


def falloff(d, rs: float, rf: float) -> np.ndarray:
    """The far field's fall-off: 1 up to ``rs``, ``(1 + cos(pi (d - rs)/(rf - rs))) / 2`` to
    ``rf``, 0 beyond: a raised cosine, smooth (C1) at both ends. (Waters' quarter cosine
    ``cos((d - rs)/(rf - rs) pi/2)`` has a kink at ``rf`` that shows as a crease where the
    fade crosses a mesh border: twice the border roughness on the ICT face.)"""
    d = np.asarray(d, np.float64)
    if not rf > rs >= 0:
        raise JaxfaceError(f"far field: expected 0 <= Rs < Rf, got Rs={rs!r}, Rf={rf!r}")
    t = np.clip((d - rs) / (rf - rs), 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * t))


#: the fall-off is smoothed over the mesh across about this fraction of the far-field distance
FADE_SMOOTHING = 0.1


def smooth_fade(mesh, fade, dist, rf: float, k: int | None = None) -> np.ndarray:
    """The fall-off averaged ``k`` times over each vertex's one ring, held at 1 within
    ``rf / 4`` of a marker and at 0 beyond ``rf`` after every pass. The distance to the
    nearest marker has creases (where the nearest marker changes), and a fade of it creases the
    motion: on a jaw opening across a forehead border, the border's roughness with ``rbf`` goes
    from 1.46 to 0.34 mm (``benchmarks/borders.py``). ``k`` (default) spreads the averaging
    over ``FADE_SMOOTHING * rf`` whatever the mesh's resolution: (that / median edge)^2 passes,
    none on a mesh whose edges are that long."""
    import scipy.sparse as sp

    if k is None:
        A0 = sp.triu(mesh.adjacency).tocoo()
        h = float(np.median(np.linalg.norm(mesh.vertices[A0.row] - mesh.vertices[A0.col],
                                           axis=1))) if A0.nnz else 0.0
        k = int(min(50, (FADE_SMOOTHING * rf / h) ** 2)) if h > 0 else 0
    f = np.asarray(fade, np.float64).copy()
    one, zero = dist <= rf / 4, dist > rf
    f[one], f[zero] = 1.0, 0.0
    if k <= 0:
        return f
    # a border vertex averages along its border only: its ring lies on one side of it, and
    # averaging over that side pulls each border vertex by how its ring happens to lie
    loops = [lp for lp in mesh.boundary_loops if len(lp) >= 3]
    on_border = np.zeros(mesh.n_vertices, bool)
    rows, cols = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    for lp in loops:
        on_border[lp] = True
        rows += [lp, lp]
        cols += [np.roll(lp, 1), np.roll(lp, -1)]
    r, c = np.concatenate(rows), np.concatenate(cols)
    A = (sp.diags((~on_border).astype(np.float64)) @ sp.csr_matrix(mesh.adjacency, dtype=np.float64)
         + sp.csr_matrix((np.ones(r.size), (r, c)), shape=mesh.adjacency.shape))
    deg = np.asarray(A.sum(1)).ravel()
    A = sp.csr_matrix(sp.diags(np.where(deg > 0, 1.0 / np.maximum(deg, 1), 0.0)) @ A)
    iso = deg == 0
    for _ in range(int(k)):  # averaged with the ends held: no step where they begin
        f = np.where(iso, f, A @ f)
        f[one], f[zero] = 1.0, 0.0
    return f


def marker_distance(vertices, control_points) -> np.ndarray:
    """Distance (mesh units) from each vertex to its nearest control point."""
    from scipy.spatial import cKDTree

    return cKDTree(np.asarray(control_points, np.float64)).query(
        np.asarray(vertices, np.float64))[0]


@dataclass(frozen=True, eq=False)
class FarField:
    """The far-field plan of one mesh + rig: which vertices are held or follow markers."""

    far_mm: float | None  # None: no distance hold
    distance: np.ndarray  # (V,) mesh units, to the nearest control point
    fade: np.ndarray  # (V,) in [0, 1]: the fall-off applied to interpolating operators
    fixed: np.ndarray  # (n,) int: vertices whose motion is prescribed (held or following)
    targets: np.ndarray  # (n, M): their rows of the operator (0 for held vertices)
    parts: dict  # name -> {"vertices": n, "follow": "head" | [marker names]}

    def report(self) -> dict:
        return {"far_field_mm": self.far_mm, "fixed": int(self.fixed.size),
                "beyond_far_mm": int((self.fade == 0).sum()) if self.far_mm else 0,
                "parts": self.parts}

    def apply(self, W: np.ndarray) -> np.ndarray:
        """The far field on an interpolating operator: rows faded, fixed rows prescribed."""
        W = W * self.fade[:, None]
        W[self.fixed] = self.targets
        return W


def follow_rows(vertices, control_points, idx, names) -> np.ndarray:
    """(n, M) rows: the affine least-squares fit of markers ``idx``'s motion, evaluated at
    ``vertices`` (exact for any rigid or affine motion of those markers)."""
    C = np.asarray(control_points, np.float64)[idx]
    c = C.mean(0)
    s = float(np.abs(C - c).max()) or 1.0
    P = np.c_[(C - c) / s, np.ones(len(idx))]
    sv = np.linalg.svd(P, compute_uv=False)
    if len(idx) < 4 or sv[-1] < 1e-6 * sv[0]:
        raise RigError(f"rig.rigid: a part follows markers {', '.join(names)}: an affine fit "
                       f"needs at least 4 markers not in one plane, got {len(idx)}"
                       + ("" if len(idx) < 4 else " in a plane"))
    G = np.linalg.pinv(P)  # (4, J)
    rows = np.zeros((len(vertices), np.asarray(control_points).shape[0]))
    rows[:, idx] = np.c_[(np.asarray(vertices, np.float64) - c) / s,
                         np.ones(len(vertices))] @ G
    return rows


def check_far_mm(far_mm) -> float | None:
    """``far_field_mm`` checked: a positive finite distance in mm (a float), or None."""
    if far_mm is None:
        return None
    if (isinstance(far_mm, bool) or not isinstance(far_mm, int | float | np.integer | np.floating)
            or not 0 < float(far_mm) < np.inf):
        raise JaxfaceError(f"far_field_mm: expected a positive distance in mm, 'auto' or None "
                           f"(no hold), got {far_mm!r}")
    return float(far_mm)


def plan(mesh, rig, control_points, far_mm: float | None = 60.0,
         warn_free: bool = True) -> FarField:
    """Build the :class:`FarField` of a mesh and a resolved rig."""
    import warnings

    from ..units import scale_factor

    far_mm = check_far_mm(far_mm)
    V, M = mesh.n_vertices, rig.n_markers
    X = mesh.vertices
    dist = marker_distance(X, control_points)
    if far_mm is None:
        fade = np.ones(V)
        held = np.zeros(V, bool)
    else:
        rf = float(far_mm) * scale_factor("mm", rig.units)
        fade = smooth_fade(mesh, falloff(dist, rf / 2, rf), dist, rf)
        held = dist > rf
    follow = np.full(V, -1)  # -1: interpolated or held; k >= 0: part k follows markers
    parts: dict = {}
    follow_sets: list = []
    # marker-free connected pieces ride with the head
    comp = mesh.components
    used = mesh.referenced()
    anchor = rig.marker_vertices[np.arange(M), np.argmax(rig.marker_weights, 1)]
    carried = set(np.unique(comp[anchor]).tolist())
    free = [int(c) for c in np.unique(comp[used]) if int(c) not in carried]
    # vertices no face uses are held (an OBJ's leftovers), unless the mesh is a point cloud
    # (no faces at all: every point is a target) or a marker sits on them
    loose = ~used if used.any() else np.zeros(V, bool)
    loose[rig.marker_vertices[rig.marker_weights > 0]] = False
    held |= loose
    if free:
        n = int(np.isin(comp, free).sum())
        parts["unmarked pieces"] = {"vertices": n, "follow": "head", "pieces": len(free)}
        held |= np.isin(comp, free)
        if warn_free:
            warnings.warn(f"far field: {len(free)} connected piece(s) of the mesh ({n} "
                          "vertices) carry no marker; they are held with the head (declare "
                          "parts that follow markers in the rig's 'rigid')", stacklevel=4)
    for name, part in (getattr(rig, "rigid", None) or {}).items():
        vs = np.asarray(part["vertices"], np.int64)
        if vs.size and (vs.min() < 0 or vs.max() >= V):
            raise RigError(f"rig.rigid.{name}: vertex index out of range for a mesh of {V} "
                           "vertices")
        fol = part.get("follow", "head")
        if fol == "head":
            held[vs] = True
            follow[vs] = -1
            parts[name] = {"vertices": int(vs.size), "follow": "head"}
        else:
            missing = [n for n in fol if n not in rig.marker_names]
            if missing:
                raise RigError(f"rig.rigid.{name}: follows unknown marker(s) {missing}")
            follow[vs] = len(follow_sets)
            held[vs] = False
            follow_sets.append(([rig.marker_names.index(n) for n in fol], list(fol)))
            parts[name] = {"vertices": int(vs.size), "follow": list(fol)}
    if getattr(rig, "pinned", None):
        still = np.asarray(rig.pinned.get("still", []), np.int64)
        if still.size and (still.min() < 0 or still.max() >= V):
            raise RigError("rig.pinned.still: vertex index out of range")
        held[still] = True
    ctrl_v = np.unique(rig.marker_vertices[rig.marker_weights > 0])
    fixed_mask = held | (follow >= 0)
    clash = ctrl_v[fixed_mask[ctrl_v]]
    if clash.size:
        raise RigError(f"rig: vertex {int(clash[0])} carries a marker and is held or part of a "
                       "rigid part ('rigid', 'pinned')")
    fixed = np.nonzero(fixed_mask)[0]
    targets = np.zeros((fixed.size, M))
    for k, (idx, names) in enumerate(follow_sets):
        sel = follow[fixed] == k
        targets[sel] = follow_rows(X[fixed[sel]], control_points, idx, names)
    fade = fade.copy()
    fade[fixed] = 0.0
    return FarField(None if far_mm is None else float(far_mm), dist, fade, fixed, targets,
                    parts)

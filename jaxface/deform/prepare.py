"""The prepared take: per-take preparation as a function from (operator, take) to a value.

:func:`prepare_take` converts the take to the mesh units, matches it to the rig, validates it
(markers never seen, empty frames), repairs the frames whose present markers cannot carry the
per-frame gap fill (too few, coplanar or nearly so), takes the neutral markers (a marker missing
in the neutral frame from the nearest frames where it is present), fits the float64 cross map
``g`` from the neutral markers to the control points (paper §4.3.1) and computes the calibrated
base mesh. :func:`with_head` adds a head motion to re-apply to the mesh.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ..capture.take import Take, match_rig
from ..errors import JaxfaceError
from .engines.jit import CrossMapParams
from .operator import Operator
from .rbf import build_rbf, n_poly

#: the least out-of-plane spread of the present control points a per-frame gap fill accepts,
#: as a fraction of their largest extent (third / first singular value of the centred points)
MIN_SPREAD = 0.03


@dataclass(frozen=True, eq=False)
class PreparedTake:
    markers: np.ndarray  # (T,M,3) float32 in mesh units, rig order
    present: np.ndarray  # (T,M) bool
    cm: CrossMapParams
    base: jax.Array  # (V,3) f32
    n_frames: int
    fps: float
    take: Take  # converted, matched
    cross: tuple | None = None  # (RBFSystem, coefficients) of the float64 cross map
    head: tuple | None = None  # mesh-space head motion (R (T,3,3), t (T,3)) to re-apply
    neutral: np.ndarray | None = None  # (M,3) neutral markers (gaps: from the nearest frames)
    head_pose: tuple | None = None  # mesh-space head motion (R, t) measured, kept or not


def well_spread(points: np.ndarray, min_spread: float = MIN_SPREAD) -> bool:
    """Whether ``points`` (N,3) span 3-D enough for an affine fit: the third singular value of
    the centred points at least ``min_spread`` times the first."""
    X = np.asarray(points, np.float64)
    if len(X) < 4:
        return False
    sv = np.linalg.svd(X - X.mean(0), compute_uv=False)
    return bool(sv[0] > 0 and sv[2] >= min_spread * sv[0])


def sparse_frames(op: Operator, present: np.ndarray) -> list[int]:
    """Frames whose present markers cannot carry the RBF: too few, coplanar, or so nearly
    coplanar (:func:`well_spread`) that the affine term would extrapolate wildly, or whose RBF
    system is singular (as :func:`~jaxface.deform.rbf.build_rbf` judges it). Each pattern of
    present markers is judged once, all of them batched (:func:`solvable_patterns`)."""
    partial_rows = ~present.all(axis=1)
    if not partial_rows.any():
        return []
    rows = np.nonzero(partial_rows)[0]
    masks, inverse = np.unique(present[partial_rows], axis=0, return_inverse=True)
    ok = solvable_patterns(op.rbf, masks)
    return sorted(int(t) for t in rows[~ok[np.ravel(inverse)]])


def solvable_patterns(rbf, masks: np.ndarray, chunk_bytes: int = 32 << 20) -> np.ndarray:
    """(U,) bool: whether the RBF of ``rbf``'s centres restricted to each row of ``masks``
    (U, M) bool (the same kernel, smoothing and normalisation) can be built: enough points,
    well spread for an affine term, no unsmoothed duplicates, and an equilibrated system with
    a condition number within :data:`~jaxface.deform.rbf.SINGULAR_COND`. A pattern's system
    is the full system's principal submatrix, so all of them come from one matrix, their
    condition numbers from batched symmetric eigenvalues (one ``build_rbf`` each took 1.2 ms:
    0.7 s for a take with 560 patterns)."""
    from .rbf import SINGULAR_COND, WARN_COND

    masks = np.asarray(masks, bool)
    U, M = masks.shape
    P = n_poly(rbf.degree)
    counts = masks.sum(axis=1)
    ok = counts >= max(P, 1)
    C = np.asarray(rbf.centers, np.float64)
    if rbf.degree >= 1:
        ok &= _well_spread_rows(C, masks)
    cn = rbf.normalize(C)  # duplicates: singular unless one of the pair is smoothed
    d2 = ((cn[:, None, :] - cn[None, :, :]) ** 2).sum(-1)
    for i, j in zip(*np.nonzero(np.triu(d2 < 1e-18, 1)), strict=True):
        if rbf.smoothing[i] == 0 and rbf.smoothing[j] == 0:
            ok &= ~(masks[:, i] & masks[:, j])
    A = rbf.system_matrix()
    worst = 0.0
    for m in np.unique(counts[ok]):
        sel = np.nonzero(ok & (counts == m))[0]
        n = m + P
        step = max(1, chunk_bytes // (8 * n * n * 3))
        for s in range(0, sel.size, step):
            rows = sel[s : s + step]
            idx = np.concatenate([np.nonzero(masks[rows])[1].reshape(rows.size, m),
                                  np.broadcast_to(M + np.arange(P), (rows.size, P))], axis=1)
            S = A[idx[:, :, None], idx[:, None, :]]  # (r, n, n) each pattern's system
            sigma = np.abs(S[:, :m, :m]).max(axis=(1, 2))
            sigma = np.where(sigma > 0, sigma, 1.0)
            d = np.concatenate([np.repeat(1.0 / np.sqrt(sigma)[:, None], m, 1),
                                np.repeat(np.sqrt(sigma)[:, None], P, 1)], axis=1)
            S = S * d[:, :, None] * d[:, None, :]  # build_rbf's equilibration
            finite = np.isfinite(S).all(axis=(1, 2))
            lam = np.abs(np.linalg.eigvalsh(np.where(finite[:, None, None], S, 0.0)))
            with np.errstate(divide="ignore", invalid="ignore"):
                cond = lam.max(axis=1) / lam.min(axis=1)
            good = finite & np.isfinite(cond) & (cond <= SINGULAR_COND)
            ok[rows] = good
            if good.any():
                worst = max(worst, float(cond[good].max()))
    if worst > WARN_COND:
        warnings.warn(f"rbf: the {rbf.kernel.name} RBF system of some frames' present markers "
                      f"is ill-conditioned (condition up to {worst:.3g}); their gap fills may "
                      "carry rounding error", stacklevel=4)
    return ok


def _well_spread_rows(C: np.ndarray, masks: np.ndarray,
                      min_spread: float = MIN_SPREAD) -> np.ndarray:
    """:func:`well_spread` of ``C[mask]`` for every row of ``masks`` (U, M), batched: the
    squared singular values of the centred points are the eigenvalues of their scatter."""
    C = C - C.mean(axis=0)  # the scatter below without cancellation far from the origin
    w = masks.astype(np.float64)
    n = w.sum(axis=1)
    mean = (w @ C) / np.maximum(n, 1)[:, None]
    scatter = np.einsum("um,mi,mj->uij", w, C, C) - n[:, None, None] * (
        mean[:, :, None] * mean[:, None, :])
    lam = np.clip(np.linalg.eigvalsh(scatter), 0.0, None)  # ascending
    return (n >= 4) & (lam[:, 2] > 0) & (lam[:, 0] >= min_spread ** 2 * lam[:, 2])


def prepare_take(op: Operator, take: Take, neutral_frame: int, rest_device=None
                 ) -> PreparedTake:
    """Convert, match and validate a take; fit its cross map (float64). ``rest_device``: the
    rest mesh already on the device (the base of every take when ``op.Wc`` is None)."""
    from ..utils._blas import one_thread

    if not isinstance(take, Take):
        raise JaxfaceError(f"take: expected a jaxface.Take, got {type(take).__name__}")
    with one_thread():  # tiny solves: keep OpenBLAS's spinning threads off the apply
        return _prepare(op, take, int(neutral_frame), rest_device)


def _prepare(op: Operator, take: Take, nf: int, rest_device) -> PreparedTake:
    names = op.rig.marker_names
    take = match_rig(take.to_units(op.rig.units), names)
    T = take.n_frames
    if nf >= T:
        raise JaxfaceError(f"neutral_frame: frame {nf} requested but the take has only {T} "
                           "frames")
    present = ~take.missing
    if not present.any(axis=0).all():
        lacking = [n for n, p in zip(names, present.any(axis=0), strict=True) if not p]
        raise JaxfaceError(f"take: marker(s) missing in every frame: {', '.join(lacking)}; "
                           "drop them from the rig")
    if not present[nf].all():
        lacking = [n for n, p in zip(names, present[nf], strict=True) if not p]
        warnings.warn(
            f"neutral_frame: {len(lacking)} marker(s) missing in neutral frame {nf} "
            f"({', '.join(lacking[:8])}{' ...' if len(lacking) > 8 else ''}); their neutral "
            "positions come from the nearest frames where they are present", stacklevel=5)
    empty = np.nonzero(~present.any(axis=1))[0]
    if empty.size:
        raise JaxfaceError(
            f"take: all markers are missing in {empty.size} frame(s) (first: "
            f"{', '.join(map(str, empty[:5]))}); fill or trim the take"
        )
    bad = sparse_frames(op, present)
    if bad:
        from ..capture.gaps import repair_sparse_frames

        warnings.warn(
            f"take: {len(bad)} frame(s) have too few (or coplanar) markers for the RBF "
            f"(first: {', '.join(map(str, bad[:8]))}); their missing markers were "
            "interpolated from the neighbouring frames", stacklevel=5)
        take, _ = repair_sparse_frames(take, frames=bad)
        present = ~take.missing
    from ..capture.gaps import neutral_reference

    A0 = neutral_reference(take.markers, nf)
    C = op.control_points
    cross = None
    if op.cross_map:
        cm_sys = build_rbf(
            A0, op.cross_kernel, epsilon=op.cross_epsilon, smoothing=op.cross_smoothing,
            degree=1, labels=names, what="cross-mapping RBF (neutral markers)",
        )
        coef = cm_sys.solve(C)
        M = C.shape[0]
        lam, beta = coef[:M], coef[M:]
        g0 = cm_sys.evaluate(A0, coef)
        a0f = A0.astype(np.float32)
        cn = (a0f.astype(np.float64) - cm_sys.shift) / cm_sys.scale
        phi0 = cm_sys.kernel(np.sqrt(((cn[:, None] - cn[None]) ** 2).sum(-1)) * cm_sys.kscale,
                             np)
        f32 = partial(np.asarray, dtype=np.float32)
        # one transfer for the eight small arrays (jnp.asarray each: 1.4 ms a take)
        cm = CrossMapParams(*jax.device_put((
            a0f, f32(cm_sys.shift), f32(1.0 / cm_sys.scale), f32(cn), f32(phi0), f32(lam),
            f32(beta[1:4]), f32(cm_sys.kscale))))
        cross = (cm_sys, coef)
    else:
        g0 = A0
        z = np.zeros((0,), np.float32)
        cm = CrossMapParams(*jax.device_put((A0.astype(np.float32), z, z, z, z, z, z, z)))
    if op.Wc is None:  # the rest mesh is the base of every take
        base = rest_device if rest_device is not None else jnp.asarray(op.mesh.vertices,
                                                                       jnp.float32)
    else:
        base = jnp.asarray(op.mesh.vertices + op.Wc @ (g0 - C), jnp.float32)
    return PreparedTake(take.markers, present, cm, base, T, take.fps, take, cross,
                        neutral=A0.astype(np.float32))


def head_transforms(op: Operator, pt: PreparedTake, rotation, translation, units: str):
    """Mesh-space rigid motion per frame for a capture-space head motion
    (``A_t = R_t A_0 + t_t``, translation in ``units``): the cross map applied to the
    rigidly moved neutral markers, fitted back to a rigid motion (Kabsch)."""
    from ..capture.rigid import kabsch_batch
    from ..units import scale_factor

    R = np.asarray(rotation, np.float64)
    tr = np.asarray(translation, np.float64) * scale_factor(units, op.rig.units)
    if R.shape != (pt.n_frames, 3, 3) or tr.shape != (pt.n_frames, 3):
        raise JaxfaceError(
            f"head motion: expected rotation ({pt.n_frames}, 3, 3) and translation "
            f"({pt.n_frames}, 3), got {R.shape} and {tr.shape}"
        )
    A0 = pt.neutral.astype(np.float64)
    if pt.cross is None:
        return R, tr
    sys_, coef = pt.cross
    T, M = R.shape[0], A0.shape[0]
    C0 = sys_.evaluate(A0, coef)
    moved = np.einsum("tij,mj->tmi", R, A0) + tr[:, None]
    Ct = sys_.evaluate(moved.reshape(-1, 3), coef).reshape(T, M, 3)
    return kabsch_batch(np.broadcast_to(C0, Ct.shape), Ct)


def with_head(op: Operator, pt: PreparedTake, head) -> PreparedTake:
    """``pt`` with the mesh-space head motion of ``head`` (a stabilisation, or anything with
    ``rotation``, ``translation``, ``units`` and ``keep``) to re-apply when ``head.keep``."""
    if head is None:
        return pt
    Rm, tm = head_transforms(op, pt, head.rotation, head.translation, head.units)
    head32 = (Rm.astype(np.float32), tm.astype(np.float32))
    return replace(pt, head=head32 if head.keep else None, head_pose=head32)

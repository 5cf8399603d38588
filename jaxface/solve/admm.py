"""The weight solve of a whole take in one jitted call: proximal (linearised) ADMM over the
per-frame data terms (gaps masked) with the temporal smoothness, and the bounds with the L1
term (a clip). The objective and its defaults are described in :mod:`jaxface.solve.solver`.

The x-step solves each frame's data term exactly (batched K x K inverses) and takes the
temporal term at the previous iterate, with a proximal weight ``tau = 8 smooth`` that bounds
the path Laplacian's curvature (its eigenvalues are below 4): proximal ADMM with the
positive semi-definite metric ``tau I - 2 smooth L``, which converges like ADMM and needs no
transform along the frames.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

#: defaults of the solve (measured in benchmarks/solve.py; docs/solve.md)
SMOOTH = 2.0
SPARSITY = 0.5
RIDGE = 1e-4
#: the solver stops when its residual (weight units) is at most TOL, or after ITERATIONS
ITERATIONS = 1000
TOL = 2e-4
#: over-relaxation of the ADMM updates and the per-shape penalty (times the shape's mean
#: data curvature)
ALPHA = 1.6
RHO = 0.3
#: a solve whose residual (weight units) ends above this warns
TOLERANCE = 2e-3
#: the native iterations (``jaxface_admm`` in admm.cc) take models of at most this many shapes
NATIVE_MAX_SHAPES = 64


def _soft(v, thr):
    return jnp.sign(v) * jnp.maximum(jnp.abs(v) - thr, 0.0)


def _padded(k: int, step: int) -> int:
    return max(step, -(-k // step) * step) if k else 1


def low_markers(miss, K: int, step: int = 64) -> int:
    """The most missing markers of a frame whose inverse is the low-rank correction, for
    frames missing ``miss`` (T,) markers and K shapes (:func:`gap_layout`): 0 (every gap
    frame its own inverse) or the power of two c (6 c < K) with the fewest numbers an
    iteration reads, ``L (6 c K + 9 c^2)`` for the L frames missing 1..c and ``K^2`` for each
    of the others (rows padded to multiples of ``step``)."""
    import numpy as np

    miss = np.asarray(miss)
    m = miss[miss > 0]
    if not m.size:
        return 0

    def cost(c):
        n_low = int(np.sum(m <= c)) if c else 0
        return ((_padded(n_low, step) * (6 * c * K + 9 * c * c) if n_low else 0)
                + _padded(m.size - n_low, step) * K * K)

    best, c, cand = cost(0), 0, 1
    while cand < 2 * int(m.max()) and 6 * cand < K:
        here = cost(cand)
        if here < best:
            best, c = here, cand
        cand *= 2
    return c


def gap_layout(present, n_rows: int, K: int, step: int = 64):
    """The frames that miss a marker, split by how their data term is inverted in
    :func:`solve_weights`: ``(dense_rows, low_rows, low_missing)``.

    A frame missing n markers has the full data term less a rank-3n downdate. Its inverse is
    either the full one corrected by Woodbury's identity (``low``: (K, 3c) numbers twice and
    a 3c x 3c inverse per frame, for all such frames padded to one c, a power of two) or its
    own K x K inverse (``dense``). The frames missing at most c markers are low, the others
    dense, with the c that makes the fewest numbers in all (what an iteration reads): a
    frame missing one marker is not padded to the worst frame's count. ``present`` (T, M)
    bool; rows are padded to multiples of ``step`` with ``n_rows`` (an index past the end),
    ``low_missing`` (rows, c) with M (no marker)."""
    import numpy as np

    present = np.asarray(present, bool)
    M = present.shape[1]
    miss = (~present).sum(axis=1)
    gap = np.nonzero(miss > 0)[0]
    c = low_markers(miss, K, step)
    low = gap[miss[gap] <= c]
    dense = gap[miss[gap] > c]

    def rows(idx):
        out = np.full(_padded(idx.size, step), n_rows, np.int32)
        out[: idx.size] = idx
        return out

    low_rows = rows(low)
    lm = np.full((low_rows.shape[0], max(c, 1)), M, np.int32)
    if low.size:  # each frame's missing markers in order, then M
        first = np.argsort(present[low], axis=1, kind="stable")[:, :c]
        lm[: low.size] = np.where(np.arange(c)[None] < miss[low][:, None], first, M)
    return rows(dense), low_rows, lm


def native_admm(K: int, dtype) -> bool:
    """Whether :func:`solve_weights` can iterate in the native kernel: float32, at most
    :data:`NATIVE_MAX_SHAPES` shapes, and the kernel built (:mod:`jaxface.deform.native`)."""
    from ..deform import native

    return jnp.dtype(dtype) == jnp.float32 and K <= NATIVE_MAX_SHAPES and native.available()


@partial(jax.jit, static_argnames=("smooth_on", "native"))
def solve_weights(Bm, D, present, valid, lo, hi, smooth, sparsity, ridge, gap_rows, tol,
                  low_rows=None, low_missing=None, *, iterations: int, smooth_on: bool,
                  native: bool | None = False):
    """Weights (T, K) for marker motion ``D`` (T, M, 3) with presence ``present`` (T, M).

    ``Bm`` (M, 3, K) the marker basis (same units as D); ``valid`` (T,) frames that count
    (padding: False); ``lo``/``hi`` (K,); ``smooth``: the temporal weight (per frame pair);
    ``sparsity``: the L1 weight; ``ridge``: relative; ``gap_rows`` (G,) int: the frames that
    miss a marker (padded with T, an index past the end) and get their own inverse; the other
    valid frames share one data term, applied as one GEMM. ``low_rows`` (L,) and
    ``low_missing`` (L, c): frames that miss few markers (which, M: none) and whose inverse is
    the shared one with a low-rank correction (:func:`gap_layout` makes all three). Iterates
    until the residual (the largest primal residual |x - z| and step of z, in weight units) is
    at most ``tol``, or ``iterations`` times (traced: another count does not recompile).
    ``native``: the iterations run in the native kernel (None: where :func:`native_admm` says
    they can; ``valid`` must then be a prefix of the frames), the same iterations on the same
    operands, a frame's whole step in one pass. Returns (weights, residual, iterations run)."""
    dt = D.dtype
    T = present.shape[0]
    native = native_admm(Bm.shape[2], dt) if native is None else native
    p = (present & valid[:, None]).astype(dt)
    g = jnp.einsum("tm,mak,tma->tk", p, Bm, D)
    G_full = jnp.einsum("mak,mal->kl", Bm, Bm)
    pg = p.at[gap_rows].get(mode="fill", fill_value=0.0)  # (G, M)
    H_gap = jnp.einsum("gm,mak,mal->gkl", pg, Bm, Bm)
    nvalid = jnp.maximum(jnp.sum(valid.astype(dt)), 1.0)
    n_gap = jnp.sum(gap_rows < T).astype(dt)
    diag = ((nvalid - n_gap) * jnp.diagonal(G_full)
            + jnp.sum(jnp.diagonal(H_gap, axis1=1, axis2=2), axis=0)) / nvalid  # (K,)
    if low_rows is not None:  # those frames lack their missing markers' curvature
        pl = 1.0 - p.at[low_rows].get(mode="fill", fill_value=1.0)  # (L, M) missing
        diag = diag - jnp.einsum("gm,mak->k", pl, Bm * Bm) / nvalid
    scale = jnp.maximum(jnp.mean(diag), jnp.asarray(1e-12, dt))
    floor = diag + 1e-3 * scale  # each shape's data curvature (with a floor for unseen ones)
    rho = RHO * floor  # per-shape penalty
    # the temporal term's proximal weight: 8 smooth >= the curvature of smooth * sum (dw)^2
    tau = 8.0 * smooth if smooth_on else jnp.zeros((), dt)
    reg = jnp.diag(2.0 * ridge * floor + rho + tau)
    low = low_rows is not None
    if low:  # (A - U U^T)^-1 = A^-1 + A^-1 U (I - U^T A^-1 U)^-1 U^T A^-1, U = sqrt2 S_miss B
        Bz = jnp.concatenate([Bm, jnp.zeros((1,) + Bm.shape[1:], dt)])  # row M: no marker
        Lr, c = low_missing.shape
        Ut = jnp.sqrt(2.0).astype(dt) * Bz[low_missing].reshape(Lr, 3 * c, -1)  # (L, 3c, K)
        Ut = jnp.where((low_rows < T)[:, None, None], Ut, 0.0)
    if native:  # the kernel inverts the data terms itself (XLA's inverse calls LAPACK)
        return _native(2.0 * g, 2.0 * G_full + reg, 2.0 * H_gap + reg[None], gap_rows,
                       Ut if low else None, low_rows if low else None, rho,
                       sparsity / rho, lo, hi, tau, smooth, tol, valid, iterations, smooth_on)
    M_full = jnp.linalg.inv(2.0 * G_full + reg)
    M_gap = jnp.linalg.inv(2.0 * H_gap + reg[None])
    if low:
        Pt = Ut @ M_full  # (L, 3c, K): (A^-1 U)^T
        cap = jnp.eye(3 * c, dtype=dt)[None] - jnp.einsum("gck,gdk->gcd", Ut, Pt)
        Cinv = jnp.linalg.inv(cap)
    g2 = 2.0 * g
    thr = sparsity * valid.astype(dt)[:, None] / rho[None, :]
    pairs = (valid[1:] & valid[:-1])[:, None]

    def smooth_grad_step(x):
        """``tau x - 2 smooth L x``: the temporal term linearised at x, plus its proximal
        pull (L the path Laplacian over the valid frames)."""
        dx = jnp.where(pairs, x[1:] - x[:-1], 0.0)
        edge = jnp.zeros_like(x[:1])
        Lx = jnp.concatenate([edge, dx]) - jnp.concatenate([dx, edge])
        return tau * x - 2.0 * smooth * Lx

    def x1_step(z, u1, xk):
        rhs = g2 + rho[None] * (z - u1)
        if smooth_on:
            rhs = rhs + smooth_grad_step(xk)
        x = rhs @ M_full  # symmetric
        xg = jnp.einsum("gkl,gl->gk", M_gap, rhs.at[gap_rows].get(mode="fill", fill_value=0))
        if low:
            y = x.at[low_rows].get(mode="fill", fill_value=0)  # (L, K) = rhs A^-1
            b = jnp.einsum("gcd,gd->gc", Cinv, jnp.einsum("gck,gk->gc", Ut, y))
            x = x.at[low_rows].set(y + jnp.einsum("gc,gck->gk", b, Pt), mode="drop")
        # padding frames have no data term (and no ridge): their step is the identity
        return jnp.where(valid[:, None], x.at[gap_rows].set(xg, mode="drop"), z - u1)

    ok = valid[:, None]

    def vmax(a):
        return jnp.max(jnp.where(ok, jnp.abs(a), 0.0))

    def body(state):
        i, z, u, xk, _r = state
        x = x1_step(z, u, xk)
        xr = ALPHA * x + (1 - ALPHA) * z
        zn = jnp.clip(_soft(xr + u, thr), lo[None], hi[None])
        return i + 1, zn, u + xr - zn, x, vmax(jnp.maximum(jnp.abs(xr - zn), jnp.abs(zn - z)))

    def cond(state):
        return (state[0] < iterations) & (state[4] > tol)

    zero = jnp.zeros_like(g)
    z0 = jnp.clip(x1_step(zero, zero, zero), lo[None], hi[None])  # warm start: frames alone
    inf = jnp.asarray(jnp.inf, dt)
    n, z, _u, _x, r = jax.lax.while_loop(cond, body, (0, z0, zero, z0, inf))
    return z, r, n


def _native(g2, A_full, A_gap, gap_rows, Ut, low_rows, rho, thr, lo, hi, tau, smooth, tol,
            valid, iterations, smooth_on):
    """The iterations of :func:`solve_weights` in the native kernel (inside its jit)."""
    import numpy as np

    from ..deform import native

    f32, i32 = jnp.float32, jnp.int32
    K = g2.shape[1]
    if Ut is None:  # no low-rank frames: one padded row that names no frame
        Ut = jnp.zeros((1, 3, K), f32)
        low_rows = jnp.full((1,), g2.shape[0], i32)
    T = g2.shape[0]
    call = jax.ffi.ffi_call("jaxface_admm", (jax.ShapeDtypeStruct((T, K), f32),
                                             jax.ShapeDtypeStruct((), f32),
                                             jax.ShapeDtypeStruct((), i32)),
                            vmap_method="sequential")
    scalars = jnp.stack([jnp.asarray(tau, f32), 2.0 * jnp.asarray(smooth, f32),
                         jnp.asarray(ALPHA, f32), jnp.asarray(tol, f32),
                         jnp.asarray(smooth, f32)])
    counts = jnp.stack([jnp.sum(valid, dtype=i32), jnp.asarray(iterations, i32),
                        jnp.asarray(int(smooth_on), i32), jnp.asarray(gap_rows.shape[0], i32)])
    rows = jnp.concatenate([gap_rows.astype(i32), low_rows.astype(i32)])
    vecs = jnp.stack([rho, thr, lo, hi]).astype(f32)
    return call(g2.astype(f32), A_full.astype(f32), A_gap.astype(f32), Ut.astype(f32), rows,
                vecs, scalars, counts, nthreads=np.int32(native.threads()))


@jax.jit
def marker_rms(Bm, D, present, w):
    e = jnp.einsum("mak,tk->tma", Bm, w) - D
    e2 = jnp.where(present, jnp.sum(e * e, axis=-1), 0.0)
    n = jnp.maximum(jnp.sum(present, axis=1), 1).astype(e2.dtype)
    return jnp.sqrt(jnp.sum(e2, axis=1) / n)


def pad_frames(T: int, step: int = 256) -> int:
    """Frames a take of T is padded to (compiled shapes: multiples of ``step``)."""
    return max(step, -(-int(T) // step) * step)

"""The pure jitted functions every engine calls (float32, no state).

For a block of frames ``A`` (S, M, 3) with presence ``present`` (S, M):

    D = g(A) - g(A_0)                (cross map; D = A - A_0 when cross_map=False)
    D[missing] = masked RBF fill     (only the frames with gaps; capped, see FILL_CLIP)
    P = base + W @ D                 (one GEMM per chunk)

:func:`marker_motion` and :func:`deform_chunk` work chunk by chunk, :func:`deform_take` a whole
take (or block) into a donated buffer, :func:`deform_take_host` into a host array through the
native kernel. Shapes are fixed per engine, so takes of any length reuse the compiled code.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..kernels import get_kernel


class CrossMapParams(NamedTuple):
    a0: jax.Array  # (M,3) neutral markers, mesh units
    shift: jax.Array  # (3,)
    inv_scale: jax.Array  # ()
    centers_n: jax.Array  # (M,3) normalised neutral markers
    phi0: jax.Array  # (M,M) kernel between neutral markers
    lam: jax.Array  # (M,3)
    lin: jax.Array  # (3,3) linear part of the affine term (normalised coordinates)
    kscale: jax.Array  # ()


class SparsePost(NamedTuple):
    rows: jax.Array  # (nnz,) int32
    cols: jax.Array
    vals: jax.Array  # (nnz,) f32


def _ring(sp_: SparsePost, U):
    """(A U) for U (Tc, V, 3) with the sparse ring average A (scatter-add)."""
    contrib = U[:, sp_.cols, :] * sp_.vals[None, :, None]
    return jnp.zeros_like(U).at[:, sp_.rows, :].add(contrib)


class FillParams(NamedTuple):
    K: jax.Array  # (M,M) deformation kernel matrix on control points (+ smoothing)
    P: jax.Array  # (M,n_poly)


def _kernel_fn(name):
    k = get_kernel(name)
    return lambda s: k(s, jnp)


def _cross_delta(cm: CrossMapParams, A, kernel: str):
    """g(A) - g(A_0) for A (Tc,M,3); exactly zero for markers equal to their neutral position."""
    phi = _kernel_fn(kernel)
    An = (A - cm.shift[None, None, :]) * cm.inv_scale
    # per coordinate, so that no trailing axis of length 3 spoils vectorisation
    r2 = sum((An[:, :, None, k] - cm.centers_n[None, None, :, k]) ** 2 for k in range(3))
    r = jnp.sqrt(r2)
    same = jnp.all(A == cm.a0[None], axis=-1)  # (Tc,M)
    dphi = jnp.where(same[:, :, None], 0.0, phi(r * cm.kscale) - cm.phi0[None])
    dlin = (A - cm.a0[None]) * cm.inv_scale
    return jnp.einsum("tmi,id->tmd", dphi, cm.lam) + jnp.einsum("tmi,id->tmd", dlin, cm.lin)


def _fill_missing(fp: FillParams, D, present):
    """Replace missing rows of D by the RBF through the present control points (per frame)."""
    Tc, M, _ = D.shape
    P = fp.P.shape[1]
    pp = present[:, :, None] & present[:, None, :]
    eye = jnp.eye(M, dtype=bool)
    Kt = jnp.where(pp, fp.K[None], jnp.where(eye[None] & ~pp, 1.0, 0.0).astype(D.dtype))
    Pt = jnp.where(present[:, :, None], fp.P[None], 0.0)
    top = jnp.concatenate([Kt, Pt], axis=2)
    bot = jnp.concatenate([jnp.swapaxes(Pt, 1, 2), jnp.zeros((Tc, P, P), D.dtype)], axis=2)
    A = jnp.concatenate([top, bot], axis=1)
    rhs = jnp.concatenate([jnp.where(present[:, :, None], D, 0.0),
                           jnp.zeros((Tc, P, 3), D.dtype)], axis=1)
    coef = jnp.linalg.solve(A, rhs)
    full = jnp.einsum("mi,tid->tmd", fp.K, coef[:, :M]) + jnp.einsum(
        "mp,tpd->tmd", fp.P, coef[:, M:]
    )
    # guard: a filled marker moves at most FILL_CLIP times the most any present one moves
    n_full = jnp.sqrt(jnp.sum(full * full, axis=-1))
    top = jnp.max(jnp.where(present, jnp.sqrt(jnp.sum(D * D, axis=-1)), 0.0), axis=1)
    cap = FILL_CLIP * top[:, None] + jnp.asarray(1e-6, D.dtype)
    full = full * jnp.minimum(1.0, cap / jnp.maximum(n_full, cap))[:, :, None]
    return jnp.where(present[:, :, None], D, full)


#: a gap-filled marker's motion is capped at this multiple of the largest present motion
FILL_CLIP = 2.0


def _by_blocks(fn, n, S, out, *arrays):
    """Rows [0, n) of ``out`` <- ``fn`` of the same rows of ``arrays``, S rows at a time (the
    last block is clamped to the end and may redo a few rows: ``fn`` must be row-wise)."""
    Tb = out.shape[0]

    def body(j, out):
        s = jnp.minimum(j * S, Tb - S)
        parts = [jax.lax.dynamic_slice_in_dim(x, s, S, axis=0) for x in arrays]
        return jax.lax.dynamic_update_slice_in_dim(out, fn(*parts), s, axis=0)

    return jax.lax.fori_loop(0, (n + S - 1) // S, body, out)


#: frames per batched gap-fill solve (only groups that hold a frame with a gap are solved)
FILL_GROUP = 32


def _fill_gaps(fp: FillParams, D, present):
    """:func:`_fill_missing` for the frames that have gaps only: they are moved to the front
    (a stable sort), filled in groups of FILL_GROUP while a group holds one, and moved back.
    The batched (M+4)^2 solves cost ~35 us a frame; real takes have gaps in a few frames."""
    gap = ~jnp.all(present, axis=1)
    order = jnp.argsort(~gap, stable=True)  # frames with gaps first
    Ds, ps = D[order], present[order]
    Ds = _by_blocks(partial(_fill_missing, fp), jnp.sum(gap), min(FILL_GROUP, D.shape[0]),
                    Ds, Ds, ps)
    return D.at[order].set(Ds)


def _motion(cm, fp, A, present, kernel, cross, masked):
    A = jnp.where(present[:, :, None], A, cm.a0[None])
    if cross:
        D = _cross_delta(cm, A, kernel)
    else:
        D = A - cm.a0[None]
    if masked:
        D = _fill_gaps(fp, D, present)
    return D


def _deform(WT, base, D, sp_, post):
    # (3 Tc, M) @ (M, V): the GEMM's natural layout, then interleave x, y, z in cache
    Tc, M, _ = D.shape
    G = jnp.swapaxes(D, 1, 2).reshape(Tc * 3, M) @ WT
    U = jnp.swapaxes(G.reshape(Tc, 3, -1), 1, 2)
    if post is not None:
        kind, k = post
        if kind == "smooth":
            for _ in range(k):
                U = _ring(sp_, U)
        else:
            U = U - _ring(sp_, U)
    return base[None] + U


@partial(jax.jit, static_argnames=("kernel", "cross", "masked"))
def marker_motion(cm, fp, A, present, *, kernel: str, cross: bool, masked: bool):
    """Control-point motion D (S, M, 3) = g(A) - g(A_0) for markers A (S, M, 3), gaps filled."""
    return _motion(cm, fp, A, present, kernel, cross, masked)


@partial(jax.jit, static_argnames=("frames", "post"))
def deform_chunk(WT, base, D, index, sp_=None, *, frames: int, post: tuple | None = None):
    """Vertices (frames, V, 3) for rows [index*frames, (index+1)*frames) of D."""
    Dc = jax.lax.dynamic_slice_in_dim(D, index * frames, frames, axis=0)
    return _deform(WT, base, Dc, sp_, post)


@partial(jax.jit, static_argnames=("post",))
def deform_sharded(WT, base, Dc, sp_=None, *, post: tuple | None = None):
    """Vertices for a chunk ``Dc`` whose frames are sharded across devices (the GEMM has no
    cross-frame coupling, so every device computes its own frames)."""
    return _deform(WT, base, Dc, sp_, post)


#: frames per marker-motion step inside the whole-take functions ((S, M, M) temporaries)
MOTION_BLOCK = 256


def _take_motion(cm, fp, A, present, n, kernel, cross, masked, native=False):
    """Marker motion D (Tb, M, 3) for rows [0, n) of A (blocks of 256 frames; small
    (S, M, M) temporaries); rows beyond the last block stay zero.

    ``native``: the linear-kernel cross map runs in the native kernel (one call, every core),
    the gap fill stays here."""
    S = min(MOTION_BLOCK, A.shape[0])
    if native and cross and kernel == "linear":
        from .. import native as _native

        D = _native.cross_linear(cm, jnp.where(present[:, :, None], A, cm.a0[None]), n)
        return _by_blocks(partial(_fill_gaps, fp), n, S, D, D, present) if masked else D
    return _by_blocks(lambda a, p: _motion(cm, fp, a, p, kernel, cross, masked), n, S,
                      jnp.zeros(A.shape, jnp.float32), A, present)


@partial(jax.jit, static_argnames=("frames", "kernel", "cross", "masked", "post", "head",
                                   "native"),
         donate_argnums=(0,))
def deform_take(buf, WT, base, cm, fp, A, present, n, sp_=None, R=None, tr=None, *,
                frames: int, kernel: str, cross: bool, masked: bool, post: tuple | None,
                head: bool, native: bool = False):
    """A whole take in one call: rows [0, n) of the donated ``buf`` (Tb, V, 3) are written.

    ``A``/``present`` (Tb, M, 3)/(Tb, M) are padded to the buffer's length; a loop over chunks
    of ``frames`` frames computes each chunk's marker motion and its vertices and writes them in
    place (the marker motion, (Tb, M, 3), is computed first in blocks of 256 frames), so
    nothing but the buffer is ever of take size, no output is allocated (XLA reuses the
    donated memory) and the trip count ``n`` is traced: one compile per buffer shape serves
    every take that fits. The last chunk is clamped to the buffer (it may rewrite a few earlier
    rows with the same values); rows >= n hold the padding's result. Returns the buffer and
    the marker motion D (Tb, M, 3).

    ``native``: ``WT`` is the packed operator of :func:`jaxface.deform.native.pack_operator` and the
    native kernel writes rows [0, n) in one call (rows >= n are left as they were).
    """
    Tb = buf.shape[0]
    D = _take_motion(cm, fp, A, present, n, kernel, cross, masked, native)
    if native:
        from .. import native as _native

        return _native.deform_into_buffer(buf, WT, base, D, n, R, tr, head=head), D

    def body(j, buf):
        s = jnp.minimum(j * frames, Tb - frames)
        U = _deform(WT, base, jax.lax.dynamic_slice_in_dim(D, s, frames, axis=0), sp_, post)
        if head:
            Rc = jax.lax.dynamic_slice_in_dim(R, s, frames, axis=0)
            tc = jax.lax.dynamic_slice_in_dim(tr, s, frames, axis=0)
            U = jnp.einsum("tvk,tjk->tvj", U, Rc) + tc[:, None, :]
        return jax.lax.dynamic_update_slice_in_dim(buf, U.astype(buf.dtype), s, axis=0)

    return jax.lax.fori_loop(0, (n + frames - 1) // frames, body, buf), D


@partial(jax.jit, static_argnames=("kernel", "cross", "masked", "head", "n_vertices"))
def deform_take_host(address, Wp, base, cm, fp, A, present, n, R=None, tr=None, *,
                     kernel: str, cross: bool, masked: bool, head: bool, n_vertices: int):
    """Like :func:`deform_take` with the native kernel, but rows [0, n) go straight into the
    host (numpy) array that ``address`` describes (:func:`jaxface.deform.native.host_address`).
    Returns (n, marker motion D); the caller keeps the array alive until n is ready."""
    from .. import native as _native

    D = _take_motion(cm, fp, A, present, n, kernel, cross, masked, True)
    return _native.deform_into_host(address, Wp, base, D, n, R, tr, n_vertices=n_vertices,
                                    head=head), D


@partial(jax.jit, static_argnames=("residual", "head", "fill", "post"))
def blend_block(WT, Bflat, base, Bm, fp, D, present, w, R=None, tr=None, sp_=None, *,
                residual: bool, head: bool, fill: bool = True, post: tuple | None = None):
    """Vertices (S, V, 3) of a block: ``base + B w`` (+ ``W r`` with the residual ``r`` of the
    present markers' motion ``D`` (S, M, 3), a missing marker's filled from the present ones).
    Returns (vertices, r (S, M, 3))."""
    S, K = w.shape
    V = base.shape[0]
    U = (w @ Bflat).reshape(S, V, 3)
    if residual:
        r = jnp.where(present[:, :, None], D - jnp.einsum("mak,tk->tma", Bm, w), 0.0)
        if fill:  # only blocks that miss a marker
            r = _fill_gaps(fp, r, present)
        P = _deform(WT, base, r, sp_, post) + U
    else:
        r = jnp.zeros(D.shape, D.dtype)
        P = base[None] + U
    if head:
        P = jnp.einsum("tvk,tjk->tvj", P, R) + tr[:, None, :]
    return P, r


@partial(jax.jit, static_argnames=("fill",))
def blend_residual(Bm, fp, D, present, w, *, fill: bool):
    """The markers' residual ``r = D - S B w`` (S, M, 3) of the present markers, a missing
    marker's filled from the present ones (what ``W`` spreads in :func:`blend_block`)."""
    r = jnp.where(present[:, :, None], D - jnp.einsum("mak,tk->tma", Bm, w), 0.0)
    return _fill_gaps(fp, r, present) if fill else r


@partial(jax.jit, static_argnames=("n_vertices",))
def blend_into_host(address, Wp, base, D, Bp, w, n, *, n_vertices: int):
    """``base + W D_t + B w_t`` for rows [0, n) straight into the host array ``address``
    describes (the native kernel, one pass). Returns n once written."""
    from .. import native as _native

    return _native.blend_into_host(address, Wp, base, D, Bp, w, n, n_vertices=n_vertices)


@partial(jax.jit, static_argnames=("kernel", "cross", "masked", "native"))
def take_motion(cm, fp, A, present, n, *, kernel: str, cross: bool, masked: bool,
                native: bool = False):
    """Control-point motion D (Tb, M, 3) for rows [0, n) of markers A (Tb, M, 3), gaps filled,
    in blocks of MOTION_BLOCK frames (memory bounded by the block, not the take)."""
    return _take_motion(cm, fp, A, present, n, kernel, cross, masked, native)

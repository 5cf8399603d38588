"""Precompute once, then apply fast: the :class:`Reconstructor`.

Build (float64, numpy/scipy, once per mesh + rig + method): control points, one-ring adjacency,
the deformation RBF system and the method's folded (V, M) operator ``W``.

Per take (float64, tiny): unit conversion, marker matching, the cross-mapping RBF ``g`` fitted from
the actor's neutral markers ``A_0`` to the control points ``C`` (paper §4.3.1), and the calibrated
base mesh.

Apply (float32, JAX, jitted): for a chunk of frames ``A`` (Tc, M, 3)

    D = g(A) - g(A_0)                (cross map; D = A - A_0 when cross_map=False)
    D[missing] = masked RBF fill     (only when the chunk has gaps)
    P = base + W @ D                 (one GEMM; (Tc, V, 3) out)

Chunks have a fixed number of frames (from a memory budget, rounded to a power of two), so a
second take of another length reuses the compiled function.
"""

from __future__ import annotations

import json
import os
import queue
import threading
import time
import warnings
from collections import deque
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .errors import JaxfaceError, SingularSystemError
from .kernels import get_kernel
from .mesh import Mesh
from .methods import BuildContext, build_method
from .rbf import RBFSystem, build_rbf, n_poly, poly_matrix
from .rig import Rig
from .take import Take, match_rig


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


#: the least out-of-plane spread of the present control points a per-frame gap fill accepts,
#: as a fraction of their largest extent (third / first singular value of the centred points)
MIN_SPREAD = 0.03


def well_spread(points: np.ndarray, min_spread: float = MIN_SPREAD) -> bool:
    """Whether ``points`` (N,3) span 3-D enough for an affine fit: the third singular value of
    the centred points at least ``min_spread`` times the first."""
    X = np.asarray(points, np.float64)
    if len(X) < 4:
        return False
    sv = np.linalg.svd(X - X.mean(0), compute_uv=False)
    return bool(sv[0] > 0 and sv[2] >= min_spread * sv[0])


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
        from . import native as _native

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

    ``native``: ``WT`` is the packed operator of :func:`jaxface.native.pack_operator` and the
    native kernel writes rows [0, n) in one call (rows >= n are left as they were).
    """
    Tb = buf.shape[0]
    D = _take_motion(cm, fp, A, present, n, kernel, cross, masked, native)
    if native:
        from . import native as _native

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
    host (numpy) array that ``address`` describes (:func:`jaxface.native.host_address`).
    Returns (n, marker motion D); the caller keeps the array alive until n is ready."""
    from . import native as _native

    D = _take_motion(cm, fp, A, present, n, kernel, cross, masked, True)
    return _native.deform_into_host(address, Wp, base, D, n, R, tr, n_vertices=n_vertices,
                                    head=head), D


def _pow2_floor(n: int) -> int:
    return 1 << max(0, int(n).bit_length() - 1)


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


class Reconstructor:
    """Precomputed reconstruction of takes on one mesh with one rig.

    Parameters
    ----------
    mesh, rig : the face mesh and the marker rig (rig units = mesh units).
    method : ``"rbf"`` (more in :func:`jaxface.methods.available`).
    kernel, epsilon, smoothing, degree : the deformation RBF from control points to vertices.
    cross_map : fit the cross-mapping RBF from the neutral markers to the control points
        (set ``False`` when the markers are already in mesh space).
    cross_kernel, cross_epsilon, cross_smoothing : the cross-mapping RBF (default: linear).
    neutral_frame : frame of each take whose markers define the neutral pose.
    calibrate : subtract the neutral-frame deformation (paper Eq. 1).
    chunk_bytes : memory budget of one output chunk (frames x V x 3 float32); a block is 16
        chunks, and up to ``blocks_in_flight + 2`` block buffers are kept on the device between
        takes (see :meth:`free_buffers`).
    native : the apply kernel on the CPU: ``None`` (default) uses the native kernel of
        :mod:`jaxface.native` where it can be built (a C++ compiler) and applies (one CPU
        device, a method without a sparse per-frame operator), else XLA; ``True`` requires it,
        ``False`` always uses XLA. Both give the same numbers to float32 rounding.
    **method_options : passed to the method builder.
    """

    def __init__(
        self,
        mesh: Mesh,
        rig: Rig,
        method: str = "rbf",
        kernel: str = "linear",
        *,
        epsilon: float | None = None,
        smoothing: float = 0.0,
        degree: int = 1,
        cross_map: bool = True,
        cross_kernel: str | None = None,
        cross_epsilon: float | None = None,
        cross_smoothing: float = 0.0,
        neutral_frame: int = 0,
        calibrate: bool = True,
        chunk_bytes: int = 4 << 20,
        cache_dir: str | os.PathLike | None = None,
        devices: int | str | None = "auto",
        native: bool | None = None,
        **method_options,
    ):
        if not isinstance(mesh, Mesh):
            raise JaxfaceError(f"mesh: expected a jaxface.Mesh, got {type(mesh).__name__}")
        if not isinstance(rig, Rig):
            raise JaxfaceError(f"rig: expected a jaxface.Rig, got {type(rig).__name__}")
        if not isinstance(neutral_frame, int | np.integer) or neutral_frame < 0:
            raise JaxfaceError(f"neutral_frame: expected an int >= 0, got {neutral_frame!r}")
        if chunk_bytes <= 0:
            raise JaxfaceError(f"chunk_bytes: expected a positive byte count, got {chunk_bytes}")
        t0 = time.perf_counter()
        rig = rig.resolve(mesh.faces)
        rig.check_mesh(mesh.n_vertices)
        self.mesh, self.rig = mesh, rig
        self.method = method
        self.kernel = get_kernel(kernel).name
        self.cross_map = bool(cross_map)
        # the cross map defaults to the robust linear kernel whatever the deformation kernel:
        # an interpolating shape kernel fitted to noisy neutral markers amplifies the noise
        self.cross_kernel = get_kernel(cross_kernel or "linear").name
        self.cross_epsilon = cross_epsilon
        self.cross_smoothing = float(cross_smoothing)
        self.neutral_frame = int(neutral_frame)
        self.calibrate = bool(calibrate)
        self.chunk_bytes = int(chunk_bytes)
        self.params = dict(
            epsilon=epsilon, smoothing=smoothing, degree=degree, cross_map=self.cross_map,
            cross_kernel=self.cross_kernel, cross_epsilon=self.cross_epsilon,
            cross_smoothing=self.cross_smoothing, neutral_frame=self.neutral_frame,
            calibrate=self.calibrate, **method_options,
        )
        X = mesh.vertices
        self.control_points = rig.control_points(X)
        self.adjacency = mesh.adjacency  # one-ring CSR, built once (used by later methods)
        self.rbf: RBFSystem = build_rbf(
            self.control_points, self.kernel, epsilon=epsilon, smoothing=smoothing,
            degree=degree, labels=rig.marker_names, what="deformation RBF",
        )
        if self.cross_map:
            if get_kernel(self.cross_kernel).needs_epsilon and self.cross_epsilon is None:
                raise JaxfaceError(
                    f"cross_epsilon: kernel {self.cross_kernel!r} needs a shape parameter"
                )
        ctx = BuildContext(mesh, rig, self.control_points, self.rbf, self.kernel,
                           dict(epsilon=epsilon, smoothing=smoothing, degree=degree))
        self.cache_key, self.cache_hit, op = None, False, None
        if cache_dir is not None:
            self.cache_key = operator_key(mesh, rig, method, self.kernel, epsilon, smoothing,
                                          degree, method_options)
            op = _load_operator(cache_dir, self.cache_key)
            self.cache_hit = op is not None
        if op is None:
            op = build_method(method, ctx, **method_options)
            if cache_dir is not None:
                _save_operator(cache_dir, self.cache_key, op)
        if op.W.shape != (mesh.n_vertices, rig.n_markers):
            raise AssertionError(f"method {method!r} built W of shape {op.W.shape}")
        self.W = op.W
        self.W0 = op.W if op.W0 is None else op.W0
        # the neutral-frame calibration of every take's base mesh: X + Wc (g(A_0) - C)
        # (zero operator for the usual W0 == W with calibration: the base is the rest mesh)
        self._Wc = (None if (self.calibrate and op.W0 is None) else
                    self.W - self.W0 if self.calibrate else self.W)
        self._rest_dev = None
        self.method_info = op.info
        # device copies (float32)
        if op.sparse is not None:
            self._W = jnp.asarray(op.sparse["W_pre"].T, jnp.float32)
            self._post = (op.sparse["kind"], int(op.sparse["k"]))
            self._sp = SparsePost(jnp.asarray(op.sparse["rows"], jnp.int32),
                                  jnp.asarray(op.sparse["cols"], jnp.int32),
                                  jnp.asarray(op.sparse["vals"], jnp.float32))
        else:
            self._W = jnp.asarray(self.W.T, jnp.float32)  # (M, V): see _deform
            self._post, self._sp = None, None
        self._rest = np.asarray(X, np.float32)
        K = self.rbf.kernel_matrix(self.control_points) + np.diag(self.rbf.smoothing)
        Pm = poly_matrix(self.rbf.normalize(self.control_points), self.rbf.degree)
        self._fill = FillParams(jnp.asarray(K, jnp.float32), jnp.asarray(Pm, jnp.float32))
        self.build_seconds = time.perf_counter() - t0
        V = mesh.n_vertices
        self.chunk_frames = int(min(1024, _pow2_floor(max(1, self.chunk_bytes // (V * 12)))))
        # several devices (GPUs, or forced CPU devices): shard each chunk's frames across them
        devs = jax.local_devices()
        n_dev = len(devs) if devices == "auto" else int(devices or 1)
        if n_dev < 1 or n_dev > len(devs):
            raise JaxfaceError(f"devices: expected 1..{len(devs)} or 'auto', got {devices!r}")
        self.n_devices = n_dev
        self._sharding = None
        if n_dev > 1:
            from jax.sharding import Mesh as DMesh
            from jax.sharding import NamedSharding
            from jax.sharding import PartitionSpec as PS

            dm = DMesh(np.array(devs[:n_dev]), ("frames",))
            self._sharding = NamedSharding(dm, PS("frames"))
            rep = NamedSharding(dm, PS())
            self.chunk_frames = max(n_dev, (self.chunk_frames // n_dev) * n_dev)
            self._W = jax.device_put(self._W, rep)
        self.native = self._use_native(native)
        if self.native:
            from . import native as _native

            self._Wp = jnp.asarray(_native.pack_operator(np.asarray(self._W)))
        self.motion_frames = MOTION_BLOCK
        # whole-take path: blocks of several chunks (16 x chunk_bytes) in reusable device buffers
        self.block_frames = int(max(self.chunk_frames, min(
            4096, _pow2_floor(max(1, 16 * self.chunk_bytes // (V * 12))))))
        self.blocks_in_flight = 4  # measured best on 2 cores (2: 0.37 s, 4: 0.31 s at V=25k)
        # native kernel writing into the caller's array: nothing is allocated per block, so
        # blocks are larger (~256 MB; fewer calls: 0.26 s instead of 0.29 s at V=25k, T=3,600)
        self.host_block_frames = int(max(self.block_frames, min(
            4096, _pow2_floor(max(1, (256 << 20) // (V * 12))))))
        self._pool: list = []
        self._pool_lock = threading.Lock()
        self.pipeline_depth = 3  # chunks in flight (measured best for streaming to HDF5)

    def _use_native(self, native) -> bool:
        if native not in (None, True, False):
            raise JaxfaceError(f"native: expected None, True or False, got {native!r}")
        if native is False:
            return False
        why = None
        if jax.default_backend() != "cpu":
            why = f"the default backend is {jax.default_backend()!r} (the kernel is for the CPU)"
        elif self.n_devices > 1:
            why = f"the apply is sharded over {self.n_devices} devices (use devices=1)"
        elif self._post is not None:
            why = f"method {self.method!r} applies a sparse per-frame operator"
        else:
            from . import native as _native

            if _native.available():
                return True
            why = _native.status()
        if native is True:
            raise JaxfaceError(f"native=True: the native kernel cannot be used: {why}")
        return False

    def with_neutral_frame(self, neutral_frame: int) -> Reconstructor:
        """The same operator for takes whose neutral pose is another frame (nothing rebuilt:
        the neutral frame only enters the per-take cross map and calibration)."""
        if not isinstance(neutral_frame, int | np.integer) or neutral_frame < 0:
            raise JaxfaceError(f"neutral_frame: expected an int >= 0, got {neutral_frame!r}")
        if int(neutral_frame) == self.neutral_frame:
            return self
        import copy

        other = copy.copy(self)
        other.neutral_frame = int(neutral_frame)
        other.params = {**self.params, "neutral_frame": int(neutral_frame)}
        return other

    # ------------------------------------------------------------------ info
    @property
    def n_vertices(self) -> int:
        return self.mesh.n_vertices

    @property
    def n_markers(self) -> int:
        return self.rig.n_markers

    def __repr__(self) -> str:
        return (f"Reconstructor(method={self.method!r}, kernel={self.kernel!r}, "
                f"V={self.n_vertices}, M={self.n_markers}, chunk={self.chunk_frames} frames)")

    def attrs(self) -> dict:
        return {"method": self.method, "kernel": self.kernel, "params": self.params}

    # ------------------------------------------------------------------ per take
    def prepare(self, take: Take) -> PreparedTake:
        """Convert, match and validate a take; fit its cross map (float64)."""
        from ._blas import one_thread

        with one_thread():  # tiny solves: keep OpenBLAS's spinning threads off the apply
            return self._prepare(take)

    def _prepare(self, take: Take) -> PreparedTake:
        if not isinstance(take, Take):
            raise JaxfaceError(f"take: expected a jaxface.Take, got {type(take).__name__}")
        take = match_rig(take.to_units(self.rig.units), self.rig.marker_names)
        T = take.n_frames
        nf = self.neutral_frame
        if nf >= T:
            raise JaxfaceError(
                f"neutral_frame: frame {nf} requested but the take has only {T} frames"
            )
        present = ~take.missing
        if not present.any(axis=0).all():
            lacking = [n for n, p in zip(self.rig.marker_names, present.any(axis=0), strict=True)
                       if not p]
            raise JaxfaceError(f"take: marker(s) missing in every frame: {', '.join(lacking)}; "
                               "drop them from the rig")
        if not present[nf].all():
            lacking = [n for n, p in zip(self.rig.marker_names, present[nf], strict=True) if not p]
            warnings.warn(
                f"neutral_frame: {len(lacking)} marker(s) missing in neutral frame {nf} "
                f"({', '.join(lacking[:8])}{' ...' if len(lacking) > 8 else ''}); their neutral "
                "positions come from the nearest frames where they are present", stacklevel=3)
        empty = np.nonzero(~present.any(axis=1))[0]
        if empty.size:
            raise JaxfaceError(
                f"take: all markers are missing in {empty.size} frame(s) (first: "
                f"{', '.join(map(str, empty[:5]))}); fill or trim the take"
            )
        bad = self._sparse_frames(present)
        if bad:
            from .gaps import repair_sparse_frames

            warnings.warn(
                f"take: {len(bad)} frame(s) have too few (or coplanar) markers for the RBF "
                f"(first: {', '.join(map(str, bad[:8]))}); their missing markers were "
                "interpolated from the neighbouring frames", stacklevel=3)
            take, _ = repair_sparse_frames(take, frames=bad)
            present = ~take.missing
        from .gaps import neutral_reference

        A0 = neutral_reference(take.markers, nf)
        C = self.control_points
        if self.cross_map:
            cm_sys = build_rbf(
                A0, self.cross_kernel, epsilon=self.cross_epsilon, smoothing=self.cross_smoothing,
                degree=1, labels=self.rig.marker_names, what="cross-mapping RBF (neutral markers)",
            )
            coef = cm_sys.solve(C)
            M = C.shape[0]
            lam, beta = coef[:M], coef[M:]
            g0 = cm_sys.evaluate(A0, coef)
            a0f = A0.astype(np.float32)
            cn = (a0f.astype(np.float64) - cm_sys.shift) / cm_sys.scale
            phi0 = cm_sys.kernel(
                np.sqrt(((cn[:, None] - cn[None]) ** 2).sum(-1)) * cm_sys.kscale, np
            )
            f32 = partial(np.asarray, dtype=np.float32)
            # one transfer for the eight small arrays (jnp.asarray each: 1.4 ms a take)
            cm = CrossMapParams(*jax.device_put((
                a0f, f32(cm_sys.shift), f32(1.0 / cm_sys.scale), f32(cn), f32(phi0), f32(lam),
                f32(beta[1:4]), f32(cm_sys.kscale))))
        else:
            g0 = A0
            z = np.zeros((0,), np.float32)
            cm = CrossMapParams(*jax.device_put((A0.astype(np.float32), z, z, z, z, z, z, z)))
        if self._Wc is None:  # the rest mesh, on the device once
            if self._rest_dev is None:
                self._rest_dev = jnp.asarray(self.mesh.vertices, jnp.float32)
            base = self._rest_dev
        else:
            base = jnp.asarray(self.mesh.vertices + self._Wc @ (g0 - C), jnp.float32)
        return PreparedTake(
            take.markers, present, cm, base, T, take.fps, take,
            (cm_sys, coef) if self.cross_map else None, neutral=A0.astype(np.float32),
        )

    def head_transforms(self, pt: PreparedTake, rotation, translation, units: str):
        """Mesh-space rigid motion per frame for a capture-space head motion
        (``A_t = R_t A_0 + t_t``, translation in ``units``): the cross map applied to the
        rigidly moved neutral markers, fitted back to a rigid motion (Kabsch)."""
        from .stabilize import kabsch_batch
        from .units import scale_factor

        R = np.asarray(rotation, np.float64)
        tr = np.asarray(translation, np.float64) * scale_factor(units, self.rig.units)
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

    def _sparse_frames(self, present: np.ndarray) -> list[int]:
        """Frames whose present markers cannot carry the RBF: too few, coplanar, or so nearly
        coplanar (:func:`well_spread`) that the affine term would extrapolate wildly."""
        need = max(n_poly(self.rbf.degree), 1)
        partial_rows = ~present.all(axis=1)
        if not partial_rows.any():
            return []
        bad = []
        rows = np.nonzero(partial_rows)[0]
        masks, inverse = np.unique(present[partial_rows], axis=0, return_inverse=True)
        for u, mask in enumerate(masks):
            frames = rows[np.ravel(inverse) == u]
            if int(mask.sum()) < need:
                bad += frames.tolist()
                continue
            if self.rbf.degree >= 1 and not well_spread(self.control_points[mask]):
                bad += frames.tolist()  # nearly coplanar: the affine part would explode
                continue
            try:
                build_rbf(self.control_points[mask], self.kernel, epsilon=self.rbf.epsilon,
                          smoothing=self.rbf.smoothing[mask], degree=self.rbf.degree)
            except SingularSystemError:
                bad += frames.tolist()
        return sorted(int(t) for t in bad)

    # ------------------------------------------------------------------ apply
    def _chunk_size(self, T: int) -> int:
        # fixed per reconstructor (from the memory budget): short takes are padded, so no take
        # length ever triggers a recompile
        return self.chunk_frames

    def _super_size(self, T: int, Tc: int) -> int:
        """Frames per marker-motion call: a fixed multiple of Tc."""
        return Tc * max(1, -(-self.motion_frames // Tc))

    def iter_chunks(self, take: Take | PreparedTake, progress=None, motion_out=None):
        """Yield ``(start, vertices (n, V, 3) float32)`` chunk by chunk (double-buffered).

        Marker motion is computed per super-chunk of S frames (one small jitted call), then
        the vertices per chunk of Tc frames (one GEMM each); all shapes are fixed, so takes of
        any length reuse the compiled functions.
        """
        pt = take if isinstance(take, PreparedTake) else self.prepare(take)
        T = pt.n_frames
        Tc = self._chunk_size(T)
        S = self._super_size(T, Tc)
        A = pt.markers
        pres = pt.present
        bar = _progress(progress, T)
        pending: deque = deque()

        def chunks():
            for s in range(0, T, S):
                a = A[s : s + S]
                p = pres[s : s + S]
                n = a.shape[0]
                if n < S:  # pad with the neutral frame
                    a = np.concatenate([a, np.repeat(pt.neutral[None], S - n, 0)])
                    p = np.concatenate([p, np.ones((S - n, a.shape[1]), bool)])
                D = marker_motion(pt.cm, self._fill, a, p, kernel=self.cross_kernel,
                                  cross=self.cross_map, masked=not p.all())
                if motion_out is not None:
                    motion_out[s : s + n] = np.asarray(D)[:n]
                for j in range(-(-n // Tc)):
                    if self._sharding is not None:
                        Dc = jax.device_put(D[j * Tc : (j + 1) * Tc], self._sharding)
                        r = deform_sharded(self._W, pt.base, Dc, self._sp, post=self._post)
                    else:
                        r = deform_chunk(self._W, pt.base, D, j, self._sp, frames=Tc,
                                         post=self._post)
                    yield s + j * Tc, min(Tc, n - j * Tc), r

        head = pt.head

        def out(s0, n0, r0):
            block = np.asarray(r0)[:n0]
            if head is not None:  # re-apply the head motion in mesh space
                Rm, tm = head
                block = (np.einsum("tvk,tjk->tvj", block, Rm[s0 : s0 + n0])
                         + tm[s0 : s0 + n0, None, :])
            return s0, block

        try:
            for item in chunks():
                pending.append(item)
                if len(pending) < self.pipeline_depth:
                    continue
                s0, n0, r0 = pending.popleft()
                yield out(s0, n0, r0)
                if bar is not None:
                    bar.update(n0)
            while pending:
                s0, n0, r0 = pending.popleft()
                yield out(s0, n0, r0)
                if bar is not None:
                    bar.update(n0)
        finally:
            if bar is not None:
                bar.close()

    def _with_head(self, pt: PreparedTake, head) -> PreparedTake:
        if head is None:
            return pt
        R, tr, units = head.rotation, head.translation, head.units
        Rm, tm = self.head_transforms(pt, R, tr, units)
        from dataclasses import replace

        head32 = (Rm.astype(np.float32), tm.astype(np.float32))
        return replace(pt, head=head32 if head.keep else None)

    def reconstruct(self, take: Take, out: np.ndarray | None = None, progress=None,
                    head=None) -> np.ndarray:
        """Absolute vertex positions (T, V, 3) float32 in mesh units for every frame.

        ``head``: a :class:`jaxface.stabilize.Stabilization` (or anything with ``rotation``,
        ``translation``, ``units`` and ``keep``) whose head motion is re-applied when ``keep``.
        """
        pt = self._with_head(self.prepare(take), head)
        shape = (pt.n_frames, self.n_vertices, 3)
        if out is None:
            out = np.empty(shape, np.float32)
        elif out.shape != shape or out.dtype != np.float32:
            raise JaxfaceError(f"out: expected a float32 array of shape {shape}, got "
                               f"{out.dtype} {out.shape}")
        if self.native and out.flags.c_contiguous and out.flags.writeable:
            self._fill_host(pt, out, progress)  # the kernel writes into out, no copies
            return out
        it = (self.iter_chunks(pt, progress) if self._sharding is not None
              else self._iter_blocks(pt, progress))
        for s, block in it:
            out[s : s + block.shape[0]] = block
        return out

    def output_buffer(self, n_frames: int) -> jax.Array:
        """A device buffer (n_frames, V, 3) float32 for :meth:`reconstruct_device` to fill.

        Reuse one buffer (of the longest take) across takes: its memory and the compiled
        whole-take function are then reused too."""
        if not isinstance(n_frames, int | np.integer) or n_frames < 1:
            raise JaxfaceError(f"n_frames: expected an int >= 1, got {n_frames!r}")
        return jnp.zeros((int(n_frames), self.n_vertices, 3), jnp.float32)

    def reconstruct_device(self, take: Take, out: jax.Array | None = None,
                           head=None) -> jax.Array:
        """The whole take in one jitted call, into a device array; frames [0, T) are the take.

        ``out``: a buffer from :meth:`output_buffer` (or a previous call) with at least T
        frames. It is donated: its memory receives the result and it must not be used again
        (use the returned array, which may be passed back as ``out`` for the next take).
        Without ``out`` a (T, V, 3) buffer is allocated (and the whole-take function compiled
        once per take length). Same numbers as :meth:`reconstruct`; on the CPU
        ``np.asarray(result)[:T]`` is a zero-copy (read-only) view.
        """
        if self._sharding is not None:
            raise JaxfaceError("reconstruct_device: runs on one device; build the Reconstructor"
                               " with devices=1 (or use reconstruct, which shards chunks)")
        if not isinstance(take, Take):
            raise JaxfaceError(f"take: expected a jaxface.Take, got {type(take).__name__}")
        T, V = take.n_frames, self.n_vertices
        if out is not None and (not isinstance(out, jax.Array) or out.ndim != 3
                                or out.shape[1:] != (V, 3) or out.shape[0] < T
                                or out.dtype != jnp.float32):
            got = (f"{out.dtype} {tuple(out.shape)}" if isinstance(out, jax.Array) else
                   f"a {type(out).__name__} (numpy output: reconstruct(take, out=...))")
            raise JaxfaceError(f"out: expected a float32 jax.Array of shape (>= {T}, {V}, 3) "
                               f"(see Reconstructor.output_buffer), got {got}")
        pt = self._with_head(self.prepare(take), head)
        return self._run_block(self.output_buffer(T) if out is None else out, pt, 0, T)[0]

    def _block_inputs(self, pt: PreparedTake, start: int, n: int, Tb: int):
        """Markers, presence and head motion of frames [start, start + n), padded to Tb rows
        (with the neutral frame and the identity)."""
        A, pres = pt.markers[start : start + n], pt.present[start : start + n]
        if Tb > n:  # pad with the neutral frame
            A = np.concatenate([A, np.repeat(pt.neutral[None], Tb - n, 0)])
            pres = np.concatenate([pres, np.ones((Tb - n, pres.shape[1]), bool)])
        R = tr = None
        if pt.head is not None:
            eye = np.repeat(np.eye(3, dtype=np.float32)[None], Tb - n, 0)
            R = np.concatenate([pt.head[0][start : start + n], eye])
            tr = np.concatenate([pt.head[1][start : start + n], np.zeros((Tb - n, 3), np.float32)])
        return A, pres, R, tr

    def _run_block(self, buf, pt: PreparedTake, start: int, n: int):
        """Dispatch frames [start, start + n) of a prepared take into the donated ``buf``
        (asynchronous); returns (buf, marker motion) as device arrays."""
        Tb = buf.shape[0]
        A, pres, R, tr = self._block_inputs(pt, start, n, Tb)
        return deform_take(buf, self._Wp if self.native else self._W, pt.base, pt.cm,
                           self._fill, A, pres, np.int32(n), self._sp, R, tr,
                           frames=min(self.chunk_frames, Tb), kernel=self.cross_kernel,
                           cross=self.cross_map, masked=not pres.all(), post=self._post,
                           head=pt.head is not None, native=self.native)

    def _run_host(self, dst: np.ndarray, pt: PreparedTake, start: int):
        """Native kernel: frames [start, start + len(dst)) straight into the C-contiguous
        float32 host array ``dst`` (n, V, 3); returns the marker motion once written."""
        from . import native as _native

        n = dst.shape[0]
        Tb = self.block_frames if n <= self.block_frames else self.host_block_frames
        A, pres, R, tr = self._block_inputs(pt, start, n, Tb)
        done, D = deform_take_host(
            _native.host_address(dst), self._Wp, pt.base, pt.cm, self._fill, A, pres,
            np.int32(n), R, tr, kernel=self.cross_kernel, cross=self.cross_map,
            masked=not pres.all(), head=pt.head is not None, n_vertices=self.n_vertices)
        done.block_until_ready()  # dst must outlive the write
        return D

    def _fill_host(self, pt: PreparedTake, out: np.ndarray, progress=None) -> None:
        """Native kernel, in memory: every block written in place into ``out``."""
        T, B = pt.n_frames, self.host_block_frames
        bar = _progress(progress, T)
        try:
            for s in range(0, T, B):
                n = min(B, T - s)
                self._run_host(out[s : s + n], pt, s)
                if bar is not None:
                    bar.update(n)
        finally:
            if bar is not None:
                bar.close()

    def free_buffers(self) -> None:
        """Drop the device buffers kept between takes (up to ``blocks_in_flight + 2`` of
        ``block_frames`` x V x 12 bytes); the next take allocates them again."""
        with self._pool_lock:
            self._pool.clear()

    def _acquire(self):
        with self._pool_lock:
            if self._pool:
                return self._pool.pop()
        return jnp.zeros((self.block_frames, self.n_vertices, 3), jnp.float32)

    def _release(self, buf) -> None:
        if buf is not None and not buf.is_deleted():
            with self._pool_lock:
                if len(self._pool) < self.blocks_in_flight + 2:
                    self._pool.append(buf)

    def _iter_blocks(self, pt: PreparedTake, progress=None, motion_out=None):
        """Yield ``(start, view (n, V, 3))`` block by block (single device).

        Buffers of ``block_frames`` frames rotate: several blocks compute while the consumer
        handles the current one, and a block's buffer is reused once the consumer has asked
        for the next item (a view is valid until then).

        * XLA path: device buffers, kept by the Reconstructor (repeated takes allocate
          nothing), ``blocks_in_flight`` of them dispatched at once. Independent executions
          overlap on XLA's threads (the single-threaded interleave of one block runs beside the
          GEMM of another: 0.31 s instead of 0.40 s for V = 25k, T = 3,600); a consumer that
          keeps a view makes JAX copy instead of reusing the memory (still correct, only
          slower).
        * Native kernel: numpy blocks that one worker thread fills (the kernel runs on every
          core and releases the GIL) while the consumer handles the previous ones.
        """
        if not self.native:
            yield from self._rotate_blocks(
                pt, progress, motion_out, self.blocks_in_flight, self._acquire,
                dispatch=lambda buf, s, n: self._run_block(buf, pt, s, n),
                settle=lambda h, n: (h[0], np.asarray(h[0])[:n], h[1]),
                cleanup=lambda bufs, hs: [self._release(b) for b in bufs + [h[0] for h in hs]])
            return
        from concurrent.futures import ThreadPoolExecutor

        ex = ThreadPoolExecutor(max_workers=1, thread_name_prefix="jaxface-apply")

        def cleanup(bufs, handles):
            # the kernel writes into the blocks: wait for every dispatched write before they
            # can be freed
            for _, fut in handles:
                try:
                    fut.result()
                except Exception:  # noqa: BLE001 - already failing; the first error wins
                    pass
            ex.shutdown(wait=True)

        yield from self._rotate_blocks(
            pt, progress, motion_out, self.blocks_in_flight - 1,
            lambda: np.empty((self.block_frames, self.n_vertices, 3), np.float32),
            dispatch=lambda blk, s, n: (blk, ex.submit(self._run_host, blk[:n], pt, s)),
            settle=lambda h, n: (h[0], h[0][:n], h[1].result()), cleanup=cleanup)

    def _rotate_blocks(self, pt: PreparedTake, progress, motion_out, depth, acquire, *,
                       dispatch, settle, cleanup):
        """The rotation behind :meth:`_iter_blocks`: ``dispatch(buffer, start, n)`` starts a
        block and returns a handle, ``settle(handle, n)`` waits for it and returns (buffer,
        view, marker motion), ``cleanup(buffers, unsettled handles)`` runs at the end."""
        T, B = pt.n_frames, self.block_frames
        bar = _progress(progress, T)
        starts = list(range(0, T, B))
        free: list = []  # buffers ready for the next dispatch
        pending: deque = deque()  # (start, n, handle) dispatched, in order
        held = None  # the buffer of the block yielded last (the consumer may still view it)
        nxt = 0
        try:
            while nxt < len(starts) or pending:
                while nxt < len(starts) and len(pending) < max(1, int(depth)):
                    s = starts[nxt]
                    n = min(B, T - s)
                    pending.append((s, n, dispatch(free.pop() if free else acquire(), s, n)))
                    nxt += 1
                s, n, h = pending.popleft()
                buf, view, D = settle(h, n)
                if motion_out is not None:
                    motion_out[s : s + n] = np.asarray(D)[:n]
                yield s, view
                del view
                # the consumer has asked for the next item: it is done with the block before
                if held is not None:
                    free.append(held)
                held = buf
                if bar is not None:
                    bar.update(n)
        finally:
            cleanup(free + ([held] if held is not None else []), [p[2] for p in pending])
            if bar is not None:
                bar.close()

    def reconstruct_to_h5(self, take: Take, path: str | os.PathLike, progress=None,
                          extra_attrs: dict | None = None, head=None) -> str:
        """Stream the reconstruction into a jaxface HDF5 file (layout v1); returns the path.

        With ``head`` (a stabilisation) the per-frame head rotation (T,3,3) and translation
        (T,3) are stored under /take, and re-applied to the mesh when ``head.keep``."""
        from .io.h5 import ResultWriter

        t_start = time.perf_counter()
        pt = self._with_head(self.prepare(take), head)
        # the rig's anchors: the surface point each marker drives is sum_k w_mk P[v_mk]
        extra = {"rig/marker_vertices": np.asarray(self.rig.marker_vertices, np.int32),
                 "rig/marker_weights": np.asarray(self.rig.marker_weights, np.float32)}
        if head is not None:
            from .units import scale_factor

            extra["take/head_rotation"] = np.asarray(head.rotation, np.float32)
            extra["take/head_translation"] = (np.asarray(head.translation) * scale_factor(
                head.units, self.rig.units)).astype(np.float32)
            extra["take/head_residual"] = (np.asarray(head.rms) * scale_factor(
                head.units, self.rig.units)).astype(np.float32)
        if pt.head is not None:  # the mesh-space motion re-applied: vertices = U R^T + t
            extra["animation/head_rotation"] = pt.head[0]
            extra["animation/head_translation"] = pt.head[1]
        attrs = self.attrs()
        attrs.update(extra_attrs or {})
        with ResultWriter(
            path, rest_vertices=self.mesh.vertices, faces=self.mesh.faces, n_frames=pt.n_frames,
            units=self.rig.units, fps=pt.fps, take=pt.take,
            control_points=self.control_points, attrs=attrs,
            chunk_frames=self._chunk_size(pt.n_frames), extra=extra,
        ) as w:
            motion = np.zeros((pt.n_frames, self.n_markers, 3), np.float32)
            if self._sharding is not None:
                _write_overlapped(w, self.iter_chunks(pt, progress, motion_out=motion))
            else:  # the next block computes (XLA threads) while this one is written
                for s, block in self._iter_blocks(pt, progress, motion_out=motion):
                    w.write(s, block)
            # the linear structure of the result, for exact subspace exports (glTF morphs):
            # vertices = base + operator @ marker_motion (before any re-applied head motion)
            g = w.f["animation"]
            g.create_dataset("operator", data=self.W.astype(np.float32))
            g.create_dataset("marker_motion", data=motion)
            g.create_dataset("base", data=np.asarray(pt.base, np.float32))
            w.dset.attrs["head_motion_kept"] = bool(pt.head is not None)
            if head is not None:
                w.f["take"].attrs["stabilizers"] = json.dumps(list(head.markers))
            w.dset.attrs["apply_seconds"] = time.perf_counter() - t_start
        return os.fspath(path)


def operator_key(mesh, rig, method, kernel, epsilon, smoothing, degree, options) -> str:
    """sha256 of everything the operator depends on (mesh, rig, method and its parameters)."""
    import hashlib
    import json

    from . import __version__

    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, np.int64).tobytes())
    h.update(json.dumps(rig.to_dict(), sort_keys=True, default=str).encode())
    h.update(json.dumps([method, kernel, epsilon, smoothing, degree, options, __version__],
                        sort_keys=True, default=str).encode())
    return h.hexdigest()


def _load_operator(cache_dir, key):
    import json

    from .methods import MethodOperator

    p = os.path.join(os.fspath(cache_dir), f"operator-{key[:32]}.npz")
    if not os.path.exists(p):
        return None
    try:
        with np.load(p, allow_pickle=False) as d:
            if str(d["key"]) != key:
                return None
            W0 = d["W0"] if "W0" in d.files else None
            return MethodOperator(d["W"], W0, json.loads(str(d["info"])))
    except (OSError, ValueError, KeyError):
        return None  # a damaged cache entry is rebuilt


def _save_operator(cache_dir, key, op) -> None:
    import json
    import tempfile

    d = os.fspath(cache_dir)
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".operator-", suffix=".npz", dir=d)
    os.close(fd)
    arrays = {"W": op.W, "key": np.array(key), "info": np.array(json.dumps(op.info,
                                                                          default=str))}
    if op.W0 is not None:
        arrays["W0"] = op.W0
    np.savez(tmp, **arrays)
    os.replace(tmp, os.path.join(d, f"operator-{key[:32]}.npz"))


def _write_overlapped(writer, chunks, depth: int = 4) -> None:
    """Write chunks from a bounded queue in a second thread, so that HDF5 I/O (which releases
    the GIL) overlaps with dispatching and copying the next chunks. Errors in either thread
    propagate; memory stays bounded by ``depth`` chunks."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    failure: list[BaseException] = []

    def work():
        while True:
            item = q.get()
            if item is None:
                return
            if failure:
                continue  # drain after an error
            try:
                writer.write(*item)
            except BaseException as exc:  # noqa: BLE001 - re-raised in the caller
                failure.append(exc)

    th = threading.Thread(target=work, name="jaxface-h5-writer", daemon=True)
    th.start()
    try:
        for item in chunks:
            if failure:
                break
            q.put(item)
    finally:
        q.put(None)
        th.join()
    if failure:
        raise failure[0]


def _progress(progress, total):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="reconstruct", leave=False,
                disable=None if progress == "auto" else False)

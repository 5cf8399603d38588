"""Precompute once, then apply fast: the :class:`Reconstructor`, a thin facade over the
stages of the apply (docs/design.md):

* the **operator** (:mod:`jaxface.deform.operator`): everything built once per mesh + rig +
  method, in float64, a frozen value;
* the **prepared take** (:mod:`jaxface.deform.prepare`): per-take conversion, matching, repair,
  cross map and calibrated base, a function from (operator, take) to a value;
* the **engines** (:mod:`jaxface.deform.engines`): each apply path in its own module behind one
  small interface, the choice among them in one place, the pure jitted functions in
  :mod:`jaxface.deform.engines.jit`;
* the **streams** (:mod:`jaxface.io.stream`): blocks into a caller's array or an HDF5 file.
"""

from __future__ import annotations

import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from ..capture.take import Take
from ..errors import JaxfaceError
from ..face.mesh import Mesh
from ..face.rig import Rig
from ..registry import DEFAULT_METHOD
from .engines import choose
from .engines.blocks import block_inputs
from .engines.chunks import iter_chunks as _iter_chunks
from .engines.jit import (  # noqa: F401 - the jitted functions, re-exported
    FILL_CLIP,
    FILL_GROUP,
    MOTION_BLOCK,
    CrossMapParams,
    FillParams,
    SparsePost,
    _fill_gaps,
    _fill_missing,
    _take_motion,
    deform_chunk,
    deform_sharded,
    deform_take,
    deform_take_host,
    marker_motion,
)
from .operator import build_operator, operator_key  # noqa: F401 - re-exported
from .prepare import MIN_SPREAD, PreparedTake, prepare_take, well_spread, with_head  # noqa: F401
from .prepare import head_transforms as _head_transforms


class Reconstructor:
    """Precomputed reconstruction of takes on one mesh with one rig.

    Parameters
    ----------
    mesh, rig : the face mesh and the marker rig (rig units = mesh units).
    method : ``"surface"`` (default), ``"rbf"`` (the paper's), ``"regions"``, ``"onering"``
        (:func:`jaxface.deform.methods.available`; docs/methods.md compares them).
    kernel, epsilon, smoothing, degree : the deformation RBF from control points to vertices.
    cross_map : fit the cross-mapping RBF from the neutral markers to the control points
        (set ``False`` when the markers are already in mesh space).
    cross_kernel, cross_epsilon, cross_smoothing : the cross-mapping RBF (default: linear).
    neutral_frame : frame of each take whose markers define the neutral pose.
    calibrate : subtract the neutral-frame deformation (paper Eq. 1).
    far_field_mm : beyond this distance (mm) from every marker the head holds still (in the
        head frame: stabilise takes whose head moves); ``"auto"`` (default) the method's own
        (75 mm for ``surface``, 60 mm for the others), ``None`` for no hold. See
        :mod:`jaxface.deform.farfield`.
    chunk_bytes : memory budget of one output chunk (frames x V x 3 float32); a block is 16
        chunks, and up to ``blocks_in_flight + 2`` block buffers are kept on the device between
        takes (see :meth:`free_buffers`).
    cache_dir : keep the built operator on disk, keyed by everything it depends on.
    devices : ``"auto"`` (every local device: chunks sharded by frame) or a count.
    native : the apply kernel on the CPU: ``None`` (default) uses the native kernel of
        :mod:`jaxface.deform.native` where it can be built (a C++ compiler) and applies (one CPU
        device, a method without a sparse per-frame operator), else XLA; ``True`` requires it,
        ``False`` always uses XLA. Both give the same numbers to float32 rounding.
    **method_options : passed to the method builder.
    """

    def __init__(
        self,
        mesh: Mesh,
        rig: Rig,
        method: str = DEFAULT_METHOD,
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
        far_field_mm: float | str | None = "auto",
        chunk_bytes: int = 4 << 20,
        cache_dir: str | os.PathLike | None = None,
        devices: int | str | None = "auto",
        native: bool | None = None,
        **method_options,
    ):
        if chunk_bytes <= 0:
            raise JaxfaceError(f"chunk_bytes: expected a positive byte count, got {chunk_bytes}")
        self.op = op = build_operator(
            mesh, rig, method, kernel, epsilon=epsilon, smoothing=smoothing, degree=degree,
            cross_map=cross_map, cross_kernel=cross_kernel, cross_epsilon=cross_epsilon,
            cross_smoothing=cross_smoothing, neutral_frame=neutral_frame, calibrate=calibrate,
            far_field_mm=far_field_mm, cache_dir=cache_dir, **method_options)
        self.neutral_frame = int(neutral_frame)
        self.params = dict(op.params)
        self.chunk_bytes = int(chunk_bytes)
        self._engine, self.native = choose(op, chunk_bytes=self.chunk_bytes, devices=devices,
                                           native=native)
        self.dev = self._engine.dev
        self._rest_dev = None
        self.build_seconds = op.build_seconds

    # ------------------------------------------------------------------ what was built
    mesh = property(lambda self: self.op.mesh)
    rig = property(lambda self: self.op.rig)
    method = property(lambda self: self.op.method)
    kernel = property(lambda self: self.op.kernel)
    control_points = property(lambda self: self.op.control_points)
    adjacency = property(lambda self: self.op.adjacency)
    rbf = property(lambda self: self.op.rbf)
    W = property(lambda self: self.op.W)
    W0 = property(lambda self: self.op.W0)
    method_info = property(lambda self: self.op.info)
    cache_key = property(lambda self: self.op.cache_key)
    cache_hit = property(lambda self: self.op.cache_hit)
    cross_map = property(lambda self: self.op.cross_map)
    cross_kernel = property(lambda self: self.op.cross_kernel)
    cross_epsilon = property(lambda self: self.op.cross_epsilon)
    cross_smoothing = property(lambda self: self.op.cross_smoothing)
    calibrate = property(lambda self: self.op.calibrate)
    # the layout and device copies (engines.DeviceOperator)
    n_devices = property(lambda self: self.dev.n_devices)
    chunk_frames = property(lambda self: self.dev.chunk_frames)
    block_frames = property(lambda self: self.dev.block_frames)
    host_block_frames = property(lambda self: self.dev.host_block_frames)
    blocks_in_flight = property(lambda self: self.dev.blocks_in_flight)
    pipeline_depth = property(lambda self: self.dev.pipeline_depth)
    motion_frames = property(lambda self: self.dev.motion_frames)
    _W = property(lambda self: self.dev.W)
    _Wp = property(lambda self: self.dev.Wp)
    _fill = property(lambda self: self.dev.fill)
    _rest = property(lambda self: self.dev.rest)
    _pool = property(lambda self: getattr(self._engine, "pool", []))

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

    @property
    def n_vertices(self) -> int:
        return self.op.n_vertices

    @property
    def n_markers(self) -> int:
        return self.op.n_markers

    def __repr__(self) -> str:
        return (f"Reconstructor(method={self.method!r}, kernel={self.kernel!r}, "
                f"V={self.n_vertices}, M={self.n_markers}, chunk={self.chunk_frames} frames)")

    def attrs(self) -> dict:
        return {"method": self.method, "kernel": self.kernel, "params": self.params}

    # ------------------------------------------------------------------ per take
    def prepare(self, take: Take) -> PreparedTake:
        """Convert, match and validate a take; fit its cross map (float64)."""
        if self.op.Wc is None and self._rest_dev is None:  # the rest mesh, on the device once
            self._rest_dev = jnp.asarray(self.op.mesh.vertices, jnp.float32)
        return prepare_take(self.op, take, self.neutral_frame, self._rest_dev)

    def head_transforms(self, pt: PreparedTake, rotation, translation, units: str):
        """Mesh-space rigid motion per frame for a capture-space head motion
        (``A_t = R_t A_0 + t_t``, translation in ``units``)."""
        return _head_transforms(self.op, pt, rotation, translation, units)

    def _with_head(self, pt: PreparedTake, head) -> PreparedTake:
        return with_head(self.op, pt, head)

    # ------------------------------------------------------------------ apply
    def iter_chunks(self, take: Take | PreparedTake, progress=None, motion_out=None):
        """Yield ``(start, vertices (n, V, 3) float32)`` chunk by chunk (XLA, any engine)."""
        pt = take if isinstance(take, PreparedTake) else self.prepare(take)
        return _iter_chunks(self.dev, pt, progress, motion_out)

    def _iter_blocks(self, pt: PreparedTake, progress=None, motion_out=None):
        """Yield ``(start, view (n, V, 3))`` block by block from the engine (a view is valid
        until the next item is asked for)."""
        return self._engine.blocks(pt, progress, motion_out)

    def _block_inputs(self, pt: PreparedTake, start: int, n: int, Tb: int):
        return block_inputs(pt, start, n, Tb)

    def reconstruct(self, take: Take, out: np.ndarray | None = None, progress=None,
                    head=None) -> np.ndarray:
        """Absolute vertex positions (T, V, 3) float32 in mesh units for every frame.

        ``head``: a :class:`jaxface.capture.stabilize.Stabilization` (or anything with ``rotation``,
        ``translation``, ``units`` and ``keep``) whose head motion is re-applied when ``keep``.
        """
        pt = self._with_head(self.prepare(take), head)
        shape = (pt.n_frames, self.n_vertices, 3)
        if out is None:
            out = np.empty(shape, np.float32)
        elif out.shape != shape or out.dtype != np.float32:
            raise JaxfaceError(f"out: expected a float32 array of shape {shape}, got "
                               f"{out.dtype} {out.shape}")
        self._engine.into(pt, out, progress)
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
        if self.dev.sharding is not None:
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
        return self._engine.device(pt, self.output_buffer(T) if out is None else out)

    def free_buffers(self) -> None:
        """Drop the device buffers kept between takes (up to ``blocks_in_flight + 2`` of
        ``block_frames`` x V x 12 bytes); the next take allocates them again."""
        self._engine.free()

    def reconstruct_to_h5(self, take: Take, path: str | os.PathLike, progress=None,
                          extra_attrs: dict | None = None, head=None, raw: Take | None = None
                          ) -> str:
        """Stream the reconstruction into a jaxface HDF5 file (layout v1); returns the path.

        With ``head`` (a stabilisation) the per-frame head rotation (T,3,3) and translation
        (T,3) are stored under /take, and re-applied to the mesh when ``head.keep``. ``raw``:
        the take as read before preprocessing (same frames), stored as /take/raw_markers when
        it differs from ``take`` (see docs/hdf5-layout.md)."""
        from ..io.stream import stream_to_h5
        from ..utils.timing import phase

        started = time.perf_counter()
        with phase("prepare"):  # the take matched to the rig, its cross map fitted
            pt = self._with_head(self.prepare(take), head)
        attrs = self.attrs()
        attrs.update(extra_attrs or {})
        return stream_to_h5(
            path, self.op, pt, lambda motion: self._iter_blocks(pt, progress, motion),
            head=head, raw=raw, attrs=attrs, chunk_frames=self.chunk_frames,
            overlapped=self._engine.overlap_writes, started=started)

"""The engines: each apply path in its own module behind one small interface.

An engine turns a :class:`~jaxface.deform.prepare.PreparedTake` into vertices:

* ``blocks(pt, progress, motion_out)`` yields ``(start, view (n, V, 3))`` in frame order (a
  view is valid until the next item is asked for); ``motion_out`` (T, M, 3) receives the
  marker motion;
* ``into(pt, out, progress)`` fills a caller's (T, V, 3) float32 array;
* ``device(pt, buf)`` writes a whole take into a donated device buffer (one jitted call);
* ``free()`` drops buffers kept between takes; ``overlap_writes``: whether a file writer should
  run in its own thread (the chunk engine's blocks are small).

The engines share one :class:`DeviceOperator` (the operator's float32 device copies and the
frame layout) and the pure jitted functions of :mod:`jaxface.deform.engines.jit`. :func:`choose`
picks the engine in one place:

* :class:`~jaxface.deform.engines.chunks.ChunkEngine`: several devices, chunks sharded by frame;
* :class:`~jaxface.deform.engines.host.NativeEngine`: the native CPU kernel
  (:mod:`jaxface.deform.native`);
* :class:`~jaxface.deform.engines.device.XlaEngine`: XLA, whole-take blocks in device buffers.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ...errors import JaxfaceError
from .jit import FillParams, SparsePost


def pow2_floor(n: int) -> int:
    return 1 << max(0, int(n).bit_length() - 1)


@dataclass(frozen=True, eq=False)
class DeviceOperator:
    """The operator on the device (float32) and the frame layout every engine uses."""

    W: jax.Array  # (M, V) = W^T (the GEMM's layout), or the pre-ring operator for onering
    fill: FillParams
    sp: SparsePost | None
    post: tuple | None  # ("smooth", k) / ("subtract", k): a sparse per-frame ring operator
    rest: np.ndarray  # (V, 3) float32 rest mesh
    cross_kernel: str
    cross_map: bool
    n_vertices: int
    n_markers: int
    chunk_frames: int  # frames per GEMM chunk (from the memory budget, a power of two)
    block_frames: int  # frames per whole-take block (16 chunk budgets)
    host_block_frames: int  # frames per native block into a caller's array (~256 MB)
    sharding: object = None  # NamedSharding over frames when several devices
    n_devices: int = 1
    Wp: jax.Array | None = None  # the native kernel's packed operator
    motion_frames: int = 256  # frames per marker-motion call of the chunk engine
    blocks_in_flight: int = 4  # measured best on 2 cores (2: 0.37 s, 4: 0.31 s at V=25k)
    pipeline_depth: int = 3  # chunks in flight (measured best for streaming to HDF5)


def n_devices(devices="auto") -> int:
    """How many local devices ``devices`` ("auto" or a count) asks for, checked."""
    devs = jax.local_devices()
    n = len(devs) if devices == "auto" else int(devices or 1)
    if n < 1 or n > len(devs):
        raise JaxfaceError(f"devices: expected 1..{len(devs)} or 'auto', got {devices!r}")
    return n


def device_operator(op, *, chunk_bytes: int, devices="auto", native: bool = False
                    ) -> DeviceOperator:
    """Copy an :class:`~jaxface.deform.operator.Operator` to the device(s) and fix the layout."""
    from .jit import MOTION_BLOCK

    V = op.n_vertices
    if op.sparse is not None:
        W = jnp.asarray(op.sparse["W_pre"].T, jnp.float32)
        post = (op.sparse["kind"], int(op.sparse["k"]))
        sp = SparsePost(jnp.asarray(op.sparse["rows"], jnp.int32),
                        jnp.asarray(op.sparse["cols"], jnp.int32),
                        jnp.asarray(op.sparse["vals"], jnp.float32))
    else:
        W, post, sp = jnp.asarray(op.W.T, jnp.float32), None, None
    fill = FillParams(jnp.asarray(op.fill_K, jnp.float32), jnp.asarray(op.fill_P, jnp.float32))
    chunk = int(min(1024, pow2_floor(max(1, chunk_bytes // (V * 12)))))
    n_dev = n_devices(devices)
    devs = jax.local_devices()
    sharding = None
    if n_dev > 1:
        from jax.sharding import Mesh as DMesh
        from jax.sharding import NamedSharding
        from jax.sharding import PartitionSpec as PS

        dm = DMesh(np.array(devs[:n_dev]), ("frames",))
        sharding = NamedSharding(dm, PS("frames"))
        chunk = max(n_dev, (chunk // n_dev) * n_dev)
        W = jax.device_put(W, NamedSharding(dm, PS()))
    Wp = None
    if native:
        from .. import native as _native

        Wp = jnp.asarray(_native.pack_operator(np.asarray(W)))
    block = int(max(chunk, min(4096, pow2_floor(max(1, 16 * chunk_bytes // (V * 12))))))
    # native kernel writing into the caller's array: nothing is allocated per block, so
    # blocks are larger (~256 MB; fewer calls: 0.26 s instead of 0.29 s at V=25k, T=3,600)
    host_block = int(max(block, min(4096, pow2_floor(max(1, (256 << 20) // (V * 12))))))
    return DeviceOperator(W, fill, sp, post, np.asarray(op.mesh.vertices, np.float32),
                          op.cross_kernel, op.cross_map, V, op.n_markers, chunk, block,
                          host_block, sharding, n_dev, Wp, MOTION_BLOCK)


def native_reason(op, n_devices: int, native) -> str | None:
    """Why the native kernel cannot run (None: it can)."""
    if jax.default_backend() != "cpu":
        return f"the default backend is {jax.default_backend()!r} (the kernel is for the CPU)"
    if n_devices > 1:
        return f"the apply is sharded over {n_devices} devices (use devices=1)"
    if op.sparse is not None:
        return f"method {op.method!r} applies a sparse per-frame operator"
    from .. import native as _native

    return None if _native.available() else _native.status()


def choose(op, *, chunk_bytes: int, devices="auto", native=None):
    """The engine for an operator: returns (engine, uses the native kernel)."""
    if native not in (None, True, False):
        raise JaxfaceError(f"native: expected None, True or False, got {native!r}")
    n_dev = n_devices(devices)
    use = False
    if native is not False:
        why = native_reason(op, n_dev, native)
        if why is not None and native is True:
            raise JaxfaceError(f"native=True: the native kernel cannot be used: {why}")
        use = why is None
    dev = device_operator(op, chunk_bytes=chunk_bytes, devices=devices, native=use)
    if dev.sharding is not None:
        from .chunks import ChunkEngine

        return ChunkEngine(dev), False
    if use:
        from .host import NativeEngine

        return NativeEngine(dev), True
    from .device import XlaEngine

    return XlaEngine(dev), False

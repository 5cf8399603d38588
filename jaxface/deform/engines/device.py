"""The XLA engine: whole-take blocks of ``block_frames`` frames computed by one jitted call
each (:func:`~jaxface.deform.engines.jit.deform_take`) into donated device buffers, which the engine
keeps between takes (repeated takes allocate nothing).

``blocks_in_flight`` blocks are dispatched at once: independent executions overlap on XLA's
threads (the single-threaded interleave of one block runs beside the GEMM of another: 0.31 s
instead of 0.40 s for V = 25k, T = 3,600). A consumer that keeps a view makes JAX copy instead
of reusing the memory (still correct, only slower)."""

from __future__ import annotations

import threading

import jax.numpy as jnp
import numpy as np

from .blocks import BlockEngine, block_inputs, rotate_blocks
from .jit import deform_take


def run_block(dev, buf, pt, start: int, n: int, native: bool = False):
    """Dispatch frames [start, start + n) of a prepared take into the donated ``buf``
    (asynchronous); returns (buf, marker motion) as device arrays. ``native``: the native
    kernel writes the buffer (``dev.Wp``)."""
    Tb = buf.shape[0]
    A, pres, R, tr = block_inputs(pt, start, n, Tb)
    return deform_take(buf, dev.Wp if native else dev.W, pt.base, pt.cm, dev.fill, A, pres,
                       np.int32(n), dev.sp, R, tr, frames=min(dev.chunk_frames, Tb),
                       kernel=dev.cross_kernel, cross=dev.cross_map, masked=not pres.all(),
                       post=dev.post, head=pt.head is not None, native=native)


class XlaEngine(BlockEngine):
    name = "XLA"

    def __init__(self, dev):
        super().__init__(dev)
        self.pool: list = []  # device buffers kept between takes
        self._lock = threading.Lock()

    def _acquire(self):
        with self._lock:
            if self.pool:
                return self.pool.pop()
        return jnp.zeros((self.dev.block_frames, self.dev.n_vertices, 3), jnp.float32)

    def _release(self, buf) -> None:
        if buf is not None and not buf.is_deleted():
            with self._lock:
                if len(self.pool) < self.dev.blocks_in_flight + 2:
                    self.pool.append(buf)

    def free(self) -> None:
        with self._lock:
            self.pool.clear()

    def blocks(self, pt, progress=None, motion_out=None):
        dev = self.dev
        yield from rotate_blocks(
            pt.n_frames, dev.block_frames, progress, motion_out, dev.blocks_in_flight,
            self._acquire, dispatch=lambda buf, s, n: run_block(dev, buf, pt, s, n),
            settle=lambda h, n: (h[0], np.asarray(h[0])[:n], h[1]),
            cleanup=lambda bufs, hs: [self._release(b) for b in bufs + [h[0] for h in hs]])

    def device(self, pt, buf):
        return run_block(self.dev, buf, pt, 0, pt.n_frames)[0]

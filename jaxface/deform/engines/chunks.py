"""The chunk engine: marker motion per super-chunk, vertices chunk by chunk (one GEMM each),
a few chunks in flight. It serves several devices (each chunk's frames sharded across them)
and :meth:`Reconstructor.iter_chunks` on one."""

from __future__ import annotations

from collections import deque

import jax
import numpy as np

from .blocks import BlockEngine, progress_bar
from .jit import deform_chunk, deform_sharded, marker_motion


def iter_chunks(dev, pt, progress=None, motion_out=None):
    """Yield ``(start, vertices (n, V, 3) float32)`` chunk by chunk (``pipeline_depth``
    chunks in flight). Marker motion is computed per super-chunk of S frames (one small jitted
    call), then the vertices per chunk of Tc frames; all shapes are fixed, so takes of any
    length reuse the compiled functions."""
    T = pt.n_frames
    Tc = dev.chunk_frames
    S = Tc * max(1, -(-dev.motion_frames // Tc))
    A, pres = pt.markers, pt.present
    bar = progress_bar(progress, T)
    pending: deque = deque()

    def chunks():
        for s in range(0, T, S):
            a, p = A[s : s + S], pres[s : s + S]
            n = a.shape[0]
            if n < S:  # pad with the neutral frame
                a = np.concatenate([a, np.repeat(pt.neutral[None], S - n, 0)])
                p = np.concatenate([p, np.ones((S - n, a.shape[1]), bool)])
            D = marker_motion(pt.cm, dev.fill, a, p, kernel=dev.cross_kernel,
                              cross=dev.cross_map, masked=not p.all())
            if motion_out is not None:
                motion_out[s : s + n] = np.asarray(D)[:n]
            for j in range(-(-n // Tc)):
                if dev.sharding is not None:
                    Dc = jax.device_put(D[j * Tc : (j + 1) * Tc], dev.sharding)
                    r = deform_sharded(dev.W, pt.base, Dc, dev.sp, post=dev.post)
                else:
                    r = deform_chunk(dev.W, pt.base, D, j, dev.sp, frames=Tc, post=dev.post)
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
            if len(pending) < dev.pipeline_depth:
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


class ChunkEngine(BlockEngine):
    """Chunks sharded by frame across several devices (the GEMM has no cross-frame
    coupling); small blocks, so file writes run in their own thread."""

    name = "chunks"
    overlap_writes = True

    def blocks(self, pt, progress=None, motion_out=None):
        return iter_chunks(self.dev, pt, progress, motion_out)

    def device(self, pt, buf):
        from ...errors import JaxfaceError

        raise JaxfaceError("reconstruct_device: runs on one device; build the Reconstructor"
                           " with devices=1 (or use reconstruct, which shards chunks)")

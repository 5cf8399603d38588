"""The blendshape engine: the dense frames of a solve (:mod:`jaxface.solve`), block by block.

For weights ``w`` (T, K) of a model with deltas ``B`` and marker basis ``S B``, and the take's
marker motion ``d`` (T, M, 3: the cross map the solve computed), each block of frames is one
jitted call (:func:`~jaxface.deform.engines.jit.blend_block`): ``base + B w`` and, with a residual,
``W r`` for the markers' residual ``r = d - S B w`` (a missing marker's filled from the present
ones), the head motion re-applied when kept. The next block is dispatched before
the current one is handed over, so XLA computes it while the caller writes.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .blocks import block_inputs, progress_bar
from .jit import blend_block


class BlendEngine:
    name = "blend"

    def __init__(self, dev, deltas, marker_basis, *, residual: bool, block_bytes: int = 8 << 20):
        K, V = deltas.shape[0], deltas.shape[1]
        self.dev = dev
        self.residual = bool(residual)
        self.Bflat = jnp.asarray(np.asarray(deltas).reshape(K, V * 3), jnp.float32)
        self.Bm = jnp.asarray(marker_basis, jnp.float32)  # (M, 3, K) mesh units
        # measured best on 2 cores at V = 9,409: 74-frame blocks (0.39 s for 3,600 frames
        # with the residual; 0.62 s with 148, 1.0 s with 594)
        self.block_frames = int(max(16, min(1024, block_bytes // (V * 12))))
        self.K = K

    def _dispatch(self, pt, D, weights, s, B):
        dev = self.dev
        n = min(B, pt.n_frames - s)
        _, pres, R, tr = block_inputs(pt, s, n, B)
        w = np.zeros((B, self.K), np.float32)
        w[:n] = weights[s : s + n]
        d = np.zeros((B,) + D.shape[1:], np.float32)  # padding: the neutral pose, no motion
        d[:n] = D[s : s + n]
        return n, blend_block(dev.W, self.Bflat, pt.base, self.Bm, dev.fill, jnp.asarray(d),
                              jnp.asarray(pres), jnp.asarray(w),
                              None if R is None else jnp.asarray(R),
                              None if tr is None else jnp.asarray(tr), dev.sp,
                              residual=self.residual, head=pt.head is not None,
                              fill=not pres.all(), post=dev.post)

    def blocks(self, pt, D, weights, progress=None, motion_out=None):
        """Yield (start, vertices (n, V, 3) float32 numpy) in frame order for the marker
        motion ``D`` (T, M, 3, mesh units); ``motion_out`` (T, M, 3) receives the residual the
        interpolation spread."""
        D = np.asarray(D, np.float32)
        T = pt.n_frames
        B = min(self.block_frames, max(T, 1))
        bar = progress_bar(progress, T, "solve")
        starts = list(range(0, T, B))
        nxt = self._dispatch(pt, D, weights, starts[0], B) if starts else None
        try:
            for i, s in enumerate(starts):
                n, (P, r) = nxt
                nxt = (self._dispatch(pt, D, weights, starts[i + 1], B)
                       if i + 1 < len(starts) else None)
                if motion_out is not None:
                    motion_out[s : s + n] = np.asarray(r)[:n]
                yield s, np.asarray(P)[:n]
                if bar is not None:
                    bar.update(n)
        finally:
            if bar is not None:
                bar.close()

    def into(self, pt, D, weights, out, progress=None):
        for s, block in self.blocks(pt, D, weights, progress):
            out[s : s + block.shape[0]] = block
        return out

"""The blendshape engine: the dense frames of a solve (:mod:`jaxface.solve`), block by block.

For weights ``w`` (T, K) of a model with deltas ``B`` and marker basis ``S B``, and the take's
marker motion ``d`` (T, M, 3: the cross map the solve computed), each block of frames is one
jitted call (:func:`~jaxface.deform.engines.jit.blend_block`): ``base + B w`` and, with a residual,
``W r`` for the markers' residual ``r = d - S B w`` (a missing marker's filled from the present
ones), the head motion re-applied when kept. The next block is dispatched before
the current one is handed over, so XLA computes it while the caller writes.

With the native kernel (:mod:`jaxface.deform.native`) and no head motion to re-apply, the
residual of the whole take is computed first (small: T x M x 3); then each block is the native
kernel's ``base + W r + B w`` written once, interleaved, straight into a host array (the
deltas in the kernel's 16-vertex panels beside the operator's: no second pass over the
vertices), the next block computed in a worker thread while the caller writes the current one.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .blocks import block_inputs, progress_bar, rotate_blocks
from .jit import blend_block, blend_into_host, blend_residual


class BlendEngine:
    name = "blend"

    def __init__(self, dev, deltas, marker_basis, *, residual: bool, block_bytes: int = 8 << 20):
        K, V = deltas.shape[0], deltas.shape[1]
        self.dev = dev
        self.residual = bool(residual)
        self._B_host = np.ascontiguousarray(np.asarray(deltas, np.float32).reshape(K, V * 3))
        self.Bflat = jnp.asarray(self._B_host)
        self.Bm = jnp.asarray(marker_basis, jnp.float32)  # (M, 3, K) mesh units
        # measured best on 2 cores at V = 9,409: 74-frame blocks (0.39 s for 3,600 frames
        # with the residual; 0.62 s with 148, 1.0 s with 594)
        self.block_frames = int(max(16, min(1024, block_bytes // (V * 12))))
        self.K = K
        self._Bp = None  # the deltas packed for the native kernel (its first block)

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

    def native(self, pt) -> bool:
        """Whether the blocks of ``pt`` go through the native kernel."""
        dev = self.dev
        return (self.residual and getattr(dev, "Wp", None) is not None and dev.post is None
                and pt.head is None and dev.sharding is None)

    def _residual(self, pt, D, weights):
        """(weights float32, the whole take's residual r (T, M, 3) that W spreads)."""
        w = np.asarray(weights, np.float32)
        r = blend_residual(self.Bm, self.dev.fill, jnp.asarray(D), jnp.asarray(pt.present),
                           jnp.asarray(w), fill=not pt.present.all())
        return w, np.asarray(r)

    def _run_host(self, dst, r, weights, s, base):
        """Frames [s, s + len(dst)) into the host array ``dst``: base + W r + B w, one pass
        of the native kernel."""
        from .. import native as _native

        dev = self.dev
        n = dst.shape[0]
        Tb = dev.block_frames if n <= dev.block_frames else dev.host_block_frames
        rb = np.zeros((Tb,) + r.shape[1:], np.float32)
        rb[:n] = r[s : s + n]
        wb = np.zeros((Tb, self.K), np.float32)
        wb[:n] = weights[s : s + n]
        if self._Bp is None:  # the deltas in the kernel's panels, once
            self._Bp = jnp.asarray(_native.pack_deltas(
                self._B_host.reshape(self.K, -1, 3)))
        done = blend_into_host(_native.host_address(dst), dev.Wp, base, jnp.asarray(rb),
                               self._Bp, jnp.asarray(wb), np.int32(n),
                               n_vertices=dev.n_vertices)
        done.block_until_ready()  # dst must outlive the write

    def window_residual(self, pt, D, weights, c0: int, c1: int) -> np.ndarray:
        """The residual (n, M, 3) of frames [c0, c1) for their ``weights`` (n, K) (padded to
        a multiple of 256 frames: a few compiled shapes for every window)."""
        n = c1 - c0
        Tp = max(256, -(-n // 256) * 256)
        d = np.zeros((Tp,) + tuple(D.shape[1:]), np.float32)
        d[:n] = np.asarray(D[c0:c1])
        pres = np.ones((Tp, pt.present.shape[1]), bool)
        pres[:n] = pt.present[c0:c1]
        w = np.zeros((Tp, self.K), np.float32)
        w[:n] = weights
        r = blend_residual(self.Bm, self.dev.fill, jnp.asarray(d), jnp.asarray(pres),
                           jnp.asarray(w), fill=not pres.all())
        return np.asarray(r)[:n]

    def native_blocks(self, pt, w, r, progress=None, motion_out=None, wait=None):
        """The native blocks for dense weights ``w`` (T, K) and residual ``r`` (T, M, 3);
        ``wait(upto)``: block until frames [0, upto) of both are known (a streamed solve:
        each block's worker waits for its frames, never the caller)."""
        from concurrent.futures import ThreadPoolExecutor

        dev = self.dev
        T = pt.n_frames
        ex = ThreadPoolExecutor(max_workers=1, thread_name_prefix="jaxface-blend")

        def cleanup(bufs, handles):
            for _, fut in handles:  # every dispatched write ends before its block is freed
                try:
                    fut.result()
                except Exception:  # noqa: BLE001 - already failing; the first error wins
                    pass
            ex.shutdown(wait=True)

        def run(blk, s, n):
            if wait is not None:
                wait(s + n)
            self._run_host(blk, r, w, s, pt.base)

        B = dev.block_frames
        yield from rotate_blocks(
            T, B, progress, None, max(dev.blocks_in_flight - 1, 1),
            lambda: np.empty((B, dev.n_vertices, 3), np.float32),
            dispatch=lambda blk, s, n: (blk, ex.submit(run, blk[:n], s, n)),
            settle=lambda h, n: (h[0], h[0][:n], h[1].result()), cleanup=cleanup)
        if motion_out is not None:
            if wait is not None:
                wait(T)
            motion_out[:] = r

    def blocks(self, pt, D, weights, progress=None, motion_out=None):
        """Yield (start, vertices (n, V, 3) float32 numpy) in frame order for the marker
        motion ``D`` (T, M, 3, mesh units); ``motion_out`` (T, M, 3) receives the residual the
        interpolation spread. A block's array is reused once the caller asks for the next."""
        if self.native(pt) and pt.n_frames:
            w, r = self._residual(pt, D, weights)
            yield from self.native_blocks(pt, w, r, progress, motion_out)
            return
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
        if self.native(pt) and out.flags.c_contiguous and out.flags.writeable:
            # the native kernel and the GEMM write straight into the caller's array
            dev, T = self.dev, pt.n_frames
            w, r = self._residual(pt, D, weights)
            bar = progress_bar(progress, T, "solve")
            try:
                for s in range(0, T, dev.host_block_frames):
                    n = min(dev.host_block_frames, T - s)
                    self._run_host(out[s : s + n], r, w, s, pt.base)
                    if bar is not None:
                        bar.update(n)
            finally:
                if bar is not None:
                    bar.close()
            return out
        for s, block in self.blocks(pt, D, weights, progress):
            out[s : s + block.shape[0]] = block
        return out

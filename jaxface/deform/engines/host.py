"""The native engine: the native CPU kernel (:mod:`jaxface.deform.native`, an XLA FFI custom call)
writes each block's vertices once, interleaved, on every core, straight into host (numpy)
arrays: the caller's own array for ``into``, or blocks that one worker thread fills (the
kernel releases the GIL) while the consumer handles the previous ones."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .blocks import BlockEngine, block_inputs, progress_bar, rotate_blocks
from .device import run_block
from .jit import deform_take_host


class NativeEngine(BlockEngine):
    name = "native"

    def run_host(self, dst: np.ndarray, pt, start: int):
        """Frames [start, start + len(dst)) straight into the C-contiguous float32 host array
        ``dst`` (n, V, 3); returns the marker motion once written."""
        from .. import native as _native

        dev = self.dev
        n = dst.shape[0]
        Tb = dev.block_frames if n <= dev.block_frames else dev.host_block_frames
        A, pres, R, tr = block_inputs(pt, start, n, Tb)
        done, D = deform_take_host(
            _native.host_address(dst), dev.Wp, pt.base, pt.cm, dev.fill, A, pres,
            np.int32(n), R, tr, kernel=dev.cross_kernel, cross=dev.cross_map,
            masked=not pres.all(), head=pt.head is not None, n_vertices=dev.n_vertices)
        done.block_until_ready()  # dst must outlive the write
        return D

    def into(self, pt, out: np.ndarray, progress=None) -> None:
        if not (out.flags.c_contiguous and out.flags.writeable):
            return super().into(pt, out, progress)
        T, B = pt.n_frames, self.dev.host_block_frames
        bar = progress_bar(progress, T)
        try:
            for s in range(0, T, B):
                n = min(B, T - s)
                self.run_host(out[s : s + n], pt, s)  # written in place, no copies
                if bar is not None:
                    bar.update(n)
        finally:
            if bar is not None:
                bar.close()

    def blocks(self, pt, progress=None, motion_out=None):
        dev = self.dev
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

        yield from rotate_blocks(
            pt.n_frames, dev.block_frames, progress, motion_out, dev.blocks_in_flight - 1,
            lambda: np.empty((dev.block_frames, dev.n_vertices, 3), np.float32),
            dispatch=lambda blk, s, n: (blk, ex.submit(self.run_host, blk[:n], pt, s)),
            settle=lambda h, n: (h[0], h[0][:n], h[1].result()), cleanup=cleanup)

    def device(self, pt, buf):
        return run_block(self.dev, buf, pt, 0, pt.n_frames, native=True)[0]

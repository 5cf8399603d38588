"""What the block engines share: a block's padded inputs, the rotation of block buffers and
the progress bar."""

from __future__ import annotations

from collections import deque

import numpy as np

from ...utils.progress import progress_bar as _bar


def progress_bar(progress, total, desc: str = "reconstruct"):
    return _bar(progress, total, desc)


def block_inputs(pt, start: int, n: int, Tb: int):
    """Markers, presence and head motion of frames [start, start + n), padded to Tb rows
    (with the neutral markers and the identity)."""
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


def rotate_blocks(T: int, B: int, progress, motion_out, depth, acquire, *, dispatch, settle,
                  cleanup):
    """Blocks of ``B`` frames over a take of ``T``, ``depth`` in flight, in rotating buffers:
    ``acquire()`` gives a new buffer, ``dispatch(buffer, start, n)`` starts a block and returns
    a handle, ``settle(handle, n)`` waits for it and returns (buffer, view, marker motion),
    ``cleanup(buffers, unsettled handles)`` runs at the end. A block's buffer is reused once
    the consumer has asked for the next item."""
    bar = progress_bar(progress, T)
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


class BlockEngine:
    """The defaults of the interface (see :mod:`jaxface.deform.engines`)."""

    name = "engine"
    overlap_writes = False

    def __init__(self, dev):
        self.dev = dev

    def blocks(self, pt, progress=None, motion_out=None):
        raise NotImplementedError

    def into(self, pt, out: np.ndarray, progress=None) -> None:
        for s, block in self.blocks(pt, progress):
            out[s : s + block.shape[0]] = block

    def device(self, pt, buf):
        from ...errors import JaxfaceError

        raise JaxfaceError(f"reconstruct_device: the {self.name} engine has no device path")

    def free(self) -> None:
        pass

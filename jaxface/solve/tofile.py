"""A solve streamed into a jaxface HDF5 file (:meth:`jaxface.solve.solver.Solver.solve_to_h5`).

A take of one window is solved first, then its dense frames are computed and written block by
block. A longer take, on the native kernel, is streamed: its windows are solved in a worker
thread (:class:`~jaxface.solve.windows.WeightStream`) while the frames of the windows already
solved are computed and written, and ``/solve`` is filled in once the last window is known.
"""

from __future__ import annotations

import json
import time

import numpy as np


def solve_to_h5(solver, take, path, *, progress=None, head=None, raw=None, extra_attrs=None):
    from ..io.stream import stream_to_h5
    from .windows import WeightStream, window_for, windows

    s = solver
    started = time.perf_counter()
    pt = s.rec._with_head(s.prepare(take), head)
    D = s._motion(pt)
    T, K = pt.n_frames, len(s.names)
    streamed = (s.residual_smooth_hz is None and s._engine.native(pt)
                and len(windows(T, window_for(pt.present, K, s.window_frames))) > 1)
    done = []  # the Solution, once known
    if streamed:
        ws = WeightStream(s, pt, D)

        def blocks(motion):
            return s._engine.native_blocks(pt, ws.dense, ws.residual, progress, motion,
                                           wait=ws.wait)
    else:
        done.append(s._solve(pt, D))
        dense = s._dense_weights(done[0])
        spread = s._spread(pt, D, dense)

        def blocks(motion):
            return s._engine.blocks(pt, spread, dense, progress, motion)

    sol = done[0] if done else None
    params = {**s.params, "neutral_frame": s.neutral_frame,
              "primal_residual": sol.residual if sol else None}
    attrs = {"method": "solve", "kernel": s.rec.kernel if s.residual else "",
             "params": params, "solve_seconds": sol.seconds if sol else 0.0,
             **(extra_attrs or {})}

    def per_frame(get, shape):  # a streamed solve's are written at the end
        return np.asarray(get(sol), np.float32) if sol else np.zeros(shape, np.float32)

    extra = {"solve/weights": per_frame(lambda x: x.weights, (T, K)),
             "solve/names": np.array(s.names, dtype=object).astype("S"),
             "solve/ranges": s.ranges.astype(np.float32),
             "solve/marker_rms": per_frame(lambda x: x.marker_rms, T),
             "solve/deltas": s.model.deltas.astype(np.float32),
             "solve/dense_weights": per_frame(s._dense_weights, (T, K)),
             "solve/confidence": per_frame(lambda x: x.confidence, T)}

    def finish(f, dset):
        """The streamed solve's weights and attributes, once every window is solved."""
        got = ws.solution()
        done.append(got)
        f["solve/weights"][...] = got.weights
        f["solve/marker_rms"][...] = got.marker_rms
        f["solve/dense_weights"][...] = s._dense_weights(got)
        f["solve/confidence"][...] = got.confidence
        params["primal_residual"] = got.residual
        dset.attrs["params"] = json.dumps(params, sort_keys=True, default=str)
        dset.attrs["solve_seconds"] = got.seconds

    try:
        # the reconstruction's HDF5 chunks: its blocks cover them whole, so every chunk goes
        # straight to the file (18-frame chunks split every 512-frame block's two edges)
        stream_to_h5(path, s.rec.op, pt, blocks, head=head, raw=raw, attrs=attrs, extra=extra,
                     chunk_frames=s.rec.chunk_frames, started=started,
                     linear=s.residual is not None, finish=finish if streamed else None)
    finally:
        if streamed and not done:
            ws.cancel()  # the writer failed: the windows still to solve are not
    return done[-1]

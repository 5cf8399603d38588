"""Streams: moving an engine's blocks into a caller's array or a jaxface HDF5 file."""

from __future__ import annotations

import json
import os
import queue
import threading
import time

import numpy as np


def write_overlapped(writer, chunks, depth: int = 4) -> None:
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


def stream_to_h5(path, op, pt, blocks, *, head=None, raw=None, attrs=None, chunk_frames=None,
                 overlapped: bool = False, started: float | None = None,
                 extra: dict | None = None, linear: bool = True, finish=None) -> str:
    """Write a prepared take's result into a jaxface HDF5 file (layout v1).

    ``blocks(motion_out)`` returns the engine's ``(start, view)`` iterator, filling the marker
    motion into ``motion_out``; ``overlapped``: write in a second thread. With ``head`` (a
    stabilisation) the head motion, its residual and the stabilisers are stored under /take,
    and the mesh-space motion re-applied (``pt.head``) under /animation. ``extra``: more
    datasets {path: array}; ``linear``: store the operator, the marker motion and the base
    (``vertices = base + operator @ marker_motion``, plus ``/solve`` for a solve);
    ``finish(file, vertices dataset)``: called after the frames (to fill in what was known
    only then: a streamed solve's weights)."""
    from ..units import scale_factor
    from ..utils.timing import phase
    from .h5 import ResultWriter

    started = time.perf_counter() if started is None else started
    rig = op.rig
    # the rig's anchors: the surface point each marker drives is sum_k w_mk P[v_mk]
    extra = {"rig/marker_vertices": np.asarray(rig.marker_vertices, np.int32),
             "rig/marker_weights": np.asarray(rig.marker_weights, np.float32),
             **(extra or {})}
    if head is not None:
        f = scale_factor(head.units, rig.units)
        extra["take/head_rotation"] = np.asarray(head.rotation, np.float32)
        extra["take/head_translation"] = (np.asarray(head.translation) * f).astype(np.float32)
        extra["take/head_residual"] = (np.asarray(head.rms) * f).astype(np.float32)
    if raw is not None:  # the take as read, where preprocessing changed it
        from ..capture.take import match_rig

        r = match_rig(raw.to_units(rig.units), pt.take.names, warn=False).markers.astype(
            np.float32)
        m = np.asarray(pt.take.markers, np.float32)
        if r.shape != m.shape:
            from ..errors import JaxfaceError

            raise JaxfaceError(f"raw: {r.shape} markers for a take of {m.shape}")
        if not np.array_equal(r, m, equal_nan=True):
            extra["take/raw_markers"] = r
    meta = getattr(pt.take, "meta", {}) or {}
    if "filled" in meta:  # the samples a fill made (and their expected error), in rig order
        pos = {n: i for i, n in enumerate(meta["filled_names"])}
        sel = [pos[n] for n in pt.take.names]
        filled = np.asarray(meta["filled"], bool)[:, sel]
        if filled.shape == pt.take.markers.shape[:2]:
            f = scale_factor(pt.take.units, rig.units)
            extra["take/filled"] = filled
            extra["take/fill_error"] = (np.asarray(meta["fill_error"])[:, sel] * f).astype(
                np.float32)
    if pt.head_pose is not None:  # the head pose in the mesh's axes (Live Link's head angles)
        extra["take/head_rotation_mesh"] = np.asarray(pt.head_pose[0], np.float32)
    if pt.head is not None:  # the mesh-space motion re-applied: vertices = U R^T + t
        extra["animation/head_rotation"] = pt.head[0]
        extra["animation/head_translation"] = pt.head[1]
    with phase("apply"), ResultWriter(
        path, rest_vertices=op.mesh.vertices, faces=op.mesh.faces, n_frames=pt.n_frames,
        units=rig.units, fps=pt.fps, take=pt.take, control_points=op.control_points,
        attrs=attrs, chunk_frames=chunk_frames, extra=extra,
        # written after the frames: the operator, the marker motion and the base
        extra_bytes=(op.W.size * 4 + pt.n_frames * rig.n_markers * 12
                     + op.mesh.n_vertices * 12) if linear else 0,
    ) as w:
        motion = np.zeros((pt.n_frames, rig.n_markers, 3), np.float32)
        it = blocks(motion)
        if overlapped:
            write_overlapped(w, it)
        else:  # the next block computes (XLA threads) while this one is written
            for s, block in it:
                w.write(s, block)
        # the linear structure of the result, for exact subspace exports (glTF morphs):
        # vertices = base + operator @ marker_motion (before any re-applied head motion)
        with phase("write"):
            g = w.f["animation"]
            if linear:
                g.create_dataset("operator", data=op.W.astype(np.float32))
                g.create_dataset("marker_motion", data=motion)
                g.create_dataset("base", data=np.asarray(pt.base, np.float32))
            if finish is not None:
                finish(w.f, w.dset)
            w.dset.attrs["head_motion_kept"] = bool(pt.head is not None)
            if head is not None:
                w.f["take"].attrs["stabilizers"] = json.dumps(list(head.markers))
            w.dset.attrs["apply_seconds"] = time.perf_counter() - started
    return os.fspath(path)

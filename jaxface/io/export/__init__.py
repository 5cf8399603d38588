"""Exports of a result that Blender, Maya, ParaView and glTF tools read (``jaxface export``).

All exports write the same vertices in the same order: the vertices used by at least one face
(importers such as Blender's OBJ reader drop unused ones, which would silently shift a cache).

* **PC2** (Blender / 3ds Max point cache), little-endian: ``b"POINTCACHE2\\0"``, int32 version 1,
  int32 points, float32 start frame, float32 sample rate (frames per sample, 1.0), int32
  samples, then float32 x, y, z per point per sample.
* **MDD** (LightWave / Blender / Maya), big-endian: int32 frames, int32 points, float32 time of
  each frame (seconds), then float32 x, y, z per point per frame. Coordinates are written as
  stored (``--up y``: Y up, the ICT / Maya convention of jaxface meshes) or turned to Z up
  (``--up z``: (x, y, z) -> (x, -z, y), Blender's convention).
* **OBJ** sequence (``NAME_00000.obj`` = frame 0, ...) and the mesh alone (``--format obj-mesh``).
* Every series is numbered from 0, as the frames of a result file are; a series of chosen
  frames (``frames=``) keeps each frame's number.
* **VTK** series: one ``.vtp`` per frame and a ``.pvd`` collection for ParaView.
* **glTF 2.0** binary (``.glb``): a base mesh, one morph target per basis vector of the
  take's displacement subspace, and the per-frame weights (all in [0, 1], so importers that
  clamp shape-key values read them right) as a LINEAR animation. When the result
  file holds the method's operator (``/animation/operator``, ``/animation/marker_motion``,
  ``/animation/base``), the basis is the operator's columns per axis (3M targets + 1 for the
  calibrated base) and the export is exact up to float32; otherwise a truncated SVD of the
  displacements is used and its error reported.
"""

from __future__ import annotations

import os

import numpy as np

from ...errors import JaxfaceError
from ...registry import EXPORT_FORMATS
from ...utils.outputs import atomic_output
from .gltf import gltf_basis, read_glb, unit_weights, write_glb, write_morph_glb
from .meshes import write_obj_mesh, write_obj_sequence, write_vtk_series
from .pointcache import read_mdd, read_pc2, write_mdd, write_pc2
from .source import _axis, _check_out, _Source
from .usd import write_usd

FORMATS = tuple(EXPORT_FORMATS)
__all__ = ["FORMATS", "export", "gltf_basis", "read_glb", "read_mdd", "read_pc2", "unit_weights",
           "write_glb", "write_mdd", "write_morph_glb", "write_obj_mesh", "write_obj_sequence",
           "write_pc2", "write_usd", "write_vtk_series", "_Source", "_axis"]


def export(result, fmt: str, out, up: str = "y", start_frame: float = 0.0,
           shapes_only: bool = False, frames=None) -> dict:
    """Export ``result`` (a jaxface .h5) as ``fmt`` to ``out``; returns a summary dict.
    ``frames``: for the ``obj`` and ``vtk`` series, the frame numbers to write (each file
    keeps its number); every frame by default."""
    curves = ("curves", "livelink")  # jaxface.io.curves, jaxface.io.livelink
    if fmt not in FORMATS or fmt in curves:
        raise JaxfaceError(f"format: unknown export format {fmt!r}; expected one of "
                           f"{', '.join(f for f in FORMATS if f not in curves)}")
    if shapes_only and fmt != "gltf":
        raise JaxfaceError("shapes_only: only the gltf export of a solve has shapes to keep")
    from ...utils.outputs import same_file

    if same_file(result, out):
        raise JaxfaceError(f"out: {os.fspath(out)} is the result being exported; writing it "
                           "would destroy it, choose another file name")
    if frames is not None and fmt not in ("obj", "vtk"):
        raise JaxfaceError(f"frames: only the obj and vtk series export a choice of frames, "
                           f"not {fmt!r} (whose files hold the whole take)")
    src = _Source(result, up=up)
    try:
        if frames is not None:
            frames = _frame_list(frames, src.T)
        info = {"format": fmt, "frames": src.T if frames is None else len(frames),
                "vertices": int(src.keep.size),
                "dropped_unused_vertices": int(src.vset.shape[1] - src.keep.size), "up": up}
        series = fmt in ("obj", "vtk")
        _check_out(out, is_dir=series)
        with atomic_output(out, folder=series) as tmp:
            if fmt == "pc2":
                write_pc2(src, tmp, start_frame)
            elif fmt == "mdd":
                write_mdd(src, tmp)
            elif fmt == "obj-mesh":
                write_obj_mesh(src, tmp)
            elif fmt == "obj":
                info["files"] = write_obj_sequence(src, tmp, frames=frames)
            elif fmt == "vtk":
                info["files"] = write_vtk_series(src, tmp, frames=frames)
            elif fmt == "usd":
                info.update(write_usd(src, tmp))
            elif os.fspath(out).lower().endswith(".gltf"):  # JSON and its .bin, both atomic
                bin_out = os.path.splitext(os.fspath(out))[0] + ".bin"
                with atomic_output(bin_out) as tmp_bin:
                    info.update(write_glb(src, tmp, bin_path=tmp_bin,
                                          bin_uri=os.path.basename(bin_out),
                                          shapes_only=shapes_only))
            else:
                info.update(write_glb(src, tmp, shapes_only=shapes_only))
        return info
    finally:
        src.close()


def _frame_list(frames, T: int) -> list[int]:
    """``frames`` as a list of increasing frame numbers of a ``T``-frame result, checked."""
    try:
        f = np.asarray(list(frames))
    except TypeError:
        raise JaxfaceError(f"frames: expected a sequence of frame numbers, got {frames!r}") \
            from None
    if f.ndim != 1 or f.size == 0 or not np.issubdtype(f.dtype, np.integer):
        raise JaxfaceError(f"frames: expected a non-empty sequence of frame numbers (integers), "
                           f"got {frames!r}")
    if f.min() < 0 or f.max() >= T:
        raise JaxfaceError(f"frames: expected numbers in 0..{T - 1} (the result's frames), got "
                           f"{int(f.min())}..{int(f.max())}")
    if (np.diff(f) <= 0).any():
        raise JaxfaceError("frames: expected increasing frame numbers, each once")
    return [int(x) for x in f]

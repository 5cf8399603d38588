"""USD (usd-core): the mesh with its points animated by time samples."""

from __future__ import annotations

import os

import numpy as np

from ...errors import JaxfaceError
from ...face.mesh import vertex_normals
from .source import _Source, _triangles


def write_usd(src: _Source, path) -> dict:
    """OpenUSD (``.usd`` binary crate, ``.usda`` text or ``.usdc``): one ``UsdGeomMesh`` with the
    rest mesh's topology, time-sampled points and normals at every frame (time code = frame
    number, from 0), ``timeCodesPerSecond`` and ``framesPerSecond`` = the take's rate,
    ``startTimeCode`` 0 and ``endTimeCode`` T - 1, ``metersPerUnit`` from the mesh units and
    ``upAxis`` Y. Needs ``usd-core`` (``pip install usd-core``)."""
    try:
        from pxr import Usd, UsdGeom, Vt
    except ImportError:
        raise JaxfaceError("format: USD export needs the usd-core package (pip install "
                           "usd-core)") from None
    from ...units import scale_factor

    if src.up != "y":
        raise JaxfaceError("up: the USD export is Y up (its upAxis says so); use --up y")
    faces = np.asarray(src.faces, np.int64)
    counts = (faces >= 0).sum(axis=1).astype(np.int32)
    indices = faces[faces >= 0].astype(np.int32)
    tris = _triangles(src.faces)
    stage = Usd.Stage.CreateNew(os.fspath(path))
    if stage is None:  # pragma: no cover - the extension decides the format
        raise JaxfaceError(f"out: USD cannot create {path}")
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, scale_factor(src.r.units, "m"))
    stage.SetTimeCodesPerSecond(float(src.fps))
    stage.SetFramesPerSecond(float(src.fps))
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(float(max(src.T - 1, 0)))
    root = UsdGeom.Xform.Define(stage, "/jaxface")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, "/jaxface/face")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # the polygons as they are
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    pts = mesh.CreatePointsAttr()
    nrm = mesh.CreateNormalsAttr()
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    rest = src.rest.astype(np.float32)
    pts.Set(Vt.Vec3fArray.FromNumpy(rest))  # the default (untimed) value: the rest mesh
    nrm.Set(Vt.Vec3fArray.FromNumpy(vertex_normals(rest, tris).astype(np.float32)))
    lo, hi = rest.min(0), rest.max(0)
    for s, block in src.frames():
        for i, P in enumerate(block):
            t = Usd.TimeCode(float(s + i))
            pts.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(P, np.float32)), t)
            nrm.Set(Vt.Vec3fArray.FromNumpy(vertex_normals(P, tris).astype(np.float32)), t)
            lo, hi = np.minimum(lo, P.min(0)), np.maximum(hi, P.max(0))
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    mesh.GetPrim().SetCustomDataByKey("jaxface:source_units", src.r.units)
    stage.GetRootLayer().customLayerData = {"jaxface": {"frames": int(src.T),
                                                        "fps": float(src.fps)}}
    stage.GetRootLayer().Save()
    return {"metres_per_unit": scale_factor(src.r.units, "m"), "bytes": os.path.getsize(path)}

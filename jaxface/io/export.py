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
* Every series is numbered from 0, as the frames of a result file are.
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

import json
import os
import struct

import numpy as np

from ..errors import FileFormatError, JaxfaceError
from ..face.mesh import vertex_normals
from ..registry import EXPORT_FORMATS
from . import atomic_output
from .h5 import open_result

FORMATS = tuple(EXPORT_FORMATS)


def _axis(points: np.ndarray, up: str) -> np.ndarray:
    if up == "y":
        return points
    if up == "z":
        out = np.empty_like(points)
        out[..., 0] = points[..., 0]
        out[..., 1] = -points[..., 2]
        out[..., 2] = points[..., 1]
        return out
    raise JaxfaceError(f"up: expected 'y' or 'z', got {up!r}")


class _Source:
    """Frames of a result file restricted to the referenced vertices, read chunk by chunk."""


    def __init__(self, path, up="y", chunk=256):
        self.r = open_result(path)
        try:
            self.vset = self.r.vertices
        except FileFormatError:
            self.r.close()
            raise
        faces = self.r.faces.astype(np.int64)
        used = np.zeros(self.vset.shape[1], bool)
        used[faces[faces >= 0]] = True
        self.keep = np.nonzero(used)[0]
        remap = -np.ones(self.vset.shape[1], np.int64)
        remap[self.keep] = np.arange(self.keep.size)
        self.faces = np.where(faces >= 0, remap[np.maximum(faces, 0)], -1)
        self.rest = _axis(self.r.rest_vertices[self.keep].astype(np.float32), up)
        self.up = up
        self.chunk = chunk
        self.T = self.vset.shape[0]
        self.fps = self.r.fps
        self.all_used = self.keep.size == self.vset.shape[1]

    def frames(self):
        for s in range(0, self.T, self.chunk):
            from .h5 import finite_frames

            block = finite_frames(self.vset[s : s + self.chunk], s,
                                  f"{self.r.path}: /animation/vertices")
            if not self.all_used:
                block = block[:, self.keep]
            yield s, _axis(block.astype(np.float32), self.up)

    def close(self):
        self.r.close()


def _check_out(path, is_dir=False):
    """The output's folder (for a series: the folder above it) exists and is writable; a
    series folder is created only when the series is complete (see ``atomic_output``)."""
    d = os.path.dirname(os.path.abspath(path)) or "."
    if not os.path.isdir(d) or not os.access(d, os.W_OK):
        raise JaxfaceError(f"output: cannot write to {d}")
    if is_dir and os.path.lexists(path) and not os.path.isdir(path):
        raise JaxfaceError(f"output: {path} is a file, expected a folder for the series")


def write_pc2(src: _Source, path, start_frame: float = 0.0):
    V = src.keep.size
    with open(path, "wb") as fh:
        fh.write(struct.pack("<12siiffi", b"POINTCACHE2\0", 1, V, float(start_frame), 1.0,
                             src.T))
        for _, block in src.frames():
            fh.write(np.ascontiguousarray(block, "<f4").tobytes())


def write_mdd(src: _Source, path):
    V = src.keep.size
    with open(path, "wb") as fh:
        fh.write(struct.pack(">ii", src.T, V))
        fh.write((np.arange(src.T) / src.fps).astype(">f4").tobytes())
        for _, block in src.frames():
            fh.write(np.ascontiguousarray(block, ">f4").tobytes())


def read_pc2(path):
    with open(path, "rb") as fh:
        head = fh.read(32)
        if len(head) < 32 or head[:12] != b"POINTCACHE2\0":
            raise FileFormatError(f"{path}: not a PC2 file")
        _, ver, V, start, rate, T = struct.unpack("<12siiffi", head)
        data = np.frombuffer(fh.read(), "<f4")
    if data.size != T * V * 3:
        raise FileFormatError(f"{path}: PC2 holds {data.size} floats, header says {T * V * 3}")
    return data.reshape(T, V, 3), {"version": ver, "start": start, "rate": rate}


def read_mdd(path):
    with open(path, "rb") as fh:
        T, V = struct.unpack(">ii", fh.read(8))
        times = np.frombuffer(fh.read(4 * T), ">f4")
        data = np.frombuffer(fh.read(), ">f4")
    if data.size != T * V * 3:
        raise FileFormatError(f"{path}: MDD holds {data.size} floats, header says {T * V * 3}")
    return data.reshape(T, V, 3).astype(np.float32), times.astype(np.float32)


def _obj_faces(faces) -> str:
    """The ``f`` lines of an OBJ (1-based, -1 padding dropped), each corner with the normal of
    its vertex (``v//v``), made once per export."""
    f = np.asarray(faces, np.int64) + 1
    if (f > 0).all():  # one polygon size: formatted in one call
        return ("f" + " %d//%d" * f.shape[1] + "\n") * f.shape[0] % tuple(np.repeat(f.ravel(), 2))
    return "".join("f " + " ".join(f"{i}//{i}" for i in row[row > 0]) + "\n" for row in f)


def _obj_vertices(vertices, tris) -> str:
    """``v`` and ``vn`` lines: the positions and their area-weighted vertex normals (so that
    Blender and other viewers shade the face smooth)."""
    v = np.asarray(vertices, np.float64)
    n = vertex_normals(v, tris)
    return (("v %.9g %.9g %.9g\n" * v.shape[0]) % tuple(v.ravel())
            + ("vn %.6f %.6f %.6f\n" * n.shape[0]) % tuple(n.ravel()))


def _obj_text(vertices, faces):
    return _obj_vertices(vertices, _triangles(faces)) + _obj_faces(faces)


def write_obj_mesh(src: _Source, path):
    with open(path, "w") as fh:
        fh.write("# jaxface rest mesh (the vertex order of the exported caches)\n")
        fh.write(f"# units {src.r.units}\n")  # scripts/blender_import.py scales by it
        fh.write(_obj_text(src.rest, src.faces))


def write_obj_sequence(src: _Source, folder, stem="frame"):
    """One OBJ per frame, ``NAME_00000.obj`` = take frame 0 (numbered from 0, as the VTK
    series and the result file count frames), each with its own vertex normals."""
    n = 0
    ftext = _obj_faces(src.faces)
    tris = _triangles(src.faces)
    for s, block in src.frames():
        for i, P in enumerate(block):
            with open(os.path.join(folder, f"{stem}_{s + i:05d}.obj"), "w") as fh:
                fh.write(f"# frame {s + i}, t = {(s + i) / src.fps:.6g} s\n# units {src.r.units}\n")
                fh.write(_obj_vertices(P, tris))
                fh.write(ftext)
            n += 1
    return n


def write_vtk_series(src: _Source, folder, stem="frame"):
    from ..face.mesh import to_polydata

    entries = []
    poly = to_polydata(src.rest, src.faces)
    for s, block in src.frames():
        for i, P in enumerate(block):
            name = f"{stem}_{s + i:05d}.vtp"
            poly.points = np.asarray(P, np.float64)
            poly.save(os.path.join(folder, name), binary=True)
            entries.append(f'    <DataSet timestep="{(s + i) / src.fps:.9g}" part="0" '
                           f'file="{name}"/>')
    with open(os.path.join(folder, f"{stem}.pvd"), "w") as fh:
        fh.write('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n'
                 "  <Collection>\n" + "\n".join(entries) + "\n  </Collection>\n</VTKFile>\n")
    return len(entries)


# ------------------------------------------------------------------------------------- glTF


def gltf_basis(src: _Source, tol: float = 1e-6, max_rank: int | None = None,
               shapes_only: bool = False):
    """(targets (K, V, 3), weights (T, K), info): an exact or truncated displacement basis.

    A solve (``/solve``): the model's shapes with the solved weights, then (unless
    ``shapes_only``) the interpolated residual's operator basis."""
    f = src.r.file
    if "solve/weights" in f and "solve/deltas" in f:
        return _solve_basis(src, shapes_only)
    if shapes_only:
        raise JaxfaceError("shapes-only: the result is not a blendshape solve (no /solve)")
    return _operator_basis(src, tol, max_rank)


def _solve_basis(src: _Source, shapes_only: bool):
    from .h5 import solve_weights

    f = src.r.file
    keep = src.keep
    w, names = solve_weights(f, src.r.path)
    if f["animation/vertices"].attrs.get("head_motion_kept", False):
        raise JaxfaceError("gltf: the head motion was re-applied to this solve; export the "
                           "solve made without --keep-head-motion")
    B = _axis(f["solve/deltas"][()].astype(np.float64)[:, keep], src.up)
    if not shapes_only and "solve/dense_weights" in f and "animation/operator" in f:
        w = f["solve/dense_weights"][()]  # what the dense frames used (the gated weights)
        if w.shape != (src.T, len(names)) or not np.isfinite(w).all():
            raise FileFormatError(f"{src.r.path}: /solve/dense_weights must be ({src.T}, "
                                  f"{len(names)}) finite floats, got {w.shape}")
    targets, weights, labels = [B], [w.astype(np.float64)], list(names)
    info = {"basis": "solve", "shapes": len(names), "keep": set(names)}
    if not shapes_only and "animation/operator" in f:
        t2, w2, i2 = _operator_basis(src, 0.0, None)
        targets.append(t2)
        weights.append(w2)
        labels += [f"residual:{n}" for n in i2["names"]]
    elif "animation/operator" in f:
        info["residual_dropped"] = True
    info["names"] = labels
    targets = np.concatenate(targets)
    return targets.astype(np.float32), np.concatenate(weights, 1).astype(np.float32), info


def _operator_basis(src: _Source, tol: float, max_rank: int | None):
    f = src.r.file
    keep = src.keep
    if "animation/operator" in f and "animation/marker_motion" in f and \
            "animation/base" in f and not f["animation/vertices"].attrs.get(
                "head_motion_kept", False):
        W = f["animation/operator"][()].astype(np.float64)[keep]  # (V, M)
        D = f["animation/marker_motion"][()].astype(np.float64)  # (T, M, 3)
        base = f["animation/base"][()].astype(np.float64)[keep]
        V, M = W.shape
        T = D.shape[0]
        targets = np.zeros((3 * M + 1, V, 3))
        for k in range(3):
            targets[k * M : (k + 1) * M, :, k] = W.T
        targets[-1] = base - src.r.rest_vertices[keep]
        weights = np.concatenate([D[:, :, 0], D[:, :, 1], D[:, :, 2], np.ones((T, 1))], 1)
        targets = _axis(targets, src.up)
        markers = _marker_names(src, M)
        names = [f"{n}.{ax}" for ax in "xyz" for n in markers] + ["calibration"]
        return targets.astype(np.float32), weights.astype(np.float32), {
            "basis": "operator", "targets": 3 * M + 1, "names": names}
    # truncated SVD of the displacements through the (T x T) Gram matrix
    rest = src.rest.astype(np.float64).reshape(-1)
    T = src.T
    if T > 20000:
        raise JaxfaceError("gltf: no operator in the result file and more than 20,000 frames; "
                           "reconstruct with jaxface >= 0.1 to store the operator")
    Y = np.empty((T, rest.size), np.float32)
    for s, block in src.frames():
        Y[s : s + block.shape[0]] = block.reshape(block.shape[0], -1) - rest
    G = Y.astype(np.float64) @ Y.T.astype(np.float64)
    ev, U = np.linalg.eigh(G)
    ev, U = ev[::-1], U[:, ::-1]
    sv = np.sqrt(np.clip(ev, 0, None))
    K = int((sv > tol * max(sv[0], 1e-30)).sum())
    if max_rank:
        K = min(K, max_rank)
    K = max(K, 1)
    B = (U[:, :K] / sv[:K]).T @ Y  # (K, 3V) orthonormal rows
    Wt = Y @ B.T
    return (B.reshape(K, -1, 3).astype(np.float32), Wt.astype(np.float32),
            {"basis": "svd", "targets": K, "singular_values": sv[: K + 1].tolist(),
             "names": [f"mode_{k:03d}" for k in range(K)]})


def _marker_names(src: _Source, M: int) -> list[str]:
    """The markers of the operator's columns: the stored take's names (in the rig's order)."""
    f = src.r.file
    if "take/names" in f and f["take/names"].shape == (M,):
        return [n.decode() if isinstance(n, bytes) else str(n) for n in f["take/names"][()]]
    return [f"marker_{m:03d}" for m in range(M)]


def unit_weights(targets, weights, names=None, keep=()):
    """A morph basis whose weights all lie in [0, 1] over the take, on the rest mesh as base.

    Importers such as Blender 3.4's clamp shape-key values to [0, 1] (its glTF add-on widens
    the slider range from the first keyframe only), so signed weights would be cut off, and a
    viewer without morph targets shows the base alone, which must be the rest (neutral) face.
    Each target is split into its positive and negative parts (``NAME+``, and ``NAME-`` the
    negated target), each scaled by the largest weight of its part; a part whose weight is 0
    throughout (a marker that moves only one way along an axis) is dropped. A target named in
    ``keep`` (a blendshape's) whose weights already lie in [0, 1] is kept as it is, under its
    own name. Returns (targets, weights, names)."""
    t = targets.astype(np.float64)
    w = weights.astype(np.float64)
    names = list(names) if names is not None else [f"target_{k:03d}" for k in range(len(t))]
    tiny = 1e-12 * max(float(np.abs(w).max()), 1e-30)
    out_t, out_w, out_n = [], [], []
    for k in range(t.shape[0]):
        if not np.abs(t[k]).max() > 0 and names[k] not in keep:  # a zero target (a
            continue  # calibration that leaves the rest); a model's shapes are all kept
        hi, lo = float(w[:, k].max()), float(w[:, k].min())
        if names[k] in keep and lo >= 0.0 and hi <= 1.0:
            out_t.append(t[k])
            out_w.append(w[:, k])
            out_n.append(names[k])
            continue
        parts = [(+1.0, hi, "+"), (-1.0, -lo, "-")]  # empty parts are skipped below
        for sign, top, suffix in parts:
            if top <= tiny:
                continue
            out_t.append(t[k] * (sign * top))
            out_w.append(np.clip(sign * w[:, k], 0.0, None) / top)
            out_n.append(names[k] + suffix)
    if not out_t:  # a take that never moves: one zero target keeps the file valid
        return np.zeros((1,) + t.shape[1:]), np.zeros((w.shape[0], 1)), ["rest"]
    return np.stack(out_t), np.stack(out_w, 1), out_n


def write_glb(src: _Source, path, tol: float = 1e-6, max_rank: int | None = None,
              bin_path=None, bin_uri: str | None = None, shapes_only: bool = False) -> dict:
    """glTF 2.0 of the take: the rest mesh in metres with vertex normals as the base, one morph
    target per (signed part of a) basis vector with its normal deltas, and the weights as a
    LINEAR animation keyed in seconds. With ``bin_path`` the JSON goes to ``path`` and the
    buffer to ``bin_path``, referred to as ``bin_uri`` (a ``.gltf`` and its ``.bin``);
    otherwise one binary ``.glb``. A solve's targets are the model's named shapes (plus the
    interpolated residual's, unless ``shapes_only``)."""
    if src.up != "y":
        raise JaxfaceError("up: glTF is Y up by its specification; export glTF with --up y "
                           "(importers turn it to their own convention)")
    targets, weights, info = gltf_basis(src, tol, max_rank, shapes_only=shapes_only)
    targets, weights, names = unit_weights(targets, weights, info.pop("names"),
                                           keep=info.pop("keep", ()))
    out = write_morph_glb(path, src.rest, src.faces, targets, names, weights, src.fps,
                          src.r.units, bin_path=bin_path, bin_uri=bin_uri)
    # exactness against the stored frames (in the result's units)
    err = 0.0
    rest = src.rest.astype(np.float64).reshape(1, -1)
    flat = targets.reshape(targets.shape[0], -1).astype(np.float64)
    w32 = weights.astype(np.float32).astype(np.float64)
    for s, block in src.frames():
        rec = rest + w32[s : s + block.shape[0]] @ flat  # one GEMM, not an einsum
        err = max(err, float(np.abs(rec - block.reshape(block.shape[0], -1)).max()))
    info.update(out)
    info.update({"max_abs_error": err, "target_names": names,
                 "pc2_bytes": 32 + src.T * src.rest.shape[0] * 12})
    return info


def write_morph_glb(path, rest, faces, targets, names, weights, fps: float, units: str, *,
                    bin_path=None, bin_uri: str | None = None, extras: dict | None = None
                    ) -> dict:
    """A glTF 2.0 file of one mesh with named morph targets and their weights animated.

    ``rest`` (V, 3) and ``targets`` (K, V, 3) in ``units`` (written in metres), ``faces``
    (F, k) with -1 padding (triangulated), ``weights`` (T, K) keyed at ``frame / fps`` seconds
    (LINEAR), the names in the mesh's ``extras.targetNames``. Normals and their per-target
    deltas are computed. ``bin_path``/``bin_uri``: a ``.gltf`` with its buffer beside it."""
    from ..units import scale_factor

    to_m = scale_factor(units, "m")  # glTF's unit is the metre
    rest64 = np.asarray(rest, np.float64)
    targets = np.asarray(targets, np.float64)
    tris = _triangles(faces).astype(np.uint32)
    n0 = vertex_normals(rest64, tris)
    # each target's normal delta: the normals of the target at weight 1 less the rest normals
    ndelta = np.stack([vertex_normals(rest64 + t, tris) - n0 for t in targets])
    rest = (rest64 * to_m).astype(np.float32)
    targets = (targets * to_m).astype(np.float32)
    weights = np.asarray(weights, np.float32)
    K = targets.shape[0]
    T = weights.shape[0]
    if weights.shape[1] != K or len(names) != K:
        raise JaxfaceError(f"gltf: {K} targets, {len(names)} names and weights of shape "
                           f"{weights.shape}")
    times = (np.arange(T) / fps).astype(np.float32)
    chunks, views, accessors = [], [], []
    offset = 0

    def add(data: np.ndarray, target=None, comp=5126, typ="VEC3", minmax=False):
        nonlocal offset
        b = np.ascontiguousarray(data).tobytes()
        pad = (-len(b)) % 4
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(b),
                      **({"target": target} if target else {})})
        chunks.append(b + b"\0" * pad)
        offset += len(b) + pad
        acc = {"bufferView": len(views) - 1, "componentType": comp,
               "count": int(data.shape[0]), "type": typ}
        if minmax:
            flat = data.reshape(data.shape[0], -1)
            acc["min"] = flat.min(0).astype(float).tolist()
            acc["max"] = flat.max(0).astype(float).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    pos = add(rest, 34962, minmax=True)
    nrm = add(n0.astype(np.float32), 34962)
    idx = add(tris.reshape(-1), 34963, comp=5125, typ="SCALAR")
    tgt = [{"POSITION": add(targets[k], 34962, minmax=True),
            "NORMAL": add(ndelta[k].astype(np.float32), 34962)} for k in range(K)]
    tin = add(times, typ="SCALAR", minmax=True)
    wout = add(weights.reshape(-1), typ="SCALAR")
    binary = b"".join(chunks)
    buffer = {"byteLength": offset, **({"uri": bin_uri} if bin_path else {})}
    gl = {
        "asset": {"version": "2.0", "generator": "jaxface",
                  "extras": {"fps": float(fps), "frames": int(T), "first_frame": 0,
                             "source_units": units, **(extras or {})}},
        "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "face"}],
        "meshes": [{"name": "face", "weights": [0.0] * K,
                    "extras": {"targetNames": list(names)},
                    "primitives": [{"attributes": {"POSITION": pos, "NORMAL": nrm},
                                    "indices": idx, "mode": 4, "targets": tgt}]}],
        "animations": [{"name": "take", "samplers": [{"input": tin, "output": wout,
                                                      "interpolation": "LINEAR"}],
                        "channels": [{"sampler": 0, "target": {"node": 0,
                                                               "path": "weights"}}]}],
        "buffers": [buffer],
        "bufferViews": views, "accessors": accessors,
    }
    js = json.dumps(gl, separators=(",", ":")).encode()
    if bin_path:
        with open(bin_path, "wb") as fh:
            fh.write(binary)
        with open(path, "wb") as fh:
            fh.write(js)
        total = len(js) + len(binary)
    else:
        js += b" " * ((-len(js)) % 4)
        total = 12 + 8 + len(js) + 8 + len(binary)
        with open(path, "wb") as fh:
            fh.write(struct.pack("<4sII", b"glTF", 2, total))
            fh.write(struct.pack("<I4s", len(js), b"JSON") + js)
            fh.write(struct.pack("<I4s", len(binary), b"BIN\0") + binary)
    return {"bytes": total, "frames": T, "targets": K, "metres_per_unit": to_m}


# -------------------------------------------------------------------------------------- USD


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
    from ..units import scale_factor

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


def _triangles(faces):
    from ..face.mesh import triangulate

    return triangulate(faces)[0]


def read_glb(path):
    """(json, binary chunk) of a .glb file (for tests)."""
    with open(path, "rb") as fh:
        magic, ver, total = struct.unpack("<4sII", fh.read(12))
        if magic != b"glTF":
            raise FileFormatError(f"{path}: not a binary glTF file")
        n, kind = struct.unpack("<I4s", fh.read(8))
        js = json.loads(fh.read(n))
        n2, kind2 = struct.unpack("<I4s", fh.read(8))
        return js, fh.read(n2)


def export(result, fmt: str, out, up: str = "y", start_frame: float = 0.0,
           shapes_only: bool = False) -> dict:
    """Export ``result`` (a jaxface .h5) as ``fmt`` to ``out``; returns a summary dict."""
    if fmt not in FORMATS or fmt == "curves":  # curves: jaxface.io.curves
        raise JaxfaceError(f"format: unknown export format {fmt!r}; expected one of "
                           f"{', '.join(f for f in FORMATS if f != 'curves')}")
    if shapes_only and fmt != "gltf":
        raise JaxfaceError("shapes_only: only the gltf export of a solve has shapes to keep")
    from ..utils.files import same_file

    if same_file(result, out):
        raise JaxfaceError(f"out: {os.fspath(out)} is the result being exported; writing it "
                           "would destroy it, choose another file name")
    src = _Source(result, up=up)
    try:
        info = {"format": fmt, "frames": src.T, "vertices": int(src.keep.size),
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
                info["files"] = write_obj_sequence(src, tmp)
            elif fmt == "vtk":
                info["files"] = write_vtk_series(src, tmp)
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

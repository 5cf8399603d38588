"""glTF 2.0 characters with named morph targets, read as blendshape models.

:func:`read_morph_targets` reads a ``.glb`` or a ``.gltf`` (buffers embedded as ``data:`` URIs
or in files beside it): the first mesh that has morph targets, every triangle primitive of it
(their vertices concatenated in order), the targets' POSITION displacements (dense or sparse
accessors, float or normalised integer components) and their names from the mesh's
``extras.targetNames`` (the convention of Blender, three.js and most exporters). The node
that holds the mesh places it: its world transform (TRS or matrix, parents included) is applied
to the positions and its linear part to the displacements. glTF's unit is the metre.

Optional per-shape weight ranges: ``extras.targetRanges`` on the mesh, ``{name: [lo, hi]}``.
"""

from __future__ import annotations

import base64
import json
import os
import struct

import numpy as np

from ..errors import FileFormatError, JaxfaceError
from ..face.mesh import Mesh

_COMPONENTS = {5120: (np.int8, 127.0), 5121: (np.uint8, 255.0), 5122: (np.int16, 32767.0),
               5123: (np.uint16, 65535.0), 5125: (np.uint32, None), 5126: (np.float32, None)}
_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_LIMIT = 2 << 30  # refuse files over 2 GiB


def _load(path):
    size = os.path.getsize(path)
    if size > _LIMIT:
        raise FileFormatError(f"{path}: {size} bytes is more than a character file may have "
                              f"({_LIMIT >> 30} GiB)")
    with open(path, "rb") as fh:
        data = fh.read()
    if data[:4] == b"glTF":
        if len(data) < 20:
            raise FileFormatError(f"{path}: a truncated binary glTF file")
        _magic, version, total = struct.unpack("<4sII", data[:12])
        if version != 2:
            raise FileFormatError(f"{path}: binary glTF version {version}; expected 2")
        pos, js, binary = 12, None, None
        while pos + 8 <= min(total, len(data)):
            n, kind = struct.unpack("<I4s", data[pos : pos + 8])
            chunk = data[pos + 8 : pos + 8 + n]
            if len(chunk) != n:
                raise FileFormatError(f"{path}: a truncated binary glTF chunk")
            if kind == b"JSON" and js is None:
                js = chunk
            elif kind == b"BIN\0" and binary is None:
                binary = chunk
            pos += 8 + n + ((-n) % 4)
        if js is None:
            raise FileFormatError(f"{path}: binary glTF without a JSON chunk")
    else:
        js, binary = data, None
    try:
        gl = json.loads(js)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"{path}: not glTF 2.0 JSON ({exc})") from None
    if not isinstance(gl, dict) or str(gl.get("asset", {}).get("version", "")).split(".")[0] \
            != "2":
        raise FileFormatError(f"{path}: not a glTF 2.0 file (asset.version must be 2.x)")
    return gl, binary


def _buffers(gl, binary, path):
    out = []
    for i, b in enumerate(gl.get("buffers", [])):
        uri = b.get("uri")
        if uri is None:
            if binary is None:
                raise FileFormatError(f"{path}: buffer {i} has no uri and the file no BIN chunk")
            out.append(binary)
        elif uri.startswith("data:"):
            try:
                out.append(base64.b64decode(uri.split(",", 1)[1]))
            except (IndexError, ValueError):
                raise FileFormatError(f"{path}: buffer {i}: a broken data URI") from None
        else:
            from urllib.parse import unquote

            p = os.path.join(os.path.dirname(os.path.abspath(path)), unquote(uri))
            if not os.path.isfile(p):
                raise FileFormatError(f"{path}: buffer {i}: file not found: {p}")
            with open(p, "rb") as fh:
                out.append(fh.read())
        if len(out[-1]) < int(b.get("byteLength", 0)):
            raise FileFormatError(f"{path}: buffer {i} is shorter than its byteLength")
    return out


class _Reader:
    def __init__(self, gl, bufs, path):
        self.gl, self.bufs, self.path = gl, bufs, path

    def _view(self, idx, count, itemsize, offset):
        try:
            v = self.gl["bufferViews"][idx]
            buf = self.bufs[v["buffer"]]
        except (KeyError, IndexError, TypeError):
            raise FileFormatError(f"{self.path}: bufferView {idx} does not exist") from None
        start = int(v.get("byteOffset", 0)) + int(offset)
        stride = int(v.get("byteStride", 0)) or itemsize
        need = start + stride * (count - 1) + itemsize if count else start
        if need > int(v.get("byteOffset", 0)) + int(v["byteLength"]) or need > len(buf):
            raise FileFormatError(f"{self.path}: bufferView {idx} is too short for its accessor")
        return buf, start, stride

    def accessor(self, idx) -> np.ndarray:
        """(count, n) float64 (or integer for indices) of an accessor, sparse included."""
        try:
            a = self.gl["accessors"][idx]
            dtype, norm = _COMPONENTS[a["componentType"]]
            n = _SIZES[a["type"]]
            count = int(a["count"])
        except (KeyError, IndexError, TypeError):
            raise FileFormatError(f"{self.path}: accessor {idx} is missing or malformed"
                                  ) from None
        if not 0 <= count <= 1 << 27:
            raise FileFormatError(f"{self.path}: accessor {idx} has count {count}")
        item = np.dtype(dtype).itemsize * n
        if "bufferView" in a:
            buf, start, stride = self._view(a["bufferView"], count, item,
                                            a.get("byteOffset", 0))
            raw = np.lib.stride_tricks.as_strided(
                np.frombuffer(buf, np.uint8, offset=start), (count, item), (stride, 1))
            out = np.ascontiguousarray(raw).view(dtype).reshape(count, n)
        else:
            out = np.zeros((count, n), dtype)
        normalized = bool(a.get("normalized")) and norm is not None
        if normalized:
            out = np.maximum(out.astype(np.float64) / norm, -1.0)
        elif dtype == np.float32:
            out = out.astype(np.float64)
        sp = a.get("sparse")
        if sp:
            k = int(sp["count"])
            idt = _COMPONENTS[sp["indices"]["componentType"]][0]
            b, s, _ = self._view(sp["indices"]["bufferView"], k, np.dtype(idt).itemsize,
                                 sp["indices"].get("byteOffset", 0))
            ind = np.frombuffer(b, idt, k, s).astype(np.int64)
            b, s, _ = self._view(sp["values"]["bufferView"], k, item,
                                 sp["values"].get("byteOffset", 0))
            vals = np.frombuffer(b, dtype, k * n, s).reshape(k, n).astype(out.dtype)
            if normalized:
                vals = np.maximum(vals / norm, -1.0)
            if ind.size and (ind.min() < 0 or ind.max() >= count):
                raise FileFormatError(f"{self.path}: accessor {idx}: sparse index out of range")
            out = out.copy()
            out[ind] = vals
        return out


def _node_matrix(node) -> np.ndarray:
    if "matrix" in node:
        return np.asarray(node["matrix"], np.float64).reshape(4, 4).T  # column-major
    from scipy.spatial.transform import Rotation

    M = np.eye(4)
    t = np.asarray(node.get("translation", [0, 0, 0]), np.float64)
    q = np.asarray(node.get("rotation", [0, 0, 0, 1]), np.float64)  # x, y, z, w
    s = np.asarray(node.get("scale", [1, 1, 1]), np.float64)
    M[:3, :3] = Rotation.from_quat(q).as_matrix() * s[None, :]
    M[:3, 3] = t
    return M


def _world(gl, mesh_index) -> np.ndarray:
    nodes = gl.get("nodes", [])
    parent = {}
    for i, n in enumerate(nodes):
        for c in n.get("children", []):
            parent[c] = i
    for i, n in enumerate(nodes):
        if n.get("mesh") == mesh_index:
            M = _node_matrix(n)
            j = i
            while j in parent:
                j = parent[j]
                M = _node_matrix(nodes[j]) @ M
            return M
    return np.eye(4)


def read_morph_targets(path):
    """(Mesh in metres, deltas (K, V, 3) float32, names, "m", ranges (K, 2) or None)."""
    path = os.fspath(path)
    try:
        return _read(path)
    except JaxfaceError:
        raise
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, OverflowError,
            struct.error, MemoryError) as exc:
        raise FileFormatError(f"{path}: malformed glTF ({type(exc).__name__}: "
                              f"{str(exc)[:120]})") from None


def _read(path):
    gl, binary = _load(path)
    bufs = _buffers(gl, binary, path)
    rd = _Reader(gl, bufs, path)
    meshes = gl.get("meshes", [])
    pick = next((i for i, m in enumerate(meshes)
                 if any(p.get("targets") for p in m.get("primitives", []))), None)
    if pick is None:
        raise JaxfaceError(f"blendshapes: {path} has no mesh with morph targets")
    mesh = meshes[pick]
    prims = [p for p in mesh["primitives"] if p.get("mode", 4) == 4]
    if not prims:
        raise JaxfaceError(f"blendshapes: {path}: mesh {mesh.get('name', pick)!r} has no "
                           "triangle primitives")
    K = len(prims[0].get("targets", []))
    names = (mesh.get("extras") or {}).get("targetNames")
    if names is None:
        names = [f"target_{k:03d}" for k in range(K)]
    if len(names) != K or any(len(p.get("targets", [])) != K for p in prims):
        raise JaxfaceError(f"blendshapes: {path}: every primitive needs the {len(names)} "
                           f"targets that extras.targetNames names, got "
                           f"{[len(p.get('targets', [])) for p in prims]}")
    verts, faces, deltas, off = [], [], [], 0
    for p in prims:
        if "POSITION" not in p.get("attributes", {}):
            raise JaxfaceError(f"blendshapes: {path}: a primitive without POSITION")
        X = rd.accessor(p["attributes"]["POSITION"])
        if X.shape[1] != 3:
            raise FileFormatError(f"{path}: POSITION must be VEC3")
        if "indices" in p:
            idx = rd.accessor(p["indices"]).reshape(-1).astype(np.int64)
        else:
            idx = np.arange(len(X))
        if idx.size % 3 or (idx.size and (idx.min() < 0 or idx.max() >= len(X))):
            raise FileFormatError(f"{path}: triangle indices out of range or not a multiple "
                                  "of 3")
        D = np.zeros((K, len(X), 3))
        for k, t in enumerate(p["targets"]):
            if "POSITION" in t:
                D[k] = rd.accessor(t["POSITION"])
        verts.append(X)
        faces.append(idx.reshape(-1, 3) + off)
        deltas.append(D)
        off += len(X)
    X = np.concatenate(verts)
    D = np.concatenate(deltas, axis=1)
    Mw = _world(gl, pick)
    X = X @ Mw[:3, :3].T + Mw[:3, 3]
    D = D @ Mw[:3, :3].T
    if not (np.isfinite(X).all() and np.isfinite(D).all()):
        raise FileFormatError(f"{path}: positions or targets are not finite")
    ranges = None
    spec = (mesh.get("extras") or {}).get("targetRanges")
    if isinstance(spec, dict):
        ranges = np.tile(np.array([0.0, 1.0]), (K, 1))
        for n, lohi in spec.items():
            if n in names:
                ranges[list(names).index(n)] = [float(v) for v in lohi]
    return Mesh(X, np.concatenate(faces)), D.astype(np.float32), tuple(map(str, names)), "m", \
        ranges

"""glTF 2.0 binary: a base mesh, morph targets (the operator's columns, a solve's shapes or a
truncated SVD of the displacements) and their weights as a LINEAR animation; read back."""

from __future__ import annotations

import json
import struct

import numpy as np

from ...errors import FileFormatError, JaxfaceError
from ...face.mesh import vertex_normals
from .source import _axis, _Source, _triangles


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
    from ..h5 import solve_weights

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
    from ...units import scale_factor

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

"""jaxface HDF5 layout v1 (readable with plain h5py; see docs/hdf5-layout.md).

Root attributes ``format="jaxface"``, ``version=1``, ``units``, ``fps``;
``/mesh/vertices`` (V,3) f32, ``/mesh/faces`` (F,K) i32; ``/take/markers`` (T,M,3) f32,
``/take/names`` (M,) str; ``/rig/control_points`` (M,3) f32; ``/animation/vertices`` (T,V,3) f32
chunked along frames with attributes ``method``, ``kernel``, ``params`` (JSON), ``jaxface_version``.

Files are written under a temporary name and renamed when complete.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import h5py
import numpy as np

from ..capture.take import Take
from ..errors import FileFormatError, JaxfaceError

# the writers, the layout constants and the version stamp live in h5write (re-exported here)
from .h5write import (  # noqa: E402, F401
    _STR,
    FORMAT,
    H5_ERRORS,
    VERSION,
    ResultWriter,
    _known,
    _version,
    file_version,
    frame_chunk,
    write_arrays,
    write_take,
)

#: walks a file's metadata in a child process: every attribute, every dataset's shape and
#: chunk index, the names; HDF5 loops forever or crashes on some corrupt files (a global-heap
#: loop reading a string attribute), which no in-process timeout can stop
_PROBE = r"""
import sys
import h5py
import numpy as np
with h5py.File(sys.argv[1], "r") as f:
    def visit(name, obj):
        for k in obj.attrs:
            obj.attrs[k]
        if isinstance(obj, h5py.Dataset):
            obj.shape, obj.dtype
            if obj.chunks is not None and obj.id.get_num_chunks() > 0:
                n = obj.id.get_num_chunks()
                for i in sorted({0, n // 2, n - 1}):
                    obj.id.get_chunk_info(i)
            if obj.dtype.kind == "O" and obj.size < 1_000_000:
                obj[()]
    for k in f.attrs:
        f.attrs[k]
    f.visititems(visit)
np.savez(sys.argv[2], ok=np.ones(1))
"""
#: seconds the metadata walk may take (``$JAXFACE_H5_PROBE_S``; 0 turns it off)
PROBE_SECONDS = 20.0


def probe(path) -> None:
    """Walk the file's metadata in a child process first (once per file version, and not for
    a file this process wrote), so that a corrupt file that would hang or crash HDF5 is one
    :class:`FileFormatError`."""
    from ..utils.files import read_in_child

    limit = float(os.environ.get("JAXFACE_H5_PROBE_S", PROBE_SECONDS))
    if limit <= 0:
        return
    key = file_version(path)
    if key in _known:
        return
    read_in_child(_PROBE, path, "HDF5 file", timeout=limit)
    _known.add(key)


def _open(path) -> h5py.File:
    from ..utils.files import check_input, one_line

    path = os.fspath(path)
    # no size limit: results are read frame by frame; what is read whole is checked by shape
    check_input(path, "input", max_bytes=1 << 62)
    probe(path)
    try:
        f = h5py.File(path, "r")
    except H5_ERRORS as exc:
        raise FileFormatError(f"{path}: not a readable HDF5 file ({one_line(exc)})") from None
    _checked(f, path, _check_root, f, path)
    return f


def _checked(f, path, fn, *args):
    """``fn(*args)`` on the open file ``f``; on any failure ``f`` is closed, and what h5py
    raises on a corrupt file becomes a :class:`FileFormatError`."""
    try:
        return fn(*args)
    except JaxfaceError:
        f.close()
        raise
    except H5_ERRORS as exc:
        f.close()
        raise _corrupt(path, exc) from None
    except BaseException:
        f.close()
        raise


def _check_root(f, path) -> None:
    """The root attributes that make a jaxface file."""
    fmt = _attr_str(f.attrs.get("format"))
    if fmt != FORMAT:
        raise FileFormatError(
            f"{path}: not a jaxface file (root attribute format is {fmt!r}, expected "
            f"{FORMAT!r})")
    v = f.attrs.get("version")
    if _attr_int(v) != VERSION:
        raise FileFormatError(f"{path}: jaxface layout version {v!r}, expected {VERSION}")
    for key in ("units", "fps"):
        if key not in f.attrs:
            raise FileFormatError(f"{path}: root attribute {key!r} is missing")


def _root_units_fps(f, path) -> tuple[str, float]:
    return _attr_units(f.attrs["units"], path, "root"), _attr_fps(f.attrs["fps"], path, "root")


def _attr_str(v) -> str | None:
    if isinstance(v, bytes):
        try:
            return v.decode()
        except UnicodeDecodeError:
            return None
    return v if isinstance(v, str) else None


def _attr_int(v) -> int | None:
    if isinstance(v, bool | np.bool_):
        return None
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating) and float(v).is_integer():
        return int(v)
    return None


def _attr_fps(v, path, where) -> float:
    try:
        fps = float(v)
    except (TypeError, ValueError):
        raise FileFormatError(f"{path}: {where} fps is {v!r}, expected a frame rate") from None
    if not (np.isfinite(fps) and fps > 0):
        raise FileFormatError(f"{path}: {where} fps is {fps:g}, expected a positive frame rate")
    return fps


def _attr_units(v, path, where) -> str:
    from ..units import normalize_unit

    u = _attr_str(v)
    if u is None:
        raise FileFormatError(f"{path}: {where} units is {v!r}, expected 'mm', 'cm' or 'm'")
    try:
        return normalize_unit(u, f"{path}: {where} units")
    except JaxfaceError as exc:
        raise FileFormatError(str(exc)) from None


def _dataset(f, key, path, *, ndim=None, last=None, kind="f"):
    """The dataset ``key``, checked: present, a dataset, of ``ndim`` dimensions (the last of
    size ``last``), of a real float (``kind="f"``) or integer (``"i"``) type."""
    if key not in f:
        raise FileFormatError(f"{path}: /{key} is missing")
    d = f[key]
    if not isinstance(d, h5py.Dataset):
        raise FileFormatError(f"{path}: /{key} is a group, expected a dataset")
    if ndim is not None and (d.ndim != ndim or (last is not None and d.shape[-1] != last)):
        want = "(" + ", ".join(["N"] * (ndim - 1) + [str(last) if last else "N"]) + ")"
        raise FileFormatError(f"{path}: /{key} has shape {d.shape}, expected {want}")
    dk = d.dtype.kind
    ok = dk == "f" if kind == "f" else dk in "iu" if kind == "i" else True
    if not ok:
        want = {"f": "a float", "i": "an integer"}[kind]
        raise FileFormatError(f"{path}: /{key} has dtype {d.dtype}, expected {want} type")
    return d


def _names(f, key, path, n, what="markers") -> tuple[str, ...]:
    d = _dataset(f, key, path, ndim=1, kind="any")
    if d.dtype.kind not in "OSU":
        raise FileFormatError(f"{path}: /{key} has dtype {d.dtype}, expected strings")
    if d.shape[0] != n:
        raise FileFormatError(f"{path}: /{key} holds {d.shape[0]} names for {n} {what}")
    out = []
    for v in d[()]:
        try:
            out.append(v.decode() if isinstance(v, bytes) else str(v))
        except UnicodeDecodeError:
            raise FileFormatError(f"{path}: /{key} holds a name that is not UTF-8") from None
    return tuple(out)




def _corrupt(path, exc) -> FileFormatError:
    from ..utils.files import one_line

    return FileFormatError(f"{path}: corrupt or unreadable HDF5 file ({one_line(exc)})")


def read_take(path) -> Take:
    try:
        return _read_take(path)
    except JaxfaceError:
        raise
    except H5_ERRORS as exc:
        raise _corrupt(path, exc) from None


def _read_take(path) -> Take:
    from ..utils.files import check_elements, clean_coordinates

    with _open(path) as f:
        if "take" not in f or not isinstance(f["take"], h5py.Group) or "markers" not in f["take"]:
            raise FileFormatError(f"{path}: no /take/markers in this jaxface file")
        g = f["take"]
        m = _dataset(f, "take/markers", path, ndim=3, last=3)
        check_elements(m.shape, 4, f"{path}: /take/markers")
        if m.shape[0] == 0 or m.shape[1] == 0:
            raise FileFormatError(f"{path}: /take/markers has shape {m.shape}, expected at "
                                  "least one frame and one marker")
        names = _names(f, "take/names", path, m.shape[1])
        fps = _attr_fps(g.attrs.get("fps", f.attrs["fps"]), path, "/take")
        units = _attr_units(g.attrs.get("units", f.attrs["units"]), path, "/take")
        markers = clean_coordinates(m[()], units, os.fspath(path))
        try:
            return Take(markers, names, fps, units, {"source": os.fspath(path), "format": "h5"})
        except JaxfaceError as exc:
            raise FileFormatError(f"{path}: {exc}") from None


@dataclass
class Result:
    """A jaxface result file opened for reading. ``vertices`` is the (T,V,3) h5py dataset."""

    path: str
    file: h5py.File
    units: str
    fps: float

    @property
    def vertices(self) -> h5py.Dataset:
        if "animation" not in self.file or "vertices" not in self.file["animation"]:
            raise FileFormatError(f"{self.path}: no /animation/vertices in this file")
        return self.file["animation/vertices"]

    @property
    def rest_vertices(self) -> np.ndarray:
        return self.file["mesh/vertices"][()]

    @property
    def faces(self) -> np.ndarray:
        return self.file["mesh/faces"][()]

    @property
    def attrs(self) -> dict:
        a = dict(self.vertices.attrs)
        if "params" in a:
            try:
                a["params"] = json.loads(a["params"])
            except (TypeError, ValueError):
                raise FileFormatError(f"{self.path}: /animation/vertices attribute params is "
                                      "not JSON") from None
        return a

    def close(self):
        self.file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def solve_weights(f, path) -> tuple[np.ndarray, tuple[str, ...]]:
    """A solve's weights (T, K) float32 and shape names from ``/solve`` of an open file,
    checked: (T, K) finite floats, K names; T the frames of /animation/vertices if present."""
    w = _dataset(f, "solve/weights", path, ndim=2)
    K = w.shape[1]
    names = _names(f, "solve/names", path, K, what="shapes")
    if "animation/vertices" in f and f["animation/vertices"].shape[0] != w.shape[0]:
        raise FileFormatError(f"{path}: /solve/weights has {w.shape[0]} frames, "
                              f"/animation/vertices {f['animation/vertices'].shape[0]}")
    if "solve/deltas" in f:
        d = _dataset(f, "solve/deltas", path, ndim=3, last=3)
        V = f["mesh/vertices"].shape[0] if "mesh/vertices" in f else d.shape[1]
        if d.shape[:2] != (K, V):
            raise FileFormatError(f"{path}: /solve/deltas has shape {d.shape}, expected "
                                  f"({K}, {V}, 3)")
    a = w[()].astype(np.float32)
    if not np.isfinite(a).all():
        raise FileFormatError(f"{path}: /solve/weights holds NaN or inf (a damaged result?)")
    return a, names


def finite_frames(block: np.ndarray, frames, where: str):
    """``block`` unchanged, or a :class:`FileFormatError` naming the first of its ``frames``
    (an int: the first frame's number; else one number per row) that holds NaN or inf (a
    damaged result: never drawn, exported or scored as is). ``where`` names the data."""
    ok = np.isfinite(block).reshape(block.shape[0], -1).all(axis=1)
    if not ok.all():
        i = int(np.argmin(ok))
        t = frames + i if isinstance(frames, int | np.integer) else int(np.asarray(frames)[i])
        raise FileFormatError(f"{where} frame {t} holds NaN or inf (a damaged result?)")
    return block


def open_result(path, *, animation: bool = True) -> Result:
    """Open a jaxface result, checking its layout first: ``/mesh/vertices`` (V, 3) finite
    floats, ``/mesh/faces`` (F, K>=3) integers indexing them, and (``animation``)
    ``/animation/vertices`` (T>=1, V, 3) floats."""
    f = _open(path)
    p = os.fspath(path)
    return Result(p, f, *_checked(f, p, _check_result, f, p, animation))


def _check_result(f, p, animation) -> tuple[str, float]:
    """Check a result's layout (see :func:`open_result`); returns its (units, fps)."""
    units_fps = _root_units_fps(f, p)
    rest = _dataset(f, "mesh/vertices", p, ndim=2, last=3)
    V = rest.shape[0]
    if V == 0:
        raise FileFormatError(f"{p}: /mesh/vertices holds no vertices")
    faces = _dataset(f, "mesh/faces", p, ndim=2, kind="i")
    if faces.shape[0] == 0 or faces.shape[1] < 3:
        raise FileFormatError(f"{p}: /mesh/faces has shape {faces.shape}, expected (F>=1, "
                              "K>=3)")
    from ..utils.files import check_elements

    check_elements(faces.shape, 8, f"{p}: /mesh/faces")
    check_elements(rest.shape, 8, f"{p}: /mesh/vertices")
    fv = faces[()]
    if fv.max() >= V or fv.min() < -1:
        bad = int(fv.max()) if fv.max() >= V else int(fv.min())
        raise FileFormatError(f"{p}: /mesh/faces indexes vertex {bad}, expected 0 to "
                              f"{V - 1} (or -1 as padding)")
    if not np.isfinite(rest[()]).all():
        raise FileFormatError(f"{p}: /mesh/vertices holds NaN or inf")
    if animation and "animation" in f and "vertices" in f["animation"]:
        a = _dataset(f, "animation/vertices", p, ndim=3, last=3)
        if a.shape[1] != V:
            raise FileFormatError(f"{p}: /animation/vertices has {a.shape[1]} vertices per "
                                  f"frame, /mesh/vertices {V}")
        if a.shape[0] == 0:
            raise FileFormatError(f"{p}: /animation/vertices holds no frames")
    return units_fps


def info(path) -> str:
    """A human-readable summary of a jaxface HDF5 file."""
    lines = []
    with _open(path) as f:
        p = os.fspath(path)
        r = Result(p, f, *_checked(f, p, _root_units_fps, f, p))
        lines.append(f"{path}: jaxface v{f.attrs['version']} file, units {r.units}, "
                     f"{r.fps:g} fps, written by jaxface {f.attrs.get('jaxface_version', '?')}")

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                lines.append(f"  /{name}: {obj.shape} {obj.dtype}")

        f.visititems(visit)
        if "animation/vertices" in f:
            a = r.attrs
            lines.append(f"  method={a.get('method')} kernel={a.get('kernel')} "
                         f"params={json.dumps(a.get('params', {}), sort_keys=True)}")
        if "solve/weights" in f:
            w, names = _checked(f, p, solve_weights, f, p)
            top = np.argsort(-w.max(axis=0))[:5]
            lines.append(f"  solve: {w.shape[1]} shapes over {w.shape[0]} frames; largest "
                         "weights: " + ", ".join(f"{names[k]} {w[:, k].max():.2f}"
                                                 for k in top))
    return "\n".join(lines)

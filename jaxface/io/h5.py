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

FORMAT = "jaxface"
VERSION = 1
_STR = h5py.string_dtype("utf-8")


def _version() -> str:
    from .. import __version__

    return __version__


def frame_chunk(n_vertices: int, target_bytes: int = 1 << 21) -> int:
    """Frames per HDF5 chunk so that a chunk is about ``target_bytes`` (default 2 MiB)."""
    return int(max(1, min(1024, target_bytes // max(1, n_vertices * 12))))


class ResultWriter:
    """Stream a reconstruction into a jaxface HDF5 file, chunk by chunk.

    The file is written as ``.NAME.partial-XXXX`` beside the target and renamed on a clean
    exit, so an interrupted run never leaves a file that looks finished.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        rest_vertices,
        faces,
        n_frames: int,
        units: str,
        fps: float,
        take: Take | None = None,
        control_points=None,
        attrs: dict | None = None,
        extra: dict[str, np.ndarray] | None = None,
        chunk_frames: int | None = None,
        extra_bytes: int = 0,
    ):
        from ..utils.files import check_output, partial_path, sweep_partials
        from ..utils.timing import phase

        self.path = check_output(os.fspath(path))
        sweep_partials(self.path)
        self.f = None
        self.tmp = partial_path(self.path)
        try:
            with phase("write"):
                self._create(rest_vertices, faces, n_frames, units, fps, take, control_points,
                             attrs, extra, chunk_frames)
                self._reserve(extra_bytes)
        except BaseException:  # an error or a signal while the partial is created
            self._discard()
            raise

    def _create(self, rest_vertices, faces, n_frames, units, fps, take, control_points, attrs,
                extra, chunk_frames):
        self.f = h5py.File(self.tmp, "w-")  # created fresh (see partial_path)
        f = self.f
        f.attrs["format"] = FORMAT
        f.attrs["version"] = VERSION
        f.attrs["units"] = units
        f.attrs["fps"] = float(fps)
        f.attrs["jaxface_version"] = _version()
        rest = np.asarray(rest_vertices, np.float32)
        V = rest.shape[0]
        g = f.create_group("mesh")
        g.create_dataset("vertices", data=rest)
        g.create_dataset("faces", data=np.asarray(faces, np.int32))
        if take is not None:
            g = f.create_group("take")
            g.create_dataset("markers", data=take.markers, chunks=True)
            g.create_dataset("names", data=np.array(take.names, dtype=object), dtype=_STR)
            g.attrs["units"] = take.units
            g.attrs["fps"] = take.fps
        if control_points is not None:
            f.create_group("rig").create_dataset(
                "control_points", data=np.asarray(control_points, np.float32)
            )
        for key, val in (extra or {}).items():
            f.create_dataset(key, data=val)
        g = f.require_group("animation")
        cf = int(chunk_frames or frame_chunk(V))
        self.chunk_frames = max(1, min(cf, max(1, n_frames)))
        # write-once data: allocate every chunk up front (laid out in frame order) and never
        # write fill values
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        dcpl.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
        dcpl.set_fill_time(h5py.h5d.FILL_TIME_NEVER)
        self.dset = g.create_dataset(
            "vertices",
            shape=(n_frames, V, 3),
            dtype=np.float32,
            chunks=(self.chunk_frames, V, 3),
            dcpl=dcpl,
        )
        self._direct = self.dset.compression is None and not self.dset.shuffle
        a = dict(attrs or {})
        for k in ("method", "kernel"):
            self.dset.attrs[k] = str(a.pop(k, ""))
        self.dset.attrs["params"] = json.dumps(a.pop("params", {}), sort_keys=True, default=str)
        self.dset.attrs["jaxface_version"] = _version()
        for k, v in a.items():
            self.dset.attrs[k] = v
        self.written = 0

    def _reserve(self, extra_bytes: int) -> None:
        """Reserve the disk space the whole file will take (the frames, what is stored so far
        and ``extra_bytes`` written later, plus room for metadata)."""
        from ..utils.files import check_file_limit, one_line, reserve_space

        T, V, _ = self.dset.shape
        name = os.path.basename(self.path)
        stored = sum(d.size * d.dtype.itemsize for d in self._datasets())
        frames = -(-T // self.chunk_frames) * self.chunk_frames * V * 12
        estimate = stored + frames + int(extra_bytes)
        check_file_limit(estimate + (64 << 10), "output", name)  # before HDF5 writes past it
        try:
            self.f.flush()
            # the frames' chunks are allocated (ALLOC_TIME_EARLY): the end of the file's
            # address space covers them and what was stored before
            need = self.f.id.get_filesize() + int(extra_bytes)
        except H5_ERRORS as exc:
            raise JaxfaceError(f"output: could not write {self.path} ({one_line(exc)}); "
                               "nothing was written") from None
        reserve_space(self.tmp, need + (64 << 10) + need // 100, "output", name=name)

    def _datasets(self):
        out = []
        self.f.visititems(lambda n, o: out.append(o) if isinstance(o, h5py.Dataset) and
                          o.name != self.dset.name else None)
        return out

    def write(self, start: int, block: np.ndarray) -> None:
        """Write frames [start, start + len(block)). Blocks that are whole HDF5 chunks (or the
        last, partial one) go straight to the file (``write_direct_chunk``, no chunk cache)."""
        from ..utils.timing import phase

        with phase("write"):
            self._write(start, block)

    def _write(self, start: int, block: np.ndarray) -> None:
        n = block.shape[0]
        cf = self.chunk_frames
        T = self.dset.shape[0]
        if self._direct and start % cf == 0 and (n % cf == 0 or start + n == T):
            block = np.ascontiguousarray(block, dtype=np.float32)
            for i in range(0, n, cf):
                b = block[i : i + cf]
                if b.shape[0] < cf:
                    b = np.concatenate([b, np.zeros((cf - b.shape[0],) + b.shape[1:],
                                                    np.float32)])
                self.dset.id.write_direct_chunk((start + i, 0, 0), b)
        else:
            self.dset[start : start + n] = block
        self.written = max(self.written, start + n)

    def _discard(self) -> None:
        """Close and remove the partial. Its blocks are freed first (truncated to 0): on a full
        disk HDF5's closing metadata writes then find room (without it, a close whose flush
        fails can crash inside the HDF5 library)."""
        f, self.f = self.f, None
        try:
            if f is not None:
                try:
                    os.truncate(self.tmp, 0)
                except OSError:
                    pass
                f.close()
        except Exception:  # noqa: BLE001 - the partial is removed either way
            pass
        finally:
            if os.path.lexists(self.tmp):
                os.remove(self.tmp)

    def close(self, ok: bool = True) -> None:
        """Close the file; with ``ok`` rename it to the target, else remove it. The rename
        happens only after a successful flush and close: a failed one (a full disk) removes
        the partial and leaves any old output untouched."""
        if self.f is None:
            return
        if not ok:
            self._discard()
            return
        from ..utils.timing import phase

        with phase("write"):
            self._close()

    def _close(self) -> None:
        from ..utils.files import one_line, raise_if_interrupted

        for step in ("flush", "close"):  # the metadata flushed while the file can be abandoned
            try:
                getattr(self.f, step)()
            except BaseException as exc:
                if step == "close":
                    self.f = None  # closing it twice is not safe: only the partial goes
                self._discard()
                if isinstance(exc, Exception):
                    raise JaxfaceError(f"output: could not finish {self.path} "
                                       f"({one_line(exc)}); nothing was written") from None
                raise
        self.f = None
        try:
            raise_if_interrupted()  # a signal whose KeyboardInterrupt was swallowed
        except KeyboardInterrupt:
            os.remove(self.tmp)
            raise
        os.replace(self.tmp, self.path)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close(ok=exc_type is None and self.written == self.dset.shape[0])
        if isinstance(exc, OSError):  # h5py's write errors: one line naming the output
            from ..utils.files import one_line

            raise JaxfaceError(f"output: could not write {self.path} ({one_line(exc)}); "
                               "nothing was written") from None
        if exc_type is None and not os.path.exists(self.path):
            raise JaxfaceError(
                f"output: only {self.written} of {self.dset.shape[0]} frames were written; "
                "the file was discarded"
            )
        return False


def write_arrays(path, *, vertices, rest_vertices, faces, units, fps, **kw) -> None:
    """Write a whole (T,V,3) animation at once (tests, synth)."""
    vertices = np.asarray(vertices, np.float32)
    with ResultWriter(
        path, rest_vertices=rest_vertices, faces=faces, n_frames=vertices.shape[0], units=units,
        fps=fps, **kw
    ) as w:
        w.write(0, vertices)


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
_probed: dict = {}
#: seconds the metadata walk may take (``$JAXFACE_H5_PROBE_S``; 0 turns it off)
PROBE_SECONDS = 20.0


def probe(path) -> None:
    """Walk the file's metadata in a child process first (once per file version), so that a
    corrupt file that would hang or crash HDF5 is one :class:`FileFormatError`."""
    from ..utils.files import read_in_child

    limit = float(os.environ.get("JAXFACE_H5_PROBE_S", PROBE_SECONDS))
    if limit <= 0:
        return
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_ino, st.st_size, st.st_mtime_ns)
    if key in _probed:
        return
    read_in_child(_PROBE, path, "HDF5 file", timeout=limit)
    _probed[key] = True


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


#: what h5py raises on a corrupt file (bad signatures, addresses past the end, ...)
H5_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError, IndexError)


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


def write_take(path, take: Take) -> None:
    """Write a take alone (no animation) as a jaxface HDF5 file."""
    from . import atomic_output

    with atomic_output(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["version"] = VERSION
        f.attrs["units"] = take.units
        f.attrs["fps"] = take.fps
        f.attrs["jaxface_version"] = _version()
        g = f.create_group("take")
        g.create_dataset("markers", data=take.markers)
        g.create_dataset("names", data=np.array(take.names, dtype=object), dtype=_STR)
        g.attrs["units"] = take.units
        g.attrs["fps"] = take.fps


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

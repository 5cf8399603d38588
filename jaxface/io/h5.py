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

from ..errors import FileFormatError, JaxfaceError
from ..take import Take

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
    ):
        self.path = os.fspath(path)
        d = os.path.dirname(os.path.abspath(self.path))
        if not os.path.isdir(d):
            raise JaxfaceError(f"output: folder does not exist: {d}")
        from . import partial_path

        self.tmp = partial_path(self.path)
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

    def write(self, start: int, block: np.ndarray) -> None:
        """Write frames [start, start + len(block)). Blocks that are whole HDF5 chunks (or the
        last, partial one) go straight to the file (``write_direct_chunk``, no chunk cache)."""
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

    def close(self, ok: bool = True) -> None:
        if self.f is None:
            return
        try:
            self.f.close()
        finally:
            self.f = None
            if ok:
                os.replace(self.tmp, self.path)
            elif os.path.exists(self.tmp):
                os.remove(self.tmp)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close(ok=exc_type is None and self.written == self.dset.shape[0])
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


def _open(path) -> h5py.File:
    path = os.fspath(path)
    if not os.path.exists(path):
        raise JaxfaceError(f"file not found: {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise FileFormatError(f"{path}: not a readable HDF5 file ({exc})") from None
    if f.attrs.get("format") != FORMAT:
        f.close()
        raise FileFormatError(f"{path}: not a jaxface file (root attribute format != 'jaxface')")
    if int(f.attrs.get("version", -1)) != VERSION:
        v = f.attrs.get("version")
        f.close()
        raise FileFormatError(f"{path}: jaxface layout version {v}, expected {VERSION}")
    return f


def read_take(path) -> Take:
    with _open(path) as f:
        if "take" not in f or "markers" not in f["take"]:
            raise FileFormatError(f"{path}: no /take/markers in this jaxface file")
        g = f["take"]
        names = [n.decode() if isinstance(n, bytes) else str(n) for n in g["names"][()]]
        return Take(
            g["markers"][()],
            tuple(names),
            float(g.attrs.get("fps", f.attrs["fps"])),
            str(g.attrs.get("units", f.attrs["units"])),
            {"source": os.fspath(path), "format": "h5"},
        )


def write_take(path, take: Take) -> None:
    """Write a take alone (no animation) as a jaxface HDF5 file."""
    from . import atomic_output

    with atomic_output(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["version"] = VERSION
        f.attrs["units"] = take.units
        f.attrs["fps"] = take.fps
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
            a["params"] = json.loads(a["params"])
        return a

    def close(self):
        self.file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_result(path) -> Result:
    f = _open(path)
    return Result(os.fspath(path), f, str(f.attrs["units"]), float(f.attrs["fps"]))


def info(path) -> str:
    """A human-readable summary of a jaxface HDF5 file."""
    lines = []
    with open_result(path) as r:
        f = r.file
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
    return "\n".join(lines)

"""Writers of the jaxface HDF5 layout v1 (see :mod:`jaxface.io.h5` and docs/hdf5-layout.md):
a result streamed chunk by chunk (:class:`ResultWriter`), whole arrays (:func:`write_arrays`)
and a take alone (:func:`write_take`). Files are written under a temporary name and renamed
when complete.
"""

from __future__ import annotations

import json
import os

import h5py
import numpy as np

from ..capture.take import Take
from ..errors import JaxfaceError

#: files known to be sound, by version (path, inode, size, mtime): those this process wrote
#: and closed, and those the reader's child-process probe walked (``h5.probe``). A file
#: changed since (another size or mtime) is a new version and is probed again.
_known: set = set()


def file_version(path) -> tuple:
    st = os.stat(path)
    return (os.path.abspath(path), st.st_ino, st.st_size, st.st_mtime_ns)


def _wrote(path) -> None:
    """``path`` was just written and closed by this process: reading it back needs no probe."""
    try:
        _known.add(file_version(path))
    except OSError:
        pass

FORMAT = "jaxface"
VERSION = 1
_STR = h5py.string_dtype("utf-8")
#: what h5py raises on a corrupt file (bad signatures, addresses past the end, ...)
H5_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError, IndexError)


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
        from ..utils.outputs import check_output, partial_path, sweep_partials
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
            clock = take.clock() if take.n_frames == n_frames else None
            if clock is not None:  # a TRC or CSV Time column: the take's own start
                g.attrs["start_s"] = float(clock[0])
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
        from ..utils.files import one_line
        from ..utils.outputs import check_file_limit, reserve_space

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
        """Write frames [start, start + len(block)). The whole HDF5 chunks a block covers (and
        the last, partial one) go straight to the file (``write_direct_chunk``, no chunk
        cache); only the frames of a chunk it covers in part go through HDF5's selection."""
        from ..utils.timing import phase

        with phase("write"):
            self._write(start, block)

    def _write(self, start: int, block: np.ndarray) -> None:
        n = block.shape[0]
        cf = self.chunk_frames
        T = self.dset.shape[0]
        end = start + n
        if not self._direct:
            self.dset[start:end] = block
            self.written = max(self.written, end)
            return
        a = min(-(-start // cf) * cf, end)  # the first chunk boundary in the block
        b = T if end == T else max(a, end // cf * cf)  # the last one (the file's end counts)
        if a > start:
            self.dset[start:a] = block[: a - start]
        if b > a:
            whole = np.ascontiguousarray(block[a - start : b - start], dtype=np.float32)
            for i in range(0, b - a, cf):
                c = whole[i : i + cf]
                if c.shape[0] < cf:
                    c = np.concatenate([c, np.zeros((cf - c.shape[0],) + c.shape[1:],
                                                    np.float32)])
                self.dset.id.write_direct_chunk((a + i, 0, 0), c)
        if end > b:
            self.dset[b:end] = block[b - start :]
        self.written = max(self.written, end)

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
        from ..utils.files import one_line
        from ..utils.outputs import raise_if_interrupted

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
        _wrote(self.path)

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
    _wrote(path)

"""Reading and writing takes by file extension, from one registry of formats."""

from __future__ import annotations

import importlib
import os

from ..capture.take import Take
from ..errors import JaxfaceError
from ..registry import TAKE_FORMATS as FORMATS  # extension -> (module, reader, writer, what)
from ..registry import take_extensions


def _fn(ext: str, which: int):
    mod, *names, _ = FORMATS[ext]
    name = names[which]
    return None if name is None else getattr(importlib.import_module(f".{mod}", __package__),
                                             name)


def load_take(path: str | os.PathLike, what: str = "take", **kwargs) -> Take:
    """Read a take, choosing the reader by extension (see :data:`FORMATS`); ``what`` names
    the argument in messages (``"--template"``)."""
    from ..utils.files import check_input

    path = os.fspath(path)
    check_input(path, what, max_bytes=1 << 62)  # exists, a regular file; sizes by reader
    ext = os.path.splitext(path)[1].lower()
    if ext not in FORMATS:
        raise JaxfaceError(f"{what}: unsupported extension {ext!r}; expected "
                           f"{take_extensions()}")
    if FORMATS[ext][0] == "h5":
        kwargs = {}  # the file says its units and rate
    return _fn(ext, 0)(path, **kwargs)


def declared_seconds(path: str | os.PathLike) -> float | None:
    """How long a take file says it is (s), from its header alone, without reading the take:
    C3D (frames and rate in its first 512 bytes) and TRC (NumFrames and DataRate on line 3);
    None for other formats and for a header that does not say (work that only needs to know
    early, such as starting worker processes, waits for the take instead)."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    try:
        if ext == ".c3d":
            from .c3d import c3d_header

            frames, rate = c3d_header(path)
            return frames / rate if rate else None
        if ext == ".trc":
            with open(path, "rb") as fh:
                head = fh.read(4096)
            keys, vals = head.decode("utf-8", "replace").splitlines()[1:3]
            h = dict(zip(keys.split("\t"), vals.split("\t"), strict=False))
            return int(h["NumFrames"]) / float(h.get("DataRate") or h["CameraRate"])
    except (OSError, ValueError, KeyError, IndexError, ZeroDivisionError, JaxfaceError):
        pass
    return None


def read_take(path: str | os.PathLike, *, units: str | None = None, fps: float | None = None
              ) -> tuple[Take, str | None]:
    """Read a take with ``units`` and ``fps`` that give what the file lacks and override what
    it says; returns the take and a note when they differ from the file (else None)."""
    from ..units import normalize_unit

    ext = os.path.splitext(os.fspath(path))[1].lower()
    kw = {}
    if units:
        units = normalize_unit(units, "units")
        kw["units"] = units
    if fps is not None:
        if not fps > 0:
            raise JaxfaceError(f"fps: expected a frame rate > 0, got {fps:g}")
        if FORMATS.get(ext, ("",))[0] == "csv":
            kw["fps"] = float(fps)
    take = load_take(path, **kw)
    what = []
    if units and take.units != units:
        what.append(f"units: the file says {take.units}, its numbers are read as {units} "
                    "(not converted)")
    if fps is not None and take.fps != fps:
        what.append(f"fps: the file says {take.fps:g}, replaced by {fps:g}")
    if not what:
        return take, None
    return (Take(take.markers, take.names, float(fps or take.fps), units or take.units,
                 dict(take.meta)), f"{path}: {'; '.join(what)}")


def save_take(path: str | os.PathLike, take: Take) -> None:
    """Write a take, choosing the writer by extension (.trc, .c3d, .csv, .h5), atomically."""
    from . import atomic_output

    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    w = _fn(ext, 1) if ext in FORMATS else None
    if w is None:
        raise JaxfaceError(f"output: unsupported extension {ext!r}; expected "
                           f"{take_extensions(writable=True)}")
    with atomic_output(path) as tmp:
        if ext == ".trc":
            w(tmp, take, name=os.path.basename(path))
        else:
            w(tmp, take)

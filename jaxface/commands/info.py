"""``jaxface info``: describe a jaxface HDF5 file (a result, a take or a truth), or a take
file."""

from __future__ import annotations

from ._args import _sub


def add_parser(sub) -> None:
    p = _sub(sub, "info", "describe a jaxface HDF5 file (a result, a take or a truth), or a "
             "take file (TRC, C3D, CSV)", "jaxface info out.h5\njaxface info take.trc")
    p.add_argument("file", help="jaxface HDF5 file, or a take file")
    p.set_defaults(func="info")


def run(a) -> int:
    import os

    if os.path.splitext(os.fspath(a.file))[1].lower() not in (".h5", ".hdf5"):
        return _take_info(a.file)
    from ..io.h5 import info

    print(info(a.file))
    return 0


def _take_info(path) -> int:
    """A take file: its frames, markers, rate, units, duration and gaps."""
    import numpy as np

    from ..io import load_take

    t = load_take(path)
    miss = t.missing
    worst = np.argsort(-miss.mean(0))[:3]
    print(f"{path}: take ({t.meta.get('format', '?')}), {t.n_frames} frames x {t.n_markers} "
          f"markers, {t.fps:g} fps ({t.n_frames / t.fps:.2f} s), {t.units}")
    print(f"  missing samples: {miss.mean():.1%}" + (
        "; most: " + ", ".join(f"{t.names[m]} {miss[:, m].mean():.0%}" for m in worst
                               if miss[:, m].any()) if miss.any() else ""))
    print("  markers: " + ", ".join(t.names[:12]) + (" ..." if t.n_markers > 12 else ""))
    return 0

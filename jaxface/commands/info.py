"""``jaxface info``: describe a jaxface HDF5 file (a result, a take or a truth), a take file,
or a weight-curves CSV (jaxface's or Live Link Face's)."""

from __future__ import annotations

from ._args import _sub


def add_parser(sub) -> None:
    p = _sub(sub, "info", "describe a jaxface HDF5 file (a result, a take or a truth), or a "
             "take file (TRC, C3D, CSV), or weight curves (CSV)",
             "jaxface info out.h5\njaxface info take.trc\njaxface info take_livelink.csv")
    p.add_argument("file", help="jaxface HDF5 file, a take file, or a curves CSV")
    p.set_defaults(func="info")


def run(a) -> int:
    import os

    ext = os.path.splitext(os.fspath(a.file))[1].lower()
    if ext == ".csv" and _curves_info(a.file):
        return 0
    if ext not in (".h5", ".hdf5"):
        return _take_info(a.file)
    from ..io.h5 import info

    print(info(a.file))
    return 0


def _curves_info(path) -> bool:
    """A weight-curves CSV (jaxface's or Live Link Face's): its frames, rate, shapes and head
    angles. False when the file is not one (a take CSV)."""
    import numpy as np

    from ..io.curves import file_curves_format, load_curves
    from ..io.livelink import format_timecode, read_livelink
    from ..utils.files import check_input

    check_input(path, "file")
    fmt = file_curves_format(path)
    if fmt is None:
        return False
    if fmt == "livelink":
        c = read_livelink(path)
        rate = f"{c.fps:g} fps" if c.fps else "rate unknown"
        tc = (f"timecode from {format_timecode(c.start_seconds, c.timecode_rate)} at "
              f"{c.timecode_rate:g} fps" if c.timecode_rate else "frame numbers")
        print(f"{path}: Live Link Face curves, {c.weights.shape[0]} frames x "
              f"{len(c.names)} shapes, {rate}, {tc}, BlendShapeCount {c.count}")
        if c.head is not None:
            print("  head angles: yaw/pitch/roll up to "
                  + "/".join(f"{np.degrees(np.abs(c.head[:, i]).max()):.1f}" for i in range(3))
                  + " deg")
        for n in c.notes:
            print(f"  note: {n}")
        w, names = c.weights, c.names
    else:
        c = load_curves(path)
        print(f"{path}: weight curves, {c.weights.shape[0]} frames x {len(c.names)} shapes, "
              + (f"{c.fps:g} fps" if c.fps else "rate unknown"))
        w, names = c.weights, c.names
    top = np.argsort(-np.abs(w).max(axis=0))[:4] if w.size else []
    if len(top):
        print("  largest: " + ", ".join(f"{names[k]} {np.abs(w[:, k]).max():.2f}" for k in top))
    return True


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

"""jaxface: optical facial MoCap to facial mesh animation. Start with ``jaxface demo``."""

from __future__ import annotations

import argparse
import os
import sys
import warnings

import numpy as np

from .commands import (
    NONNEG_FLOAT,
    NONNEG_INT,
    POS_FLOAT,
    POS_INT,
    _add_rbf_args,
    _take_args,
    cmd_batch,
    cmd_convert,
    cmd_demo,
    cmd_evaluate,
    cmd_export,
    cmd_info,
    cmd_reconstruct,
    cmd_regions,
    cmd_render,
    cmd_report,
    cmd_rig_fit,
    cmd_synth,
)


def _cli_words(exc) -> str:
    """An error in the CLI's terms: keyword arguments named as the flags that set them."""
    from .errors import MissingInfoError

    msg = str(exc)
    if isinstance(exc, MissingInfoError):
        msg = (msg.replace("pass units='mm' (or cm, m)", "use --units mm (or cm, m)")
               .replace("pass units=", "use --units").replace("pass fps=", "use --fps"))
    return msg



def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    ap = argparse.ArgumentParser(prog="jaxface", description=__doc__)
    ap.add_argument("--version", action="version", version=f"jaxface {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True)

    p = sub.add_parser("reconstruct", help="reconstruct a take on a mesh, streamed to HDF5")
    p.add_argument("take", help="take file (.trc, .h5)")
    p.add_argument("--mesh", required=True, help="mesh file (.obj, .ply, .vtk, .vtp, .stl)")
    p.add_argument("--rig", required=True, help="rig JSON file")
    p.add_argument("-o", "--output", required=True, help="output .h5")
    _take_args(p)
    p.add_argument("--frames", default=None, metavar="START:END",
                   help="reconstruct frames [START, END) of the file (leading and trailing "
                        "frames with every marker missing are trimmed in any case)")
    p.add_argument("--stabilize", default=None, metavar="auto|auto:all|rig|NAME,NAME,...",
                   help="remove rigid head motion fitted to these markers (auto: the most rigid "
                        "subset, jaw, chin, lip and cheek markers left out; auto:all: any "
                        "marker; rig: the rig's 'stabilize' list)")
    p.add_argument("--stabilize-smooth", type=POS_FLOAT, default=None, metavar="HZ",
                   help="low-pass the fitted head motion at this cutoff (zero-phase)")
    p.add_argument("--keep-head-motion", action="store_true",
                   help="re-apply the removed head motion to the output mesh")
    p.add_argument("--fill", choices=["linear", "cubic", "rigid"], default=None,
                   help="fill gaps before reconstruction")
    p.add_argument("--max-gap", type=POS_FLOAT, default=None, metavar="SECONDS",
                   help="longest gap --fill fills (default: any)")
    p.add_argument("--filter-hz", type=POS_FLOAT, default=None,
                   help="zero-phase Butterworth low-pass cutoff (gaps respected)")
    p.add_argument("--spike-speed", type=POS_FLOAT, default=None, metavar="UNITS_PER_S",
                   help="samples reached and left faster than this become gaps")
    _add_rbf_args(p)
    p.set_defaults(func=cmd_reconstruct)

    p = sub.add_parser("demo", help="reconstruct the embedded procedural demo take")
    p.add_argument("-o", "--output", default="demo.h5")
    p.add_argument("--frames", type=POS_INT, default=600)
    p.add_argument("--noise-mm", type=NONNEG_FLOAT, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    _add_rbf_args(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("regions", help="build the model divisions and write them into the rig")
    p.add_argument("--mesh", required=True)
    p.add_argument("--rig", required=True)
    p.add_argument("-o", "--output", required=True, help="rig JSON with vertex lists")
    p.add_argument("--png", default=None, help="draw the regions (PyVista off-screen)")
    p.set_defaults(func=cmd_regions)

    p = sub.add_parser("synth", help="synthetic take + dense truth from blendshapes")
    p.add_argument("--blendshapes", required=True, help="ICT-style .npz, or 'demo'")
    p.add_argument("--curves", default="preset:each",
                   help="CURVES.json, or preset:each / preset:performance")
    p.add_argument("--layout", required=True, help="LAYOUT.json (marker -> vertex), or 'demo'")
    p.add_argument("-o", "--output", required=True, help="truth .h5")
    p.add_argument("--take-out", default=None, help="take file (.trc or .h5)")
    p.add_argument("--noise-mm", type=NONNEG_FLOAT, default=0.0)
    p.add_argument("--head-motion", default=None, metavar="DEG,MM")
    p.add_argument("--drop", type=NONNEG_FLOAT, default=0.0, help="fraction of samples dropped")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fps", type=POS_FLOAT, default=60.0)
    p.add_argument("--full-mesh", action="store_true",
                   help="use every vertex of the .npz, not only its face region")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("evaluate", help="errors of a result against dense truth (mm)")
    p.add_argument("result")
    p.add_argument("--truth", required=True)
    p.add_argument("--region-mask", default=None, help="JSON: region name -> vertex list")
    p.add_argument("--covered-mm", type=POS_FLOAT, default=15.0)
    p.add_argument("--json", default=None)
    p.add_argument("--png", default=None, help="heat map of the worst frame")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("convert", help="convert a take between TRC, C3D, CSV and HDF5")
    p.add_argument("input")
    p.add_argument("output")
    _take_args(p, "input")
    p.add_argument("--frames", default=None, metavar="START:END",
                   help="keep frames [START, END) of the input")
    p.add_argument("--no-trim", action="store_true",
                   help="keep leading and trailing frames where every marker is missing")
    p.add_argument("--to-units", default=None, help="convert the coordinates to these units")
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser("rig", help="rig tools")
    rs = p.add_subparsers(dest="rig_cmd", required=True)
    q = rs.add_parser("fit", help="fit a marker rig from a take and a few landmark vertices")
    q.add_argument("--mesh", required=True)
    q.add_argument("--take", required=True)
    q.add_argument("--landmarks", required=True, help="JSON: marker name -> vertex index")
    q.add_argument("-o", "--output", required=True)
    q.add_argument("--png", default=None)
    q.add_argument("--mesh-units", default="cm")
    _take_args(q)
    q.add_argument("--neutral-frame", type=NONNEG_INT, default=0)
    q.add_argument("--suspect-mm", type=POS_FLOAT, default=5.0)
    q.set_defaults(func=cmd_rig_fit)

    p = sub.add_parser("render", help="PyVista off-screen picture or movie of a result")
    p.add_argument("result")
    p.add_argument("-o", "--output", required=True, help="OUT.png | OUT.mp4 | OUT.gif")
    p.add_argument("--frames", default=None,
                   help="N, N,M,... or A:B:STEP (default: the take's motion peaks for a PNG, "
                        "every frame for a movie)")
    p.add_argument("--peaks", type=POS_INT, default=5,
                   help="how many motion peaks a PNG strip shows without --frames (default 5)")
    p.add_argument("--view", default="front", choices=["front", "three-quarter", "profile"])
    p.add_argument("--color", default="displacement", choices=["displacement", "skin"],
                   help="displacement: mm from the neutral frame, one range for the take "
                        "(default); skin: plain shading")
    p.add_argument("--max-mm", type=POS_FLOAT, default=None,
                   help="top of the colour range in mm (default: the take's largest)")
    p.add_argument("--framing", default="face", choices=["face", "head"],
                   help="frame the marker-covered face (default) or the whole head")
    p.add_argument("--markers", action="store_true",
                   help="draw the measured markers (blue), the surface points they drive "
                        "(orange) and the distance between them (red)")
    p.add_argument("--labels", action="store_true", help="label the markers with their names")
    p.add_argument("--compare", default=None,
                   help="a second result, side by side, with a map of the distance between them")
    p.add_argument("--truth", default=None, help="colour by error against this truth (mm)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("report", help="a self-contained HTML page for checking a take")
    p.add_argument("result")
    p.add_argument("-o", "--output", required=True, help="OUT.html")
    p.add_argument("--truth", default=None, help="dense truth: adds error tables and maps")
    p.add_argument("--markers", default=None, metavar="NAME,NAME,...",
                   help="markers whose trajectories are plotted (default: the 4 that move most)")
    p.add_argument("--peaks", type=POS_INT, default=5, help="motion peaks pictured (default 5)")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("export", help="export a result: pc2, mdd, obj, obj-mesh, vtk, gltf")
    p.add_argument("result")
    p.add_argument("--format", required=True, choices=["pc2", "mdd", "obj", "obj-mesh", "vtk",
                                                        "gltf"])
    p.add_argument("-o", "--output", required=True, help="file, or folder for obj/vtk series")
    p.add_argument("--up", choices=["y", "z"], default="y",
                   help="axis convention written: y (as stored) or z (x, -z, y)")
    p.add_argument("--start-frame", type=NONNEG_FLOAT, default=0.0, help="PC2 start frame")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("batch", help="reconstruct every take of a manifest (resumable)")
    p.add_argument("manifest", help="TOML or JSON manifest")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--workers", type=POS_INT, default=None, help="local processes (default: cores)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://host:port")
    p.add_argument("--no-report", action="store_true",
                   help="no HTML report per take and no index.html")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser("info", help="describe a jaxface HDF5 file")
    p.add_argument("file")
    p.set_defaults(func=cmd_info)
    return ap


def enable_compile_cache() -> str | None:
    """Persist compiled XLA code between runs of the CLI (a second ``jaxface reconstruct`` on
    the same mesh skips most of the compile). Directory: ``$JAXFACE_XLA_CACHE`` or
    ``$XDG_CACHE_HOME/jaxface/xla`` (``~/.cache/jaxface/xla``); ``JAXFACE_XLA_CACHE=0`` turns it
    off, and a cache the user configured for JAX is left alone. Returns the directory used."""
    import jax

    setting = os.environ.get("JAXFACE_XLA_CACHE", "")
    if setting == "0" or jax.config.jax_compilation_cache_dir:
        return None
    d = setting or os.path.join(os.environ.get("XDG_CACHE_HOME") or
                                os.path.join(os.path.expanduser("~"), ".cache"), "jaxface", "xla")
    try:
        os.makedirs(d, exist_ok=True)
    except OSError:
        return None  # read-only home: run without the cache
    jax.config.update("jax_compilation_cache_dir", d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return d


class _Signals:
    """SIGTERM (what ``timeout``, schedulers and ``kill`` send) handled like SIGINT: both raise
    :class:`KeyboardInterrupt` in the main thread, so that writers remove their partial files.
    ``received`` remembers the signal, so that an interrupt that surfaced inside a library as
    another exception still ends as an interruption."""

    def __init__(self):
        self.received: int | None = None
        self._old = {}

    def _handler(self, signum, frame):
        from .io.files import note_signal

        self.received = signum
        note_signal(signum)
        raise KeyboardInterrupt

    def _unraisable(self, info):
        if isinstance(info.exc_value, KeyboardInterrupt):
            return  # our own interrupt, swallowed in a __del__: main() reports it
        self._hook(info)

    def __enter__(self):
        import signal
        import threading

        from .io import files

        files._received.clear()
        self._hook = sys.unraisablehook
        sys.unraisablehook = self._unraisable
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    self._old[sig] = signal.signal(sig, self._handler)
                except (ValueError, OSError):  # pragma: no cover - embedded interpreters
                    pass
        return self

    def __exit__(self, *exc):
        import signal

        from .io import files

        for sig, old in self._old.items():
            signal.signal(sig, old)
        sys.unraisablehook = self._hook
        files._received.clear()
        return False

    def code(self) -> int:
        import signal

        return 128 + int(self.received or signal.SIGINT)


def main(argv=None) -> int:

    ap = build_parser()
    try:
        a = ap.parse_args(argv)
    except SystemExit as exc:  # --help, --version, a usage error: its exit status
        return exc.code if isinstance(exc.code, int) else 2
    if argv is None:  # the installed command (in-process callers keep their JAX settings)
        enable_compile_cache()
    warnings.simplefilter("default")
    with _Signals() as sig:
        try:
            code = int(a.func(a) or 0)
            if not sig.received:
                return code
        except KeyboardInterrupt:
            pass
        except Exception as exc:
            # after a signal, whatever surfaced (its KeyboardInterrupt may have been swallowed
            # or turned into another error inside a library) is the interruption
            if not sig.received:
                return _failure(a.cmd, exc)
        print(f"jaxface {a.cmd}: interrupted", file=sys.stderr)
        return sig.code()


def _failure(cmd: str, exc: Exception) -> int:
    """Report a failed command on one line; returns its exit status (2: an error in the input
    or the environment, 3: a bug in jaxface)."""
    from .errors import JaxfaceError
    from .io.files import one_line

    if isinstance(exc, JaxfaceError):
        print(f"jaxface {cmd}: error: {_cli_words(exc)}", file=sys.stderr)
        return 2
    if isinstance(exc, OSError | np.linalg.LinAlgError | MemoryError):
        what = "out of memory" if isinstance(exc, MemoryError) else one_line(exc)
        print(f"jaxface {cmd}: error: {what}", file=sys.stderr)
        return 2
    if os.environ.get("JAXFACE_TRACEBACK"):
        raise exc
    print(f"jaxface {cmd}: internal error: {type(exc).__name__}: {one_line(exc)} "
          "(a bug in jaxface; set JAXFACE_TRACEBACK=1 for the traceback)", file=sys.stderr)
    return 3


if __name__ == "__main__":
    sys.exit(main())

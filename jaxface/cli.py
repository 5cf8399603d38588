"""The ``jaxface`` command line. Building the parser imports nothing heavy (no numpy, SciPy or
JAX): a command's module is imported after its arguments are parsed, and only the commands that
compute import JAX."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
import warnings

#: when this process reached jaxface (the phases of ``reconstruct --verbose`` count from here,
#: less the interpreter's own start-up of some 20 ms)
STARTED = time.perf_counter()

from .registry import (  # noqa: E402 - after the start stamp
    EXPORT_FORMATS,
    RENDER_FORMATS,
    TAKE_FORMATS,
)

OVERVIEW = """\
Optical facial motion capture to facial mesh animation: the markers of a take (TRC, C3D, CSV
or HDF5) drive a face mesh, and every frame becomes a deformed mesh, streamed to HDF5.

Start with 'jaxface demo', which builds a procedural face, rig and take and reconstructs it.
'jaxface COMMAND --help' describes a command. Exit status: 0 done, 1 a batch with failed takes,
2 an error in the input or the environment, 3 a bug in jaxface, 130/143 interrupted."""


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    from .commands import COMMANDS, _args

    ap = _args._Parser(prog="jaxface", description=OVERVIEW)
    ap.add_argument("--version", action="version", version=f"jaxface {__version__}")
    sub = ap.add_subparsers(dest="cmd", metavar="COMMAND", title="commands",
                            parser_class=_args._Parser)
    for name in COMMANDS:
        importlib.import_module(f".commands.{name}", __package__).add_parser(sub)
    return ap


def _cli_words(exc, parser=None) -> str:
    """An error in the CLI's terms: keyword arguments named as the flags that set them
    ("pass units='mm'" -> "use --units mm", "smoothing: ..." -> "--smoothing: ...")."""
    import re

    msg = str(exc)
    flags = {}
    for action in getattr(parser, "_actions", ()):
        if action.option_strings:
            flags[action.dest] = max(action.option_strings, key=len)
    msg = re.sub(r"pass (\w+)='([^']*)'", lambda m: f"use {flags.get(m[1], m[1])} {m[2]}", msg)
    msg = re.sub(r"pass (\w+)=", lambda m: f"use {flags.get(m[1], m[1])}", msg)
    head, sep, rest = msg.partition(": ")
    if sep and head in flags:
        msg = flags[head] + sep + rest
    return msg


H5 = (".h5", ".hdf5")


def writes(a) -> tuple[list, list]:
    """What a parsed command writes and reads: ``([(flag, path, extensions)], [(what, path)])``
    for :func:`jaxface.utils.outputs.check_writes` (run before the command: an output that is one of
    the inputs, or whose extension does not fit, is refused before anything is read)."""
    take_w = tuple(e for e, f in TAKE_FORMATS.items() if f[2] is not None)
    g = lambda k: getattr(a, k, None)  # noqa: E731
    cmd = a.cmd if a.cmd != "rig" else "rig_fit"
    outs = {
        "reconstruct": [("--output", g("output"), H5)],
        "solve": [("--output", g("output"), H5), ("--curves", g("curves"), (".csv",)),
                  ("--livelink", g("livelink"), (".csv",))],
        "retarget": [("--output", g("output"), (*H5, ".glb", ".gltf")),
                     ("--curves", g("curves"), (".csv",))],
        "demo": [("--output", g("output"), H5),
                 ("--out-dir", g("out_dir"),
                  ("folder", r"mesh\.obj|rig\.json|take\.trc|truth\.h5"))],
        "regions": [("--output", g("output"), (".json",)), ("--png", g("png"), (".png",))],
        "synth": [("--output", g("output"), H5), ("--take-out", g("take_out"), take_w)],
        "evaluate": [("--json", g("json"), (".json",)), ("--png", g("png"), (".png",))],
        "convert": [("output", g("output"), take_w)],
        "label": [("--output", g("output"), take_w), ("--json", g("json"), (".json",)),
                  ("--report", g("report"), (".html", ".htm"))],
        "rig_fit": [("--output", g("output"), (".json",)), ("--png", g("png"), (".png",))],
        "render": [("--output", g("output"), RENDER_FORMATS)],
        "report": [("--output", g("output"), (".html", ".htm"))],
        "export": [("--output", g("output"), _export_exts(a) if cmd == "export" else ())],
        "batch": [("--output", g("output"),
                   ("folder", r".*\.(h5|html|sha256)|batch_summary\.json"))],
        "info": [],
        "check": [],
    }[cmd]
    ins = [(what, g(k)) for what, k in (
        ("take", "take"), ("mesh", "mesh"), ("rig", "rig"), ("result", "result"),
        ("truth", "truth"), ("compare", "compare"), ("input", "input"), ("layout", "layout"),
        ("blendshapes", "blendshapes"), ("landmarks", "landmarks"), ("manifest", "manifest"),
        ("region mask", "region_mask"), ("curves", "curves"), ("template", "template"))]
    if cmd in ("solve", "retarget"):  # --curves is an output there
        ins = [i for i in ins if i[0] != "curves"]
    if cmd == "rig_fit":
        ins.append(("take", g("take")))
    if cmd == "synth" and g("curves") and str(g("curves")).startswith("preset:"):
        ins = [i for i in ins if i[0] != "curves"]
    return outs, [(w, p) for w, p in ins if isinstance(p, str)]


def _export_exts(a):
    exts = EXPORT_FORMATS[a.format][1]
    if exts:
        return exts
    return ("folder", {"obj": r"frame_\d+\.obj", "vtk": r"frame_\d+\.vtp|frame\.pvd"}
            .get(a.format, ".*"))


#: the commands that compute (and import JAX); the others read and write files only
COMPUTES = {"reconstruct", "demo", "regions", "synth", "rig_fit", "batch", "solve"}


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
        from .utils.outputs import note_signal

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

        from .utils import outputs as files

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

        from .utils import outputs as files

        for sig, old in self._old.items():
            signal.signal(sig, old)
        sys.unraisablehook = self._hook
        files._received.clear()
        return False

    def code(self) -> int:
        import signal

        return 128 + int(self.received or signal.SIGINT)


def main(argv=None) -> int:
    """Run the command line (``argv``: the arguments, default ``sys.argv[1:]``); returns the
    exit status. A reader that closes the pipe early (``jaxface info f | head``) ends the
    command quietly with status 141, as ``cat`` would."""
    try:
        return _main(argv)
    except BrokenPipeError:
        _quiet_stdout()
        return 141


def _quiet_stdout() -> None:
    """Point stdout at /dev/null: the interpreter's final flush into the closed pipe would
    print 'Exception ignored ... BrokenPipeError' otherwise."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # pragma: no cover - stdout without a descriptor
        pass


def _main(argv=None) -> int:
    ap = build_parser()
    args = sys.argv[1:] if argv is None else list(argv)
    try:
        a, extra = ap.parse_known_args(args)
        if extra:  # named in the command's terms, with the closest of its flags
            (_command_parser(ap, a) if a.cmd else ap).unrecognized(extra)
    except SystemExit as exc:  # --help, --version, a usage error: its exit status
        return exc.code if isinstance(exc.code, int) else 2
    a.started = STARTED  # this module's stamp (python -m jaxface.cli imports it twice)
    if a.cmd is None or (a.cmd == "rig" and a.rig_cmd is None):  # a bare command: its help
        (ap if a.cmd is None else ap._subparsers._group_actions[0].choices["rig"]).print_help()
        return 0
    with _Signals() as sig:
        try:
            from .utils.outputs import check_writes

            check_writes(*writes(a))
            if argv is None and a.func in COMPUTES:  # the installed command (in-process
                enable_compile_cache()               # callers keep their JAX settings)
            module = "rig" if a.func == "rig_fit" else a.func
            with warnings.catch_warnings():
                warnings.simplefilter("default")
                warnings.showwarning = _show_warning
                command = importlib.import_module(f".commands.{module}", __package__)
                code = int(command.run(a) or 0)
            if not sig.received:
                return code
        except KeyboardInterrupt:
            pass
        except BrokenPipeError:
            raise
        except Exception as exc:
            # after a signal, whatever surfaced (its KeyboardInterrupt may have been swallowed
            # or turned into another error inside a library) is the interruption
            if not sig.received:
                return _failure(_name(a), exc, _command_parser(ap, a))
        print(f"jaxface {_name(a)}: interrupted", file=sys.stderr)
        return sig.code()


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """A warning on one line, ``jaxface: warning: ...``: no file, line number or source line
    (other than a UserWarning, its category: ``(RuntimeWarning)``)."""
    from .utils.files import one_line

    text = one_line(message)
    if not issubclass(category, UserWarning):
        text += f" ({category.__name__})"
    try:
        print(f"jaxface: warning: {text}", file=file or sys.stderr)
    except (OSError, ValueError):  # stderr gone: warnings are not worth a failure
        pass


def _name(a) -> str:
    return f"{a.cmd} {a.rig_cmd}" if a.cmd == "rig" else a.cmd


def _command_parser(ap, a):
    sub = ap._subparsers._group_actions[0].choices[a.cmd]
    if a.cmd == "rig" and getattr(a, "rig_cmd", None):
        sub = sub._subparsers._group_actions[0].choices[a.rig_cmd]
    return sub


def _failure(cmd: str, exc: Exception, parser=None) -> int:
    """Report a failed command on one line; returns its exit status (2: an error in the input
    or the environment, 3: a bug in jaxface)."""
    from .errors import JaxfaceError
    from .utils.files import one_line

    if isinstance(exc, JaxfaceError):
        print(f"jaxface {cmd}: error: {_cli_words(exc, parser)}", file=sys.stderr)
        return 2
    if isinstance(exc, OSError | MemoryError) or type(exc).__name__ == "LinAlgError":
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

"""The pieces of the ``jaxface`` parser that several commands share: number types, the flags
of the reconstruction and of the preprocessing, the help formatter. Imports nothing heavy."""

from __future__ import annotations

import argparse
import math
import os

from ..registry import (
    DEFAULT_METHOD,
    FAR_FIELD_MM,
    KERNELS,
    METHODS,
)


def _number(kind, lo, strict):
    """An argparse type: a finite ``kind`` >= ``lo`` (> ``lo`` when ``strict``)."""
    def conv(text):
        try:
            v = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not math.isfinite(v) or v < lo or (strict and v == lo):
            op = ">" if strict else ">="
            raise argparse.ArgumentTypeError(f"expected a number {op} {lo:g}, got {text}")
        return v
    conv.__name__ = kind.__name__
    return conv


POS_FLOAT = _number(float, 0.0, True)
NONNEG_FLOAT = _number(float, 0.0, False)
POS_INT = _number(int, 0, True)
NONNEG_INT = _number(int, 0, False)


def _far_arg(v: str):
    if v == "off":
        return None
    if v == "auto":
        return v
    try:
        x = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a distance in mm, 'auto' or 'off', got "
                                         f"{v!r}") from None
    if not (x > 0 and x < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a distance in mm > 0 or 'off', got {v!r}")
    return x


def _neutral_arg(v: str):
    if v == "auto":
        return v
    try:
        n = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a frame number or 'auto', got {v!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a frame number >= 0, got {n}")
    return n


def _kernel_arg(v: str) -> str:
    from ..registry import KERNEL_ALIASES

    key = v.strip().lower()
    if key in KERNELS or key in KERNEL_ALIASES:
        return v
    raise argparse.ArgumentTypeError(f"unknown kernel {v!r}; expected one of "
                                     f"{', '.join(KERNELS)}")


def _listing(table: dict) -> str:
    return "; ".join(f"{k}: {v if isinstance(v, str) else v[0]}" for k, v in table.items())


def _neutral_args(g):
    """--neutral-frame and --no-cross-map (reconstruct, demo, solve)."""
    g.add_argument("--neutral-frame", type=_neutral_arg, default=0, metavar="N|auto",
                   help="neutral frame (default 0; auto: the most complete frame closest to "
                        "the take's rest shape, reported)")
    g.add_argument("--no-cross-map", action="store_true",
                   help="the markers are already in mesh space: skip the cross-mapping RBF")


def _add_rbf_args(p):
    g = p.add_argument_group("method")
    g.add_argument("--method", default=DEFAULT_METHOD, choices=list(METHODS), metavar="METHOD",
                   help="reconstruction method, one of " + _listing(METHODS))
    g.add_argument("--kernel", default="linear", metavar="KERNEL", type=_kernel_arg,
                   help="RBF kernel of the rbf, regions and onering methods (default linear): "
                        + ", ".join(KERNELS))
    g.add_argument("--epsilon", type=POS_FLOAT, default=None,
                   help="shape parameter of the gaussian, multiquadric, inverse_*, wendland_c2 "
                        "kernels, in 1/mesh units")
    g.add_argument("--smoothing", type=NONNEG_FLOAT, default=0.0,
                   help="RBF smoothing >= 0 (default 0: exact at the markers)")
    _neutral_args(g)
    g.add_argument("--far-field", type=_far_arg, default="auto", metavar="MM|auto|off",
                   help="beyond this distance from every marker the head holds still, in the "
                        "head frame (stabilise a take whose head moves); auto (default): "
                        + ", ".join(f"{v:g} mm for {k}" for k, v in FAR_FIELD_MM.items())
                        + "; off: every vertex follows the interpolation")
    g.add_argument("--reading", choices=["neutral", "current", "smooth"], default=None,
                   help="onering: which motion V_j the one-ring adjustment subtracts "
                        "(default neutral)")
    g.add_argument("--iterations", type=POS_INT, default=None,
                   help="onering with --reading smooth: smoothing iterations k")
    g.add_argument("--apply", choices=["auto", "folded", "sparse"], default=None,
                   help="onering: one folded dense operator or a sparse ring average per frame "
                        "(default auto)")
    g.add_argument("--blend-width", type=POS_FLOAT, default=None,
                   help="regions: seam blend band width in mesh units (default 0: hard borders)")
    add_progress(p)



def add_progress(p):
    """``--progress`` / ``--no-progress``; without either, a bar only on a terminal."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--progress", action="store_true",
                   help="draw progress bars even when stderr is not a terminal")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")


def _take_args(p, what="take"):
    p.add_argument("--units", default=None,
                   help=f"the {what}'s coordinate units (mm, cm, m): needed where the file has "
                        "none; where it has some, its numbers are read as these units instead "
                        "(a relabel, not a conversion, with a note)")
    p.add_argument("--fps", type=POS_FLOAT, default=None,
                   help=f"the {what}'s frame rate: needed where the file has none (a CSV "
                        "without a Time column); where it has one, it is replaced (with a note)")


def _preprocess_args(p, fill: str = "auto"):
    """The preprocessing flags of ``reconstruct`` and ``solve``; ``fill``: --fill's default
    (a solve masks its gaps instead)."""
    p.add_argument("--allow-rig-misfit", action="store_true",
                   help="go on when the rig does not fit the mesh (its neutral markers far from "
                        "their control points after a similarity fit; see jaxface check)")
    g = p.add_argument_group("preprocessing")
    g.add_argument("--frames", default=None, metavar="START:END",
                   help="reconstruct frames [START, END) of the file, counted from 0 (leading "
                        "and trailing frames with every marker missing are trimmed in any case)")
    g.add_argument("--stabilize", default=None, metavar="auto|auto:all|rig|NAME,NAME,...",
                   help="remove rigid head motion fitted to these markers (auto: the most rigid "
                        "subset, jaw, chin, lip and cheek markers left out; auto:all: any "
                        "marker; rig: the rig's 'stabilize' list)")
    g.add_argument("--stabilize-smooth", type=POS_FLOAT, default=None, metavar="HZ",
                   help="low-pass the fitted head motion at this cutoff (zero-phase)")
    g.add_argument("--keep-head-motion", action="store_true",
                   help="re-apply the removed head motion to the output mesh")
    g.add_argument("--fill", choices=["auto", "model", "cubic", "linear", "rigid", "none"],
                   default=fill,
                   help="fill gaps first: auto: a cubic spline for gaps up to 0.25 s, the "
                        "marker-space model of the actor beyond, learned from the take or "
                        "--model-from; model: the model for every gap; none: "
                        + ("the reconstruction fills them per frame from the markers present "
                           if fill == "auto" else "the solve leaves a frame's missing markers "
                           "out of its fit ") + f"(default {fill})")
    g.add_argument("--max-gap", type=POS_FLOAT, default=None, metavar="SECONDS",
                   help="longest gap --fill fills (default: any)")
    g.add_argument("--model-from", nargs="+", default=None, metavar="FILE",
                   help="--fill model/auto: learn the marker model from these takes of the same "
                        "actor and marker set (a range-of-motion take), or load a saved one "
                        "(.npz)")
    g.add_argument("--save-model", default=None, metavar="NPZ",
                   help="--fill model/auto: save the marker model used, for --model-from")
    g.add_argument("--filter-hz", type=POS_FLOAT, default=None, metavar="HZ",
                   help="zero-phase Butterworth low-pass cutoff (gaps respected)")
    g.add_argument("--spike-speed", type=POS_FLOAT, default=None, metavar="UNITS_PER_S",
                   help="samples reached and left faster than this become gaps")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog):
        super().__init__(prog, max_help_position=30, width=min(100, _columns()))

    def add_argument(self, action):
        super().add_argument(action)
        if isinstance(action, argparse._SubParsersAction):  # argparse leaves out the commands'
            for sub in action._get_subactions():          # own indent: "reconstruct" wrapped
                self._action_max_length = max(self._action_max_length,
                                              len(sub.dest) + self._current_indent + 4)


def _columns() -> int:
    try:
        return max(60, os.get_terminal_size().columns - 2)
    except OSError:
        return 100


class _Parser(argparse.ArgumentParser):
    """A usage error on one line, with the command's name and where its help is (argparse
    would print the whole usage first), and the closest flag or command for a misspelled one."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        import re

        m = re.search(r"invalid choice: '([^']*)'", message)
        if m and "choose from" in message:
            close = _closest(m[1], re.findall(r"'([^']*)'", message.split("choose from")[1]))
            message += f"; did you mean {close}?" if close else ""
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")

    def unrecognized(self, extra):
        """Refuse arguments the command does not take, suggesting the closest of its flags."""
        flags = [o for a in self._actions for o in a.option_strings]
        first = next((x for x in extra if x.startswith("-")), extra[0])
        close = _closest(first.split("=")[0], flags) if first.startswith("-") else None
        what = "unrecognized argument" + ("s" if len(extra) > 1 else "")
        self.error(f"{what}: {' '.join(extra)}" +
                   (f"; did you mean {close}?" if close else ""))


def _closest(word, options):
    import difflib

    hit = difflib.get_close_matches(word, options, n=1, cutoff=0.6)
    return hit[0] if hit else None


def _sub(sub, name, help, example, **kw):
    return sub.add_parser(name, help=help, description=help[0].upper() + help[1:] + ".",
                          epilog="example:\n  " + "\n  ".join(example.splitlines()), **kw)

"""Reconstruction methods. Each folds into one dense (V, M) operator on control-point motion.

A method builder receives a :class:`BuildContext` (mesh, rig, control points, the deformation RBF
system) and returns a :class:`MethodOperator`: ``W`` maps control-point displacements to vertex
displacements per frame, ``W0`` is the operator whose neutral-frame deformation is subtracted
(calibration, Eq. 1). A take is then ``P_t = base + W (C_t - C_0)`` with
``base = X + (W - W0)(C_0 - C)``: one GEMM per chunk of frames.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...errors import JaxfaceError


@dataclass(frozen=True, eq=False)
class BuildContext:
    mesh: Any
    rig: Any
    control_points: np.ndarray  # (M,3) f64
    rbf: Any  # RBFSystem on the control points (the paper's deformation RBF)
    kernel: str
    rbf_options: dict
    far: Any = None  # jaxface.deform.farfield.FarField: held and rigid vertices (see there)


@dataclass(frozen=True, eq=False)
class MethodOperator:
    W: np.ndarray  # (V, M) float64
    W0: np.ndarray | None = None  # None: same as W (full neutral calibration)
    info: dict = field(default_factory=dict)
    #: optional sparse per-frame form: {"kind": "smooth"|"current", "k", "rows", "cols", "vals",
    #: "W_pre"}: the device computes U = W_pre D, then applies the sparse ring average k times
    sparse: dict | None = None


_BUILDERS: dict[str, Callable[..., MethodOperator]] = {}


def register(name: str):
    from ...registry import METHODS

    if name not in METHODS:  # pragma: no cover - a method must be described for the help
        raise RuntimeError(f"method {name!r} is missing from jaxface.registry.METHODS")

    def deco(fn):
        _BUILDERS[name] = fn
        return fn

    return deco


def available() -> list[str]:
    _load()
    return sorted(_BUILDERS)


def _load():
    from . import onering, rbf, regions, surface  # noqa: F401


def build_method(name: str, ctx: BuildContext, **options) -> MethodOperator:
    _load()
    if name not in _BUILDERS:
        raise JaxfaceError(
            f"method: unknown method {name!r}; expected one of {', '.join(sorted(_BUILDERS))}"
        )
    return _BUILDERS[name](ctx, **options)

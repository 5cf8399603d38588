"""Radial basis kernels, written once for numpy (fit, float64) and jax.numpy (apply, float32).

Each kernel is a function of the scaled distance ``s``: for the polyharmonic kernels (linear,
thin-plate, cubic) ``s = r / L`` with ``L`` the centres' radius about their centroid (rotation
invariant); for kernels with a shape parameter ``s = epsilon*r`` with ``r`` in mesh units (so
``1/epsilon`` is a length in mesh units; for Wendland C2 it is the support radius).

At smoothing 0 the polyharmonic interpolant does not depend on ``L``. With smoothing ``s`` it
does: ``s`` is added to the diagonal of the kernel matrix of the distances divided by ``L``, so
the same ``s`` means the same thing whatever the units or size of the rig (results are
invariant to rotation, translation and uniform scaling of centres and targets). SciPy's
``RBFInterpolator`` adds its ``smoothing`` to the kernel matrix of raw distances; the same fit
there takes ``smoothing = s * L**k`` (``k`` the kernel's :attr:`Kernel.order`: 1 linear, 2
thin-plate, 3 cubic) and ``smoothing = s`` for the shape kernels (whose argument is ``epsilon *
r`` in both). :attr:`jaxface.deform.rbf.RBFSystem.scipy_smoothing` gives the converted values.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import JaxfaceError
from ..registry import KERNEL_ALIASES as _ALIASES
from ..registry import KERNELS as _DOC


@dataclass(frozen=True)
class Kernel:
    name: str
    fn: Callable  # fn(s, xp) -> phi
    min_degree: int  # smallest polynomial degree that makes the system solvable
    needs_epsilon: bool
    doc: str
    #: k with phi(a s) = a^k phi(s) + (a polynomial the side conditions cancel) for the
    #: polyharmonic kernels (linear 1, thin-plate 2, cubic 3); None for shape kernels
    order: int | None = None

    def __call__(self, s, xp=np):
        return self.fn(s, xp)


def _linear(s, xp):
    return -s


def _tps(s, xp):
    safe = xp.where(s > 0, s, 1.0)
    return xp.where(s > 0, s * s * xp.log(safe), 0.0)


def _cubic(s, xp):
    return s * s * s


def _gaussian(s, xp):
    return xp.exp(-s * s)


def _mq(s, xp):
    return -xp.sqrt(1.0 + s * s)


def _imq(s, xp):
    return 1.0 / xp.sqrt(1.0 + s * s)


def _iq(s, xp):
    return 1.0 / (1.0 + s * s)


def _wendland(s, xp):
    t = xp.clip(1.0 - s, 0.0, None)
    t2 = t * t
    return t2 * t2 * (4.0 * s + 1.0)


KERNELS: dict[str, Kernel] = {
    k.name: k
    for k in [
        Kernel("linear", _linear, 0, False, _DOC["linear"], 1),
        Kernel("thin_plate_spline", _tps, 1, False, _DOC["thin_plate_spline"], 2),
        Kernel("cubic", _cubic, 1, False, _DOC["cubic"], 3),
        Kernel("gaussian", _gaussian, -1, True, _DOC["gaussian"]),
        Kernel("multiquadric", _mq, 0, True, _DOC["multiquadric"]),
        Kernel("inverse_multiquadric", _imq, -1, True, _DOC["inverse_multiquadric"]),
        Kernel("inverse_quadratic", _iq, -1, True, _DOC["inverse_quadratic"]),
        Kernel("wendland_c2", _wendland, -1, True, _DOC["wendland_c2"]),
    ]
}


def get_kernel(name: str) -> Kernel:
    if isinstance(name, Kernel):
        return name
    key = str(name).strip().lower()
    key = _ALIASES.get(key, key)
    if key not in KERNELS:
        raise JaxfaceError(
            f"kernel: unknown kernel {name!r}; expected one of {', '.join(KERNELS)}"
        )
    return KERNELS[key]

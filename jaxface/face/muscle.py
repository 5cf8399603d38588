"""Waters' linear muscle (Waters 1987; seed paper §5.1, Eqs. 2-3).

A muscle runs from a bony attachment ``V1`` to a skin attachment ``V2``. A point ``p`` at
distance ``D = |p - V1|`` whose direction from ``V1`` makes an angle ``mu`` with ``V2 - V1`` lies
in the muscle's zone when ``mu <= zone_angle`` and ``D <= Rf``. It is pulled toward ``V1`` by

    k * A(mu) * R(D) * (V1 - p) / |V1 - p|

with angular fall-off ``A = cos(mu / zone_angle * pi/2)`` and radial factor

    R = cos((1 - D/Rs) * pi/2)                 for D <= Rs
    R = cos((D - Rs) / (Rf - Rs) * pi/2)       for Rs < D <= Rf
    R = 0                                       beyond Rf.

So the bony attachment does not move, the pull is largest at ``D = Rs`` on the muscle's axis
(the skin attachment, by default ``Rs = |V2 - V1|``), and nothing outside the zone moves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import JaxfaceError


def waters_radial(D, rs: float, rf: float):
    """Waters' radial factor R(D) (vectorised)."""
    D = np.asarray(D, np.float64)
    inner = np.cos((1.0 - D / rs) * np.pi / 2)
    outer = np.cos(np.clip((D - rs) / (rf - rs), 0.0, 1.0) * np.pi / 2)
    return np.where(D <= rs, inner, np.where(D <= rf, outer, 0.0))


@dataclass(frozen=True)
class LinearMuscle:
    bone: np.ndarray  # V1 (3,)
    skin: np.ndarray  # V2 (3,)
    zone_angle: float = np.deg2rad(40.0)  # radians
    rs: float | None = None  # default |V2 - V1|
    rf: float | None = None  # default 1.5 * rs

    def __post_init__(self):
        b = np.asarray(self.bone, np.float64).reshape(3)
        s = np.asarray(self.skin, np.float64).reshape(3)
        L = float(np.linalg.norm(s - b))
        if L == 0:
            raise JaxfaceError("muscle: bone and skin attachments coincide")
        rs = L if self.rs is None else float(self.rs)
        rf = 1.5 * rs if self.rf is None else float(self.rf)
        if not 0 < rs < rf:
            raise JaxfaceError(f"muscle: expected 0 < Rs < Rf, got Rs={rs}, Rf={rf}")
        if not 0 < self.zone_angle <= np.pi:
            raise JaxfaceError(f"muscle: zone_angle must be in (0, pi], got {self.zone_angle}")
        object.__setattr__(self, "bone", b)
        object.__setattr__(self, "skin", s)
        object.__setattr__(self, "rs", rs)
        object.__setattr__(self, "rf", rf)

    def factors(self, points) -> np.ndarray:
        """A(mu) * R(D) for every point (N,), zero outside the zone."""
        p = np.asarray(points, np.float64)
        d = p - self.bone
        D = np.linalg.norm(d, axis=-1)
        axis = (self.skin - self.bone) / np.linalg.norm(self.skin - self.bone)
        cosmu = np.where(D > 0, (d @ axis) / np.where(D > 0, D, 1.0), 1.0)
        mu = np.arccos(np.clip(cosmu, -1.0, 1.0))
        A = np.where(mu <= self.zone_angle, np.cos(mu / self.zone_angle * np.pi / 2), 0.0)
        return A * waters_radial(D, self.rs, self.rf)

    def displacement(self, points, contraction: float = 1.0) -> np.ndarray:
        """Displacement (N,3) of ``points`` for a contraction of ``contraction`` mesh units."""
        p = np.asarray(points, np.float64)
        d = self.bone - p
        D = np.linalg.norm(d, axis=-1, keepdims=True)
        u = np.where(D > 0, d / np.where(D > 0, D, 1.0), 0.0)
        return contraction * self.factors(p)[:, None] * u

"""RBF systems in float64: build, solve (with a diagnosis when singular), evaluate in chunks.

The interpolant through centres ``c_i`` is ``f(x) = sum_i lam_i phi(|x - c_i|) + p(x)`` with an
affine (degree 1), constant (0) or no (-1) polynomial ``p`` and the usual side conditions. Since
``f`` is linear in the data, :meth:`RBFSystem.operator` returns the dense matrix ``W`` with
``f(Y) = W @ d`` for any data ``d`` at the centres.

Coordinates are normalised for conditioning (shifted to the centres' mean, scaled by their
largest half-extent); see :mod:`jaxface.kernels` for how distances are scaled.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .errors import JaxfaceError, SingularSystemError
from .kernels import Kernel, get_kernel


def n_poly(degree: int) -> int:
    return {-1: 0, 0: 1, 1: 4}[degree]


def poly_matrix(xn: np.ndarray, degree: int, xp=np):
    """Polynomial block for normalised points ``xn`` (N,3): [1] or [1, x, y, z]."""
    if degree < 0:
        return xp.zeros(xn.shape[:-1] + (0,), xn.dtype)
    one = xp.ones(xn.shape[:-1] + (1,), xn.dtype)
    if degree == 0:
        return one
    return xp.concatenate([one, xn], axis=-1)


def _check_points(x, what: str) -> np.ndarray:
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise JaxfaceError(f"{what}: expected an (N, 3) array of points, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise JaxfaceError(f"{what}: expected finite coordinates, got NaN or inf")
    return x


@dataclass(frozen=True, eq=False)
class RBFSystem:
    """A factored RBF system on fixed centres (everything float64)."""

    centers: np.ndarray  # (M,3) raw coordinates
    shift: np.ndarray  # (3,)
    scale: float
    kernel: Kernel
    epsilon: float | None
    degree: int
    smoothing: np.ndarray  # (M,)
    lu: tuple
    cond: float

    @property
    def n_centers(self) -> int:
        return self.centers.shape[0]

    @property
    def kscale(self) -> float:
        """Factor from normalised distance to the kernel's argument."""
        return self.epsilon * self.scale if self.kernel.needs_epsilon else 1.0

    def normalize(self, x):
        return (np.asarray(x, np.float64) - self.shift) / self.scale

    def kernel_matrix(self, x: np.ndarray, y: np.ndarray | None = None) -> np.ndarray:
        """phi(|x_i - y_j|) for raw points ``x`` (N,3), ``y`` (default: the centres)."""
        xn = self.normalize(x)
        yn = self.normalize(self.centers if y is None else y)
        r = np.sqrt(((xn[:, None, :] - yn[None, :, :]) ** 2).sum(-1))
        return self.kernel(r * self.kscale, np)

    def system_matrix(self) -> np.ndarray:
        M, P = self.n_centers, n_poly(self.degree)
        A = np.zeros((M + P, M + P))
        A[:M, :M] = self.kernel_matrix(self.centers) + np.diag(self.smoothing)
        Pm = poly_matrix(self.normalize(self.centers), self.degree)
        A[:M, M:] = Pm
        A[M:, :M] = Pm.T
        return A

    def solve(self, values: np.ndarray) -> np.ndarray:
        """Coefficients (M+P, d) for data ``values`` (M, d) at the centres."""
        v = np.asarray(values, np.float64)
        rhs = np.zeros((self.n_centers + n_poly(self.degree),) + v.shape[1:])
        rhs[: self.n_centers] = v
        return sla.lu_solve(self.lu, rhs)

    def basis(self, points: np.ndarray) -> np.ndarray:
        """[phi(|y - c|), p(y)] for raw points (N,3): shape (N, M+P)."""
        return np.concatenate(
            [self.kernel_matrix(points), poly_matrix(self.normalize(points), self.degree)], axis=1
        )

    def evaluate(self, points, coeffs, chunk_bytes: int = 64 << 20) -> np.ndarray:
        points = _check_points(points, "points")
        out = np.empty((points.shape[0],) + coeffs.shape[1:])
        step = max(1, chunk_bytes // (32 * (self.n_centers + 4)))
        for i in range(0, points.shape[0], step):
            out[i : i + step] = self.basis(points[i : i + step]) @ coeffs
        return out

    def operator(self, points, chunk_bytes: int = 64 << 20) -> np.ndarray:
        """Dense (N, M) matrix W with f(points) = W @ d for data d (M, ...) at the centres."""
        M = self.n_centers
        S = self.solve(np.eye(M))  # (M+P, M)
        return self.evaluate(points, S, chunk_bytes)


def build_rbf(
    centers,
    kernel: str | Kernel = "linear",
    *,
    epsilon: float | None = None,
    smoothing: float | np.ndarray = 0.0,
    degree: int = 1,
    labels=None,
    what: str = "rbf",
) -> RBFSystem:
    """Build and factor an RBF system on ``centers`` (M,3), in float64.

    Raises :class:`SingularSystemError` with a diagnosis when the system cannot be solved:
    duplicate centres, too few or coplanar centres for the polynomial term, or a numerically
    singular kernel matrix.
    """
    c = _check_points(centers, f"{what}: centers")
    k = get_kernel(kernel)
    M = c.shape[0]
    labels = list(labels) if labels is not None else [f"#{i}" for i in range(M)]
    if degree not in (-1, 0, 1):
        raise JaxfaceError(f"{what}: degree must be -1, 0 or 1, got {degree!r}")
    if degree < k.min_degree:
        raise JaxfaceError(
            f"{what}: kernel {k.name!r} needs a polynomial of degree >= {k.min_degree}, "
            f"got degree={degree}"
        )
    if k.needs_epsilon:
        if epsilon is None:
            raise JaxfaceError(
                f"{what}: kernel {k.name!r} needs a shape parameter epsilon "
                "(1/length in mesh units), got None"
            )
        if not np.isfinite(epsilon) or epsilon <= 0:
            raise JaxfaceError(f"{what}: epsilon must be a positive number, got {epsilon!r}")
        epsilon = float(epsilon)
    else:
        epsilon = None
    sm = np.broadcast_to(np.asarray(smoothing, np.float64), (M,)).copy()
    if np.any(~np.isfinite(sm)) or np.any(sm < 0):
        raise JaxfaceError(f"{what}: smoothing must be >= 0, got {smoothing!r}")
    P = n_poly(degree)
    if M < max(P, 1):
        raise SingularSystemError(
            f"{what}: {M} control point(s) cannot determine a degree-{degree} polynomial term "
            f"({P} unknowns); need at least {P} points not in a common plane"
        )
    shift = c.mean(axis=0)
    scale = float(np.abs(c - shift).max())
    if scale == 0.0:
        raise SingularSystemError(f"{what}: all {M} control points coincide")
    cn = (c - shift) / scale
    # duplicates
    d2 = ((cn[:, None, :] - cn[None, :, :]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    i, j = np.unravel_index(np.argmin(d2), d2.shape)
    if np.sqrt(d2[i, j]) < 1e-9 and not np.all(sm > 0):
        raise SingularSystemError(
            f"{what}: control points {labels[min(i, j)]!r} and {labels[max(i, j)]!r} coincide "
            "(duplicate positions make the RBF system singular)"
        )
    if degree >= 1:
        sv = np.linalg.svd(cn - cn.mean(0), compute_uv=False)
        rank = int((sv > 1e-8 * max(sv[0], 1e-300)).sum())
        if rank < 3:
            shape = {0: "a single point", 1: "a line", 2: "a plane"}[rank]
            raise SingularSystemError(
                f"{what}: the affine term needs at least 4 control points not in a common plane; "
                f"these {M} points lie on {shape} (rank of the polynomial part is {rank + 1} < 4). "
                "Add markers off that plane or use degree=0."
            )
    sys0 = RBFSystem(c, shift, scale, k, epsilon, degree, sm, (None, None), np.nan)
    A = sys0.system_matrix()
    try:
        lu = sla.lu_factor(A, check_finite=True)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise SingularSystemError(f"{what}: the RBF system could not be factored ({exc})") from None
    cond = float(np.linalg.cond(A))
    if not np.isfinite(cond) or cond > 1e15:
        raise SingularSystemError(
            f"{what}: the {k.name} RBF system is numerically singular (condition number "
            f"{cond:.3g}); for shape kernels try a larger epsilon, or add smoothing"
        )
    if cond > 1e11:
        warnings.warn(
            f"{what}: the {k.name} RBF system is ill-conditioned (condition {cond:.3g})",
            stacklevel=2,
        )
    return RBFSystem(c, shift, scale, k, epsilon, degree, sm, lu, cond)


def rbf_operator(centers, points, kernel="linear", **kw) -> np.ndarray:
    """One-off: the dense (N, M) operator from data at ``centers`` to values at ``points``."""
    return build_rbf(centers, kernel, **kw).operator(points)

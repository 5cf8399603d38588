"""RBF systems in float64: build, solve (with a diagnosis when singular), evaluate in chunks.

The interpolant through centres ``c_i`` is ``f(x) = sum_i lam_i phi(|x - c_i|) + p(x)`` with an
affine (degree 1), constant (0) or no (-1) polynomial ``p`` and the usual side conditions. Since
``f`` is linear in the data, :meth:`RBFSystem.operator` returns the dense matrix ``W`` with
``f(Y) = W @ d`` for any data ``d`` at the centres.

Coordinates are normalised (shifted to the centres' mean, scaled by their radius about it,
:func:`spread`, which rotation does not change); see :mod:`jaxface.deform.kernels` for how distances
and smoothing are scaled and how they compare with ``scipy.interpolate.RBFInterpolator``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import JaxfaceError, SingularSystemError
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
    x = np.asarray(x)
    if np.iscomplexobj(x):
        raise JaxfaceError(f"{what}: expected real coordinates, got complex values")
    if x.dtype.kind not in "biuf":
        raise JaxfaceError(f"{what}: expected an (N, 3) array of numbers, got dtype {x.dtype}")
    x = x.astype(np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise JaxfaceError(f"{what}: expected an (N, 3) array of points, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise JaxfaceError(f"{what}: expected finite coordinates, got NaN or inf")
    return x


def spread(points: np.ndarray) -> float:
    """The centres' radius about their centroid: the length that normalises distances (the
    same under rotation and translation, proportional under uniform scaling)."""
    c = np.asarray(points, np.float64)
    return float(np.sqrt(((c - c.mean(axis=0)) ** 2).sum(axis=1)).max()) if len(c) else 0.0


#: condition number (of the equilibrated system) above which a system is called singular, and
#: above which a warning is given
SINGULAR_COND = 1e15
WARN_COND = 1e11


@dataclass(frozen=True, eq=False)
class RBFSystem:
    """A factored RBF system on fixed centres (everything float64).

    The system ``[[K + S, P], [P^T, 0]]`` is equilibrated (the kernel block divided by its
    largest entry, the polynomial block left as it is: ``d`` holds the symmetric scaling) and
    factored by what it is: Cholesky when it is positive definite (a positive definite kernel
    without polynomial), else the symmetric indefinite Bunch-Kaufman factorisation."""

    centers: np.ndarray  # (M,3) raw coordinates
    shift: np.ndarray  # (3,)
    scale: float
    kernel: Kernel
    epsilon: float | None
    degree: int
    smoothing: np.ndarray  # (M,)
    factor: tuple  # ("cholesky", c_and_lower) | ("bunch-kaufman", lu, ipiv)
    sigma: float  # the kernel block's largest entry: the equilibration
    cond: float  # of the equilibrated system

    @property
    def n_centers(self) -> int:
        return self.centers.shape[0]

    @property
    def kscale(self) -> float:
        """Factor from normalised distance to the kernel's argument."""
        return self.epsilon * self.scale if self.kernel.needs_epsilon else 1.0

    @property
    def scipy_smoothing(self) -> np.ndarray:
        """The ``smoothing`` that gives this fit in ``scipy.interpolate.RBFInterpolator``
        (which adds it to the kernel matrix of raw distances): ``smoothing * scale**k`` for the
        polyharmonic kernels, ``smoothing`` for the shape kernels (see
        :mod:`jaxface.deform.kernels`)."""
        k = self.kernel.order
        return self.smoothing * (self.scale ** k if k is not None else 1.0)

    def normalize(self, x):
        return (np.asarray(x, np.float64) - self.shift) / self.scale

    def kernel_matrix(self, x: np.ndarray, y: np.ndarray | None = None) -> np.ndarray:
        """phi(|x_i - y_j|) for raw points ``x`` (N,3), ``y`` (default: the centres)."""
        xn = self.normalize(x)
        yn = self.normalize(self.centers if y is None else y)
        # per axis, summed in the order of .sum(-1): the same numbers without an (N, M, 3)
        r2 = (xn[:, None, 0] - yn[None, :, 0]) ** 2
        for k in range(1, xn.shape[1]):
            r2 += (xn[:, None, k] - yn[None, :, k]) ** 2
        return self.kernel(np.sqrt(r2, out=r2) * self.kscale, np)

    def system_matrix(self) -> np.ndarray:
        M, P = self.n_centers, n_poly(self.degree)
        A = np.zeros((M + P, M + P))
        A[:M, :M] = self.kernel_matrix(self.centers) + np.diag(self.smoothing)
        Pm = poly_matrix(self.normalize(self.centers), self.degree)
        A[:M, M:] = Pm
        A[M:, :M] = Pm.T
        return A

    @property
    def d(self) -> np.ndarray:
        """(M+P,) the symmetric equilibration: 1/sqrt(sigma) on the kernel rows, sqrt(sigma)
        on the polynomial rows."""
        M = self.n_centers
        d = np.full(M + n_poly(self.degree), np.sqrt(self.sigma))
        d[:M] = 1.0 / d[:M]
        return d

    def _solve(self, rhs: np.ndarray) -> np.ndarray:
        d = self.d[:, None]
        b = d * rhs
        if self.factor[0] == "cholesky":
            x = sla.cho_solve(self.factor[1], b)
        else:
            x, info = sla.lapack.dsytrs(self.factor[1], self.factor[2], b)
            if info != 0:  # pragma: no cover - only for invalid arguments
                raise SingularSystemError(f"rbf: the solve failed (LAPACK dsytrs info {info})")
        return d * x

    def solve(self, values) -> np.ndarray:
        """Coefficients (M+P, ...) for data ``values`` (M, ...) at the centres: any trailing
        shape; complex data is solved by parts."""
        v = np.asarray(values)
        M = self.n_centers
        if v.dtype.kind not in "biufc":
            raise JaxfaceError(f"values: expected numbers at the {M} centres, got dtype "
                               f"{v.dtype}")
        if v.ndim == 0 or v.shape[0] != M:
            raise JaxfaceError(f"values: expected data at the {M} centres, shape ({M}, ...), "
                               f"got shape {v.shape}")
        if np.iscomplexobj(v):
            return self.solve(v.real) + 1j * self.solve(v.imag)
        trailing = v.shape[1:]
        rhs = np.zeros((M + n_poly(self.degree), int(np.prod(trailing, dtype=np.int64))))
        rhs[:M] = v.reshape(M, -1)
        return self._solve(rhs).reshape((rhs.shape[0],) + trailing)

    def basis(self, points: np.ndarray) -> np.ndarray:
        """[phi(|y - c|), p(y)] for raw points (N,3): shape (N, M+P)."""
        return np.concatenate(
            [self.kernel_matrix(points), poly_matrix(self.normalize(points), self.degree)], axis=1
        )

    def evaluate(self, points, coeffs, chunk_bytes: int = 64 << 20) -> np.ndarray:
        """The interpolant with ``coeffs`` (M+P, ...) (from :meth:`solve`) at ``points``
        (N, 3): shape (N, ...)."""
        points = _check_points(points, "points")
        coeffs = np.asarray(coeffs)
        n = self.n_centers + n_poly(self.degree)
        if coeffs.ndim == 0 or coeffs.shape[0] != n:
            raise JaxfaceError(f"coeffs: expected shape ({n}, ...) from solve(), got "
                               f"{coeffs.shape}")
        trailing = coeffs.shape[1:]
        flat = coeffs.reshape(n, -1)
        out = np.empty((points.shape[0], flat.shape[1]), np.result_type(flat, np.float64))
        step = max(1, chunk_bytes // (32 * (self.n_centers + 4)))
        for i in range(0, points.shape[0], step):
            out[i : i + step] = self.basis(points[i : i + step]) @ flat
        return out.reshape((points.shape[0],) + trailing)

    def operator(self, points, chunk_bytes: int = 64 << 20) -> np.ndarray:
        """Dense (N, M) matrix W with f(points) = W @ d for data d (M, ...) at the centres."""
        M = self.n_centers
        S = self.solve(np.eye(M))  # (M+P, M)
        return self.evaluate(points, S, chunk_bytes)


def _smoothing(smoothing, M: int, what: str) -> np.ndarray:
    sm = np.asarray(smoothing)
    if np.iscomplexobj(sm) or sm.dtype.kind not in "biuf":
        raise JaxfaceError(f"{what}: smoothing must be real numbers >= 0, got {smoothing!r}")
    if sm.ndim == 0:
        sm = np.full(M, float(sm))
    elif sm.shape != (M,):
        raise JaxfaceError(f"{what}: smoothing must be a number or one per control point, "
                           f"shape ({M},), got shape {sm.shape}")
    sm = sm.astype(np.float64)
    if np.any(~np.isfinite(sm)) or np.any(sm < 0):
        raise JaxfaceError(f"{what}: smoothing must be finite and >= 0, got {smoothing!r}")
    return sm


def build_rbf(
    centers,
    kernel: str | Kernel = "linear",
    *,
    epsilon: float | None = None,
    smoothing: float | np.ndarray = 0.0,
    degree: int = 1,
    labels=None,
    what: str = "rbf",
    shift=None,
    scale: float | None = None,
) -> RBFSystem:
    """Build and factor an RBF system on ``centers`` (M,3), in float64.

    ``smoothing``: a number or one per centre, relative to the kernel on distances divided by
    the centres' :func:`spread` (see :mod:`jaxface.deform.kernels`; as smoothing grows the fit tends
    to the least-squares polynomial). ``shift``, ``scale``: pin the normalisation (e.g. to a
    full rig's, for a fit on a subset of its markers that means the same smoothing).

    Raises :class:`SingularSystemError` with a diagnosis when the system cannot be solved:
    duplicate centres that are not smoothed, too few or coplanar centres for the polynomial
    term, or a numerically singular system.
    """
    c = _check_points(centers, f"{what}: centers")
    k = get_kernel(kernel)
    M = c.shape[0]
    labels = list(labels) if labels is not None else [f"#{i}" for i in range(M)]
    if isinstance(degree, bool) or degree not in (-1, 0, 1):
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
        if isinstance(epsilon, bool) or not isinstance(epsilon, int | float | np.number) \
                or not np.isfinite(epsilon) or epsilon <= 0:
            raise JaxfaceError(f"{what}: epsilon must be a positive number, got {epsilon!r}")
        epsilon = float(epsilon)
    else:
        epsilon = None
    if M == 0:
        raise SingularSystemError(f"{what}: expected at least one control point, got 0")
    sm = _smoothing(smoothing, M, what)
    P = n_poly(degree)
    if M < P:
        raise SingularSystemError(
            f"{what}: {M} control point(s) cannot determine a degree-{degree} polynomial term "
            f"({P} unknowns); need at least {P} points not in a common plane, or degree=0"
        )
    shift = c.mean(axis=0) if shift is None else np.asarray(shift, np.float64).reshape(3)
    if scale is None:
        scale = spread(c) or 1.0  # one point (or all in one place): any length will do
    scale = float(scale)
    if not (np.isfinite(scale) and scale > 0):
        raise JaxfaceError(f"{what}: scale must be a length > 0, got {scale!r}")
    cn = (c - shift) / scale
    # duplicates: singular unless at least one of the pair is smoothed
    if M > 1:
        d2 = ((cn[:, None, :] - cn[None, :, :]) ** 2).sum(-1)
        ii, jj = np.nonzero(np.triu(d2 < 1e-18, 1))
        bad = [(i, j) for i, j in zip(ii, jj, strict=True) if sm[i] == 0 and sm[j] == 0]
        if bad:
            i, j = bad[0]
            raise SingularSystemError(
                f"{what}: control points {labels[i]!r} and {labels[j]!r} coincide "
                "(duplicate positions make the RBF system singular unless smoothing > 0 on "
                "one of them)"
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
    sys0 = RBFSystem(c, shift, scale, k, epsilon, degree, sm, ("none",), 1.0, np.nan)
    A = sys0.system_matrix()
    # equilibrate: a large smoothing (the least-squares limit) makes the kernel block dwarf the
    # polynomial block; the scaled system is well conditioned and gives the same solution
    sigma = float(np.abs(A[:M, :M]).max()) or 1.0
    sys0 = RBFSystem(c, shift, scale, k, epsilon, degree, sm, ("none",), sigma, np.nan)
    d = sys0.d
    As = A * d[:, None] * d[None, :]
    if not np.all(np.isfinite(As)):
        raise SingularSystemError(f"{what}: the RBF system holds values that are not finite")
    factor = None
    if P == 0 and k.min_degree < 0:  # positive definite kernel (+ smoothing >= 0)
        try:
            factor = ("cholesky", sla.cho_factor(As, lower=True, check_finite=False))
        except np.linalg.LinAlgError:
            factor = None  # numerically indefinite: factor it as such
    if factor is None:
        lu, ipiv, info = sla.lapack.dsytrf(As, lower=0)
        if info > 0:
            raise SingularSystemError(
                f"{what}: the {k.name} RBF system is singular (a zero pivot in its "
                "factorisation); for shape kernels try a larger epsilon, or smooth the "
                "duplicated control points")
        factor = ("bunch-kaufman", lu, ipiv)
    cond = float(np.linalg.cond(As))
    if not np.isfinite(cond) or cond > SINGULAR_COND:
        raise SingularSystemError(
            f"{what}: the {k.name} RBF system is numerically singular (condition number "
            f"{cond:.3g}); for shape kernels try a larger epsilon, or add a little smoothing"
        )
    if cond > WARN_COND:
        warnings.warn(
            f"{what}: the {k.name} RBF system is ill-conditioned (condition {cond:.3g}); "
            "results may carry rounding error",
            stacklevel=2,
        )
    return RBFSystem(c, shift, scale, k, epsilon, degree, sm, factor, sigma, cond)


def rbf_operator(centers, points, kernel="linear", **kw) -> np.ndarray:
    """One-off: the dense (N, M) operator from data at ``centers`` to values at ``points``."""
    return build_rbf(centers, kernel, **kw).operator(points)

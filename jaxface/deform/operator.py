"""The operator: everything built once per mesh + rig + method, in float64 (numpy/scipy).

:func:`build_operator` resolves the rig on the mesh, builds the control points, the one-ring
adjacency, the deformation RBF system and the method's folded (V, M) operator ``W`` (from the
on-disk cache when one is given), and returns a frozen :class:`Operator`: a plain value with no
device or threading state, which the engines copy to the device and every take shares.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import JaxfaceError
from ..face.mesh import Mesh
from ..face.rig import Rig
from ..registry import DEFAULT_METHOD, far_field_default
from .farfield import check_far_mm, plan
from .kernels import get_kernel
from .methods import BuildContext, MethodOperator, build_method
from .rbf import RBFSystem, build_rbf, poly_matrix


@dataclass(frozen=True, eq=False)
class Operator:
    """The float64 precomputation of a reconstruction (shared by every take)."""

    mesh: Mesh
    rig: Rig  # resolved on the mesh
    method: str
    kernel: str
    params: dict  # every build and per-take parameter, as stored in result files
    control_points: np.ndarray  # (M, 3)
    adjacency: object  # one-ring CSR
    rbf: RBFSystem  # the deformation RBF on the control points
    W: np.ndarray  # (V, M) folded operator
    W0: np.ndarray  # (V, M) calibration operator (W itself for most methods)
    Wc: np.ndarray | None  # base = X + Wc (g(A_0) - C); None: the base is the rest mesh
    info: dict  # the method's build report
    sparse: dict | None  # a sparse per-frame operator (onering "sparse" apply), else None
    fill_K: np.ndarray  # (M, M) deformation kernel matrix (+ smoothing), equilibrated, for the fill
    fill_P: np.ndarray  # (M, n_poly) its polynomial block
    cross_map: bool
    cross_kernel: str
    cross_epsilon: float | None
    cross_smoothing: float
    calibrate: bool
    build_seconds: float
    cache_key: str | None = None
    cache_hit: bool = False
    options: dict = field(default_factory=dict)  # the method's own options

    @property
    def n_vertices(self) -> int:
        return self.mesh.n_vertices

    @property
    def n_markers(self) -> int:
        return self.rig.n_markers


def build_operator(mesh: Mesh, rig: Rig, method: str = DEFAULT_METHOD, kernel: str = "linear", *,
                   epsilon: float | None = None, smoothing: float = 0.0, degree: int = 1,
                   cross_map: bool = True, cross_kernel: str | None = None,
                   cross_epsilon: float | None = None, cross_smoothing: float = 0.0,
                   neutral_frame: int = 0, calibrate: bool = True,
                   far_field_mm: float | str | None = "auto",
                   cache_dir: str | os.PathLike | None = None, **method_options) -> Operator:
    """Check the arguments and build the :class:`Operator` (see :class:`Reconstructor` for
    their meaning)."""
    if not isinstance(mesh, Mesh):
        raise JaxfaceError(f"mesh: expected a jaxface.Mesh, got {type(mesh).__name__}")
    if not isinstance(rig, Rig):
        raise JaxfaceError(f"rig: expected a jaxface.Rig, got {type(rig).__name__}")
    if not isinstance(neutral_frame, int | np.integer) or neutral_frame < 0:
        raise JaxfaceError(f"neutral_frame: expected an int >= 0, got {neutral_frame!r}")
    if isinstance(far_field_mm, str):
        if far_field_mm != "auto":
            raise JaxfaceError(f"far_field_mm: expected a positive distance in mm, 'auto' or "
                               f"None (no hold), got {far_field_mm!r}")
        far_field_mm = far_field_default(method)
    far_field_mm = check_far_mm(far_field_mm)
    t0 = time.perf_counter()
    rig = rig.resolve(mesh.faces)
    rig.check_mesh(mesh.n_vertices)
    kernel = get_kernel(kernel).name
    # the cross map defaults to the robust linear kernel whatever the deformation kernel:
    # an interpolating shape kernel fitted to noisy neutral markers amplifies the noise
    cross_kernel = get_kernel(cross_kernel or "linear").name
    cross_map = bool(cross_map)
    params = dict(epsilon=epsilon, smoothing=smoothing, degree=degree, cross_map=cross_map,
                  cross_kernel=cross_kernel, cross_epsilon=cross_epsilon,
                  cross_smoothing=float(cross_smoothing), neutral_frame=int(neutral_frame),
                  calibrate=bool(calibrate),
                  far_field_mm=far_field_mm,
                  **method_options)
    control_points = rig.control_points(mesh.vertices)
    adjacency = mesh.adjacency  # one-ring CSR, built once (used by the methods)
    rbf = build_rbf(control_points, kernel, epsilon=epsilon, smoothing=smoothing,
                    degree=degree, labels=rig.marker_names, what="deformation RBF")
    if cross_map and get_kernel(cross_kernel).needs_epsilon and cross_epsilon is None:
        raise JaxfaceError(f"cross_epsilon: kernel {cross_kernel!r} needs a shape parameter")
    far = plan(mesh, rig, control_points, far_field_mm)
    ctx = BuildContext(mesh, rig, control_points, rbf, kernel,
                       dict(epsilon=epsilon, smoothing=smoothing, degree=degree), far)
    key, hit, op = None, False, None
    if cache_dir is not None:
        key = operator_key(mesh, rig, method, kernel, epsilon, smoothing, degree,
                           {**method_options, "far_field_mm": far.far_mm})
        op = load_cached(cache_dir, key)
        hit = op is not None
    if op is None:
        op = build_method(method, ctx, **method_options)
        if op.W.shape == (mesh.n_vertices, rig.n_markers) and "far_field" not in op.info:
            op = _far_field(op, far)
        else:
            op = MethodOperator(op.W, op.W0, {**op.info, **far.report()}, op.sparse)
        if cache_dir is not None:
            save_cached(cache_dir, key, op)
    if op.W.shape != (mesh.n_vertices, rig.n_markers):
        raise AssertionError(f"method {method!r} built W of shape {op.W.shape}")
    W0 = op.W if op.W0 is None else op.W0
    # the neutral-frame calibration of every take's base mesh: X + Wc (g(A_0) - C) (None
    # for the usual W0 == W with calibration: the base is then the rest mesh)
    Wc = None if (calibrate and op.W0 is None) else (op.W - W0 if calibrate else op.W)
    # the gap fill's kernel block, equilibrated like the factored system (divided by its
    # largest entry): the same fill, and a float32 solve that stays accurate for any smoothing
    K = (rbf.kernel_matrix(control_points) + np.diag(rbf.smoothing)) / rbf.sigma
    Pm = poly_matrix(rbf.normalize(control_points), rbf.degree)
    return Operator(
        mesh=mesh, rig=rig, method=method, kernel=kernel, params=params,
        control_points=control_points, adjacency=adjacency, rbf=rbf, W=op.W, W0=W0, Wc=Wc,
        info=op.info, sparse=op.sparse, fill_K=K, fill_P=Pm, cross_map=cross_map,
        cross_kernel=cross_kernel, cross_epsilon=cross_epsilon,
        cross_smoothing=float(cross_smoothing), calibrate=bool(calibrate),
        build_seconds=time.perf_counter() - t0, cache_key=key, cache_hit=hit,
        options=dict(method_options))


def _far_field(op: MethodOperator, far) -> MethodOperator:
    """An interpolating method's operator with the far field: rows faded with distance from
    the markers, held and rigid rows prescribed (the calibration operator alike)."""
    import dataclasses

    if op.sparse is not None:  # pragma: no cover - such a method applies it itself (onering)
        raise AssertionError("a method with a sparse per-frame operator applies the far field")
    return dataclasses.replace(
        op, W=far.apply(op.W), W0=None if op.W0 is None else far.apply(op.W0),
        info={**op.info, "far_field": "faded", **far.report()})


# ------------------------------------------------------------------ the on-disk cache


#: the RBF numerics' revision: operators cached under another are rebuilt (2: distances and
#: smoothing normalised by the rotation-invariant spread, equilibrated symmetric factorisation)
NUMERICS = 2


def operator_key(mesh, rig, method, kernel, epsilon, smoothing, degree, options) -> str:
    """sha256 of everything the operator depends on (mesh, rig, method and its parameters)."""
    import hashlib

    from .. import __version__

    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, np.int64).tobytes())
    h.update(json.dumps(rig.to_dict(), sort_keys=True, default=str).encode())
    h.update(json.dumps([method, kernel, epsilon, smoothing, degree, options, __version__,
                         NUMERICS], sort_keys=True, default=str).encode())
    return h.hexdigest()


def load_cached(cache_dir, key) -> MethodOperator | None:
    """The cached method operator for ``key``, or None (absent or damaged: rebuilt)."""
    p = os.path.join(os.fspath(cache_dir), f"operator-{key[:32]}.npz")
    if not os.path.exists(p):
        return None
    try:
        with np.load(p, allow_pickle=False) as d:
            if str(d["key"]) != key:
                return None
            W0 = d["W0"] if "W0" in d.files else None
            return MethodOperator(d["W"], W0, json.loads(str(d["info"])))
    except (OSError, ValueError, KeyError):
        return None


def save_cached(cache_dir, key, op) -> None:
    """Write a method operator to the cache (atomically: a temporary file renamed)."""
    import tempfile

    d = os.fspath(cache_dir)
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".operator-", suffix=".npz", dir=d)
    os.close(fd)
    arrays = {"W": op.W, "key": np.array(key), "info": np.array(json.dumps(op.info,
                                                                          default=str))}
    if op.W0 is not None:
        arrays["W0"] = op.W0
    np.savez(tmp, **arrays)
    os.replace(tmp, os.path.join(d, f"operator-{key[:32]}.npz"))

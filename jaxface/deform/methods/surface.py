"""``method="surface"``: topology-aware interpolation over the mesh surface (beyond the paper).

The vertex motion ``u`` minimises the discrete energy ``u^T Q u`` subject to ``B u = d`` at the
control points, with the thin-plate-in-tension energy (default)

    Q = L M^-1 L + L / ell^2                      (ell = tension_mm, in mesh units)

a biharmonic (thin plate) energy plus a harmonic (membrane) term: below the tension length
``ell`` the interpolant behaves like a membrane, above it like a plate (the surface analogue of
splines in tension; ``tension_mm=None`` is the pure biharmonic energy). The legacy form
``Q = alpha L M^-1 L + (1 - alpha) L`` is available with ``alpha`` (it depends on the mesh units).

``L`` the cotangent Laplacian of the intrinsic Delaunay triangulation (``robust-laplacian``; quads
are triangulated for the operator only) and ``M`` the lumped mass, with natural boundary
conditions at every border (mouth slit, eye holes, outer border). ``B`` holds one row per marker
(a vertex, or barycentric weights on a face), so barycentric control points are exact linear
constraints. The KKT system is factored once (scipy SuperLU) and solved for all M columns at once:
a dense (V, M) operator, so a take is the same single GEMM as plain RBF.

Because the interpolation runs over the surface, the upper and lower lips, separated by the
mouth slit, are far apart, unlike in Euclidean RBF. The far field (:mod:`jaxface.deform.farfield`)
enters as constraints: vertices beyond ``far_field_mm`` from every marker, connected pieces
without control points and the rig's ``pinned`` vertices hold still, and the rig's ``rigid``
parts follow their markers' affine motion.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ...errors import JaxfaceError, SingularSystemError
from . import BuildContext, MethodOperator, register


def laplacian(mesh):
    """(L, M): robust cotangent Laplacian (PSD) and lumped mass of the triangulated mesh."""
    import robust_laplacian

    used = mesh.referenced()
    L, Mm = robust_laplacian.mesh_laplacian(np.asarray(mesh.vertices, np.float64),
                                            np.asarray(mesh.triangles, np.int64))
    L, Mm = sp.csr_matrix(L), sp.csr_matrix(Mm)
    m = Mm.diagonal().copy()
    m[~used] = 1.0  # isolated vertices: give them unit mass (they are pinned anyway)
    return L, sp.diags(m)


def constraint_matrix(rig, n_vertices) -> sp.csr_matrix:
    rows = np.repeat(np.arange(rig.n_markers), rig.marker_vertices.shape[1])
    B = sp.csr_matrix((rig.marker_weights.ravel(), (rows, rig.marker_vertices.ravel())),
                      shape=(rig.n_markers, n_vertices))
    B.eliminate_zeros()
    return B


def biharmonic_embedding(mesh, k: int = 300):
    """Embedding E (V, k) with |E_x - E_y| the biharmonic distance (Lipman, Rustamov and
    Funkhouser 2010): phi_i / lambda_i from the k smallest non-zero eigenpairs of
    L phi = lambda M phi."""
    L, Mm = laplacian(mesh)
    k = int(min(k, mesh.n_vertices - 2))
    ev, ph = spla.eigsh(L.tocsc(), k=k + 1, M=Mm.tocsc(), sigma=-1e-6, which="LM")
    keep = ev > 1e-8 * ev.max()
    return ph[:, keep] / ev[keep]


def bdist_operator(ctx: BuildContext, eigenpairs: int = 300) -> np.ndarray:
    """RBF (phi = -r) on biharmonic distance, with an affine term in Euclidean coordinates."""
    from scipy.spatial.distance import cdist

    X = ctx.mesh.vertices
    rig = ctx.rig
    E = biharmonic_embedding(ctx.mesh, eigenpairs)
    EC = np.einsum("mk,mkd->md", rig.marker_weights, E[rig.marker_vertices])
    C = ctx.control_points
    dE, dX = cdist(EC, EC), cdist(C, C)
    m = dE > 0
    s = float(np.median(dX[m] / dE[m]))  # keep distances in mesh units
    M = C.shape[0]
    shift = C.mean(0)
    sc = float(np.abs(C - shift).max())
    P = np.concatenate([np.ones((M, 1)), (C - shift) / sc], 1)
    A = np.zeros((M + 4, M + 4))
    A[:M, :M] = -dE * s / sc
    A[:M, M:] = P
    A[M:, :M] = P.T
    if np.linalg.cond(A) > 1e14:
        raise SingularSystemError("method 'surface' (bdist): the RBF system on biharmonic "
                                  "distance is singular (duplicate or coplanar markers?)")
    S = np.linalg.solve(A, np.vstack([np.eye(M), np.zeros((4, M))]))
    W = np.empty((X.shape[0], M))
    for i in range(0, X.shape[0], 4096):
        Kx = -cdist(E[i : i + 4096], EC) * s / sc
        Px = np.concatenate([np.ones((Kx.shape[0], 1)), (X[i : i + 4096] - shift) / sc], 1)
        W[i : i + 4096] = np.concatenate([Kx, Px], 1) @ S
    return W


def constrained_minimiser(Q, B, n_markers: int, fixed=None, targets=None) -> np.ndarray:
    """The (n, n_markers) operator taking marker values d to the minimiser u of ``u^T Q u``
    subject to ``B u = [d, 0]`` (the first ``n_markers`` rows of ``B`` are the markers, any
    others hold their combination of unknowns at zero) and ``u[fixed] = targets d``
    (``targets`` (len(fixed), n_markers), zero when None). The fixed unknowns are
    eliminated, so one sparse KKT factorisation of the free part is solved for every marker
    column at once. ``u`` may carry auxiliary unknowns after the vertex values; the caller
    keeps the rows it needs."""
    n = Q.shape[0]
    fixed = np.zeros(0, np.int64) if fixed is None else np.asarray(fixed, np.int64)
    T = np.zeros((fixed.size, n_markers)) if targets is None else np.asarray(targets)
    keep = np.ones(n, bool)
    keep[fixed] = False
    free = np.nonzero(keep)[0]
    Q, B = sp.csr_matrix(Q), sp.csr_matrix(B)
    q = abs(Q).max()  # scale the energy so the KKT blocks are balanced
    Qr = Q[free]  # the free rows: their free block is the energy, the rest couples the fixed
    Qff = Qr[:, free]
    Bf = B[:, free]
    if abs(B[:, fixed]).sum() > 0:  # pragma: no cover - the caller refuses it
        raise JaxfaceError("method 'surface': a marker lies on a held vertex")
    K = sp.bmat([[Qff / q, Bf.T], [Bf, None]], format="csc")
    try:
        lu = spla.splu(K)
    except RuntimeError as exc:
        raise SingularSystemError(f"method 'surface': the KKT system is singular ({exc})") from None
    nf = free.size
    rhs = np.zeros((nf + Bf.shape[0], n_markers))
    rhs[nf + np.arange(n_markers), np.arange(n_markers)] = 1.0
    if fixed.size and np.any(T):
        rhs[:nf] = -(Qr[:, fixed] @ T) / q
    W = np.empty((n, n_markers))
    W[free] = lu.solve(rhs)[:nf]
    W[fixed] = T
    if not np.all(np.isfinite(W)):
        raise SingularSystemError("method 'surface': the KKT solve returned non-finite values")
    return W


#: default tension length (mm): the best on the ICT face with 68 landmarks (docs/methods.md)
TENSION_MM = 10.0


@register("surface")
def build(ctx: BuildContext, tension_mm: float | None = TENSION_MM, alpha: float | None = None,
          pin_free_components: bool = True, variant: str = "biharmonic", blend: float = 0.3,
          eigenpairs: int = 300) -> MethodOperator:
    """``variant``: ``"biharmonic"`` (the energy minimiser, default), ``"bdist"`` (RBF on
    biharmonic distance), or ``"blend"``: ``blend * energy + (1 - blend) * bdist`` (both
    interpolate the control points, so the blend does too).

    ``tension_mm``: tension length of the energy ``L M^-1 L + L / ell^2`` in mm (converted to
    the rig's units); ``None`` for the pure biharmonic energy. ``alpha`` (legacy, overrides
    ``tension_mm``): ``alpha L M^-1 L + (1 - alpha) L``."""
    if alpha is not None and not 0.0 <= float(alpha) <= 1.0:
        raise JaxfaceError(f"method 'surface': alpha must be in [0, 1], got {alpha!r}")
    if tension_mm is not None and not (np.isfinite(float(tension_mm)) and float(tension_mm) > 0):
        raise JaxfaceError(f"method 'surface': tension_mm must be a positive length in mm or "
                           f"None (pure biharmonic), got {tension_mm!r}")
    if variant not in ("biharmonic", "bdist", "blend"):
        raise JaxfaceError(f"method 'surface': variant must be biharmonic, bdist or blend, "
                           f"got {variant!r}")
    if variant == "bdist":
        return MethodOperator(bdist_operator(ctx, eigenpairs), None,
                              {"variant": "bdist", "eigenpairs": eigenpairs})
    mesh, rig = ctx.mesh, ctx.rig
    V, Mk = mesh.n_vertices, rig.n_markers
    B = constraint_matrix(rig, V)
    # duplicate control points
    C = ctx.control_points
    d2 = ((C[:, None] - C[None]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    i, j = np.unravel_index(np.argmin(d2), d2.shape)
    scale = np.ptp(mesh.vertices, axis=0).max()
    if np.sqrt(d2[i, j]) <= 1e-9 * scale:
        raise SingularSystemError(
            f"method 'surface': control points {rig.marker_names[min(i, j)]!r} and "
            f"{rig.marker_names[max(i, j)]!r} coincide (duplicate constraints are singular)"
        )
    comp = mesh.components
    per_comp = {}
    for m in range(Mk):
        c = int(comp[rig.marker_vertices[m, np.argmax(rig.marker_weights[m])]])
        per_comp.setdefault(c, []).append(rig.marker_names[m])
    for names in per_comp.values():
        if len(names) < 3:
            raise SingularSystemError(
                f"method 'surface': a connected piece of the mesh holds only {len(names)} "
                f"control point(s) ({', '.join(names)}); the surface interpolation needs at "
                "least 3 per piece (or pin the piece)"
            )
    far = ctx.far
    if not pin_free_components and "unmarked pieces" in far.parts:
        raise SingularSystemError(
            f"method 'surface': {far.parts['unmarked pieces']['pieces']} connected piece(s) "
            "hold no control point")
    L, Mm = laplacian(mesh)
    Minv = sp.diags(1.0 / Mm.diagonal())
    if alpha is not None:
        Q = float(alpha) * (L @ Minv @ L) + (1.0 - float(alpha)) * L
        energy = {"alpha": float(alpha)}
    elif tension_mm is None:
        Q = L @ Minv @ L
        energy = {"tension_mm": None}
    else:
        from ...units import scale_factor

        ell = float(tension_mm) * scale_factor("mm", rig.units)
        Q = L @ Minv @ L + L / ell**2
        energy = {"tension_mm": float(tension_mm)}
    # constraints: markers (B u = d) and the far field's fixed vertices (held: u = 0; rigid
    # parts: u = their markers' affine motion), inside the minimisation: the surface bends
    # smoothly into the still head
    W = constrained_minimiser(Q, B, Mk, far.fixed, far.targets)
    info = {**energy, "pinned": int(far.fixed.size), "variant": variant,
            "far_field": "constrained"}
    if variant == "blend":
        if not 0.0 <= float(blend) <= 1.0:
            raise JaxfaceError(f"method 'surface': blend must be in [0, 1], got {blend!r}")
        W = float(blend) * W + (1.0 - float(blend)) * far.apply(bdist_operator(ctx, eigenpairs))
        info.update(blend=float(blend), eigenpairs=eigenpairs)
    return MethodOperator(W, None, info)

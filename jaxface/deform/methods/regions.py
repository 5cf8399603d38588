"""``method="regions"``: reconstruction with model divisions (seed paper §4.2-4.3).

Each region has its own RBF operator from its driving markers to its vertices (default: the
lower lip from the lower-lip markers only, the upper face and the eyes from all markers). All are
linear, so they fold into one (V, M) operator (zero columns for markers that do not drive a
vertex's region) and the method costs the same as plain RBF. Calibration (Eq. 1) subtracts the
neutral-frame deformation of the folded operator.

``blend_width`` (mesh units, default 0 = the paper's hard borders) blends the operators across
every region border except the lip opening: inside each region, over a band of that geodesic
depth, from the upper-face operator at the border to the region's own.
"""

from __future__ import annotations

import numpy as np

from ...errors import JaxfaceError, SingularSystemError
from ...face.regions import build_regions, edge_graph, geodesic_from
from ..rbf import build_rbf
from . import BuildContext, MethodOperator, register


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def region_operator(ctx: BuildContext, region, vertices_idx) -> np.ndarray:
    """(len(vertices_idx), M) operator of one region (zero columns for non-driving markers)."""
    rig = ctx.rig
    cols = np.array([rig.marker_names.index(m) for m in region.markers])
    C = ctx.control_points[cols]
    try:
        sys_ = build_rbf(C, ctx.kernel, labels=region.markers, what=f"region {region.name!r}",
                         **ctx.rbf_options)
    except SingularSystemError as exc:
        raise SingularSystemError(
            f"{exc} (region {region.name!r} is driven by {len(cols)} marker(s))"
        ) from None
    W = np.zeros((len(vertices_idx), rig.n_markers))
    W[:, cols] = sys_.operator(ctx.mesh.vertices[vertices_idx])
    return W


@register("regions")
def build(ctx: BuildContext, regions: dict | None = None, blend_width: float = 0.0
          ) -> MethodOperator:
    if not np.isfinite(blend_width) or blend_width < 0:
        raise JaxfaceError(f"method 'regions': blend_width must be >= 0, got {blend_width!r}")
    mesh = ctx.mesh
    regs = build_regions(mesh, ctx.rig, regions)
    V = mesh.n_vertices
    upper = regs["upper_face"]
    all_v = np.arange(V)
    W_up = region_operator(ctx, upper, all_v)  # evaluated everywhere (needed in the bands)
    W = W_up.copy()
    info = {"regions": {n: {"vertices": int(r.vertices.size), "markers": len(r.markers)}
                        for n, r in regs.items()}, "blend_width": float(blend_width)}
    graph = edge_graph(mesh) if blend_width > 0 else None
    if graph is not None:
        deg = np.maximum(np.diff(graph.indptr), 1)
        mean_edge = np.asarray(graph.sum(axis=1)).ravel() / deg
    for name, r in regs.items():
        if name == "upper_face" or r.vertices.size == 0:
            continue
        if blend_width <= 0:
            W[r.vertices] = region_operator(ctx, r, r.vertices)
            continue
        # the band lies inside the region: alpha runs from 0 at the border (the upper-face
        # operator, so no step) to 1 at depth blend_width, where the region's own operator rules.
        # The lip opening is a hole with no edges across it, so the geodesic depth of lower-lip
        # vertices at the slit is measured around the mouth corners and they stay at alpha = 1.
        inside = np.zeros(V, bool)
        inside[r.vertices] = True
        lim = blend_width + mean_edge.max()
        d_in = geodesic_from(mesh, np.nonzero(~inside & mesh.referenced())[0], graph, limit=lim)
        depth = d_in[r.vertices] - 0.5 * mean_edge[r.vertices]
        alpha = _smoothstep(depth / blend_width)
        W[r.vertices] = W_up[r.vertices] + alpha[:, None] * (
            region_operator(ctx, r, r.vertices) - W_up[r.vertices])
    return MethodOperator(W, None, info)

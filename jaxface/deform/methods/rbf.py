"""``method="rbf"``: the global RBF deformation from all control points (paper §4.3.2)."""

from __future__ import annotations

from ...errors import JaxfaceError
from . import BuildContext, MethodOperator, register


@register("rbf")
def build(ctx: BuildContext, **options) -> MethodOperator:
    if options:
        raise JaxfaceError(f"method 'rbf': unknown option(s) {sorted(options)}")
    W = ctx.rbf.operator(ctx.mesh.vertices)
    return MethodOperator(W, None, {"cond": ctx.rbf.cond})

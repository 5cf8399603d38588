"""The solve stage: blendshape models, the bounded weight solve of a whole take, the dense
result gated by how well the weights meet the markers, and retargeting onto other characters.

Submodules: ``blendshapes`` (:class:`BlendshapeModel`), ``admm`` (:func:`solve_weights`, the
jitted proximal ADMM), ``solver`` (:class:`Solver`, :class:`Solution`), ``retarget``.
The names of 0.3's ``jaxface.solve`` module are re-exported here.
"""

from .._lazy import attach

_ADMM = ["SMOOTH", "SPARSITY", "RIDGE", "ITERATIONS", "TOL", "ALPHA", "RHO", "TOLERANCE",
         "solve_weights", "pad_frames"]
_SOLVER = ["GATE_MM", "Solution", "marker_basis", "shape_ranges", "parse_ranges", "Solver"]

__getattr__, __dir__, __all__ = attach(
    __name__, ["blendshapes", "admm", "solver", "retarget"],
    {**dict.fromkeys(_ADMM, "admm"), **dict.fromkeys(_SOLVER, "solver"),
     "BlendshapeModel": "blendshapes", "load_blendshapes": "blendshapes"})

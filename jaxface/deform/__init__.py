"""The deformation stage: everything built once per mesh + rig + method in float64 (kernels,
RBF systems, the far field, one builder per method folded into a dense operator), the prepared
take, the apply engines (XLA and the native kernel) and the :class:`Reconstructor` façade.

Submodules: ``kernels``, ``rbf``, ``farfield``, ``methods``, ``operator``, ``prepare``,
``engines``, ``native``, ``reconstructor``.
"""

from .._lazy import attach

__getattr__, __dir__, __all__ = attach(
    __name__, ["kernels", "rbf", "farfield", "methods", "operator", "prepare", "engines",
               "native", "reconstructor"], {"Reconstructor": "reconstructor"})

"""jaxface: optical facial motion capture to facial mesh animation (RBF reconstruction in JAX).

    import jaxface
    mesh = jaxface.load_mesh("face.obj")
    rig  = jaxface.load_rig("rig.json")
    take = jaxface.load_take("take.trc")
    rec  = jaxface.Reconstructor(mesh, rig)   # method="surface"; method="rbf": the paper's
    P    = rec.reconstruct(take)              # (T, V, 3) float32, mesh units
    rec.reconstruct_to_h5(take, "out.h5")     # streamed, same numbers
    model = jaxface.load_blendshapes("ict_face.npz")   # or a .glb character
    sol = jaxface.Solver(model, jaxface.load_rig("rig.json", model.mesh)).solve(take)

The names below are imported on first use, so that ``import jaxface`` (and the command line's
help, ``info``, ``convert``, ``export`` and ``render``) does not pay for JAX and SciPy.
"""

from __future__ import annotations

import importlib

__version__ = "0.3.0"

#: public name -> the module that defines it (a module itself where the value is None)
_LAZY = {
    "FileFormatError": "errors", "JaxfaceError": "errors", "RigError": "errors",
    "SingularSystemError": "errors", "open_result": "io.h5", "load_take": "io.takes",
    "KERNELS": "kernels", "get_kernel": "kernels", "Mesh": "mesh", "load_mesh": "mesh",
    "one_ring_adjacency": "mesh", "available_methods": "methods", "muscle_weights":
    "methods.onering", "ring_average": "methods.onering", "LinearMuscle": "muscle",
    "Reconstructor": "pipeline", "build_rbf": "rbf", "rbf_operator": "rbf", "Rig": "rig",
    "load_rig": "rig", "Take": "take", "synth": None, "Solver": "solve",
    "BlendshapeModel": "blendshapes", "load_blendshapes": "blendshapes",
}
_ATTR = {"available_methods": "available"}

__all__ = sorted([*_LAZY, "__version__"])


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module 'jaxface' has no attribute {name!r}")
    where = _LAZY[name]
    if where is None:
        value = importlib.import_module(f".{name}", __name__)
    else:
        value = getattr(importlib.import_module(f".{where}", __name__), _ATTR.get(name, name))
    globals()[name] = value
    return value


def __dir__():
    return __all__

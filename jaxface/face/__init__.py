"""The face model: the mesh (:class:`Mesh`), the marker rig (:class:`Rig`) and its fit to a
mesh, the model divisions (regions), Waters' muscle, and the vocabulary of shape names."""

from .._lazy import attach

__getattr__, __dir__, __all__ = attach(
    __name__, ["mesh", "rig", "rigfit", "regions", "muscle", "shapenames"],
    {"Mesh": "mesh", "load_mesh": "mesh", "Rig": "rig", "load_rig": "rig"})

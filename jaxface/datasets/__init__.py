"""Data that ships with jaxface: the procedural demo face, rig and take (``synth``)."""

from .._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, ["synth"])

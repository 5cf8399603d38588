"""Helpers every stage may use: safe file input and output, timing phases, BLAS threads, array
type aliases. Nothing here imports another part of jaxface but ``errors`` and ``units``."""

from .._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, ["files", "outputs", "timing", "_blas",
                                                  "_typing"])

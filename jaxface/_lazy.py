"""Lazily loaded package attributes (PEP 562), in the spirit of scikit-image's ``lazy_loader``.

A package lists its submodules and the public names it re-exports from them; nothing is
imported until a name is first used, so ``import jaxface`` and the command line's help stay
free of NumPy, SciPy and JAX. Names that moved elsewhere resolve through
:mod:`jaxface._moved`, with a ``DeprecationWarning`` naming their new home.
"""

from __future__ import annotations

import importlib


def attach(package: str, submodules=(), names: dict[str, str] | None = None):
    """``(__getattr__, __dir__, __all__)`` for ``package``: ``submodules`` import on first use,
    ``names`` maps a public name to the submodule (relative to ``package``) that defines it."""
    submodules = frozenset(submodules)
    names = dict(names or {})
    public = sorted(set(names) | submodules)

    def __getattr__(name: str):
        if name in submodules:
            return importlib.import_module(f"{package}.{name}")
        if name in names:
            value = getattr(importlib.import_module(f"{package}.{names[name]}"), name)
            return value
        from . import _moved  # a top-level module with no imports of its own

        return _moved.moved_attribute(package, name)

    def __dir__():
        return public

    return __getattr__, __dir__, public

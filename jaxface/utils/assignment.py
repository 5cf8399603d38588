"""SciPy's Hungarian solver (``scipy.optimize.linear_sum_assignment``) without the import of all
of ``scipy.optimize``.

The solver is a small compiled module of its own, but importing it through ``scipy.optimize``
loads every optimiser, the sparse and linear-algebra packages with them: 0.4-0.6 s of a
command's start-up on 2 cores, for a labeller that only needs the assignment. The module is
loaded from its file directly when it is there (SciPy 1.4 and later), and through the public
import otherwise, or when ``scipy.optimize`` is already loaded."""

from __future__ import annotations

import importlib.machinery
import importlib.util
import pathlib
import sys

_solver = None


def _load():
    if "scipy.optimize" not in sys.modules:
        try:
            spec = importlib.util.find_spec("scipy")
            folder = pathlib.Path(spec.origin).parent / "optimize"
            for suffix in importlib.machinery.EXTENSION_SUFFIXES:
                path = folder / f"_lsap{suffix}"
                if path.is_file():
                    name = "scipy.optimize._lsap"
                    loader = importlib.machinery.ExtensionFileLoader(name, str(path))
                    module = importlib.util.module_from_spec(
                        importlib.util.spec_from_file_location(name, str(path), loader=loader))
                    loader.exec_module(module)
                    return module.linear_sum_assignment
        except Exception:  # any surprise in another SciPy's layout: the public import
            pass
    from scipy.optimize import linear_sum_assignment

    return linear_sum_assignment


def linear_sum_assignment(cost):
    """``scipy.optimize.linear_sum_assignment(cost)``: (rows, cols) of the least total cost."""
    global _solver
    if _solver is None:
        _solver = _load()
    return _solver(cost)

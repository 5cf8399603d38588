"""Old module paths, kept importing for one minor version (0.4) with a ``DeprecationWarning``.

0.4 split the flat package into one subpackage per stage (see ``CHANGELOG.md``). A script
written for 0.2 or 0.3 that says ``from jaxface.take import Take`` or ``import jaxface.mesh``
still works: the import hook below (installed once by ``jaxface/__init__.py``) answers for the
old names with a module that forwards every attribute to the new one, and warns once per
module with the new path. This is the only place that knows the old layout; it imports nothing
of jaxface until an old name is used, and nothing in the package imports an old path.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import sys
import types
import warnings

#: old module -> its new home (the 0.3 layout; 0.2's ``jaxface.take.save_take`` is below)
MODULES = {
    "jaxface._blas": "jaxface.utils._blas",
    "jaxface._typing": "jaxface.utils._typing",
    "jaxface.timing": "jaxface.utils.timing",
    "jaxface.io.files": "jaxface.utils.files",
    "jaxface.take": "jaxface.capture.take",
    "jaxface.preprocess": "jaxface.capture.preprocess",
    "jaxface.gaps": "jaxface.capture.gaps",
    "jaxface.stabilize": "jaxface.capture.stabilize",
    "jaxface.mesh": "jaxface.face.mesh",
    "jaxface.rig": "jaxface.face.rig",
    "jaxface.rigfit": "jaxface.face.rigfit",
    "jaxface.regions": "jaxface.face.regions",
    "jaxface.muscle": "jaxface.face.muscle",
    "jaxface.shapenames": "jaxface.face.shapenames",
    "jaxface.synth": "jaxface.datasets.synth",
    "jaxface.export": "jaxface.io.export",
    "jaxface.kernels": "jaxface.deform.kernels",
    "jaxface.rbf": "jaxface.deform.rbf",
    "jaxface.farfield": "jaxface.deform.farfield",
    "jaxface.operator": "jaxface.deform.operator",
    "jaxface.prepare": "jaxface.deform.prepare",
    "jaxface.pipeline": "jaxface.deform.reconstructor",
    "jaxface.methods": "jaxface.deform.methods",
    "jaxface.engines": "jaxface.deform.engines",
    "jaxface.native": "jaxface.deform.native",
    "jaxface.blendshapes": "jaxface.solve.blendshapes",
    "jaxface.retarget": "jaxface.solve.retarget",
    "jaxface.metrics": "jaxface.evaluate.metrics",
    "jaxface.takeview": "jaxface.viz.takeview",
    "jaxface.render": "jaxface.viz.render",
    "jaxface.report": "jaxface.viz.report",
}
#: old packages whose submodules moved with them (``jaxface.engines.jit`` and so on)
PACKAGES = ("jaxface.methods", "jaxface.engines", "jaxface.native")

#: (old module, name) -> the name's new home, for names that left the module they were in
NAMES = {
    ("jaxface.take", "save_take"): "jaxface.io.save_take",  # moved in 0.3 without a notice
    ("jaxface.take", "load_take"): "jaxface.io.load_take",
    ("jaxface.evaluate", "heatmap"): "jaxface.viz.heatmap",
    **{("jaxface.io.files", n): f"jaxface.utils.outputs.{n}" for n in (
        "atomic_output", "check_file_limit", "check_output", "check_writes", "interrupted",
        "note_signal", "partial_path", "raise_if_interrupted", "reserve_space", "same_file",
        "sweep_partials")},
}


def new_path(old: str) -> str | None:
    """The new module path of an old one, or None when ``old`` did not move."""
    if old in MODULES:
        return MODULES[old]
    for pkg in PACKAGES:
        if old.startswith(pkg + "."):
            return MODULES[pkg] + old[len(pkg):]
    return None


def _warn(old: str, new: str, stacklevel: int = 3) -> None:
    warnings.warn(f"{old} moved to {new} in jaxface 0.4; the old path goes away in 0.5",
                  DeprecationWarning, stacklevel=stacklevel)


def _resolve(dotted: str):
    module, _, name = dotted.rpartition(".")
    return getattr(importlib.import_module(module), name)


def moved_attribute(module: str, name: str):
    """The value of a name that moved out of ``module`` (with a warning, once: the value is
    then kept in the module), or AttributeError."""
    new = NAMES.get((module, name))
    if new is None:
        raise AttributeError(f"module {module!r} has no attribute {name!r}")
    _warn(f"{module}.{name}", new, stacklevel=4)
    value = _resolve(new)
    if module in sys.modules:
        sys.modules[module].__dict__[name] = value
    return value


class _OldModule(types.ModuleType):
    """Stands at an old path and forwards every attribute to the module that replaced it."""

    def __getattr__(self, name: str):
        if name.startswith("__"):  # the import system's own (__path__ above all) stay here
            raise AttributeError(name)
        target = self.__dict__["_jaxface_target"]
        if (self.__name__, name) in NAMES:
            return moved_attribute(self.__name__, name)
        return getattr(importlib.import_module(target), name)

    def __dir__(self):
        return dir(importlib.import_module(self.__dict__["_jaxface_target"]))


class _Loader:  # the loader protocol (importlib.abc costs 18 ms of start-up to import)
    def __init__(self, target: str):
        self.target = target

    def create_module(self, spec):
        module = _OldModule(spec.name)
        module.__dict__["_jaxface_target"] = self.target
        return module

    def exec_module(self, module) -> None:
        _warn(module.__name__, self.target, stacklevel=3)  # importlib frames are skipped
        importlib.import_module(self.target)  # fail here, at the import, if it cannot load

    def get_code(self, fullname: str):
        """``python -m jaxface.native`` (an old package's ``__main__``) runs the new one."""
        src = f"import runpy\nrunpy.run_module({self.target!r}, run_name='__main__')\n"
        return compile(src, f"<{fullname}>", "exec")


class _Finder:  # the meta path finder protocol
    def find_spec(self, fullname, path=None, target=None):
        new = new_path(fullname)
        if new is None:
            return None
        spec = importlib.machinery.ModuleSpec(fullname, _Loader(new))
        if fullname in PACKAGES:
            spec.submodule_search_locations = []  # a package: its submodules come here too
        return spec


def install() -> None:
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.append(_Finder())

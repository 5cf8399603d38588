"""Readers and writers of takes and results."""

from __future__ import annotations

from ..utils.files import check_input, clean_coordinates, one_line, read_text
from ..utils.outputs import atomic_output, check_output, partial_path, sweep_partials
from .takes import FORMATS, load_take, save_take  # noqa: E402 - after the helpers they use

__all__ = ["FORMATS", "atomic_output", "check_input", "check_output", "clean_coordinates",
           "load_take", "one_line", "partial_path", "read_text", "save_take", "sweep_partials"]


def __getattr__(name: str):
    """The readers and writers' modules on first use (``jaxface.io.export`` and so on)."""
    import importlib

    if name in {"c3d", "csv", "curves", "export", "gltf", "h5", "livelink", "stream", "takes",
                "trc"}:
        return importlib.import_module(f"{__name__}.{name}")
    from .. import _moved

    return _moved.moved_attribute(__name__, name)

"""Readers and writers of takes and results."""

from __future__ import annotations

from .files import (
    atomic_output,
    check_input,
    check_output,
    clean_coordinates,
    one_line,
    partial_path,
    read_text,
    sweep_partials,
)
from .takes import FORMATS, load_take, save_take  # noqa: E402 - after the helpers they use

__all__ = ["FORMATS", "atomic_output", "check_input", "check_output", "clean_coordinates",
           "load_take", "one_line", "partial_path", "read_text", "save_take", "sweep_partials"]

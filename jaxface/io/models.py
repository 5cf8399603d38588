"""Marker models from files: a saved model (``.npz``, :meth:`MarkerModel.save`) or takes of
the same actor to learn one from (``--model-from ROM.trc [...]``)."""

from __future__ import annotations

import os

from ..errors import JaxfaceError


def read_model_sources(paths, units=None, fps=None) -> list:
    """The sources of ``preprocess(model_from=...)``: [MarkerModel] for one ``.npz``, else the
    takes read from ``paths`` (any take format)."""
    from ..capture.model import load_model
    from .takes import read_take

    paths = [paths] if isinstance(paths, str | os.PathLike) else list(paths)
    if not paths:
        raise JaxfaceError("model_from: no file given")
    models = [p for p in paths if os.fspath(p).lower().endswith(".npz")]
    if models:
        if len(paths) > 1:
            raise JaxfaceError("--model-from: one saved marker model (.npz), or takes to learn "
                               f"one from, not both; got {', '.join(map(os.fspath, paths))}")
        return [load_model(paths[0])]
    return [read_take(p, units=units, fps=fps)[0] for p in paths]

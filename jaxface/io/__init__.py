"""Readers and writers of takes and results."""

from __future__ import annotations

import os
import secrets
import shutil
import tempfile
from contextlib import contextmanager


def partial_path(path) -> str:
    """A unique, not yet existing ``.NAME.partial-XXXX`` path beside ``path``.

    The file is not created: a writer that creates it fresh avoids truncating an existing
    (empty) file, which on ext4 (``auto_da_alloc``) forces a write-back of the whole file on
    close (about 0.3 s per GB here)."""
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    base, ext = os.path.splitext(os.path.basename(path))
    while True:
        tmp = os.path.join(d, f".{base}.partial-{secrets.token_hex(6)}{ext}")
        if not os.path.lexists(tmp):
            return tmp


@contextmanager
def atomic_output(path, folder: bool = False):
    """Yield a temporary path beside ``path``; rename it to ``path`` when the block succeeds and
    delete it when it fails, so a failed or interrupted write never leaves a half-written file.

    ``folder=True``: a temporary folder whose files are moved into the folder ``path``."""
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    base, ext = os.path.splitext(os.path.basename(path))
    if folder:
        tmp = tempfile.mkdtemp(prefix=f".{base}.partial-", dir=d)
    else:
        tmp = partial_path(path)
    try:
        yield tmp
        if folder:
            os.makedirs(path, exist_ok=True)
            for name in sorted(os.listdir(tmp)):
                os.replace(os.path.join(tmp, name), os.path.join(path, name))
            os.rmdir(tmp)
        else:
            os.replace(tmp, path)
    except BaseException:
        if folder:
            shutil.rmtree(tmp, ignore_errors=True)
        elif os.path.exists(tmp):
            os.remove(tmp)
        raise


from .takes import FORMATS, load_take, save_take  # noqa: E402 - after the helpers they use

__all__ = ["FORMATS", "atomic_output", "load_take", "partial_path", "save_take"]

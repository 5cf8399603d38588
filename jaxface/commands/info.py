"""``jaxface info``: describe a jaxface HDF5 file (a result, a take or a truth)."""

from __future__ import annotations

from ._args import _sub


def add_parser(sub) -> None:
    p = _sub(sub, "info", "describe a jaxface HDF5 file (a result, a take or a truth)",
             "jaxface info out.h5")
    p.add_argument("file", help="jaxface HDF5 file")
    p.set_defaults(func="info")


def run(a) -> int:
    from ..io.h5 import info

    print(info(a.file))
    return 0

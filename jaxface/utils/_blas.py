"""numpy/scipy BLAS on one thread for jaxface's small per-take linear algebra.

OpenBLAS wakes its worker threads for LAPACK calls as small as the 64 x 64 cross-map solve and
then lets them spin for about 0.1 s. On a machine with few cores they take CPU from the apply
kernel that runs right after: 40 ms of a 0.22 s take at V = 25k on 2 cores (measured with and
without ``OPENBLAS_NUM_THREADS=1``). Per-take preparation runs inside :func:`one_thread`.
"""

from __future__ import annotations

import contextlib
import threading

_lock = threading.Lock()
_ctl = None


def one_thread():
    """A context manager: BLAS libraries loaded so far run on one thread inside it."""
    global _ctl
    with _lock:
        if _ctl is None:
            try:
                from threadpoolctl import ThreadpoolController

                _ctl = ThreadpoolController()
            except Exception:  # noqa: BLE001 - not installed or unsupported: no limit
                _ctl = False
    if _ctl is False:
        return contextlib.nullcontext()
    return _ctl.limit(limits=1, user_api="blas")

"""Files out, safely: outputs written atomically, disk space reserved, interrupted runs
cleaned up.

* **Outputs** (:func:`atomic_output`, :func:`partial_path`): written as
  ``.NAME.partial-HOST-PID-XXXX.EXT`` beside the target and renamed when complete; a failed or
  interrupted write removes its partial, and partials of a process that no longer runs (a
  ``kill -9``, a power cut) are swept by the next write to the same target
  (:func:`sweep_partials`).
"""

from __future__ import annotations

import errno
import os
import re
import secrets
import shutil
import socket
import time
from contextlib import contextmanager

from ..errors import JaxfaceError

#: partials in the naming of jaxface < 0.4 (no process id) are swept when older than this
LEGACY_PARTIAL_AGE_S = 3600.0


# ------------------------------------------------------------------ atomic outputs

#: the signal a command-line run received (set by its handler): Python can swallow the
#: KeyboardInterrupt a handler raises (inside a ``__del__`` or weakref callback), so writers
#: also check this before they rename a finished output into place
_received: list[int] = []


def note_signal(signum: int) -> None:
    _received.append(int(signum))


def interrupted() -> int | None:
    """The signal received by this command-line run, if any."""
    return _received[-1] if _received else None


def raise_if_interrupted() -> None:
    if _received:
        raise KeyboardInterrupt

_HOST = re.sub(r"[^A-Za-z0-9]", "", socket.gethostname())[:16] or "host"
_NEW = re.compile(r"^\.(?P<base>.*?)\.partial-(?P<host>[A-Za-z0-9]+)-(?P<pid>\d+)-[0-9a-f]{12}")
_OLD = re.compile(r"^\.(?P<base>.*)\.partial-[0-9A-Za-z_]{6,12}(\.|$)")


def partial_path(path) -> str:
    """A unique, not yet existing ``.NAME.partial-HOST-PID-XXXX.EXT`` path beside ``path``.

    The file is not created: a writer that creates it fresh avoids truncating an existing
    (empty) file, which on ext4 (``auto_da_alloc``) forces a write-back of the whole file on
    close (about 0.3 s per GB here). Host and process id let a later run tell a partial whose
    writer died (swept) from one being written (left alone)."""
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    base, ext = os.path.splitext(os.path.basename(path))
    m = _NEW.match(os.path.basename(path))
    if m:  # a writer writing into a partial: a sibling partial of the same target, which a
        base = m.group("base")  # later run's sweep of the target finds (not a partial of one)
    while True:
        tmp = os.path.join(d, f".{base}.partial-{_HOST}-{os.getpid()}-"
                              f"{secrets.token_hex(6)}{ext}")
        if not os.path.lexists(tmp):
            return tmp


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: another user's process
        pass
    return True


def sweep_partials(path) -> list[str]:
    """Remove the partial files and folders of ``path`` left by writers that no longer run
    (same host, process gone; old-style names older than an hour). Returns what was removed."""
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    base = os.path.splitext(os.path.basename(path))[0]
    prefix = f".{base}.partial-"
    removed = []
    try:  # "." + prefix: a partial of a partial, as jaxface < 0.4 could leave
        names = [n for n in os.listdir(d) if n.startswith((prefix, "." + prefix))]
    except OSError:
        return removed
    now = time.time()
    for n in names:
        full = os.path.join(d, n)
        m = _NEW.match(n[1:] if n.startswith("." + prefix) else n)
        if m and m.group("base") == base:
            stale = m.group("host") == _HOST and not _alive(int(m.group("pid")))
        elif _OLD.match(n):
            try:
                stale = now - os.lstat(full).st_mtime > LEGACY_PARTIAL_AGE_S
            except OSError:
                stale = False
        else:
            stale = False
        if not stale:
            continue
        try:
            if os.path.isdir(full) and not os.path.islink(full):
                shutil.rmtree(full)
            else:
                os.remove(full)
            removed.append(full)
        except OSError:
            pass
    return removed


def check_output(path, *, folder: bool = False, what: str = "output") -> str:
    """Refuse an output path that cannot be written as asked (a folder where a file goes, a
    file where a folder goes, a missing parent folder)."""
    path = os.fspath(path)
    if not path:
        raise JaxfaceError(f"{what}: expected a file name, got ''")
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise JaxfaceError(f"{what}: folder does not exist: {d}")
    if not folder and os.path.isdir(path):
        raise JaxfaceError(f"{what}: {path} is a folder, expected a file name")
    if folder and os.path.lexists(path) and not os.path.isdir(path):
        raise JaxfaceError(f"{what}: {path} is a file, expected a folder")
    return path


def same_file(a, b) -> bool:
    """Whether two paths are one file (by device and inode: hard links, symbolic links and
    other spellings of the same path count); False when either does not exist."""
    try:
        sa, sb = os.stat(a), os.stat(b)
    except (OSError, ValueError):
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def check_writes(outputs, inputs) -> None:
    """Refuse a command's outputs that would overwrite one of its inputs or whose extension does
    not fit what is written.

    ``outputs``: ``(what, path, extensions)`` with ``extensions`` a tuple of allowed endings
    (lower case, with the dot), ``()`` for any, or ``("folder", NAMES)`` for a folder whose
    files match the regular expression ``NAMES``; ``inputs``: ``(what, path)``. Nones are
    skipped. Files are compared by device and inode, so a link to an input is refused too."""
    ins = [(w, os.fspath(p)) for w, p in inputs if p]
    for what, path, exts in outputs:
        if not path:
            continue
        path = os.fspath(path)
        if exts and exts[0] == "folder":
            names = re.compile(exts[1])
            real = os.path.realpath(path)
            for w, p in ins:
                rp = os.path.realpath(p)
                if same_file(p, path) or (os.path.dirname(rp) == real and
                                          names.fullmatch(os.path.basename(rp))):
                    raise JaxfaceError(f"{what}: the {w} {p} is in {path} under a name that "
                                       "is written there; choose another folder")
            continue
        ext = os.path.splitext(path)[1].lower()
        if exts and ext not in exts:
            raise JaxfaceError(f"{what}: {path!r} has the extension {ext or '(none)'!r}, "
                               f"expected {' or '.join(exts)} for what is written there")
        for w, p in ins:
            if same_file(p, path):
                raise JaxfaceError(f"{what}: {path} is the {w} ({p}); writing it would "
                                   "destroy the input, choose another file name")


@contextmanager
def atomic_output(path, folder: bool = False):
    """Yield a temporary path beside ``path``; rename it to ``path`` when the block succeeds and
    delete it when it fails, so a failed or interrupted write never leaves a half-written file.

    ``folder=True``: a temporary folder whose files are moved into the folder ``path``."""
    path = check_output(path, folder=folder)
    sweep_partials(path)
    tmp = partial_path(path)
    try:
        if folder:
            os.mkdir(tmp)
        yield tmp
        if folder:
            raise_if_interrupted()
            os.makedirs(path, exist_ok=True)
            for name in sorted(os.listdir(tmp)):
                os.replace(os.path.join(tmp, name), os.path.join(path, name))
            os.rmdir(tmp)
        else:
            if not os.path.exists(tmp):
                raise JaxfaceError(f"output: nothing was written for {path}")
            raise_if_interrupted()
            os.replace(tmp, path)
    except BaseException:
        if os.path.isdir(tmp) and not os.path.islink(tmp):
            shutil.rmtree(tmp, ignore_errors=True)
        elif os.path.lexists(tmp):
            os.remove(tmp)
        raise


def check_file_limit(nbytes: int, what: str, name: str) -> None:
    """Refuse a file larger than this process may write (``ulimit -f``)."""
    import resource

    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if soft != resource.RLIM_INFINITY and nbytes > soft:
        raise JaxfaceError(f"{what}: {name} needs about {nbytes / 2**20:,.1f} MB, above this "
                           f"process's file size limit of {soft / 2**20:,.1f} MB (ulimit -f)")


def reserve_space(path, nbytes: int, what: str = "output", name: str | None = None) -> None:
    """Reserve ``nbytes`` of disk for the (created) file ``path`` before it is written, so that
    a full disk is refused up front with a clear message instead of failing mid-write (HDF5
    can crash when a metadata write fails). Uses ``fallocate`` (keeping the file's size) where
    the filesystem has it, else compares with the free space; a process file size limit
    (``ulimit -f``) is checked too."""
    nbytes = int(nbytes)
    name = name or os.path.basename(path)
    check_file_limit(nbytes, what, name)
    d = os.path.dirname(os.path.abspath(path))
    rc, err = _fallocate(path, nbytes)
    if rc == 0:
        return
    try:
        st = os.statvfs(d)
        free = st.f_bavail * st.f_frsize
    except OSError:
        return
    if err == errno.ENOSPC or free < nbytes:
        raise JaxfaceError(f"{what}: not enough disk space in {d}: {name} "
                           f"needs about {nbytes / 2**20:,.1f} MiB, {free / 2**20:,.1f} MiB free")


def _fallocate(path, nbytes: int) -> tuple[int, int]:
    """``fallocate(FALLOC_FL_KEEP_SIZE)`` of ``nbytes``: (0, 0) when reserved, else (-1,
    errno); (-1, 0) where the call does not exist."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.fallocate64
    except (OSError, AttributeError):
        return -1, 0
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int64, ctypes.c_int64]
    fd = os.open(path, os.O_WRONLY)
    try:
        rc = fn(fd, 1, 0, nbytes)  # 1 = FALLOC_FL_KEEP_SIZE
        return (0, 0) if rc == 0 else (-1, ctypes.get_errno())
    finally:
        os.close(fd)

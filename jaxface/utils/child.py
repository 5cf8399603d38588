"""Library readers run in a child process that stays (one per process and environment), so
that a reader that crashes or hangs on a corrupt file (VTK, ezc3d, HDF5) ends as one error
naming the file, and the second file read costs no interpreter start-up and no imports.

Each request is one JSON line on the child's stdin: the reader's code (a script that reads
``sys.argv[1]`` and saves its arrays to ``sys.argv[2]``), the file and where to save. The
child runs the code and answers one line: ``ok`` or ``fail``. What the code prints goes to a
log file beside it, read back only when it fails. A child that crashed (no answer) or ran past
the time allowed (killed) is replaced at the next request.

:func:`worker` starts the same kind of child for work beside this process (the labeller's
frame spans, :mod:`jaxface.capture.spans`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import warnings

_SERVER = r"""
import json, os, signal, sys, traceback
signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C, and ends this child
out = os.fdopen(os.dup(1), "w")  # the answers; what a reader prints, in Python or in C,
os.dup2(2, 1)  # goes to the log
sys.stdout = sys.stderr
for line in sys.stdin:
    req = json.loads(line)
    sys.argv = ["reader", req["path"], req["out"]]
    ok = True
    try:
        exec(compile(req["code"], "<reader>", "exec"), {"__name__": "__main__"})
    except SystemExit as exc:
        ok = exc.code in (0, None)
        if not ok:
            print(exc.code if isinstance(exc.code, str) else f"exit status {exc.code}",
                  file=sys.stderr)
    except BaseException:
        traceback.print_exc()
        ok = False
    sys.stderr.flush()
    out.write("ok\n" if ok else "fail\n")
    out.flush()
"""


class ChildTimeout(Exception):
    """The reader ran past the time allowed (the child was killed)."""


class ChildCrash(Exception):
    """The child ended without answering; ``args[0]`` is its exit status."""


class _Child:
    def __init__(self, env: dict):
        self.env = env
        self.pid = os.getpid()
        # the log: a file without a name (nothing is left behind, even by a killed process),
        # appended to by the child and read back here without moving its offset
        fd, name = tempfile.mkstemp(prefix="jaxface-reader-", suffix=".log")
        os.close(fd)
        self.log = open(name, "a+b")  # noqa: SIM115 - held for the child's lifetime
        os.unlink(name)
        with warnings.catch_warnings():  # JAX's warning on fork: an exec follows at once
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
            self.p = subprocess.Popen([sys.executable, "-c", _SERVER], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=self.log, env=env,
                                      text=True, bufsize=1)

    def alive(self) -> bool:
        return self.p.poll() is None

    def run(self, code: str, path: str, out: str, timeout: float) -> tuple[bool, str]:
        """(read, the log of this request)."""
        self.send(code, path, out)
        return self.receive(timeout)

    def send(self, code: str, path: str, out: str) -> None:
        """Start a request; :meth:`receive` waits for its answer."""
        self.log.truncate(0)
        self.p.stdin.write(json.dumps({"code": code, "path": path, "out": out}) + "\n")
        self.p.stdin.flush()

    def receive(self, timeout: float | None) -> tuple[bool, str]:
        """(done, the log of the request sent). Without a ``timeout`` it waits as long as
        the child works: one line read, whether or not an answer before it was read with it
        into the pipe's buffer (a wait on the pipe itself would not see that line)."""
        if timeout is not None:  # one request at a time: nothing waits in the buffer
            import selectors

            sel = selectors.DefaultSelector()
            sel.register(self.p.stdout, selectors.EVENT_READ)
            ready = sel.select(timeout)
            sel.close()
            if not ready:
                self.close()
                raise ChildTimeout()
        answer = self.p.stdout.readline().strip()
        if not answer:  # the child ended: a crash
            rc = self.p.wait()
            self.close()
            raise ChildCrash(rc)
        fd = self.log.fileno()
        text = os.pread(fd, os.fstat(fd).st_size, 0).decode(errors="replace")
        return answer == "ok", text

    def close(self) -> None:
        try:
            if self.p.poll() is None:
                self.p.kill()
            self.p.wait()
        except OSError:
            pass
        for fh in (self.p.stdin, self.p.stdout):
            try:
                fh.close()
            except OSError:
                pass
        self.log.close()


_lock = threading.Lock()
_child: _Child | None = None
#: a child that stays needs pipes that can be waited on with a timeout
_POSIX = os.name == "posix"
#: variables that change while a process runs and that no reader reads (a child started
#: with another environment is replaced)
_IGNORED_ENV = ("PYTEST_CURRENT_TEST",)


def _run_once(code: str, path: str, out: str, timeout: float, env: dict) -> tuple[bool, str]:
    """One child for this file alone (where pipes cannot be waited on: not POSIX)."""
    try:
        p = subprocess.run([sys.executable, "-c", code, path, out], capture_output=True,
                           text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        raise ChildTimeout() from None
    if p.returncode < 0:
        raise ChildCrash(p.returncode)
    quiet = p.returncode and not p.stderr.strip()
    return p.returncode == 0, f"exit status {p.returncode}" if quiet else p.stderr


def run_reader(code: str, path: str, out: str, timeout: float) -> tuple[bool, str]:
    """Run reader ``code`` on ``path`` (saving to ``out``) in the process's reader child:
    (whether it read, what it logged). Raises :class:`ChildTimeout` or :class:`ChildCrash`."""
    global _child
    env = {k: v for k, v in os.environ.items() if k not in _IGNORED_ENV}
    env["PYTHONWARNINGS"] = "ignore"
    if not _POSIX:
        return _run_once(code, path, out, timeout, env)
    with _lock:
        c = _child
        if c is not None and (c.pid != os.getpid() or c.env != env or not c.alive()):
            if c.pid == os.getpid():
                c.close()
            c = _child = None  # a forked copy's child belongs to the parent
        if c is None:
            c = _child = _Child(env)
        try:
            try:
                return c.run(code, path, out, timeout)
            except BrokenPipeError:  # it had ended since the last request: a new one
                c.close()
                c = _child = _Child(env)
                return c.run(code, path, out, timeout)
        except (ChildTimeout, ChildCrash):
            _child = None
            raise
        except BaseException:  # interrupted mid-request: the child's state is unknown
            c.close()
            _child = None
            raise


def worker(threads: int = 1):
    """A child of its own for work beside this process (not the readers' child), or None where
    pipes cannot be waited on (not POSIX): ``send`` a request, ``receive`` its answer later,
    ``close`` it when done. Its numerical libraries run ``threads`` threads."""
    if not _POSIX:
        return None
    env = {k: v for k, v in os.environ.items() if k not in _IGNORED_ENV}
    env["PYTHONWARNINGS"] = "ignore"
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[k] = str(threads)
    # the same jaxface as this process's, wherever it was imported from
    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = os.pathsep.join([here, *filter(None, [env.get("PYTHONPATH")])])
    return _Child(env)


def close() -> None:
    """End the reader child (at exit, or to start afresh)."""
    global _child
    with _lock:
        if _child is not None and _child.pid == os.getpid():
            _child.close()
        _child = None


import atexit  # noqa: E402

atexit.register(close)

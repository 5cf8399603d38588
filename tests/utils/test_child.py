"""The readers' child process: a crash, a hang or an error ends as one error naming the file,
what a reader prints never reaches the answers, and the next file reuses the child (or a new
one after a crash or a hang)."""

import numpy as np
import pytest

from jaxface.errors import FileFormatError
from jaxface.utils import child
from jaxface.utils.files import read_in_child

SAVE = """
import sys
import numpy as np
print("chatter on stdout")
import os
os.write(1, b"and from C\\n")
np.savez(sys.argv[2], x=np.arange(3.0), name=np.array(sys.argv[1]))
"""


def _pid():
    return child._child.p.pid


def test_the_child_stays_and_what_a_reader_prints_stays_out(tmp_path):
    (tmp_path / "a.bin").write_bytes(b"x")
    z = read_in_child(SAVE, str(tmp_path / "a.bin"), "file")
    np.testing.assert_array_equal(z["x"], np.arange(3.0))
    assert str(z["name"]).endswith("a.bin")
    pid = _pid()
    z = read_in_child(SAVE, str(tmp_path / "a.bin"), "file")
    assert _pid() == pid and z["x"].shape == (3,)


def test_errors_crashes_and_hangs_are_one_error_and_the_next_read_works(tmp_path):
    f = str(tmp_path / "bad.bin")
    (tmp_path / "bad.bin").write_bytes(b"x")
    with pytest.raises(FileFormatError, match=r"bad.bin: not a readable thing \(ValueError: "
                                              r"no such layout\)"):
        read_in_child("raise ValueError('no such layout')", f, "thing")
    with pytest.raises(FileFormatError, match=r"not a readable thing \(exit status 3\)"):
        read_in_child("import sys; sys.exit(3)", f, "thing")
    pid = _pid()
    with pytest.raises(FileFormatError, match=r"not a readable thing \(the reader crashed "
                                              r"\(signal 11\)\)"):
        read_in_child("import os, signal; os.kill(os.getpid(), signal.SIGSEGV)", f, "thing")
    assert read_in_child(SAVE, f, "thing")["x"].shape == (3,)
    assert _pid() != pid  # a new child
    pid = _pid()
    with pytest.raises(FileFormatError, match=r"reading the thing took over 0.5 s"):
        read_in_child("import time; time.sleep(60)", f, "thing", timeout=0.5)
    assert read_in_child(SAVE, f, "thing")["x"].shape == (3,)
    assert _pid() != pid
    with pytest.raises(FileFormatError, match=r"not a readable thing \(the reader saved "
                                              r"nothing\)"):
        read_in_child("pass", f, "thing")


def test_a_child_that_ended_between_reads_is_replaced(tmp_path):
    import os
    import signal
    import time

    (tmp_path / "a.bin").write_bytes(b"x")
    read_in_child(SAVE, str(tmp_path / "a.bin"), "file")
    c = child._child
    os.kill(c.p.pid, signal.SIGKILL)
    c.p.wait()
    assert read_in_child(SAVE, str(tmp_path / "a.bin"), "file")["x"].shape == (3,)
    assert child._child is not c
    pid = child._child.p.pid
    os.kill(pid, signal.SIGINT)  # Ctrl-C reaches the child too: it stays
    time.sleep(0.2)
    assert read_in_child(SAVE, str(tmp_path / "a.bin"), "file")["x"].shape == (3,)
    assert child._child.p.pid == pid


def test_one_child_per_file_where_pipes_cannot_be_waited_on(tmp_path, monkeypatch):
    """The fallback (not POSIX) gives the same results and errors."""
    monkeypatch.setattr(child, "_POSIX", False)
    f = str(tmp_path / "a.bin")
    (tmp_path / "a.bin").write_bytes(b"x")
    assert read_in_child(SAVE, f, "file")["x"].shape == (3,)
    with pytest.raises(FileFormatError, match=r"\(ValueError: no such layout\)"):
        read_in_child("raise ValueError('no such layout')", f, "thing")
    with pytest.raises(FileFormatError, match=r"\(exit status 3\)"):
        read_in_child("import sys; sys.exit(3)", f, "thing")
    with pytest.raises(FileFormatError, match=r"\(the reader crashed \(signal 11\)\)"):
        read_in_child("import os, signal; os.kill(os.getpid(), signal.SIGSEGV)", f, "thing")
    with pytest.raises(FileFormatError, match=r"took over 0.5 s"):
        read_in_child("import time; time.sleep(60)", f, "thing", timeout=0.5)


def test_a_worker_answers_requests_sent_one_after_another():
    """A worker's answers can arrive together and be read into the pipe's buffer at once
    (the labeller's warm-up and its first span): the second is read from there, not waited
    for on the pipe (it would wait for ever)."""
    import threading
    import time

    w = child.worker()
    try:
        w.send("print('one')", "", "")
        w.send("import sys; sys.exit('two failed')", "", "")
        time.sleep(0.5)  # both answered (each within milliseconds)
        got = []
        t = threading.Thread(target=lambda: got.extend([w.receive(None), w.receive(None)]),
                             daemon=True)
        t.start()
        t.join(20.0)
        assert not t.is_alive(), "the second answer was waited for on the pipe"
        assert got[0][0] is True and got[1][0] is False
        assert "two failed" in got[1][1]
    finally:
        w.close()

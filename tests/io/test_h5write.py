"""The streamed result writer: blocks of any size, aligned with HDF5's chunks or not, give the
same file; the chunks a block covers whole are written directly; what this process wrote is
read back without the reader's child-process walk."""

import os
import shutil

import h5py
import numpy as np
import pytest

from jaxface.io.h5write import ResultWriter


@pytest.mark.parametrize("sizes", [[8, 8, 4], [7, 7, 6], [3, 10, 1, 6], [20], [5, 1, 14]])
def test_blocks_of_any_size_write_the_same_frames(tmp_path, sizes, monkeypatch):
    T, V = sum(sizes), 5
    rng = np.random.default_rng(0)
    P = rng.normal(size=(T, V, 3)).astype(np.float32)
    rest = rng.normal(size=(V, 3))
    selected = []  # frames written through HDF5's selection (the rest: whole chunks)
    real = h5py.Dataset.__setitem__

    def spy(self, key, value):
        if self.name == "/animation/vertices":
            selected.extend(range(T)[key])
        real(self, key, value)

    monkeypatch.setattr(h5py.Dataset, "__setitem__", spy)
    with ResultWriter(tmp_path / "o.h5", rest_vertices=rest, faces=np.array([[0, 1, 2]]),
                      n_frames=T, units="cm", fps=60.0, chunk_frames=4) as w:
        s = 0
        for n in sizes:
            w.write(s, P[s : s + n])
            s += n
    with h5py.File(tmp_path / "o.h5") as f:
        np.testing.assert_array_equal(f["animation/vertices"][:], P)
    # every chunk that one block covers whole (the take's last one included) went straight to
    # the file; only the frames of chunks split between blocks went through the selection
    split, s = set(), 0
    for n in sizes:
        split |= {f for c in range(0, T, 4) for f in range(c, min(c + 4, T))
                  if c < s + n and min(c + 4, T) > s and not (c >= s and min(c + 4, T) <= s + n)
                  and s <= f < s + n}
        s += n
    assert sorted(selected) == sorted(split)


def test_a_file_this_process_wrote_is_read_back_without_the_child_probe(tmp_path, monkeypatch):
    """The child-process walk guards against foreign or damaged files; what jaxface itself
    wrote and closed is read back directly, and a file changed since is walked again."""
    import jaxface.utils.files as files
    from jaxface.capture.take import Take
    from jaxface.io.h5 import read_take, write_take

    walked = []
    real = files.read_in_child

    def spy(code, path, what, **kw):
        walked.append(os.path.basename(path))
        return real(code, path, what, **kw)

    monkeypatch.setattr(files, "read_in_child", spy)
    m = np.arange(2 * 3 * 3, dtype=np.float32).reshape(2, 3, 3)
    take = Take(m, ("a", "b", "c"), 60.0, "mm")
    write_take(tmp_path / "t.h5", take)
    np.testing.assert_array_equal(read_take(tmp_path / "t.h5").markers, m)
    assert walked == []
    shutil.copy(tmp_path / "t.h5", tmp_path / "copy.h5")  # not written by jaxface
    read_take(tmp_path / "copy.h5")
    read_take(tmp_path / "copy.h5")  # walked once per version
    assert walked == ["copy.h5"]
    with open(tmp_path / "t.h5", "ab") as fh:  # changed after it was written: walked again
        fh.write(b"\0" * 16)
    read_take(tmp_path / "t.h5")
    assert walked == ["copy.h5", "t.h5"]

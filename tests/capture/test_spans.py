"""A take's frames worked in spans side by side (:mod:`jaxface.capture.spans`): the split
depends on the frames alone, the stitched result is the one call's where the work has no
memory, the labels are the same with one worker or two, and a worker that fails or crashes
is replaced by this process's own work, with a warning."""

import numpy as np
import pytest

import jaxface
from jaxface.capture import label as L
from jaxface.capture import spans
from jaxface.capture.label import build_template, label_take
from jaxface.datasets.corrupt import corrupt, label_scores
from jaxface.errors import JaxfaceError


def test_the_split_depends_on_the_frames_alone():
    assert spans.split(1199, 60.0) == [(0, 1199)]  # under two spans of 10 s: one
    s = spans.split(1590, 60.0)
    assert s == [(0, 795), (795, 1590)]
    for T in (2400, 3000, 36000, 10**6):
        s = spans.split(T, 60.0)
        n = len(s)
        assert n & (n - 1) == 0 and n <= spans.MAX_SPANS  # a power of two
        assert s[0][0] == 0 and s[-1][1] == T
        assert all(b == c for (_a, b), (c, _d) in zip(s[:-1], s[1:], strict=True))
        assert max(b - a for a, b in s) - min(b - a for a, b in s) <= 1
    assert len(spans.split(36000, 60.0)) == 16


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_spans_stitch_to_the_whole(workers):
    """numpy's divmod over the frames, span by span (nested results, the overlaps cut off):
    the same as over all of them, with any number of workers."""
    x = np.arange(4000.0).reshape(1000, 2, 2)
    q, r = spans.run_spans("numpy:divmod", x, (7.0,), 10.0, workers=workers,
                           spans=[(0, 300), (300, 520), (520, 1000)])
    np.testing.assert_array_equal(q, x // 7.0)
    np.testing.assert_array_equal(r, x % 7.0)


@pytest.mark.parametrize("workers", [1, 2])
def test_meanwhile_runs_here_once_while_the_workers_work(workers):
    import os

    x = np.arange(600.0)[:, None]
    ran = []
    q = spans.run_spans("numpy:negative", x, (), 10.0, workers=workers,
                        spans=[(0, 300), (300, 600)], meanwhile=lambda: ran.append(os.getpid()))
    np.testing.assert_array_equal(q, -x)
    assert ran == [os.getpid()]


@pytest.mark.parametrize("workers", [0, -2, 1.5, True, "2"])
def test_workers_are_checked(workers):
    x = np.zeros((30, 3))
    with pytest.raises(JaxfaceError, match=r"workers: expected a positive whole number .*got"):
        spans.run_spans("numpy:negative", x, (), 10.0, workers=workers)
    if workers == 0:  # and so at the labeller's boundary
        take = jaxface.Take(np.random.default_rng(0).normal(size=(20, 6, 3)).astype(np.float32),
                            tuple("abcdef"), 60.0, "mm")
        with pytest.raises(JaxfaceError, match=r"workers: expected a positive whole number"):
            label_take(take, take, workers=0)


@pytest.mark.parametrize("code, message", [
    ("raise SystemExit('no luck in the child')", "no luck in the child"),
    ("import os; os._exit(3)", "ChildCrash 3"),
])
def test_a_failed_worker_is_replaced_by_this_process(monkeypatch, code, message):
    monkeypatch.setattr(spans, "_CODE", code)
    x = np.arange(300.0)[:, None]
    with pytest.warns(RuntimeWarning, match=f"a worker process failed .*{message}"):
        out = spans.run_spans("numpy:negative", x, (), 10.0, workers=2,
                              spans=[(0, 100), (100, 300)])
    np.testing.assert_array_equal(out, -x)


def _demo(n_frames, seed):
    take = jaxface.synth.demo_scene(n_frames=n_frames, noise_mm=0.0).take
    raw, truth = corrupt(take, seed=seed, turn_deg=10.0, move_mm=20.0, ghost_tracks=1,
                         reflections=6, occlusion=0.15)
    return raw, truth, build_template(take)


def test_a_span_that_starts_wrong_is_tracked_again_and_workers_do_not_matter(monkeypatch):
    """4 s of the demo face in two spans of 2 s (each tracked from 1 s before it to 0.5 s
    after it): the second starts mid-expression, where its first registration mistakes close
    lip markers for each other, and its labels agree with the first span's less than
    :data:`~jaxface.capture.label.SPAN_AGREE` where both tracked (0.81). It is tracked again
    on from the first frame: the labels are one span's (0.9851). Kept (no least agreement),
    they differ (0.9741), and are the same whether this process tracks both spans or a worker
    (warmed first, as the CLI does) the second."""
    raw, truth, tpl = _demo(240, 1)
    _, whole = label_take(raw, tpl)
    monkeypatch.setattr(spans, "SPAN_S", 1.9)
    monkeypatch.setattr(spans, "WARM_S", 1.0)
    monkeypatch.setattr(spans, "TAIL_S", 0.5)
    assert len(spans.split(raw.n_frames, raw.fps)) == 2
    runs = []
    track = L._track
    monkeypatch.setattr(L, "_track", lambda pts, *a: runs.append(len(pts)) or track(pts, *a))
    _, again = label_take(raw, tpl, workers=1)
    assert runs == [120 + 30, 60 + 120, 240]  # each span (its tail, its warm-up), again
    np.testing.assert_array_equal(again["source"], whole["source"])
    monkeypatch.setattr(L, "SPAN_AGREE", 0.0)
    _, one = label_take(raw, tpl, workers=1)
    spans.warm("jaxface.capture.label", 2)
    _, two = label_take(raw, tpl, workers=2)
    assert len(runs) == 6  # the worker tracked the second span
    np.testing.assert_array_equal(one["source"], two["source"])
    np.testing.assert_array_equal(one["predicted"], two["predicted"])
    acc = [label_scores(r["source"], truth, raw.fps)["accuracy"] for r in (two, whole)]
    assert acc[0] < acc[1] - 0.005, acc

"""The labelling page (``jaxface label --report``): its sections, its pictures by their pixels,
and the page in a real headless browser."""

import base64
import io
import re

import numpy as np
import pytest

import jaxface
from jaxface.viz.labelreport import label_report

from .browser import REASON, browser, chrome

pytestmark = pytest.mark.xdist_group("labelreport")  # one worker draws the page once


@pytest.fixture(scope="module")
def labelled():
    """A labelling's take and report as ``label_take`` returns them, made by hand (the command's
    own test runs the labeller and writes the page): 41 markers, 300 frames at 60 fps, markers
    missing in runs, ghosts, uncertain and mended labels, two frames registered afresh."""
    rng = np.random.default_rng(0)
    T, M = 300, 41
    names = tuple(f"M{m:02d}" for m in range(M))
    src = np.tile(np.arange(M), (T, 1))
    for m in range(M):
        for _ in range(2):
            a = int(rng.integers(0, T - 40))
            src[a:a + int(rng.integers(5, 40)), m] = -1
    markers = np.where((src >= 0)[..., None], rng.normal(0, 30, (1, M, 3)), np.nan)
    take = jaxface.Take(markers.astype(np.float32), names, 60.0, "mm")
    labelled = (src >= 0).sum(1)
    ghosts = rng.integers(3, 8, T)
    report = {"source": src, "labelled": labelled, "ghosts": ghosts, "missing": M - labelled,
              "uncertain": rng.integers(0, 2, T), "relabelled": rng.integers(0, 3, T),
              "withdrawn": rng.integers(0, 2, T), "registered": np.isin(np.arange(T), [0, 150]),
              "uncertain_kept": False}
    report["totals"] = {k: int(np.sum(report[k])) for k in
                        ("labelled", "ghosts", "missing", "uncertain", "relabelled",
                         "withdrawn", "registered")}
    report["totals"]["points"] = int(labelled.sum() + ghosts.sum() + report["uncertain"].sum())
    return take, report


@pytest.fixture(scope="module")
def page(labelled, tmp_path_factory):
    take, report = labelled
    out = tmp_path_factory.mktemp("labelreport") / "labels.html"
    held = label_report(out, take, report, title="raw.c3d", template="rom.trc")
    return out, held


def _images(page):
    import imageio.v2 as imageio

    return [imageio.imread(io.BytesIO(base64.b64decode(b)))[..., :3].astype(float)
            for b in re.findall(r'src="data:image/png;base64,([^"]+)"', page)]


def test_the_page_shows_the_labelling(labelled, page):
    lab, rep = labelled
    out, held = page
    assert held["sections"] == ["Summary", "Frame by frame", "Markers", "Frames to look at"]
    page = out.read_text()
    tot = rep["totals"]
    assert f"{tot['labelled']:,}" in page and "rom.trc" in page and "<title>raw.c3d" in page
    assert f"{tot['withdrawn']:,}" in page
    # the markers' table names every marker, the worst frame is listed
    assert all(n in page for n in lab.names)
    worst = int(np.argmax(rep["missing"]))
    assert f"<td>{worst}</td>" in page
    counts, chart = _images(page)
    for img in (counts, chart):
        assert img.std() > 10  # lines and labels, not a blank
    # the gap chart: white where labelled, dark red where a marker has no label
    red = (chart[..., 0] > 100) & (chart[..., 1] < 60) & (chart[..., 2] < 60)
    assert red.mean() > 0.005
    # the counts: the four coloured lines are there (labelled green, missing red)
    green = (counts[..., 1] > 150) & (counts[..., 0] < 100) & (counts[..., 2] < 150)
    assert green.sum() > 200


@pytest.mark.skipif(browser() is None, reason=REASON)
def test_the_page_opens_in_a_real_browser(labelled, page, tmp_path):
    """Headless Chromium (Debian's; nothing is downloaded): no console errors, both pictures
    decode, the tables are there, and the screenshot is not blank."""
    lab, _ = labelled
    out, _ = page
    with chrome(tmp_path / "profile") as d:
        d.get(out.as_uri())
        assert d.execute_script("return document.readyState") == "complete"
        imgs = d.execute_script("return Array.from(document.images).map(i => [i.complete, "
                                "i.naturalWidth, i.naturalHeight])")
        assert len(imgs) == 2 and all(c and w > 0 and h > 0 for c, w, h in imgs), imgs
        rows = d.execute_script("return document.querySelectorAll('tr').length")
        assert rows > lab.n_markers
        assert not [e for e in d.get_log("browser") if e["level"] == "SEVERE"]
        assert "raw.c3d" in d.title
        png = d.get_screenshot_as_png()
    import imageio.v2 as imageio

    shot = imageio.imread(io.BytesIO(png))[..., :3].astype(float)
    assert shot.std() > 10 and (shot < 128).mean() > 0.002

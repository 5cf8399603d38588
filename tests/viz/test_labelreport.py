"""The labelling page (``jaxface label --report``): its sections, its pictures by their pixels,
and the page in a real headless browser."""

import base64
import io
import re
import shutil

import numpy as np
import pytest

import jaxface
from jaxface.capture.label import build_template, label_take
from jaxface.datasets.corrupt import corrupt
from jaxface.viz.labelreport import label_report

pytestmark = pytest.mark.xdist_group("labelreport")  # one worker labels the take once


@pytest.fixture(scope="module")
def labelled():
    take = jaxface.synth.demo_scene(n_frames=240, noise_mm=0.0).take
    raw, _ = corrupt(take.frames(0, 60), seed=2)
    lab, rep = label_take(raw, build_template(take.frames(120, 240)))
    return take, raw, lab, rep


def _images(page):
    import imageio.v2 as imageio

    return [imageio.imread(io.BytesIO(base64.b64decode(b)))[..., :3].astype(float)
            for b in re.findall(r'src="data:image/png;base64,([^"]+)"', page)]


def test_the_page_shows_the_labelling(labelled, tmp_path):
    take, raw, lab, rep = labelled
    out = tmp_path / "labels.html"
    held = label_report(out, lab, rep, title="raw.c3d", template="rom.trc")
    assert held["sections"] == ["Summary", "Frame by frame", "Markers", "Frames to look at"]
    page = out.read_text()
    tot = rep["totals"]
    assert f"{tot['labelled']:,}" in page and "rom.trc" in page and "<title>raw.c3d" in page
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


def _browser():
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    try:
        import selenium  # noqa: F401
    except ImportError:
        return None
    return (chromium, driver) if chromium and driver else None


@pytest.mark.skipif(_browser() is None, reason="Debian's chromium + chromium-driver and "
                    "selenium are needed (.ci/run installs them)")
def test_the_page_opens_in_a_real_browser(labelled, tmp_path):
    """Headless Chromium (Debian's; nothing is downloaded): no console errors, both pictures
    decode, the tables are there, and the screenshot is not blank."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    _, _, lab, rep = labelled
    out = tmp_path / "labels.html"
    label_report(out, lab, rep, title="raw.c3d")
    chromium, driver = _browser()
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--disable-background-networking", "--disable-component-update",
              "--disable-sync", "--no-first-run", "--window-size=1200,900",
              f"--user-data-dir={tmp_path / 'profile'}"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    d = webdriver.Chrome(service=Service(executable_path=driver), options=opts)
    try:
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
    finally:
        d.quit()
    import imageio.v2 as imageio

    shot = imageio.imread(io.BytesIO(png))[..., :3].astype(float)
    assert shot.std() > 10 and (shot < 128).mean() > 0.002

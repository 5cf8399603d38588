"""Pictures are tested by their pixels: frames that differ give panels that differ, colour maps
span their range, markers are drawn where they are, the camera stays put."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import jaxface
from jaxface.io.h5 import write_arrays
from jaxface.viz.takeview import ResultView, local_maxima, pick_peaks

from ..conftest import needs_render
from .browser import REASON, browser, chrome

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
W, H = 320, 360  # panel size used here (small: fast)


@pytest.fixture(scope="module")
def res(tmp_path_factory, demo, demo_rec):
    """The 120-frame demo take: jaw open peaks at frame 27, smile at 66."""
    d = tmp_path_factory.mktemp("render")
    p = d / "demo.h5"
    demo_rec.reconstruct_to_h5(demo.take, p)
    truth = d / "truth.h5"
    write_arrays(truth, vertices=demo.truth(), rest_vertices=demo.mesh.vertices,
                 faces=demo.mesh.faces, units="cm", fps=demo.take.fps)
    smooth = d / "smooth.h5"
    jaxface.Reconstructor(demo.mesh, demo.rig, smoothing=0.5,
                          method="rbf").reconstruct_to_h5(demo.take, smooth)
    return {"result": p, "truth": truth, "smooth": smooth, "dir": d}


def _read(p):
    import imageio.v2 as imageio

    return imageio.imread(p)[..., :3].astype(np.float64)


def _panels(img, n):
    return [img[:, i * (img.shape[1] // n):(i + 1) * (img.shape[1] // n)] for i in range(n)]


def _face(panel):
    """The face part of a panel: below the caption, above the colour bar."""
    h = panel.shape[0]
    return panel[int(0.08 * h):int(0.82 * h)]


def _chroma(img):
    return img / np.maximum(img.sum(-1, keepdims=True), 1.0)


def test_pick_peaks():
    t = np.arange(300)
    s = 5 * np.exp(-((t - 50) / 8.0) ** 2) + 2 * np.exp(-((t - 200) / 8.0) ** 2)
    s += 0.05 * np.exp(-((t - 120) / 3.0) ** 2)  # a ripple under 10 % of the largest
    assert pick_peaks(s, 5) == [50, 200]
    assert pick_peaks(s, 1) == [50]
    assert len(pick_peaks(np.zeros(10), 3)) == 1  # a still take still gives one frame
    assert pick_peaks(s, 5, min_height=0.0) == [50, 120, 200]


def test_local_maxima_are_scipy_s():
    """The peaks the pictures pick are SciPy's local maxima (flat tops at their middle, the
    ends never), found without importing scipy.signal in the command."""
    from scipy.signal import find_peaks

    rng = np.random.default_rng(0)
    for n in (0, 1, 2, 3, 4, 7, 50, 400):
        for _ in range(20):  # integers: many flat tops and flat valleys
            x = rng.integers(0, 4, n).astype(float)
            np.testing.assert_array_equal(local_maxima(x), find_peaks(x)[0])
    x = np.array([0, 1, 1, 1, 1, 0, 2, 2, 3, 3, 0, 5, 5])
    assert local_maxima(x).tolist() == [2, 8]  # the middle, rounded down; a rising end is none


def test_result_view_markers_and_motion(res, demo):
    with jaxface.open_result(res["result"]) as r:
        v = ResultView(r)
        assert v.peaks(5) == [27, 66]
        P = v.frame(27)
        X, S = v.measured(27), v.driven(P)
        # the measured markers in mesh space, not the rig's points: they moved with the jaw
        assert np.nanmax(np.linalg.norm(X - v.cp, axis=1)) > 2.0  # cm
        # rbf interpolates: each measured marker sits on the surface point it drives
        np.testing.assert_allclose(X, S, atol=2e-3)
        np.testing.assert_allclose(v.displacement(v.neutral_frame), 0.0, atol=1e-4)
        assert v.displacement(27).max() > 20.0  # mm


@needs_render
def test_strip_panels_differ_and_show_peaks(res):
    from jaxface.viz.render import render_result

    out = res["dir"] / "peaks.png"
    info = render_result(res["result"], out, size=(W, H), progress=False)
    assert info["frames"] == [27, 66]  # the motion peaks by default
    for color in ("displacement", "skin"):
        out = res["dir"] / f"strip_{color}.png"
        render_result(res["result"], out, "0,27,66", size=(W, H), progress=False, color=color)
        img = _read(out)
        assert img.shape == (H, 3 * W, 3)
        a, b, c = (_face(p) for p in _panels(img, 3))
        for x, y in ((a, b), (b, c), (a, c)):
            assert np.abs(x - y).mean() > 1.0, color  # different shapes, different pixels
        # the caption (frame number and time) is burned in and differs
        caps = [p[: int(0.06 * H), : W // 2] for p in _panels(img, 3)]
        assert np.abs(caps[0] - caps[1]).sum() > 0 and (caps[0] < 100).any()


@needs_render
def test_movie_frames_differ(res):
    import imageio.v2 as imageio

    from jaxface.viz.render import render_result

    for ext in ("gif", "mp4"):
        out = res["dir"] / f"m.{ext}"
        render_result(res["result"], out, "0:40:8", size=(W, H), progress=False)
        frames = [np.asarray(f)[..., :3].astype(float) for f in imageio.mimread(out)]
        assert len(frames) == 5
        diffs = [np.abs(_face(frames[i + 1]) - _face(frames[i])).mean() for i in range(4)]
        assert min(diffs) > 0.3, (ext, diffs)


@needs_render
def test_colour_range_spans_with_markers(res):
    from jaxface.viz.render import render_result
    from jaxface.viz.scene import FrameRenderer

    out = res["dir"] / "disp.png"
    render_result(res["result"], out, "27", markers=True, size=(W, H), progress=False,
                  labels=False)
    face = _face(_read(out))
    skin = face[(face.sum(-1) < 720) & ~(face[..., 2] > face[..., 0] + 60)]  # not bg/marker
    ch = _chroma(skin)
    # YlOrRd: pale yellow where nothing moves, dark red at the jaw: both on the face
    assert ((ch[:, 1] > 0.33) & (skin.sum(-1) > 400)).mean() > 0.05  # pale (g ~ r)
    assert (ch[:, 0] > 0.6).mean() > 0.03  # red
    # the mesh's mapper holds the range asked for, with or without a marker layer
    with jaxface.open_result(res["result"]) as r:
        for markers in (False, True):
            fr = FrameRenderer(r.faces, r.vertices.shape[1], scalars=True, clim=(0, 7),
                               markers=markers, points=markers, window_size=(W, H))
            try:
                fr.render(r.vertices[3], scalars=np.linspace(0, 7, r.vertices.shape[1]),
                          markers=r.file["rig/control_points"][()] if markers else None)
                assert tuple(fr.mesh_actor.mapper.scalar_range) == (0.0, 7.0)
            finally:
                fr.close()


@needs_render
def test_markers_drawn_where_they_are(res):
    from jaxface.viz.scene import FrameRenderer

    with jaxface.open_result(res["result"]) as r:
        v = ResultView(r)
        P = v.frame(27)
        X = v.measured(27)
        fr = FrameRenderer(v.faces, v.V, markers=True, points=True, bounds=v.bounds([27]),
                           window_size=(W, H))
        try:
            img = fr.render(P, markers=X, points=v.driven(P)).astype(float)
            px = np.round(fr.project(X)).astype(int)
            front = X[:, 2] > np.percentile(X[:, 2], 30)  # markers facing the camera
            hit = []
            for (c, row), f in zip(px, front, strict=True):
                if f and 0 <= row < H and 0 <= c < W:
                    b = img[row, c]
                    hit.append(b[2] > b[0] + 60 and b[2] > b[1] + 30)  # marker blue
            assert np.mean(hit) > 0.9, np.mean(hit)
            # where the chin marker was at rest (it moved 4 cm down): no marker now
            chin = int(np.argmin(v.cp[:, 1]))
            c, row = np.round(fr.project(v.cp[[chin]])[0]).astype(int)
            b = img[row, c]
            assert not (b[2] > b[0] + 60 and b[2] > b[1] + 30)
        finally:
            fr.close()


@needs_render
def test_camera_is_fixed(demo):
    from jaxface.viz.scene import FrameRenderer

    Vx = demo.mesh.vertices
    fr = FrameRenderer(demo.mesh.faces, len(Vx), window_size=(W, H))
    try:
        a = fr.render(Vx).astype(float)
        cam = fr.pl.camera_position
        b = fr.render(Vx + np.array([2.0, 0.0, 0.0])).astype(float)  # the head moves 2 cm
        assert fr.pl.camera_position == cam

        def cx(img):
            m = np.abs(img - 255).sum(-1) > 30
            return np.nonzero(m)[1].mean()

        assert cx(b) - cx(a) > 10  # the face moved across the picture: the camera did not
    finally:
        fr.close()


@needs_render
def test_each_frame_shows_its_own_caption(demo):
    """The caption's text changes from frame to frame (one text actor, its text set anew):
    the same face with another caption differs in the top-left corner only, and a frame
    with the first caption again is the first picture."""
    from jaxface.viz.scene import FrameRenderer

    Vx = demo.mesh.vertices
    fr = FrameRenderer(demo.mesh.faces, len(Vx), window_size=(W, H))
    try:
        a = fr.render(Vx, caption="frame 1").astype(int)
        b = fr.render(Vx, caption="frame 2222   37.03 s").astype(int)
        c = fr.render(Vx, caption="frame 1").astype(int)
        d = fr.render(Vx).astype(int)  # no caption: none drawn
    finally:
        fr.close()
    rows, cols = np.nonzero(np.abs(a - b).sum(-1))
    assert len(rows) > 50 and rows.max() < 0.15 * H and cols.max() < 0.5 * W
    np.testing.assert_array_equal(a, c)
    top = (slice(0, int(0.15 * H)), slice(0, W // 2))
    assert (np.abs(d[top] - 255).sum(-1) > 30).sum() < (np.abs(a[top] - 255).sum(-1) > 30).sum()


@needs_render
def test_compare_has_a_difference_panel(res):
    from jaxface.viz.render import render_result

    out = res["dir"] / "cmp.png"
    render_result(res["result"], out, "27", compare=res["smooth"], size=(W, H),
                  progress=False)
    img = _read(out)
    assert img.shape == (H, 3 * W, 3)
    diff = _face(_panels(img, 3)[2])
    on = diff[np.abs(diff - 255).sum(-1) > 30]
    assert on.std(axis=0).max() > 10  # the difference map varies over the face
    out = res["dir"] / "err.png"
    render_result(res["result"], out, "27", truth=res["truth"], markers=True, size=(W, H),
                  progress=False, labels=False)
    face = _face(_read(out))
    skin = face[(face.sum(-1) < 720) & ~(face[..., 2] > face[..., 0] + 60)]
    assert (_chroma(skin)[:, 0] > 0.6).mean() > 0.005  # error colours with markers drawn
    assert ((_chroma(skin)[:, 1] > 0.33) & (skin.sum(-1) > 400)).mean() > 0.05
    with pytest.raises(jaxface.JaxfaceError, match="--frames"):
        render_result(res["result"], out, "999", progress=False)
    with pytest.raises(jaxface.JaxfaceError, match="--frames"):
        render_result(res["result"], out, "5:1:-1:9", progress=False)
    with pytest.raises(jaxface.JaxfaceError, match="expected .png, .mp4 or .gif"):
        render_result(res["result"], res["dir"] / "x.jpg", "1", progress=False)
    with pytest.raises(jaxface.JaxfaceError, match="folder does not exist"):
        render_result(res["result"], res["dir"] / "nope" / "x.png", "1", progress=False)


def test_render_without_egl_fails_cleanly(res, tmp_path):
    """Where libEGL cannot load, VTK would segfault: the command says what to install."""
    fake = tmp_path / "lib"
    fake.mkdir()
    for n in ("libEGL.so.1", "libEGL.so"):
        (fake / n).write_bytes(b"not a library")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "JAXFACE_RENDER_PROBE")}
    env.update(VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow", LD_LIBRARY_PATH=str(fake))
    for cmd in (["render", str(res["result"]), "-o", str(tmp_path / "x.png")],
                ["report", str(res["result"]), "-o", str(tmp_path / "x.html")]):
        p = subprocess.run([sys.executable, "-m", "jaxface.cli", *cmd], capture_output=True,
                           text=True, env=env, cwd=ROOT, timeout=300)
        assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
        assert "apt-get install libegl1 libgl1-mesa-dri" in p.stderr
        assert "Traceback" not in p.stderr
    assert not list(tmp_path.glob("*.png")) and not list(tmp_path.glob("*.html"))


@pytest.fixture(scope="module")
def report(res, tmp_path_factory):
    """The report of the demo take with its truth (the page and what build_report returned)."""
    from jaxface.viz.report import build_report

    out = tmp_path_factory.mktemp("report") / "r.html"
    return out, build_report(res["result"], out, truth=res["truth"], size=(W, H))


@needs_render
def test_report_is_self_contained(res, report, tmp_path):
    import base64
    import re

    from jaxface.viz.report import build_report

    out, rep = report
    assert rep["peaks"] == [27, 66]
    assert {"Run", "Checks", "Gaps", "Stabilisation", "Rig fit", "Motion", "Peaks",
            "Error against the truth"} <= set(rep["sections"])
    page = out.read_text()
    # the Checks section: what jaxface check finds in the take as read
    from jaxface.capture.checks import check_take

    with jaxface.open_result(res["result"]) as r:
        f = r.file
        raw = jaxface.Take(f["take/raw_markers" if "take/raw_markers" in f else "take/markers"][()],
                           tuple(n.decode() if isinstance(n, bytes) else n
                                 for n in f["take/names"][()]), r.fps, r.units)
    assert rep["checks"] == [x.line() for x in check_take(raw, cheap=True)]
    import html as _html

    assert all(_html.escape(c) in page for c in rep["checks"])
    srcs = re.findall(r'src="([^"]+)"', page)
    assert len(srcs) >= 5 and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "http://" not in page and "https://" not in page  # opens from disk, no server
    import imageio.v2 as imageio

    for s in srcs:  # every image decodes to a picture that is not blank
        img = imageio.imread(base64.b64decode(s.split(",", 1)[1]))
        assert img.ndim == 3 and img[..., :3].std() > 5
    assert rep["error_mm"]["covered"]["mean"] > 0
    with pytest.raises(jaxface.JaxfaceError, match="no marker named"):
        build_report(res["result"], tmp_path / "x.html", markers=["Nope"])
    with pytest.raises(jaxface.JaxfaceError, match="expected an .html file"):
        build_report(res["result"], tmp_path / "x.png")
    assert not (tmp_path / "x.html").exists()


@needs_render
@pytest.mark.skipif(browser() is None, reason=REASON)
def test_report_opens_in_a_real_browser(report, tmp_path):
    """The report in headless Chromium (Debian's; nothing is downloaded): it loads with no
    console errors, every image decodes, and a screenshot of it is not blank."""
    out, _ = report
    with chrome(tmp_path / "profile") as d:
        d.get(out.as_uri())
        assert d.execute_script("return document.readyState") == "complete"
        imgs = d.execute_script(
            "return Array.from(document.images).map(i => [i.complete, i.naturalWidth, "
            "i.naturalHeight, i.alt])")
        assert len(imgs) >= 4
        assert all(c and w > 0 and h > 0 for c, w, h, _ in imgs), imgs
        errors = [e for e in d.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, errors
        assert "demo.h5" in d.title
        png = d.get_screenshot_as_png()
    import io

    import imageio.v2 as imageio

    shot = imageio.imread(io.BytesIO(png))[..., :3].astype(float)
    assert shot.std() > 10 and (shot < 128).mean() > 0.002  # text and pictures, not blank


def test_layout_equations_with_plain_h5py(tmp_path, demo, demo_rec, demo_head):
    """docs/hdf5-layout.md: the head motion re-applied and the markers' anchors, read back with
    h5py alone."""
    import h5py

    p = tmp_path / "head.h5"
    demo_rec.reconstruct_to_h5(demo.take, p, head=demo_head)
    with h5py.File(p, "r") as f:
        P = f["animation/vertices"][()].astype(np.float64)
        W, D = f["animation/operator"][()], f["animation/marker_motion"][()]
        base = f["animation/base"][()]
        R, t = f["animation/head_rotation"][()], f["animation/head_translation"][()]
        U = base[None] + np.einsum("vm,tmk->tvk", W, D)
        np.testing.assert_allclose(np.einsum("tvk,tjk->tvj", U, R) + t[:, None], P, atol=2e-4)
        idx, w = f["rig/marker_vertices"][()], f["rig/marker_weights"][()]
        rest = f["mesh/vertices"][()]
        np.testing.assert_allclose(np.einsum("mk,mkd->md", w, rest[idx]),
                                   f["rig/control_points"][()], atol=1e-6)
        assert f["take/head_residual"].shape == (demo.take.n_frames,)
    with jaxface.open_result(p) as r:  # measured markers follow the head that was kept
        v = ResultView(r)
        X, S = v.measured(60), v.driven(v.frame(60))
        np.testing.assert_allclose(X, S, atol=5e-3)


@needs_render
def test_labels_only_with_the_flag(res, tmp_path):
    """A single frame with --markers has no labels unless --labels is given."""
    import imageio.v2 as imageio

    from jaxface.cli import main

    base = ["render", str(res["result"]), "--frames", "30", "--markers", "--no-progress"]
    assert main(base + ["-o", str(tmp_path / "plain.png")]) == 0
    assert main(base + ["--labels", "-o", str(tmp_path / "labels.png")]) == 0
    plain = imageio.imread(tmp_path / "plain.png").astype(int)
    labelled = imageio.imread(tmp_path / "labels.png").astype(int)
    assert plain.shape == labelled.shape
    assert np.abs(plain - labelled).max() > 100  # the names are drawn only with the flag


def test_colour_range_reaches_the_largest_value(res):
    """The bar's top is the largest value over the frames drawn (and the take's sample), not a
    percentile: a single frame's range ends at that frame's maximum."""
    from jaxface.viz.takeview import ResultView

    with jaxface.open_result(res["result"]) as r:
        v = ResultView(r)
        lo, hi = v.ranges([27])
        top = max(float(v.displacement(t)[v.mask].max()) for t in v.sample([27]))
        assert lo == 0.0 and hi == pytest.approx(top)
        assert hi >= float(v.displacement(27)[v.mask].max())


@needs_render
def test_clipped_colours_are_marked(res, tmp_path):
    import imageio.v2 as imageio

    from jaxface.cli import main
    from jaxface.viz.scene import ABOVE_COLOR

    assert ABOVE_COLOR == "#d400ff"  # purple, shaded on the mesh: blue and red high, no green
    counts = []
    for extra in ([], ["--max-mm", "1"]):
        out = tmp_path / f"f{len(extra)}.png"
        assert main(["render", str(res["result"]), "--frames", "27", "--no-progress", "-o",
                     str(out), *extra]) == 0
        r, g, b = np.moveaxis(imageio.imread(out)[..., :3].astype(int), -1, 0)
        counts.append(int(((g < 40) & (b > 100) & (r > 60) & (b > r)).sum()))
    assert counts[1] > 20 * max(counts[0], 1)  # the jaw beyond 1 mm is purple, not dark red


def _open_sphere(flip=False):
    """A closed sphere (cm) with a round opening facing the camera (+Z)."""
    th, ph = np.meshgrid(np.linspace(0.25, np.pi, 40), np.linspace(0, 2 * np.pi, 60,
                                                                   endpoint=False))
    V = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1) * 10.0
    V = V.reshape(-1, 3)
    idx = np.arange(V.shape[0]).reshape(60, 40)
    F = []
    for i in range(60):
        for j in range(39):
            a, b = idx[i, j], idx[(i + 1) % 60, j]
            c, d = idx[(i + 1) % 60, j + 1], idx[i, j + 1]
            F.append([a, d, c, b])  # normals outward
    F = np.asarray(F)
    return V, (F[:, ::-1] if flip else F)


@needs_render
@pytest.mark.parametrize("flip", [False, True])
def test_openings_show_what_is_behind_not_the_inside(tmp_path, flip):
    """Through an opening (an open mouth, an eye) the picture shows the background, not the
    inside of the head, whichever way the mesh's faces wind."""
    import imageio.v2 as imageio

    from jaxface.viz.scene import render_frame

    V, F = _open_sphere(flip)
    out = tmp_path / "s.png"
    render_frame(V, F, str(out), window_size=(200, 200))
    img = imageio.imread(out)[..., :3].astype(int)
    centre = img[90:110, 90:110]
    assert (centre.min(axis=-1) > 245).all()  # white background through the opening
    ring = img[100, 20:40]
    assert (ring.sum(-1) < 700).any()  # the sphere itself is drawn


@pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian's chromium not installed")
def test_screenshot_of_a_page(tmp_path):
    import imageio.v2 as imageio

    from jaxface.viz.report import screenshot

    page = tmp_path / "p.html"
    page.write_text("<html><body style='margin:0;background:#fff'>"
                    "<div style='width:200px;height:100px;background:#00f'></div></body></html>")
    assert screenshot(page, tmp_path / "p.png", window=(400, 300))
    img = imageio.imread(tmp_path / "p.png")[..., :3].astype(int)
    assert img.shape[:2] == (300, 400)
    blue = (img[..., 2] > 200) & (img[..., 0] < 60)
    assert 0.1 < blue.mean() < 0.25  # the 200 x 100 box of a 400 x 300 page

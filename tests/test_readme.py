"""README's commands, run exactly as written there, in order, in one fresh folder.

Every ``bash``, ``python`` and ``toml`` block after the Quick start is run (the Quick start's
two commands are what ``.ci/run`` itself runs). The walkthrough runs in bash as a reader would
type it (activating the environment, each command its own process); in the later blocks each
``jaxface`` line runs in this process with its arguments exactly as written (``shlex``), and each
``python`` block too, which saves each start-up and shares the compiled code; every other line
runs in bash. The folder gets what a
reader's checkout has: a ``.venv`` (the environment running the tests), ``docs/`` and
``scripts/``. The blocks that use the ICT-FaceKit face and AnimFace takes get those files from
``../shared/data`` and skip without it; the export check needs Blender and the glTF validator,
and skips without them.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: one worker runs this file, in order: the export check reads what the walkthrough wrote
#: (README's test command schedules by these groups, ``--dist loadgroup``)
pytestmark = pytest.mark.xdist_group("readme")
README = ROOT / "README.md"
SHARED_FILES = {"ict_face_neutral.obj": "ict/ict_face_neutral.obj",
                "ict_face.npz": "ict/ict_face.npz", "JawMoCap.trc": "animface/JawMoCap.trc"}
NEEDS_TOOLS = ("scripts/check_exports.py", "scripts/blender_import.py")


def blocks() -> list[tuple[str, str, str]]:
    """(section, language, text) of every fenced block after the Quick start."""
    out, section = [], ""
    text = README.read_text()
    for m in re.finditer(r"^## ([^\n]+)$|^```(\w+)\n(.*?)^```$", text, re.M | re.S):
        if m.group(1):
            section = m.group(1).strip()
        elif section != "Quick start":
            out.append((section, m.group(2), m.group(3)))
    return out


def shared_data() -> Path | None:
    base = os.environ.get("JAXFACE_SHARED")
    d = Path(base) / "data" if base else ROOT.parent / "shared" / "data"
    return d if d.is_dir() else None


def _needs_shared(text: str) -> bool:
    return any(name in text for name in SHARED_FILES)


def _folder(tmp: Path) -> Path:
    """A folder laid out like the reader's checkout."""
    venv = tmp / ".venv"
    if sys.prefix != sys.base_prefix:
        venv.symlink_to(sys.prefix)
    else:  # tests run outside a venv: an activate script that finds this interpreter's tools
        (venv / "bin").mkdir(parents=True)
        (venv / "bin" / "activate").write_text(
            f'export PATH="{Path(sys.executable).parent}:$PATH"\n')
    for name in ("docs", "scripts"):
        (tmp / name).symlink_to(ROOT / name)
    return tmp


def _run_bash(text: str, cwd: Path, skip_lines=(), activated=True) -> None:
    """Run lines in bash; ``activated``: in the shell the walkthrough left, with the venv
    activated (every block after the walkthrough reads so)."""
    script = "\n".join(ln for ln in text.replace("\\\n", " ").splitlines()
                       if not any(s in ln for s in skip_lines))
    if activated:
        script = "source .venv/bin/activate\n" + script
    env = {**os.environ, "MPLBACKEND": "Agg"}
    env.pop("VIRTUAL_ENV", None)
    p = subprocess.run(["bash", "-e", "-c", script], cwd=cwd, capture_output=True, text=True,
                       env=env, timeout=600)
    assert p.returncode == 0, f"README block failed ({p.returncode}):\n{script}\n{p.stdout}\n" \
                              f"{p.stderr}"


def _run_in_process(text: str, cwd: Path, skip_lines=()) -> None:
    import shlex

    from jaxface.cli import main

    for line in text.replace("\\\n", " ").splitlines():
        if not line.strip() or any(s in line for s in skip_lines):
            continue
        if not line.startswith("jaxface "):
            _run_bash(line, cwd)
            continue
        old = os.getcwd()
        os.chdir(cwd)
        try:
            argv = shlex.split(line, comments=True)[1:]
            assert main(argv) == 0, line
        finally:
            os.chdir(old)


def _run_block(lang: str, text: str, cwd: Path, skip_lines=(), shell=True) -> None:
    if lang == "bash" and not shell:
        _run_in_process(text, cwd, skip_lines)
    elif lang == "bash":
        _run_bash(text, cwd, skip_lines, activated=False)  # the walkthrough activates itself
    elif lang == "python" and not shell:  # in this process, as the commands run
        import contextlib
        import io

        old = os.getcwd()
        os.chdir(cwd)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                exec(compile(text, "README.md (python block)", "exec"), {"__name__": "__main__"})
        finally:
            os.chdir(old)
    elif lang == "python":
        p = subprocess.run([sys.executable, "-c", text], cwd=cwd, capture_output=True,
                           text=True, timeout=600)
        assert p.returncode == 0, f"README python block failed:\n{text}\n{p.stderr}"
    elif lang == "toml":
        m = re.search(r"jaxface batch (\S+\.toml)", README.read_text())
        assert m, "a toml block but no 'jaxface batch NAME.toml' command to use it"
        (cwd / m.group(1)).write_text(text)
    else:
        raise AssertionError(f"README: a {lang!r} block the test does not know how to run")


@pytest.fixture(scope="module")
def checkout(tmp_path_factory):
    return _folder(tmp_path_factory.mktemp("readme"))


def test_readme_has_the_walkthrough():
    got = blocks()
    assert got[0][0] == "Walkthrough" and got[0][2].startswith("source .venv/bin/activate\n")
    langs = {lang for _, lang, _ in got}
    assert langs <= {"bash", "python", "toml"}, langs
    assert "jaxface demo -o demo/rbf.h5 --out-dir demo --method rbf" in got[0][2]


def test_ci_runs_the_readme_test_command():
    """.ci/run ends with exactly the Quick start's test command (and fails on exit 5)."""
    quick = README.read_text().split("## Quick start", 1)[1].split("## ", 1)[0]
    cmd = re.findall(r"^(\.venv/bin/python -m pytest[^\n]*)$", quick, re.M)
    assert len(cmd) == 1, cmd
    ci = (ROOT / ".ci" / "run").read_text()
    assert re.search(r"^" + re.escape(cmd[0]) + r"$", ci, re.M), cmd[0]
    assert '"$rc" -eq 5' in ci


def test_readme_blocks_run_as_written(checkout):
    """Every block without the shared data, its jaxface commands run by the command line's
    main() in this process (what the installed command calls; one start-up for all), the other
    lines in bash. The walkthrough's shell itself is checked apart: the activated venv has the
    installed `jaxface` command."""
    walk = blocks()[0][2].splitlines()
    _run_bash("\n".join([walk[0], "jaxface --version"]), checkout, activated=False)
    for _section, lang, text in blocks():
        if _needs_shared(text):
            continue
        _run_block(lang, text, checkout, skip_lines=NEEDS_TOOLS, shell=False)
    for name in ("demo/surface.h5", "demo/peaks.png", "demo/surface.html", "demo/surface.pc2",
                 "demo/api.h5", "demo/take.mp4", "demo/surface.glb", "day/batch_summary.json"):
        assert (checkout / name).is_file(), name
    assert len(list((checkout / "demo" / "frames").glob("*.obj"))) == 60  # --frames 0::10


def test_readme_blocks_on_real_data_run_as_written(checkout):
    data = shared_data()
    if data is None:
        pytest.skip("no ../shared/data (the ICT-FaceKit face and AnimFace takes)")
    for name, rel in SHARED_FILES.items():
        if not (checkout / name).exists():
            (checkout / name).symlink_to(data / rel)
    ran = 0
    for _section, lang, text in blocks():
        if _needs_shared(text):
            _run_block(lang, text, checkout, shell=False)
            ran += 1
    assert ran >= 2
    for name in ("rig.json", "jaw.h5", "strip.png", "jaw.c3d", "jaw.csv", "jaw_first_10s.trc",
                 "synth.h5", "errors.json", "heat.png"):
        assert (checkout / name).is_file(), name
    # the README's pictures come from the current code: the strip these commands drew is the
    # one in docs/img (scripts/readme_pictures.py makes both), and what it shows is quoted
    # nowhere but in docs/img/figures.json
    import imageio.v2 as imageio
    import numpy as np

    made = imageio.imread(checkout / "strip.png")[..., :3].astype(float)
    kept = imageio.imread(ROOT / "docs" / "img" / "jawmocap_strip.png")[..., :3].astype(float)
    assert made.shape == kept.shape, "docs/img is stale: python scripts/readme_pictures.py"
    assert np.abs(made - kept).mean() < 2.0, "docs/img is stale: python scripts/readme_pictures.py"
    figures = json.loads((ROOT / "docs" / "img" / "figures.json").read_text())
    import jaxface
    from jaxface.viz.takeview import ResultView

    with jaxface.open_result(checkout / "jaw.h5") as r:
        v = ResultView(r)
        assert [v.neutral_frame, v.V] == [figures["neutral_frame"], figures["vertices"]]
        assert sorted(v.peaks(4)) == figures["strip_frames"]


def _missing() -> str:
    """What of Blender and the npm gltf-validator is not installed ('' when both are)."""
    gone = [what for what, ok in (
        ("Blender", shutil.which("blender")),
        ("the npm gltf-validator", (ROOT / ".ci" / "node" / "node_modules").is_dir()))
        if not ok]
    return " and ".join(gone)


def test_readme_export_check_runs_as_written(checkout):
    if _missing():
        pytest.skip(f"{_missing()} not installed (.ci/run installs them)")
    if not (checkout / "demo" / "surface.h5").is_file():
        test_readme_blocks_run_as_written(checkout)
    lines = [ln for _, lang, text in blocks() if lang == "bash" for ln in text.splitlines()
             if any(s in ln for s in NEEDS_TOOLS)]
    assert lines
    _run_bash("\n".join(lines), checkout)


def test_user_docs_speak_to_users():
    """README and the user docs talk about jaxface, not about how it was made (the research
    history has its own page, docs/research.md)."""
    pages = [README] + [p for p in (ROOT / "docs").glob("*.md") if p.name != "research.md"]
    for page in pages:
        text = page.read_text().lower()
        for word in ("closing note", "the issue", " goal", "todo"):
            assert word not in text, f"{page.name}: {word!r}"
    assert "research.md" in (ROOT / "docs" / "methods.md").read_text()

"""The package's layout, checked as CI would: scripts/check_layout.py counts the top-level
modules, measures every module's length, finds import circles (imports inside functions
count) and imports that go up the stages."""

import importlib.util
import json
import subprocess
import sys

from .conftest import ROOT


def _checker():
    spec = importlib.util.spec_from_file_location("check_layout", ROOT / "scripts" /
                                                  "check_layout.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_layout_holds():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "check_layout.py"), "--json"],
                       capture_output=True, text=True, timeout=60)
    report = json.loads(r.stdout)
    assert report["findings"] == [] and r.returncode == 0, report["findings"]
    assert len(report["top_level"]) <= 12
    assert report["longest"][0] <= 400


def test_the_checker_finds_circles_long_modules_and_upward_imports(tmp_path, monkeypatch):
    """The checker itself: a planted circle (inside a function), a long module and an import
    from an earlier stage to a later one are each found."""
    check = _checker()
    pkg = tmp_path / "jaxface"
    for sub in ("capture", "viz"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "capture" / "a.py").write_text("def f():\n    from . import b\n")
    (pkg / "capture" / "b.py").write_text("from .a import f\n")
    (pkg / "capture" / "c.py").write_text("from ..viz import scene\n")
    (pkg / "viz" / "scene.py").write_text("x = 1\n" * 401)
    monkeypatch.setattr(check, "ROOT", pkg)
    findings = check.check()["findings"]
    assert any("import circle" in f and "capture.a" in f and "capture.b" in f for f in findings)
    assert any("jaxface.viz.scene: 401 lines" in f for f in findings)
    assert any("jaxface.capture.c (capture) imports jaxface.viz.scene (viz)" in f
               for f in findings)
    for i in range(12):
        (pkg / f"m{i}.py").write_text("")
    assert any("modules directly under jaxface/" in f for f in check.check()["findings"])

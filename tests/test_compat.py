"""The module paths of 0.2 and 0.3 keep importing in 0.4, each with a DeprecationWarning that
names the new path, and give the very objects of the new modules."""

import json
import subprocess
import sys
import warnings

import pytest

import jaxface
from jaxface import _moved


def test_old_module_paths_import_with_a_warning():
    """Every old path, imported once in a fresh interpreter (one for all: each path is new to
    it), warns with its new path."""
    code = ("import importlib, json, warnings\nfrom jaxface import _moved\nout = {}\n"
            "for old in sorted(_moved.MODULES):\n"
            "    with warnings.catch_warnings(record=True) as w:\n"
            "        warnings.simplefilter('always')\n"
            "        importlib.import_module(old)\n"
            "    out[old] = [str(x.message) for x in w if x.category is DeprecationWarning]\n"
            "print(json.dumps(out))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.splitlines()[-1])
    assert sorted(got) == sorted(_moved.MODULES)
    for old, new in _moved.MODULES.items():
        assert f"{old} moved to {new}" in " ".join(got[old]), (old, got[old])


def test_old_paths_give_the_new_objects():
    with pytest.warns(DeprecationWarning, match="jaxface.take moved to jaxface.capture.take"):
        from jaxface.take import Take
    assert Take is jaxface.Take
    with pytest.warns(DeprecationWarning, match="jaxface.take.save_take moved to "
                                                 "jaxface.io.save_take"):
        from jaxface.take import save_take
    from jaxface.io import save_take as new_save_take

    assert save_take is new_save_take
    with pytest.warns(DeprecationWarning, match="jaxface.engines"):
        import jaxface.engines.jit as old_jit
    from jaxface.deform.engines import jit

    assert old_jit.deform_take is jit.deform_take  # one module, not a second copy
    with pytest.warns(DeprecationWarning, match="jaxface.io.files"):
        from jaxface.io.files import atomic_output, check_input
    from jaxface.utils import files, outputs

    assert atomic_output is outputs.atomic_output and check_input is files.check_input


def test_modules_that_became_packages_keep_their_names_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        from jaxface.batch import load_manifest, run_batch  # noqa: F401
        from jaxface.evaluate import evaluate_arrays  # noqa: F401
        from jaxface.solve import Solver, solve_weights  # noqa: F401
        from jaxface.viz import FrameRenderer, render_frame, render_result  # noqa: F401
    assert Solver is jaxface.Solver
    with pytest.warns(DeprecationWarning, match="jaxface.evaluate.heatmap moved to "
                                                 "jaxface.viz.heatmap"):
        from jaxface.evaluate import heatmap
    from jaxface.viz.render import heatmap as new

    assert heatmap is new


def test_public_names_and_unknown_ones():
    for name in jaxface.__all__:
        assert getattr(jaxface, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        jaxface.nope  # noqa: B018
    with pytest.raises(ImportError):
        from jaxface.capture import nope  # noqa: F401


def test_python_m_old_native_still_runs():
    r = subprocess.run([sys.executable, "-W", "always::DeprecationWarning", "-m",
                        "jaxface.native"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[0] in {"native", "XLA"}
    assert "jaxface.native moved to jaxface.deform.native" in r.stderr

import os
import pathlib

#: the tests' problems are small: compile time dominates, and LLVM's optimisation of XLA's
#: CPU code (not XLA's own passes: the same fusion and the same float semantics) is skipped.
#: Set before JAX's backend starts; subprocesses inherit it.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_backend_optimization_level=0").strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

# Tests run with x64 enabled and strict dtype and rank promotion, so that any silent promotion
# inside jaxface's jitted code fails here.
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")

#: compiled XLA code is kept for the test run in one folder that both xdist workers and every
#: ``jaxface`` subprocess share (what the installed command does with ~/.cache/jaxface/xla):
#: the same functions on the same shapes compile once per run, not once per process. Made by
#: the controller (pytest_configure), removed when the run ends.
_XLA_ENV = "JAXFACE_TEST_XLA_CACHE"


def _use_run_cache() -> None:
    d = os.environ.get(_XLA_ENV)
    if d and os.path.isdir(d):
        os.environ["JAXFACE_XLA_CACHE"] = d  # subprocesses: jaxface.cli.enable_compile_cache
        jax.config.update("jax_compilation_cache_dir", d)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    else:  # no run folder: subprocesses write nothing into the user's ~/.cache
        os.environ["JAXFACE_XLA_CACHE"] = "0"


def pytest_configure(config):
    if not hasattr(config, "workerinput") and not os.environ.get(_XLA_ENV):
        import tempfile  # the controller, before the workers start

        os.environ[_XLA_ENV] = tempfile.mkdtemp(prefix="jaxface-test-xla-")
        config._jaxface_xla = os.environ[_XLA_ENV]
    _use_run_cache()


def pytest_unconfigure(config):
    d = getattr(config, "_jaxface_xla", None)
    if d:
        import shutil

        shutil.rmtree(d, ignore_errors=True)


ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED = pathlib.Path(os.environ.get("JAXFACE_SHARED", ROOT.parent / "shared")) / "data"
ICT = SHARED / "ict"
ANIMFACE = SHARED / "animface"

needs_ict = pytest.mark.skipif(not (ICT / "ict_face.npz").exists(),
                               reason="../shared/data/ict not present")
needs_animface = pytest.mark.skipif(not (ANIMFACE / "JawMoCap.trc").exists(),
                                    reason="../shared/data/animface not present")


@pytest.fixture(scope="session")
def demo():
    import jaxface

    return jaxface.synth.demo_scene(n_frames=120, noise_mm=0.0)


@pytest.fixture(scope="session")
def model():
    """The demo's blendshape model: the procedural face with its four linear shapes."""
    from jaxface.solve.blendshapes import demo_blendshapes

    return demo_blendshapes()


@pytest.fixture(scope="session")
def rig(model):
    """The demo's 60-marker rig on that face."""
    from jaxface.datasets.synth import procedural_rig

    return procedural_rig(model.mesh)


@pytest.fixture(scope="session")
def demo_rec(demo):
    import jaxface

    return jaxface.Reconstructor(demo.mesh, demo.rig, method="rbf")


@pytest.fixture(scope="session")
def ict():
    d = np.load(ICT / "ict_face.npz")
    import json

    lm = json.loads((ICT / "landmarks_multipie68.json").read_text())
    return d, lm


@pytest.fixture(scope="session")
def ict_face(ict):
    """(mesh of the face region, landmark vertex indices, names, deltas of the region)."""
    import jaxface

    d, lm = ict
    nv, nf = int(d["face_region_nverts"]), int(d["face_region_nfaces"])
    mesh = jaxface.Mesh(d["neutral"][:nv], d["faces"][:nf])
    return mesh, np.asarray(lm["indices"]), [str(n) for n in d["names"]], d["deltas"][:, :nv]


@pytest.fixture(scope="session")
def demo_head(demo):
    """A head motion for the demo take (a 10 degree turn and a 5 cm rise), kept."""
    import numpy as np

    from jaxface.capture.stabilize import Stabilization

    T = demo.take.n_frames
    ang = np.radians(np.linspace(0, 10, T))
    R = np.zeros((T, 3, 3))
    R[:, 0, 0] = R[:, 2, 2] = np.cos(ang)
    R[:, 0, 2], R[:, 2, 0] = np.sin(ang), -np.sin(ang)
    R[:, 1, 1] = 1
    tr = np.zeros((T, 3))
    tr[:, 1] = np.linspace(0, 5, T)
    return Stabilization(demo.take, R, tr, (), np.full(T, -1), np.zeros(T), keep=True)


def _render_problem():
    from jaxface.viz.scene import RenderUnavailableError, ensure_offscreen

    try:
        ensure_offscreen()
    except RenderUnavailableError as exc:
        return str(exc)
    return None


RENDER_PROBLEM = _render_problem()
needs_render = pytest.mark.skipif(RENDER_PROBLEM is not None, reason=str(RENDER_PROBLEM))


#: the longest tests (seconds on 2 cores, from ``--durations``): started first, so that the
#: two xdist workers do not end with one of them running a long test alone
LONGEST_FIRST = (
    "tests/test_readme.py::test_readme_blocks_run_as_written",
    "tests/test_readme.py::test_readme_blocks_on_real_data_run_as_written",
    "tests/batch/test_batch.py::test_batch_runs_resumes_and_reports_failures",
    "tests/capture/test_label.py::test_refit_labels_again_from_what_a_short_template_lacked",
    "tests/commands/test_cli.py::test_installed_command_persists_compiled_code",
    "tests/batch/test_batch.py::test_process_pool_and_dask_give_the_same_files",
    "tests/io/test_hostile.py::test_disk_full_is_one_line_and_leaves_nothing",
    "tests/capture/test_spans.py::"
    "test_a_span_that_starts_wrong_is_tracked_again_and_workers_do_not_matter",
    "tests/io/test_exports.py::test_inspection_scripts",
    "tests/io/test_hostile.py::test_sigterm_ends_cleanly",
    "tests/solve/test_solve.py::test_native_iterations_equal_the_xla_iterations",
    "tests/capture/test_model.py::"
    "test_the_ridge_model_beats_the_plain_pca_on_long_gaps_of_a_real_take",
    "tests/capture/test_rivals.py::"
    "test_a_ghost_that_held_a_real_markers_label_for_seconds_gives_it_back",
    "tests/io/test_exports.py::test_blender_and_gltf_validator_read_the_exports",
)


def pytest_collection_modifyitems(config, items):
    rank = {nodeid: i for i, nodeid in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda it: rank.get(it.nodeid, len(rank)))  # stable: the rest keep order

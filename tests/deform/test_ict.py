"""Tests on the real ICT-FaceKit face (skipped when ../shared/data/ict is absent)."""

import numpy as np
import pytest

import jaxface
from jaxface.evaluate.metrics import covered_mask, summarize, vertex_errors

from ..conftest import needs_ict

pytestmark = needs_ict


@pytest.fixture(scope="module")
def face(ict_face):
    mesh, idx, names, deltas = ict_face
    rig = jaxface.Rig(tuple(f"LM{i:02d}" for i in range(68)), idx, units="cm")
    return mesh, rig, names, deltas


def _expr(face, **w):
    mesh, rig, names, deltas = face
    P = mesh.vertices.copy()
    for k, v in w.items():
        P = P + v * deltas[names.index(k)]
    return P


def test_ict_exact_at_landmarks_and_bounded_error(face):
    mesh, rig, names, deltas = face
    frames = np.stack([mesh.vertices, _expr(face, jawOpen=1.0),
                       _expr(face, mouthSmile_L=1.0, mouthSmile_R=1.0)])
    idx = rig.marker_vertices[:, 0]
    # capture space: mm, rotated and offset
    cap = jaxface.synth.to_capture(frames[:, idx].reshape(-1, 3)).reshape(3, 68, 3)
    take = jaxface.Take(cap.astype(np.float32), rig.marker_names, 60.0, "mm")
    rec = jaxface.Reconstructor(mesh, rig, method="rbf")
    P = rec.reconstruct(take)
    np.testing.assert_allclose(P[:, idx], frames[:, idx], atol=2e-4)  # 2 micrometres
    err = vertex_errors(P, frames, "cm")
    cov = covered_mask(mesh.vertices, rec.control_points, 15.0, "cm")
    assert 4000 < cov.sum() < 6000
    smile = summarize(err[2:3], cov)
    jaw = summarize(err[1:2], cov)
    # the measured anchors for global linear RBF on this layout: smile ~0.5 mm, jawOpen ~1.8 mm
    assert smile["mean"] < 0.8 and jaw["mean"] < 2.5
    assert jaw["max"] > 10  # the upper-lip drag that the later methods address is real

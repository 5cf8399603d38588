"""The demo face, the first thing a new user sees: a smooth outline and elliptical eye
openings (no staircase left by the grid it is cut from)."""

import numpy as np

from jaxface.datasets.synth import EYE_X, EYE_Y, MOUTH_Y, procedural_face


def _turn_deg(P):
    """The largest turn between consecutive edges of a closed polyline (degrees)."""
    e = np.roll(P, -1, axis=0) - P
    a = np.arctan2(e[:, 1], e[:, 0])
    d = np.abs(np.angle(np.exp(1j * (np.roll(a, -1) - a))))
    return float(np.degrees(d).max())


def test_outline_and_eye_openings_are_smooth():
    mesh = procedural_face()
    X = mesh.vertices
    loops = mesh.boundary_loops
    assert len(loops) == 4  # outline, mouth slit, two eyes
    outline = X[loops[0], :2]
    np.testing.assert_allclose((outline[:, 0] / 8.0) ** 2 + (outline[:, 1] / 11.0) ** 2, 1.0,
                               atol=1e-9)
    assert _turn_deg(outline) < 25.0  # a grid's staircase turns 90 degrees at every step
    eyes = [lp for lp in loops[1:] if abs(X[lp, 1].mean() - EYE_Y) < 1.0]
    assert len(eyes) == 2
    for lp in eyes:
        P = X[lp, :2]
        cx = EYE_X * np.sign(P[:, 0].mean())
        np.testing.assert_allclose(((P[:, 0] - cx) / 1.3) ** 2 + ((P[:, 1] - EYE_Y) / 0.45) ** 2,
                                   1.0, atol=1e-9)
    mouth = [lp for lp in loops[1:] if abs(X[lp, 1].mean() - MOUTH_Y) < 0.5]
    assert len(mouth) == 1 and np.ptp(X[mouth[0], 0]) > 4.0  # the slit, as cut
    # no face folded by the move: every corner of every quad turns the same way (seen from +Z)
    F = np.asarray(mesh.faces)
    for k in range(4):
        a, b, c = (X[F[:, (k + j) % 4], :2] for j in range(3))
        cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
        assert (cross > 0).all(), (k, int((cross <= 0).sum()))

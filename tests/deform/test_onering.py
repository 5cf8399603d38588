import numpy as np
import pytest
import scipy.sparse as sp

import jaxface
from jaxface.deform.methods.onering import ring_average
from jaxface.face.muscle import LinearMuscle, waters_radial


def test_adjacency_triangle_mesh_hand_counted():
    # a fan of 4 triangles around vertex 0, plus an isolated vertex 5
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    A = jaxface.one_ring_adjacency(faces, 6)
    nb = {i: sorted(A[i].indices.tolist()) for i in range(6)}
    assert nb == {0: [1, 2, 3, 4], 1: [0, 2, 4], 2: [0, 1, 3], 3: [0, 2, 4], 4: [0, 1, 3],
                  5: []}
    assert isinstance(A, sp.csr_matrix) and A.nnz == 16


def test_muscle_weights_nearest_one_farthest_zero_equidistant_all_one():
    X = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [-3, 0, 0], [0, -1, 0], [9, 9, 9.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    A = jaxface.one_ring_adjacency(faces, 6)
    w = jaxface.muscle_weights(X, A)
    row = dict(zip(w[0].indices.tolist(), w[0].data.tolist(), strict=True))
    # d = 1, 2, 3, 1 -> Rs = 1, Rf = 3
    assert row[1] == 1.0 and row[4] == 1.0 and row[3] == 0.0
    np.testing.assert_allclose(row[2], np.cos(0.5 * np.pi / 2))
    # equidistant ring: a regular polygon around the centre
    ang = np.linspace(0, 2 * np.pi, 7)[:-1]
    Xr = np.concatenate([[[0, 0, 0]], np.stack([np.cos(ang), np.sin(ang), 0 * ang], 1)])
    fr = np.array([[0, i, i % 6 + 1] for i in range(1, 7)])
    wr = jaxface.muscle_weights(Xr, jaxface.one_ring_adjacency(fr, 7))
    np.testing.assert_array_equal(wr[0].data, np.ones(6))
    # isolated vertex: no weights; the ring average keeps its own motion
    assert w[5].nnz == 0
    Ar = ring_average(X, A)
    assert Ar[5, 5] == 1.0 and Ar[5].nnz == 1
    np.testing.assert_allclose(np.asarray(Ar.sum(axis=1)).ravel(), 1.0)


def _loop_reference(X, faces, P, Pn, reading, k=1):
    """Direct per-vertex loop of Eq. 4-5 (independent of the CSR code)."""
    V = X.shape[0]
    nbrs = [set() for _ in range(V)]
    for f in faces:
        f = [c for c in f if c >= 0]
        for a, b in zip(f, f[1:] + f[:1], strict=True):
            nbrs[a].add(b)
            nbrs[b].add(a)

    def avg(U):
        out = U.copy()
        for i in range(V):
            js = sorted(nbrs[i])
            if not js:
                continue
            d = np.array([np.linalg.norm(X[i] - X[j]) for j in js])
            rs, rf = d.min(), d.max()
            w = np.ones_like(d) if rf - rs < 1e-9 * rf else np.cos((d - rs) / (rf - rs) * np.pi / 2)
            out[i] = (w[:, None] * U[js]).sum(0) / w.sum()
        return out

    if reading == "neutral":
        return P - avg(Pn - X)
    if reading == "current":
        return P - avg(P - X)
    U = P - X
    for _ in range(k):
        U = avg(U)
    return X + U


@pytest.fixture(scope="module")
def small():
    sc = jaxface.synth.demo_scene(n_frames=12, noise_mm=0.3, spacing=0.6)
    return sc


@pytest.mark.parametrize("reading,k", [("neutral", 1), ("current", 1), ("smooth", 1),
                                        ("smooth", 3)])
def test_readings_match_direct_loop(small, reading, k):
    sc = small
    rbf = jaxface.Reconstructor(sc.mesh, sc.rig, calibrate=False, method="rbf")
    P = rbf.reconstruct(sc.take).astype(np.float64)
    rec = jaxface.Reconstructor(sc.mesh, sc.rig, method="onering", reading=reading,
                                iterations=k, calibrate=(reading == "neutral"))
    got = rec.reconstruct(sc.take)
    ref = np.stack([_loop_reference(sc.mesh.vertices, sc.mesh.faces, P[t], P[0], reading, k)
                    for t in range(P.shape[0])])
    np.testing.assert_allclose(got, ref, atol=5e-5)


@pytest.mark.parametrize("reading", ["current", "smooth"])
def test_sparse_equals_folded(small, reading):
    sc = small
    a = jaxface.Reconstructor(sc.mesh, sc.rig, method="onering", reading=reading, iterations=2,
                              apply="folded").reconstruct(sc.take)
    b = jaxface.Reconstructor(sc.mesh, sc.rig, method="onering", reading=reading, iterations=2,
                              apply="sparse").reconstruct(sc.take)
    np.testing.assert_allclose(a, b, atol=5e-5)


def test_onering_errors(small):
    with pytest.raises(ValueError, match="reading must be one of neutral, current, smooth"):
        jaxface.Reconstructor(small.mesh, small.rig, method="onering", reading="literal")
    with pytest.raises(ValueError, match="iterations must be an int >= 1"):
        jaxface.Reconstructor(small.mesh, small.rig, method="onering", iterations=0)
    with pytest.raises(ValueError, match=r"method 'rbf': unknown option\(s\) \['reading'\]"):
        jaxface.Reconstructor(small.mesh, small.rig, reading="neutral", method="rbf")


def test_waters_muscle():
    m = LinearMuscle([0, 0, 0], [4, 0, 0], zone_angle=np.deg2rad(30), rf=6.0)
    pts = np.array([[0, 0, 0], [4, 0, 0], [2, 0, 0], [5, 0, 0], [7, 0, 0], [0, 4, 0],
                    [4 * np.cos(0.2), 4 * np.sin(0.2), 0]])
    d = m.displacement(pts, 1.0)
    np.testing.assert_allclose(d[0], 0.0)  # bony attachment does not move
    np.testing.assert_allclose(d[1], [-1.0, 0, 0])  # max pull at the skin attachment
    mags = np.linalg.norm(d, axis=1)
    assert mags[1] == mags.max()
    assert mags[4] == 0 and mags[5] == 0  # beyond Rf, outside the zone
    np.testing.assert_allclose(mags[2], np.cos(0.5 * np.pi / 2))
    np.testing.assert_allclose(mags[3], np.cos(0.5 * np.pi / 2))
    np.testing.assert_allclose(mags[6], np.cos(0.2 / np.deg2rad(30) * np.pi / 2))
    np.testing.assert_allclose(waters_radial([0.0, 4.0, 6.0], 4.0, 6.0), [0, 1, 0], atol=1e-15)
    # pulled toward the bone
    assert np.dot(d[6], -pts[6]) > 0
    with pytest.raises(ValueError, match="expected 0 < Rs < Rf"):
        LinearMuscle([0, 0, 0], [1, 0, 0], rs=2.0, rf=1.0)

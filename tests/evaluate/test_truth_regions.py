"""The lips found on a whole head: the neck's opening is the widest loop, not the mouth."""

import pathlib

import numpy as np
import pytest

import jaxface
from jaxface.evaluate.truth import auto_regions

ICT = pathlib.Path(__file__).resolve().parents[3] / "shared" / "data" / "ict" / "ict_face.npz"


def test_lips_on_the_demo_face(demo):
    masks = auto_regions(demo.mesh, 1.2)
    mouth_y = demo.mesh.vertices[masks["lips"], 1].mean()
    assert masks["lips"].sum() > 20 and -6.0 < mouth_y < -3.0  # cm, around the mouth slit


@pytest.mark.skipif(not ICT.is_file(), reason="../shared/data not found")
def test_lips_on_the_whole_ict_head():
    d = np.load(ICT)
    head = jaxface.Mesh(d["neutral"], d["faces"])
    face = jaxface.Mesh(d["neutral"][: int(d["face_region_nverts"])],
                        d["faces"][: int(d["face_region_nfaces"])])
    on_head, on_face = auto_regions(head, 1.2), auto_regions(face, 1.2)
    n = int(d["face_region_nverts"])
    # the same lips on the whole head as on its face region (the mouth, not the neck)
    assert on_head["lips"].sum() > 500
    np.testing.assert_array_equal(on_head["lips"][:n], on_face["lips"])
    assert head.vertices[on_head["lips"], 1].min() > -8.0  # cm: the neck's opening is at -16

"""One bound on coordinates for every path: the readers make far samples gaps, the Take
constructor refuses them by name (a 1e30 coordinate made a whole reconstructed frame NaN)."""

import warnings

import numpy as np
import pytest

import jaxface
from jaxface.utils.files import clean_coordinates


@pytest.mark.parametrize("value", [1e20, 1e25, 1e30, 3e38, 1e39])
def test_take_refuses_coordinates_beyond_the_bound(value):
    m = np.zeros((3, 2, 3))
    m[1, 0, 2] = value
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy overflow warning on the way
        with pytest.raises(jaxface.JaxfaceError,
                           match=r"take.markers: 1 sample\(s\) farther than 100 m from the "
                                 r"origin \(first: frame 1, marker 0"):
            jaxface.Take(m, ("a", "b"), 60.0, "mm")
    m[1, 0, 2] = 99_000.0  # 99 m, in mm: inside the bound
    assert jaxface.Take(m, ("a", "b"), 60.0, "mm").n_frames == 3
    with pytest.raises(jaxface.JaxfaceError, match="farther than 100 m"):
        jaxface.Take(m, ("a", "b"), 60.0, "cm")  # 990 m


def test_readers_make_them_gaps_without_a_numpy_warning():
    m = np.zeros((3, 2, 3))
    m[1, 0, 2] = 1e39
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        out = clean_coordinates(m, "mm", "f.trc")
    assert [x.category for x in w] == [UserWarning]
    assert np.isnan(out[1, 0]).all() and np.isfinite(out[0]).all()

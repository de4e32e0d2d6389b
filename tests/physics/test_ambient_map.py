"""Lattice and trilinear interpolation with invalid corners."""

import numpy as np
import pytest

from rain_addon.physics.ambient_map import AmbientMap, lattice_points, lattice_shape
from rain_addon.physics.errors import RainError


def make_map(f, shape=(4, 5, 3), spacing=(1.0, 2.0, 0.5), origin=(10.0, -3.0, 1.0)):
    origin, spacing = np.array(origin), np.array(spacing)
    P = lattice_points(origin, spacing, shape)
    E = f(P).reshape(shape)
    return AmbientMap(origin=origin, spacing=spacing, E=E, valid=np.ones(shape, bool))


def test_trilinear_reproduces_linear_functions_and_clamps():
    lin = lambda P: 3 * P[:, 0] - 2 * P[:, 1] + 5 * P[:, 2] + 7  # noqa: E731
    m = make_map(lin)
    rng = np.random.default_rng(0)
    lo, hi = m.bounds
    Q = lo + rng.random((200, 3)) * (hi - lo)
    np.testing.assert_allclose(m.sample(Q), lin(Q), rtol=1e-12)
    # outside: clamped to the nearest lattice face
    out = np.array([[lo[0] - 5, lo[1], lo[2]]])
    np.testing.assert_allclose(m.sample(out), lin(np.array([lo])), rtol=1e-12)


def test_sample_says_which_points_lay_outside():
    """Issue 13 item 6: a point beyond the box (by more than rounding) is flagged, one on the
    box's faces, corners or a rounding step outside (1e-12 m) is not; the values are the
    plain sample's."""
    lin = lambda P: 3 * P[:, 0] - 2 * P[:, 1] + 5 * P[:, 2] + 7  # noqa: E731
    m = make_map(lin)
    lo, hi = m.bounds
    Q = np.array([(lo + hi) / 2, lo, hi, hi + 1e-12, [lo[0] - 0.01, lo[1], lo[2]],
                  [hi[0], hi[1] + 3.0, hi[2]], [lo[0], lo[1], lo[2] - 1e-6]])
    E, out = m.sample(Q, return_outside=True)
    np.testing.assert_array_equal(out, [False, False, False, False, True, True, True])
    np.testing.assert_array_equal(out, m.outside(Q))
    np.testing.assert_array_equal(E, m.sample(Q))


def test_invalid_corners_are_dropped_and_renormalised():
    m = make_map(lambda P: np.full(len(P), 8000.0), shape=(2, 2, 2), spacing=(1, 1, 1),
                 origin=(0, 0, 0))
    # The x = 1 face is inside a wall: E = 0 there, invalid.
    m.E[1] = 0.0
    m.valid[1] = False
    q = np.array([[0.9, 0.5, 0.5]])  # just outside the wall
    assert m.sample(q)[0] == pytest.approx(8000.0)
    naive = AmbientMap(m.origin, m.spacing, m.E, np.ones((2, 2, 2), bool))
    assert naive.sample(q)[0] == pytest.approx(800.0)  # what the wall corners would do
    m.valid[:] = False
    assert m.sample(q)[0] == 0.0


def test_round_trip_dict():
    m = make_map(lambda P: P[:, 0] ** 2)
    m.valid[0, 0, 0] = False
    m.info = {"bake_seconds": 1.5}
    m2 = AmbientMap.from_dict(m.to_dict())
    np.testing.assert_allclose(m2.E, m.E, rtol=1e-6)
    np.testing.assert_array_equal(m2.valid, m.valid)
    assert m2.info["bake_seconds"] == 1.5


@pytest.mark.parametrize("lo,hi,s", [((0, 0, 0), (0, 1, 1), 1.0), ((0, 0, 0), (1, 1, 1), 0.0),
                                     ((0, 0, 0), (1, 1, 1), float("nan")),
                                     ((0, 0, 0), (1, float("inf"), 1), 1.0)])
def test_bad_lattice_refused(lo, hi, s):
    with pytest.raises(RainError):
        lattice_shape(lo, hi, s)


def test_lattice_shape_covers_bounds():
    assert lattice_shape((0, 0, 0), (10, 4, 1), 2.0) == (6, 3, 2)

"""The camera's near region over a shot as a union of pyramids (physics/camera.py)."""

import time

import numpy as np
import pytest

from rain_addon.physics.camera import CameraModel, frustum_union
from rain_addon.physics.errors import RainError


def _camera(position, yaw_deg, pitch_deg=10.0):
    """A 35 mm camera (36 mm sensor, 16:9) at ``position`` looking along +y turned by yaw
    about z and pitched up by pitch (camera-to-world matrix built from its axes)."""
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    fwd = np.array([-np.sin(y) * np.cos(p), np.cos(y) * np.cos(p), np.sin(p)])
    right = np.array([np.cos(y), np.sin(y), 0.0])
    up = np.cross(right, fwd)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = right, up, -fwd, position
    hx = 18.0 / 35.0
    return CameraModel(matrix=M, frame=(-hx, hx, -hx * 9 / 16, hx * 9 / 16),
                       resolution=(1920, 1080), clip_start=0.1, clip_end=1000.0)


def _shot():
    """A camera turning and moving over 12 frames."""
    return [_camera((0.3 * i, 1.5 * i, 1.6), yaw_deg=-40 + 7 * i) for i in range(12)]


def test_contains_is_the_union_of_the_pyramids():
    """Without padding, a point is in the union exactly when some camera sees it between depth
    0 and far (CameraModel.in_frustum: projection and depth, an independent computation)."""
    cams, far = _shot(), 6.0
    u = frustum_union(cams, far)
    rng = np.random.default_rng(1)
    lo, hi = u.bounds
    P = lo - 1 + rng.random((20000, 3)) * (hi - lo + 2)
    want = np.zeros(len(P), bool)
    for c in cams:
        want |= c.in_frustum(P, 0.0, far)
    np.testing.assert_array_equal(u.contains(P), want)
    assert 0.05 < want.mean() < 0.6  # the sample holds points of both kinds


def test_padding_holds_every_point_within_it_and_not_much_more():
    cams, far, pad = _shot(), 6.0, 0.5
    u = frustum_union(cams, far, pad)
    rng = np.random.default_rng(2)
    # Points inside a pyramid, moved by less than pad: inside the padded union.
    c = cams[5]
    d = far * rng.random(5000) ** (1 / 3)
    x0, x1, y0, y1 = c.frame
    cam_pts = np.stack([(x0 + (x1 - x0) * rng.random(5000)) * d,
                        (y0 + (y1 - y0) * rng.random(5000)) * d, -d, np.ones(5000)], 1)
    P = (cam_pts @ np.asarray(c.matrix).T)[:, :3]
    v = rng.normal(size=(5000, 3))
    P += v / np.linalg.norm(v, axis=1)[:, None] * pad * rng.random((5000, 1)) * 0.999
    assert u.contains(P).all()
    # The last camera's axis, 1.01 pad beyond its far end (past every other frame's too).
    last = cams[-1]
    axis = -np.asarray(last.matrix)[:3, 2]
    assert not u.contains(last.position + axis * (far + 1.01 * pad))[0]
    assert u.contains(last.position + axis * (far + 0.99 * pad))[0]


def test_cells_lists_every_cell_a_pyramid_meets_and_drops_the_rest():
    """Brute force over a grid: a cell is listed when, for some frame, it overlaps the
    frame's box and not all eight of its corners lie outside one of the frame's planes; and
    every cell holding a point of the union is listed."""
    cams, far = _shot(), 6.0
    u = frustum_union(cams, far, 0.2)
    lo, hi = u.bounds
    size = np.array([0.7, 0.6, 0.5])
    origin = lo - 0.3
    dims = np.ceil((hi + 0.3 - origin) / size).astype(int)
    got = u.cells(origin, size, dims)
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in dims], indexing="ij"), -1).reshape(-1, 3)
    corners = origin + (ijk[:, None, :] + np.array(
        [[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])[None]) * size
    kept = np.zeros(len(ijk), bool)
    c0 = origin + ijk * size
    for pl, a, b in zip(u.planes, u.lo, u.hi):
        side = corners @ pl[:, :3].T - pl[:, 3]  # (C, 8, 6) > 0: outside that plane
        overlap = np.all((c0 < b) & (c0 + size > a), axis=1)
        kept |= overlap & ~(side > 0).all(axis=1).any(axis=1)
    flat = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    np.testing.assert_array_equal(got, flat[kept])
    rng = np.random.default_rng(3)
    P = lo + rng.random((20000, 3)) * (hi - lo)
    P = P[u.contains(P)]
    c = np.floor((P - origin) / size).astype(int)
    assert np.isin((c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2], got).all()
    assert kept.mean() < 0.6  # most of the shot's box is dropped


def test_cells_cost_goes_with_the_region_not_the_grid():
    """A 1e12-cell grid around a short shot: listed in well under a second (the frames are
    tested over their own boxes); a frame spanning too many cells is refused with advice."""
    cams, far = _shot(), 6.0
    u = frustum_union(cams, far)
    size = np.full(3, 0.25)
    origin = np.array([-1e4, -1e4, -100.0])
    dims = np.array([80000, 80000, 800])
    t = time.perf_counter()
    got = u.cells(origin, size, dims)
    assert time.perf_counter() - t < 1.0
    vol = len(got) * 0.25 ** 3
    one = far ** 3 * (36 / 35) * (36 / 35 * 9 / 16) / 3  # one pyramid's volume
    assert one < vol < 12 * one * 1.5
    with pytest.raises(RainError, match="raise it"):
        u.cells(origin, size, dims, max_cells=1000, advice=": raise it")

"""geometry.Occluder's casting loop: the box test that decides which rays are cast, and the
flags of the rays it casts, against independent computations."""

import numpy as np
import pytest

from rain_addon.blender.geometry import Occluder


def _box_occluder():
    """A closed box 2 x 3 x 4 m at (1..3, -1..2, 0..4), outward normals."""
    lo, hi = np.array([1.0, -1.0, 0.0]), np.array([3.0, 2.0, 4.0])
    V = np.array([(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                  for z in (lo[2], hi[2])])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    T = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    return Occluder(V, T), lo, hi


def _exit_reference(p, d, lo, hi):
    """The length of the ray p + t d (t >= 0) to where it leaves the box [lo, hi], or 0 when it
    never enters: one axis at a time, a zero component decided by where p lies."""
    t0, t1 = 0.0, np.inf
    for k in range(3):
        if d[k] == 0.0:
            if not lo[k] <= p[k] <= hi[k]:
                return 0.0
            continue
        a, b = sorted(((lo[k] - p[k]) / d[k], (hi[k] - p[k]) / d[k]))
        t0, t1 = max(t0, a), min(t1, b)
    return t1 if t1 > t0 else 0.0


def test_box_test_lengths_match_the_slab_reference(scene):
    occ, lo_b, hi_b = _box_occluder()
    rng = np.random.default_rng(7)
    P = np.concatenate([rng.uniform(-3, 7, (60, 3)),              # inside and outside
                        [[2.0, 0.5, 2.0], [0.0, 0.5, 2.0], [2.0, 0.5, 6.0], [1.0, -1.0, 0.0]]])
    D = rng.normal(size=(40, 3))
    D /= np.linalg.norm(D, axis=1)[:, None]
    # Axis-aligned and in-plane directions (zero components, both signs of zero).
    D = np.concatenate([D, np.eye(3), -np.eye(3), [[0.6, 0.8, 0.0], [-0.0, 0.6, -0.8]]])
    got = occ.candidate_distances(P - occ.origin, D)
    # The occluder's box is the geometry's, grown by 2 eps on every side.
    lo, hi = lo_b - 2 * occ.eps, hi_b + 2 * occ.eps
    want = np.array([[_exit_reference(p, d, lo, hi) for d in D] for p in P])
    assert (got > 0).sum() > 200 and (got == 0).sum() > 200
    # Same rays cast; lengths to float64 rounding of a difference of coordinates of ~10 m.
    np.testing.assert_array_equal(got > 0, want > 0)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # A ray left uncast never meets the box: dense samples along it stay outside.
    i, j = np.nonzero(got == 0)
    t = np.linspace(0.0, 30.0, 3001)
    X = P[i][:, None, :] + t[None, :, None] * D[j][:, None, :]
    inside = np.all((X > lo_b) & (X < hi_b), axis=2)
    assert not inside.any()


@pytest.mark.parametrize("workers", [1, 2])
def test_flags_match_a_ray_box_reference(scene, workers):
    """Blocked: the ray meets the closed box; backface: from inside (the box's faces point
    out). Points on a face count their rays from that face on (the face itself is stepped
    over)."""
    occ, lo, hi = _box_occluder()
    rng = np.random.default_rng(3)
    P = np.concatenate([rng.uniform((0, -2, -1), (4, 3, 5), (300, 3)),
                        [[2.0, 0.5, 4.0], [1.0, 0.5, 2.0]]])
    D = rng.normal(size=(96, 3))
    D /= np.linalg.norm(D, axis=1)[:, None]
    blocked, back = occ.visibility(P, D, workers=workers)
    inside = np.all((P > lo) & (P < hi), axis=1)
    # Segment-box test with a big length: the ray hits the box iff its slab interval is open.
    L = np.array([[_exit_reference(p, d, lo, hi) for d in D] for p in P])
    want = L > 0
    on_top, on_side = len(P) - 2, len(P) - 1
    want[on_top] = D[:, 2] < 0             # on the roof: the rays into the box are blocked,
    want[on_side] = D[:, 0] > 0            # on the x = 1 wall too
    # From inside (the rays into the box from its wall too) a ray meets a face from behind;
    # from outside, from the front.
    want_back = want & inside[:, None]
    want_back[[on_top, on_side]] = want[[on_top, on_side]]
    assert blocked.sum() > 1000 and (~blocked).sum() > 1000 and inside.sum() > 30
    np.testing.assert_array_equal(blocked, want)
    np.testing.assert_array_equal(back, want_back)

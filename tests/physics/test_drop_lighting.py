"""The per-frame sum of the lights at the drops (physics/drop_lighting.py) against independent
computations: the skipping rule drop by drop, every light at every drop, and the cheap bounds
(lights.misses) that spare the drops a light cannot reach."""

import dataclasses
import math

import numpy as np
import pytest

from rain_addon.physics import area_lights
from rain_addon.physics import drop_lighting as dl
from rain_addon.physics import lights as lt
from rain_addon.physics.drop_phase import phase
from rain_addon.physics.photometry import LUMINOUS_EFFICACY


def rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def spot(name, position, direction, size_deg=60.0, blend=0.2, scale=1.0, **kw):
    """A spot at position shining along direction (its -z axis), its axes scaled by scale."""
    z = -np.asarray(direction, float) / np.linalg.norm(direction)
    x = np.cross([0.3, 0.5, 0.8], z)
    x /= np.linalg.norm(x)
    M = np.c_[x, np.cross(z, x), z] * scale
    return lt.Light(name, "SPOT", tuple(position), tuple(M.ravel()), power=800.0,
                    spot_size=math.radians(size_deg), spot_blend=blend, **kw)


def rule_by_sorting(E, sky, threshold):
    """The skipping rule drop by drop, in plain Python: the shares sorted by (value, light),
    left out while their running sum stays within threshold x (sky + all shares), and every
    zero share."""
    out = np.zeros(E.shape, bool)
    for k, row in enumerate(E):
        limit = threshold * (sky[k] + math.fsum(row))
        run = 0.0
        for j in sorted(range(len(row)), key=lambda j: (row[j], j)):
            run += row[j]
            if run > limit:
                break
            out[k, j] = True
        out[k] |= row == 0.0
    return out


def test_skipping_rule_is_the_sorted_rule_with_ties_and_zeros():
    # Small integers: many ties, zeros, and drops whose shares under the limit do not all fit
    # (exactly two of them, or more): each path of drop_lighting._skipped_rows is taken.
    rng = np.random.default_rng(11)
    E = rng.integers(0, 4, (4000, 6)).astype(float)
    E[rng.uniform(size=E.shape) < 0.2] = 0.0
    sky = rng.choice([0.0, 1.0, 5.0], 4000)
    for thr in (0.0, 0.15, 0.3, 0.6, 1.0):
        skip = dl.skipped(E, sky, thr)
        np.testing.assert_array_equal(skip, rule_by_sorting(E, sky, thr))
        # The guarantee: what is left out at a drop is at most threshold x its E_R.
        assert np.all((E * skip).sum(axis=1) <= thr * (sky + E.sum(axis=1)))
    lim = 0.3 * (sky + E.sum(axis=1))
    under = (E > 0) & (E <= lim[:, None])
    over = (E * under).sum(axis=1) > lim
    assert np.sum(over & (under.sum(axis=1) == 2)) > 100      # the two-share case
    assert np.sum(over & (under.sum(axis=1) > 2)) > 100       # the sorted case


def test_two_shares_that_fit_exactly_are_both_left_out():
    # 1 + 2 = 3 = 0.5 x (sky 0 + 1 + 2 + 3): the running sum reaches the limit, not past it.
    E = np.array([[1.0, 3.0, 2.0], [2.0, 3.0, 1.0], [1.0, 1.0, 4.0]])
    skip = dl.skipped(E, np.zeros(3), 0.5)
    np.testing.assert_array_equal(skip, [[True, False, True], [True, False, True],
                                         [True, True, False]])
    # Two shares whose sum is one rounding step over the limit: only the smaller goes (the
    # guarantee holds exactly, not within rounding).
    a, b, big = 0.6732655185893088, 0.3428080423874833, 9.144662048791126
    assert 0.1 * (a + b + big) < a + b <= 0.1 * (a + b + big) * (1 + 1e-15)
    np.testing.assert_array_equal(dl.skipped(np.array([[a, b, big]]), np.zeros(1), 0.1),
                                  [[False, True, False]])
    # Equal shares that do not both fit: the lower index goes first.
    np.testing.assert_array_equal(dl.skipped(np.array([[2.0, 2.0, 5.0]]), np.zeros(1), 0.25),
                                  [[True, False, False]])


def street():
    """Spots along a street with narrow cones (most drops outside each), a point light, a
    rotated rectangle and a disk (area lights), a sun, one light that emits nothing."""
    rng = np.random.default_rng(4)
    lights = [spot(f"S{k}", (4.0 * (-1) ** k, 6.0 * k, 5.0), (0.2 * (-1) ** k, 0.1, -1.0),
                   size_deg=40.0 + 10 * k) for k in range(4)]
    lights.append(spot("Ssc", (0.0, 10.0, 4.0), (0, 0, -1), size_deg=30.0,
                       scale=np.array([1.0, 2.0, 1.0])))            # a non-uniform scale
    lights.append(lt.Light("P", "POINT", (1.0, 3.0, 3.0), tuple(np.eye(3).ravel()),
                           power=400.0, radius=0.1, color=(1.0, 0.7, 0.4)))
    R = rotation(rng) * np.array([1.0, 1.5, 1.0])
    lights.append(lt.Light("A", "AREA", (2.0, 12.0, 2.0), tuple(R.ravel()), power=300.0,
                           shape="RECTANGLE", size=2.0, size_y=1.0, color=(1.0, 0.85, 0.6)))
    lights.append(lt.Light("D", "AREA", (-3.0, 20.0, 1.5), tuple(np.eye(3).ravel()),
                           power=200.0, shape="DISK", size=1.0))
    lights.append(lt.Light("Sun", "SUN", (0.0, 0.0, 0.0), tuple(rotation(rng).ravel()),
                           power=0.2))
    lights.append(lt.Light("off", "POINT", (0.0, 0.0, 2.0), tuple(np.eye(3).ravel()),
                           power=0.0))
    lights.append(spot("end", (0.0, 30.0, 5.0), (0, 0, -1), size_deg=20.0))
    # Drops in the order a frame has them: slab after slab in depth; the last one under the
    # last spot (the end of the list in a group it reaches).
    P = rng.uniform([-6.0, 0.0, 0.0], [6.0, 30.0, 5.0], (5000, 3))
    P = P[np.argsort(P[:, 1], kind="stable")]
    P[-1] = (0.0, 30.0, 1.0)
    return lights, P


def test_shares_are_every_light_at_every_drop():
    # The groups a light cannot reach are exactly 0 there; the others are its illuminance.
    lights, P = street()
    want = np.stack([LUMINOUS_EFFICACY * lt.illuminance(L, P)[0] for L in lights], axis=1)
    np.testing.assert_array_equal(dl.unoccluded(lights, P), want)
    # The bounds left most spot-drop pairs out of the work (they are outside the cones).
    centres, radii = dl._group_balls(np.ascontiguousarray(P.T))
    reached = np.mean([(~lt.misses(L, centres, radii)).mean() for L in lights[:4]])
    assert reached < 0.6 and np.mean(want[:, :4] > 0) < 0.3


def test_drop_light_is_the_sum_over_every_pair_and_independent_of_the_order():
    lights, P = street()
    cam = np.array([0.5, -8.0, 1.7])
    sky = np.full(len(P), 0.5)
    vis = [np.random.default_rng(i).uniform(size=len(P)) for i in range(len(lights))]
    index = {tuple(p): k for k, p in enumerate(P)}

    def visibility(i, Q):
        return vis[i][[index[tuple(q)] for q in Q]]
    out = dl.drop_light(lights, P, cam, sky, 0.01, visibility)
    # Independently: every light at every drop, the rule by sorting, the sums per drop.
    E = np.stack([LUMINOUS_EFFICACY * lt.illuminance(L, P)[0] for L in lights], axis=1)
    W = np.stack([lt.illuminance(L, P)[1] for L in lights], axis=1)          # (N, L, 3)
    c = np.array([L.color for L in lights])
    keep = ~rule_by_sorting(E * (c @ lt.LUMA), sky, 0.01)
    V = np.stack(vis, axis=1) * keep * E
    view = (cam - P) / np.linalg.norm(cam - P, axis=1)[:, None]
    ph = phase(-np.einsum("nlj,nj->nl", W, view))
    # drop_light works in float32 on the drops' offsets from the camera: each share within
    # 1e-4 of its light's value there without a spot's cone (float32's 6e-8 on the cone's
    # cosine moves a smoothstep edge by up to 2e-4 of a faint share; the polygon's edge
    # terms 1e-4 beside a disk's plane; 1e-6 elsewhere); the phase within 2e-3 of its value
    # (the direction's rounding, 1e-5 for a disk's float32 polygon, times the steepest bins,
    # the rainbow's edge: 1e-3).
    bare = [dataclasses.replace(L, kind="POINT") if L.kind == "SPOT" else L for L in lights]
    bound = np.stack(vis, axis=1) * keep * dl.unoccluded(bare, P)
    assert np.all(np.abs(out.E - V @ c) <= 1e-4 * (bound @ c))
    assert np.all(np.abs(out.I - (V * ph) @ c) <= 2e-3 * ((bound * ph) @ c))
    np.testing.assert_allclose(out.Y, out.E @ lt.LUMA, rtol=1e-6)     # its luminance
    assert out.pairs == keep.sum() and out.skipped == keep.size - keep.sum()
    # The drops in another order give the same numbers, bit for bit, in that order.
    perm = np.random.default_rng(2).permutation(len(P))
    again = dl.drop_light(lights, P[perm], cam, sky[perm], 0.01, visibility)
    np.testing.assert_array_equal(again.E, out.E[perm])
    np.testing.assert_array_equal(again.I, out.I[perm])


def cone_ball(light, beta, half_gap, dist):
    """A ball whose centre is dist from the spot at angle beta from its axis, with the radius
    that leaves half_gap (rad) between its nearest point's angle and the cone's half angle."""
    axis = -light.matrix[:, 2] / np.linalg.norm(light.matrix[:, 2])
    side = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    d = math.cos(beta) * axis + math.sin(beta) * side
    R = dist * math.sin(beta - 0.5 * light.spot_size - half_gap)
    return light.centre + dist * d, R, side, axis


@pytest.mark.parametrize("size_deg, blend", [(40.0, 0.3), (90.0, 0.0), (170.0, 0.1)])
def test_a_ball_just_outside_a_cone_is_missed_and_just_inside_is_not(size_deg, blend):
    L = spot("S", (1.0, 2.0, 3.0), (0.3, -0.2, -1.0), size_deg=size_deg, blend=blend)
    half = 0.5 * L.spot_size
    for gap, missed in ((1e-6, True), (-1e-6, False)):
        c, R, side, axis = cone_ball(L, half + 0.3, gap, 4.0)
        assert bool(lt.misses(L, c[:, None], [R])[0]) is missed
        # The ball's point nearest the axis is at angle half + gap from it: dark when missed,
        # lit (a blend > 0 inside the cone) when not.
        theta = half + gap                 # the tangent point, seen from the spot
        near = L.centre + math.sqrt(16.0 - R * R) * (math.cos(theta) * axis
                                                     + math.sin(theta) * side)
        assert np.linalg.norm(near - c) <= R * (1 + 1e-9)
        E = lt.illuminance(L, near[None, :])[0][0]
        assert (E == 0.0) if missed else (E > 0.0)


def test_misses_is_conservative_over_random_balls_and_lights():
    rng = np.random.default_rng(8)
    culled = 0
    for trial in range(60):
        M = rotation(rng) * rng.uniform(0.5, 2.0)                         # a uniform scale
        S = lt.Light("S", "SPOT", tuple(rng.uniform(-2, 2, 3)), tuple(M.ravel()),
                     spot_size=math.radians(rng.uniform(1.0, 180.0)),
                     spot_blend=rng.uniform(0, 1))
        A = lt.Light("A", "AREA", tuple(rng.uniform(-2, 2, 3)), tuple(M.ravel()),
                     shape="RECTANGLE", size=1.0, size_y=0.5)
        centres = rng.uniform(-6, 6, (3, 40))
        radii = rng.uniform(0.05, 2.0, 40)
        for L in (S, A):
            gone = lt.misses(L, centres, radii)
            culled += gone.sum()
            for k in np.flatnonzero(gone):
                u = rng.normal(size=(200, 3))
                u /= np.linalg.norm(u, axis=1)[:, None]
                pts = centres[:, k] + radii[k] * u * rng.uniform(0, 1, (200, 1)) ** 0.3
                assert np.all(lt.illuminance(L, pts)[0] == 0.0)
    assert culled > 500
    # Point lights and suns reach everything; a light that emits nothing, nothing.
    P = lt.Light("P", "POINT", (0.0, 0.0, 0.0), tuple(np.eye(3).ravel()))
    assert not lt.misses(P, np.zeros((3, 1)), [1.0]).any()
    assert lt.misses(dataclasses.replace(P, power=0.0), np.zeros((3, 1)), [1.0]).all()


def lambert_polygon(V, P):
    """Lambert's formula written out, J = 1/2 sum theta_k n_k over the edges, in extended
    precision (np.longdouble) where the platform has it; float64 out."""
    V, P = np.asarray(V, np.longdouble), np.asarray(P, np.longdouble)
    J = np.zeros(P.shape, np.longdouble)
    for k in range(len(V)):
        a, b = V[k] - P, V[(k + 1) % len(V)] - P
        a /= np.sqrt((a * a).sum(axis=1))[:, None]
        b /= np.sqrt((b * b).sum(axis=1))[:, None]
        c = np.cross(a, b)
        s = np.sqrt((c * c).sum(axis=1))
        theta = np.arctan2(s, (a * b).sum(axis=1))
        J += 0.5 * (theta / s)[:, None] * c
    return J.astype(np.float64)


def test_rectangle_lights_in_closed_form_are_lamberts_polygon():
    rng = np.random.default_rng(3)
    for trial in range(20):
        M = rotation(rng) * rng.uniform(0.3, 3.0, 3)                 # any scale per axis
        L = lt.Light("A", "AREA", tuple(rng.uniform(-1, 1, 3)), tuple(M.ravel()), power=100.0,
                     shape=("SQUARE", "RECTANGLE")[trial % 2], size=rng.uniform(0.1, 2.0),
                     size_y=rng.uniform(0.1, 2.0))
        c, u, v, n, lu, lv, A, scale = area_lights.area_frame(L)
        # Points in front: near the plane, off the edges, far (inside the near field).
        h = np.exp(rng.uniform(np.log(1e-4), np.log(10.0), 300))
        xy = rng.uniform(-3, 3, (300, 2)) * np.array([lu, lv])
        P = c + xy[:, :1] * u + xy[:, 1:] * v + h[:, None] * n
        P = P[np.linalg.norm(P - c, axis=1) < area_lights.FAR_FIELD * 0.5 * math.hypot(lu, lv)]
        E, w = lt.illuminance(L, P)                  # (beyond FAR_FIELD: a point light)
        J = L.power * scale * lambert_polygon(area_lights.outline(L), P)
        m = np.linalg.norm(J, axis=1)
        # One exact formula: the closed form in float64 is within 1e-11 of the extended
        # polygon here (points 1e-4 m above the plane by an edge lose digits), a float64
        # polygon within 7e-11 (the reference on a platform without extended precision).
        np.testing.assert_allclose(E, m, rtol=2e-10)
        np.testing.assert_allclose(w, -J / m[:, None], atol=2e-10)


def test_a_sheared_rectangle_takes_the_polygon():
    # Axes at 60 degrees: the outline is a parallelogram, not the closed form's rectangle.
    M = np.array([[1.0, 0.5, 0.0], [0.0, math.sqrt(3) / 2, 0.0], [0.0, 0.0, 1.0]])
    L = lt.Light("A", "AREA", (0.0, 0.0, 0.0), tuple(M.ravel()), power=100.0,
                 shape="RECTANGLE", size=1.0, size_y=0.6)
    P = np.array([[0.2, 0.1, -0.5], [1.0, -0.3, -0.2], [0.0, 0.0, -3.0]])
    c, u, v, n, lu, lv, A, scale = area_lights.area_frame(L)
    J = L.power * scale * lambert_polygon(area_lights.outline(L), P)
    # The polygon runs in float32 past the subtraction: 1e-6 relative.
    np.testing.assert_allclose(lt.illuminance(L, P)[0], np.linalg.norm(J, axis=1), rtol=2e-6)

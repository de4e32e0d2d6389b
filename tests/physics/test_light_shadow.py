"""Shadow rays toward lights with a size, the visibility lattice that spares them, and the
per-drop sum of the lights (skip threshold, colour, phase), against closed-form occluders."""

import math

import numpy as np
import pytest

from rain_addon.physics import drop_lighting as dl
from rain_addon.physics import light_rays, light_shadow, shadow_refine
from rain_addon.physics import lights as lt
from rain_addon.physics.drop_phase import phase
from rain_addon.physics.photometry import LUMINOUS_EFFICACY

EYE = tuple(np.eye(3).ravel())


def plane_blocker(x0):
    """Segments crossing the half-plane x < x0 of the plane z = 1 (a roof edge along y)."""
    calls = []

    def blocked(O, D, L):
        calls.append(len(O))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (1.0 - O[:, 2]) / D[:, 2]
            x = O[:, 0] + t * D[:, 0]
        return (t > 0) & (t < L) & (x < x0)
    blocked.calls = calls
    return blocked


def disk_segment_fraction(c):
    """Share of a unit disk's area beyond the chord at signed distance c from its centre."""
    c = np.clip(c, -1.0, 1.0)
    return (np.arccos(c) - c * np.sqrt(1 - c * c)) / math.pi


def test_penumbra_fraction_of_a_spherical_light_behind_an_edge():
    # A radius-r light 2 m above an edge at height 1: from a point 1 m below the edge the
    # edge cuts the facing disk along a chord, the lit share the disk segment on x > x0' (the
    # edge projected onto the light through the point). FULL_RAYS keeps it within 2% of the
    # light's value (the sunflower's p99 half-plane error at 128 points is 1.9%).
    r = 0.3
    L = lt.Light("L", "POINT", (0.0, 0.0, 3.0), EYE, power=100.0, radius=r)
    blocked = plane_blocker(0.0)
    xs = np.linspace(-0.25, 0.25, 11)
    P = np.c_[xs, np.zeros_like(xs), np.zeros_like(xs)]
    V = light_shadow.exact(L, P, blocked)
    # The edge x = 0 at z = 1 seen from (x, 0, 0) projects to x' = x + (0 - x) * 3 at z = 3.
    xp = -2.0 * xs
    want = disk_segment_fraction(xp / r)        # visible: the part of the disk at x > x'
    assert np.max(np.abs(V - want)) < 0.02


def test_point_like_lights_take_one_ray_and_share_of_weights_is_one():
    L = lt.Light("L", "SPOT", (0.0, 0.0, 3.0), EYE, power=100.0, spot_size=2.0)
    dirs, length, w = light_rays.shadow_rays(L, np.zeros((4, 3)), 128)
    assert dirs.shape == (4, 1, 3) and np.allclose(length, 3.0) and np.all(w == 1)
    A = lt.Light("A", "AREA", (0.0, 0.0, 2.0), EYE, power=100.0, shape="DISK", size=1.0)
    dirs, length, w = light_rays.shadow_rays(A, np.array([[0.3, 0.0, 0.0]]), 128)
    assert dirs.shape == (1, 128, 3) and np.all(w > 0)
    assert np.allclose(np.linalg.norm(dirs, axis=2), 1.0)
    S = lt.Light("S", "SUN", (0, 0, 0), EYE, power=3.0, angle=math.radians(10.0))
    dirs, length, w = light_rays.shadow_rays(S, np.zeros((2, 3)), 64)
    assert np.all(np.isinf(length))
    assert np.all(dirs[..., 2] >= math.cos(math.radians(5.0)) - 1e-12)   # inside its disk


def test_area_light_half_hidden_gives_the_half_polygons_share():
    # A 1 x 1 m light at z = 2 over a point at the origin, its x < 0.1 half hidden by an
    # edge at z = 1, x < 0.05 (projects to x < 0.1 on the light): the visible share is
    # Lambert's formula for the strip x > 0.1 over the whole square's.
    A = lt.Light("A", "AREA", (0.0, 0.0, 2.0), EYE, power=100.0, shape="SQUARE", size=1.0)
    P = np.zeros((1, 3))
    strip = np.array([[0.1, -0.5, 2.0], [0.5, -0.5, 2.0], [0.5, 0.5, 2.0], [0.1, 0.5, 2.0]])
    Jf = lt.polygon_vector_irradiance(lt.outline(A), P)
    Js = lt.polygon_vector_irradiance(strip, P)
    w = Jf[0] / np.linalg.norm(Jf[0])
    V = light_shadow.exact(A, P, plane_blocker(0.05))
    assert V[0] == pytest.approx(abs(float(Js[0] @ w / (Jf[0] @ w))), abs=0.02)


def test_lattice_answers_as_the_rays_do_with_fewer_rays():
    L = lt.Light("L", "POINT", (0.0, 0.0, 3.0), EYE, power=100.0)
    rng = np.random.default_rng(3)
    P = rng.uniform([-3, -3, 0], [3, 3, 0.95], (2000, 3))
    want = light_shadow.exact(L, P, plane_blocker(0.0))
    # Exact edges: the same answers, and only drops in cells the shadow's edge cuts cast.
    sh = light_shadow.LightShadow(L, 0.5, plane_blocker(0.0), exact_edges=True)
    np.testing.assert_array_equal(sh(P), want)
    assert sh.counts["exact"] < 0.3 * len(P) and sh.counts["known"] + sh.counts["exact"] == 2000
    # The lattice alone: the same where the cell's corners agree; in a cut cell a value
    # between 0 and 1 that is the corners' trilinear blend, so right within the cell.
    fast = light_shadow.LightShadow(L, 0.5, plane_blocker(0.0))
    V = fast(P)
    cut = (V > 0) & (V < 1)
    np.testing.assert_array_equal(V[~cut], want[~cut])
    assert fast.counts["interpolated"] == sh.counts["exact"] >= cut.sum() > 0
    # In another order, with another history, the same answers (nodes are world-fixed).
    sh2 = light_shadow.LightShadow(L, 0.5, plane_blocker(0.0))
    sh2(P[1000:] + 2.0)
    np.testing.assert_array_equal(sh2(P[::-1])[::-1], V)
    # Baking a box first changes nothing either.
    sh3 = light_shadow.LightShadow(L, 0.5, plane_blocker(0.0))
    assert sh3.bake(P.min(axis=0), P.max(axis=0)) > 0
    np.testing.assert_array_equal(sh3(P), V)


def test_a_hard_shadow_edge_is_refined_to_the_finest_cell():
    # Point light at (0, 0, 3) above the edge x = 0 of a plane at z = 1 that blocks x < 0:
    # the shadow's boundary is the vertical plane x = 0 (nodes at x = 0 see the light: the
    # blocker is x < 0, strictly). A cell it cuts is never smooth (its test points are 0 or 1
    # where the corners' blend is 1/2), so the drop's cell is halved REFINE_LEVELS times: at
    # spacing 0.5 the answer is 0 left of x = -0.5 / 8, and linear from there to 1 at x = 0.
    L = lt.Light("L", "POINT", (0.0, 0.0, 3.0), EYE, power=100.0)
    sh = light_shadow.LightShadow(L, 0.5, plane_blocker(0.0))
    hf = 0.5 / 2 ** shadow_refine.REFINE_LEVELS
    x = np.array([-0.4, -0.25, -0.1, -0.05, -0.02, -1e-3])
    V = sh(np.c_[x, np.full(len(x), 0.2), np.full(len(x), 0.3)])
    np.testing.assert_allclose(V, np.clip((x + hf) / hf, 0.0, 1.0), atol=1e-12)
    assert sh.counts["interpolated"] == len(x)


def test_a_smooth_penumbra_is_interpolated_without_refining():
    # A linear visibility (a fake blocker that hides the fraction (x + 1) / 2 of the light
    # between x = -1 and 1) is reproduced exactly by any cell's trilinear blend: every cut
    # cell passes its test at once, so no node finer than its 19 test points is computed.
    L = lt.Light("L", "POINT", (0.0, 0.0, 3.0), EYE, power=100.0, radius=0.2)

    def ramp(light, P, blocked):
        return np.clip((np.asarray(P)[:, 0] + 1.0) / 2.0, 0.0, 1.0)
    sh = light_shadow.LightShadow(L, 0.5, None)
    sh.blocked = object()                     # not None: the shadow is cast
    P = np.random.default_rng(2).uniform([-0.9, 0, 0], [0.9, 1, 1], (400, 3))
    orig = light_shadow.exact
    light_shadow.exact = ramp
    try:
        V = sh(P)
    finally:
        light_shadow.exact = orig
    np.testing.assert_allclose(V, (P[:, 0] + 1.0) / 2.0, atol=1e-6)
    cells = len(np.unique(np.floor(P / 0.5), axis=0))
    assert len(sh.fine) <= 19 * cells


def _descent_reference(light, blocked, h, P):
    """shadow_refine's descent written out per drop, recursively, from exact() at world
    points (node values rounded as the lattice (float32) and the cells' slots (float16) keep
    them)."""
    D, tol = shadow_refine.REFINE_LEVELS, shadow_refine.SMOOTH_TOL
    pts27 = np.array([(a, b, c) for a in range(3) for b in range(3) for c in range(3)]) / 2.0
    c8 = np.array([(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)], float)

    def val(Q, dtype=np.float16):
        return light_shadow.exact(light, Q, blocked).astype(np.float32).astype(dtype).astype(
            float)

    def tri(t, corners):
        w = np.prod(np.where(c8 == 1, t, 1 - t), axis=1)
        return float(w @ corners)

    out = []
    for p in P:
        lo_corner, size = np.floor(p / h) * h, h
        corners = val(lo_corner + c8 * size, np.float32)
        if corners.min() == corners.max() and corners[0] in (0.0, 1.0):
            out.append(corners[0])
            continue
        V = val(lo_corner + pts27 * size)
        if np.abs(V - [tri(q, corners) for q in pts27]).max() <= tol:   # smooth as it is
            out.append(tri((p - lo_corner) / size, corners))
            continue
        corners = corners.astype(np.float16).astype(float)
        for level in range(D):
            V = val(lo_corner + pts27 * size)
            pred = np.array([tri(q, corners) for q in pts27])
            o = np.minimum(np.floor((p - lo_corner) / (size / 2)), 1)
            kid = lo_corner + o * size / 2
            kc = val(kid + c8 * size / 2)
            t = np.clip((p - lo_corner) / size * 2.0 - o, 0, 1)
            agreed = kc.min() == kc.max() and kc[0] in (0.0, 1.0)
            if np.abs(V - pred).max() <= tol or level == D - 1 or agreed:
                out.append(kc[0] if agreed else tri(t, kc))
                break
            lo_corner, size, corners = kid, size / 2, kc
    return np.array(out)


def test_refined_cells_answer_as_the_descent_written_out():
    # A soft light (r 0.3) over the edge: penumbrae from 0 to 0.2 m wide in 0.5 m cells, and
    # from 1.5 to 2.1 m wide further down (cells smooth as they are).
    L = lt.Light("L", "POINT", (0.0, 0.0, 3.0), EYE, power=100.0, radius=0.3)
    rng = np.random.default_rng(8)
    P = np.c_[rng.uniform(-0.3, 0.3, 150), rng.uniform(-1, 1, 150), rng.uniform(0.2, 0.95, 150)]
    P = np.r_[P, np.c_[rng.uniform(-1.0, 1.0, 100), rng.uniform(-1, 1, 100),
                       rng.uniform(-6.0, -4.0, 100)]]
    sh = light_shadow.LightShadow(L, 0.5, plane_blocker(0.0))
    got = sh(P)
    assert len(sh._whole) > 0                  # some cells were smooth as they are
    np.testing.assert_allclose(got, _descent_reference(L, plane_blocker(0.0), 0.5, P),
                               rtol=0, atol=1e-9)
    assert sh.counts["interpolated"] > 100
    # Answered again from the verdicts the first call left: the same bits.
    np.testing.assert_array_equal(sh(P), got)


def test_corners_agreeing_on_a_part_of_the_light_answer_it_every_time(monkeypatch):
    # A light a quarter hidden from a whole region (an area light partly behind a wall's edge,
    # far off): every node sees 0.75 of it. The cells' corners agree on 0.75, which is not a
    # verdict (only all lit or all dark are): a later frame's drops, answered from the kept
    # verdicts, must get 0.75 as the first frame's did.
    L = lt.Light("L", "POINT", (0.0, 0.0, 3.0), EYE, power=100.0, radius=0.3)
    monkeypatch.setattr(light_shadow, "exact",
                        lambda light, P, blocked: np.full(len(np.asarray(P)), 0.75))
    sh = light_shadow.LightShadow(L, 0.5, plane_blocker(0.0))
    rng = np.random.default_rng(12)
    for _ in range(3):
        P = rng.uniform(-1.0, 1.0, (200, 3))
        np.testing.assert_array_equal(sh(P), 0.75)
    assert sh.counts["interpolated"] == 600


def test_dropping_the_slots_changes_no_answer(monkeypatch):
    # A long camera move fills the slots past MAX_SLOTS: they are dropped and made again, and
    # since a node's value depends only on its place, every answer stays the same bits.
    L = lt.Light("L", "POINT", (0.0, 0.0, 3.0), EYE, power=100.0, radius=0.3)
    rng = np.random.default_rng(9)
    frames = [np.c_[rng.uniform(-0.3, 0.3, 200) + 0.7 * k, rng.uniform(-1, 1, 200),
                    rng.uniform(0.2, 0.95, 200)] for k in range(4)]
    full = light_shadow.LightShadow(L, 0.5, plane_blocker(0.7))
    want = [full(P) for P in frames]
    monkeypatch.setattr(shadow_refine, "MAX_SLOTS", 3)
    small = light_shadow.LightShadow(L, 0.5, plane_blocker(0.7))
    for P, w in zip(frames + frames[:1], want + want[:1]):
        np.testing.assert_array_equal(small(P), w)
    assert len(full.fine) > 3 * shadow_refine.MAX_SLOTS and len(small.fine) < len(full.fine)


def test_refinement_resolves_a_penumbra_narrower_than_a_cell():
    # The penumbra of a radius-0.3 light 2 m above the edge, at depth d below it, is 0.3 d
    # wide; for d = 0.4-0.7 m, 12-21 cm, 4-7 of the finest cells (0.5 m / 16). Against the
    # closed form (the disk segment left of the edge's projection): the per-drop estimator
    # itself errs 0.011 RMS here (128 sunflower points); interpolating between its values at
    # nodes may add about as much again, so 0.015; the unrefined lattice blends across the
    # 0.5 m cell and is off by about a third of the light.
    r = 0.3
    L = lt.Light("L", "POINT", (0.0, 0.0, 3.0), EYE, power=100.0, radius=r)
    rng = np.random.default_rng(4)
    z = rng.uniform(0.3, 0.6, 1500)
    x = rng.uniform(-1, 1, 1500) * 0.5 * r * (1 - z) * 1.5
    P = np.c_[x, rng.uniform(-1, 1, 1500), z]
    xl = x - x * (3 - z) / (1 - z)              # the edge seen from P, on the light's plane
    want = disk_segment_fraction(xl / r)
    sh = light_shadow.LightShadow(L, 0.5, plane_blocker(0.0))
    rms = np.sqrt(np.mean((sh(P) - want) ** 2))
    coarse = light_shadow.LightShadow(L, 0.5, plane_blocker(0.0))
    coarse.refine = False
    assert rms < 0.015 and np.sqrt(np.mean((coarse(P) - want) ** 2)) > 0.2


def test_no_shadow_rays_for_a_light_that_casts_none():
    L = lt.Light("L", "POINT", (0.0, 0.0, 3.0), EYE, power=100.0, cast_shadow=False)
    b = plane_blocker(0.0)
    assert np.all(light_shadow.LightShadow(L, 0.5, b)(np.zeros((5, 3))) == 1.0)
    assert b.calls == []


def test_light_inside_geometry_is_dark():
    # Every segment toward the light is blocked (a closed box around it).
    L = lt.Light("L", "POINT", (0.0, 0.0, 3.0), EYE, power=100.0, radius=0.1)
    sh = light_shadow.LightShadow(L, 0.5, lambda O, D, Ln: np.ones(len(O), bool))
    assert np.all(sh(np.random.default_rng(0).uniform(-2, 2, (50, 3))) == 0.0)


# --- The per-drop sum --------------------------------------------------------------------------

def test_skipping_bounds_the_error_by_the_threshold():
    rng = np.random.default_rng(5)
    E = rng.exponential(100.0, (500, 6)) * (rng.uniform(size=(500, 6)) < 0.7)
    sky = rng.uniform(0, 50, 500)
    for thr in (0.0, 0.01, 0.1):
        skip = dl.skipped(E, sky, thr)
        lost = (E * skip).sum(axis=1)
        assert np.all(lost <= thr * (sky + E.sum(axis=1)) + 1e-12)
        assert np.all(skip[E == 0])
        # Only the smallest shares go: any kept light is at least as large as any skipped one.
        kept_min = np.where(~skip & (E > 0), E, np.inf).min(axis=1)
        skip_max = np.where(skip & (E > 0), E, -np.inf).max(axis=1)
        assert np.all(skip_max <= kept_min)
    assert not dl.skipped(E, sky, 0.0)[E > 0].any()


def test_drop_light_colour_phase_and_visibility():
    red = lt.Light("R", "POINT", (0.0, 10.0, 0.0), EYE, power=1000.0, color=(1.0, 0.5, 0.0))
    P = np.array([[0.0, 9.0, 0.0], [0.0, 11.0, 0.0]])
    cam = np.array([0.0, 0.0, 0.0])
    out = dl.drop_light([red], P, cam, np.zeros(2), 0.0)
    E = LUMINOUS_EFFICACY * 1000.0 / (4 * math.pi) * np.array([1.0, 0.5, 0.0])
    np.testing.assert_allclose(out.E, [E, E])
    # The first drop is backlit: the lamp beyond it shines straight through it into the
    # camera (Theta = 0). The second has the lamp between it and the camera: its light must
    # turn back (Theta = 180).
    np.testing.assert_allclose(out.I[0], E * phase(1.0))
    np.testing.assert_allclose(out.I[1], E * phase(-1.0))
    assert out.I[0, 0] > 100 * out.I[1, 0]
    half = dl.drop_light([red], P, cam, np.zeros(2), 0.0, visibility=lambda i, Q: 0.5)
    np.testing.assert_allclose(half.E, 0.5 * out.E)


def test_skipped_lights_cast_nothing():
    a = lt.Light("A", "POINT", (0.0, 0.0, 2.0), EYE, power=1000.0)
    faint = lt.Light("B", "POINT", (50.0, 0.0, 2.0), EYE, power=1.0)
    seen = []

    def vis(i, Q):
        seen.append(i)
        return np.ones(len(Q))
    out = dl.drop_light([a, faint], np.zeros((3, 3)), np.array([0, -5.0, 0]), np.zeros(3),
                        0.01, visibility=vis)
    assert seen == [0] and out.skipped == 3 and out.pairs == 3


@pytest.mark.parametrize("exact_edges", [False, True])
def test_cells_agreed_values_answer_as_the_corners_do(monkeypatch, exact_edges):
    # The one-look-up path (cells whose eight corners agree) against the corners themselves
    # (the path it spares): the same answers and tallies, frame after frame, as nodes are added.
    rng = np.random.default_rng(1)
    frames = [np.c_[rng.uniform(-2, 2, 3000), rng.uniform(-2, 2, 3000), rng.uniform(0, 2, 3000)]
              for _ in range(4)]
    light = lt.Light(name="L", kind="POINT", position=(0.3, 0.1, 3.0), axes=EYE, radius=0.2)
    got = []
    for per_drop in (light_shadow.STATE_NODES_PER_DROP, 0):
        monkeypatch.setattr(light_shadow, "STATE_NODES_PER_DROP", per_drop)
        sh = light_shadow.LightShadow(light, 0.25, plane_blocker(0.0), exact_edges)
        got.append(([sh(P) for P in frames], dict(sh.counts)))
    for a, b in zip(got[0][0], got[1][0]):
        np.testing.assert_array_equal(a, b)
    assert got[0][1] == got[1][1] and got[0][1]["known"] > 2 * got[0][1]["nodes"] > 0


def test_one_frame_lookup_for_every_light_answers_as_each_lattice_does():
    # Four lights over one roof edge (two point lights, a soft one, one that casts no shadow),
    # each asked at its own subset of a frame's drops: through FrameLookup (the grids grown to
    # one box, one of them holding other cells before, the cells' agreement read from one
    # word per cell) and through each light's own lattice, made anew: the same bits.
    lights = [lt.Light("P", "POINT", (0.3, 0.2, 3.0), EYE, power=100.0),
              lt.Light("Q", "POINT", (-1.0, 0.5, 1.6), EYE, power=100.0),
              lt.Light("S", "POINT", (-0.4, 0.0, 2.5), EYE, power=50.0, radius=0.4),
              lt.Light("N", "POINT", (0.0, 0.0, 3.0), EYE, power=10.0, cast_shadow=False)]
    rng = np.random.default_rng(11)
    P = rng.uniform([-1.5, -1.0, 0.0], [1.5, 1.0, 0.9], (3000, 3))
    keeps = [None, np.flatnonzero(rng.uniform(size=len(P)) < 0.7),
             np.flatnonzero(rng.uniform(size=len(P)) < 0.4), np.arange(10)]

    def shadows():
        out = [light_shadow.LightShadow(L, 0.25, plane_blocker(0.1)) for L in lights]
        out[2](P[:5] + 4.0)                         # a grid that already holds other cells
        return out
    mine = shadows()
    for _ in range(2):                               # the second time from the kept words
        look = light_shadow.FrameLookup(mine, P)
        for i, keep in enumerate(keeps):
            Q = P if keep is None else P[keep]
            np.testing.assert_array_equal(look.at(i, keep), shadows()[i](Q))
    assert look.lit is not None                      # (the words were read)
    a, b = look.shadows[0], look.shadows[2]
    assert np.array_equal(a.lo, b.lo) and a.grid.shape == b.grid.shape
    hard, soft = look.at(0), look.at(2)              # (both sides of the edge, a penumbra)
    assert 0.2 < np.mean(hard == 1.0) < 0.9 and np.mean((soft > 0) & (soft < 1)) > 0.05

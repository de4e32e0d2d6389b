"""Raindrops: Marshall-Palmer sizes, Atlas fall speed, the hashed rain field, streaks (no bpy)."""

import numpy as np
import pytest

from rain_addon.physics import drops as dr
from rain_addon.physics.ambient_map import AmbientMap
from rain_addon.physics.camera import CameraModel
from rain_addon.physics.params import RainParams
from rain_addon.physics.rainshadow import (MAX_CLASSES, NO_BLOCKER, SLOPE_STEP, RainShadow,
                                           RainShadowSet, column_coords, direction_classes,
                                           grid_for_bounds)


def camera(position=(0.0, -10.0, 1.6), res=(320, 180), lens=35.0, clip_start=0.1):
    """A camera looking along +y (x right, z up), 36 mm sensor width."""
    M = np.eye(4)
    M[:3, :3] = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    M[:3, 3] = position
    sx = 36.0 / lens / 2
    sy = sx * res[1] / res[0]
    return CameraModel(matrix=M, frame=(-sx, sx, -sy, sy), resolution=res,
                       clip_start=clip_start, clip_end=1000.0)


# --- Sizes and speeds --------------------------------------------------------------------------

def test_marshall_palmer_totals_match_the_notes():
    # rain-physics.md: N0/Lambda = 1951 R^0.21 m^-3 -> 1950, 2610, 3170, 4440 at 1, 4, 10, 50.
    for R, n in ((1, 1950), (4, 2610), (10, 3170), (50, 4440)):
        assert dr.mp_density(R, 0.0, np.inf) == pytest.approx(n, rel=3e-3)
    # Drops larger than 1 mm: 32, 122, 253, 731 m^-3.
    for R, n in ((1, 32), (4, 122), (10, 253), (50, 731)):
        assert dr.mp_density(R, 1.0, np.inf) == pytest.approx(n, abs=0.5)  # notes: integers
    # The closed form against a fine numerical integral of N0 exp(-Lambda D) over 0.5..6 mm.
    d = np.linspace(0.5, 6.0, 200001)
    lam = dr.mp_lambda(4.0)
    num = np.trapz(dr.N0 * np.exp(-lam * d), d)
    assert dr.mp_density(4.0, 0.5, 6.0) == pytest.approx(num, rel=1e-9)
    assert dr.mp_density(0.0, 0.5, 6.0) == 0.0


GUNN_KINZER = [(0.5, 2.06), (1.0, 4.03), (2.0, 6.49), (3.0, 8.06), (4.0, 8.83), (5.0, 9.09),
               (5.8, 9.17)]


def test_fall_speed_against_gunn_kinzer():
    D, v = np.array(GUNN_KINZER).T
    err = np.abs(dr.fall_speed(D) - v)
    # Atlas et al. fit Gunn & Kinzer to about 0.15 m/s over 0.5-5 mm; 0.16 at 5.8 mm.
    assert err[:-1].max() < 0.15, err
    assert err[-1] < 0.2
    assert dr.fall_speed(0.05) == 0.0                   # clipped where the fit goes negative
    np.testing.assert_allclose(dr.diameter_for_speed(dr.fall_speed(D)), D, rtol=1e-12)


def test_bins_speed_error_and_width():
    p = RainParams()
    bins = dr.field_bins(p)
    e = bins.edges
    assert e[0] == 0.5 and e[-1] == 6.0 and np.all(np.diff(e) > 0)
    assert np.diff(e).max() <= dr.BIN_MAX_DD + 1e-12
    vs = dr.fall_speed(e)
    vb = -bins.velocity[:, 2]
    # Every drop of a bin moves at v_b: at most BIN_DV/2 from its own Atlas speed.
    assert np.all(np.abs(vs[:-1] - vb) <= dr.BIN_DV / 2 + 1e-12)
    assert np.all(np.abs(vs[1:] - vb) <= dr.BIN_DV / 2 + 1e-12)
    np.testing.assert_allclose(bins.density.sum(), dr.mp_density(p.rain_rate, 0.5, 6.0))


# --- The field ---------------------------------------------------------------------------------

def test_field_density_matches_marshall_palmer():
    p = RainParams(rain_rate=4.0, seed=3)
    lo, hi = np.array([-3.0, 7.0, -2.0]), np.array([5.0, 15.0, 6.0])
    vol = np.prod(hi - lo)                                   # 512 m^3
    d = dr.box_drops(p, lo, hi, t=12.3)
    n = len(d["ids"])
    expect = dr.mp_density(4.0, 0.5, 6.0) * vol              # ~2.9e5
    # A cell holds floor(l) + Bernoulli drops: less spread than Poisson, so 4 sqrt(N) is safe.
    assert abs(n - expect) < 4 * np.sqrt(expect), (n, expect)
    # Drops above 1 mm and above 2 mm, each against its closed-form count.
    D = d["diameters"] * 1000
    for dmin in (1.0, 2.0):
        e = dr.mp_density(4.0, dmin, 6.0) * vol
        assert abs((D > dmin).sum() - e) < 4 * np.sqrt(e), (dmin, (D > dmin).sum(), e)
    assert D.min() >= 0.5 and D.max() <= 6.0
    # Mean diameter of the truncated exponential: 1/Lambda + (a e^-La - b e^-Lb)/(e^-La - e^-Lb).
    lam = dr.mp_lambda(4.0)
    a, b = 0.5, 6.0
    mean = 1 / lam + (a * np.exp(-lam * a) - b * np.exp(-lam * b)) / (np.exp(-lam * a)
                                                                       - np.exp(-lam * b))
    assert D.mean() == pytest.approx(mean, abs=4 * D.std() / np.sqrt(n))
    assert len(np.unique(d["ids"])) == n                      # ids are unique


def test_drop_diameters_are_the_inverse_cdf_of_their_hash():
    p = RainParams(rain_rate=4.0)
    bins = dr.field_bins(p)
    ids = dr.splitmix64(np.arange(20000, dtype=np.uint64))
    b = np.arange(20000) % len(bins.density)
    hd = dr.splitmix64(ids ^ dr._D_SALT)
    D = dr._diameters(bins, hd, b)
    u = dr.unit_float(hd, 32, 0)
    ref = dr.sample_diameter(u, bins.lam, bins.edges[b], bins.edges[b + 1]) / 1000
    np.testing.assert_allclose(D, ref, rtol=1e-12)
    assert np.all((D * 1000 >= bins.edges[b] - 1e-12) & (D * 1000 <= bins.edges[b + 1] + 1e-12))
    # Inverse CDF: the fraction below the bin's median diameter is one half.
    lam, d0, d1 = bins.lam, bins.edges[0], bins.edges[1]
    med = -np.log(0.5 * (np.exp(-lam * d0) + np.exp(-lam * d1))) / lam
    assert float(dr.sample_diameter(0.5, lam, d0, d1)) == pytest.approx(med)


def test_budget_uniforms_are_uniform_and_thinning_makes_the_same_drops():
    # (k + v) / lam over a field: the fraction below q is q (for q <= floor(lam) / lam).
    p = RainParams(rain_rate=10.0)
    bins = dr.field_bins(p)
    cells = np.indices((20, 20, 20)).reshape(3, -1).T
    cb = np.full(len(cells), 3)
    X, ids, b, hd, (k, row, lam_c) = dr._cell_drops(p, bins, cells, cb, 0.0)
    ub = dr._budget_uniform(hd, k, lam_c[row])
    lam = bins.density[3] * bins.cell[3] ** 3
    assert lam == pytest.approx(dr.CELL_TARGET, rel=1e-4)
    for q in (0.1, 0.3, 0.6, 0.85):
        n = len(ub)
        assert abs(np.mean(ub < q) - q) < 4 * np.sqrt(q * (1 - q) / n), q
    # Thinning in advance keeps exactly the drops whose uniform is below the level.
    X2, ids2, _, _, _ = dr._cell_drops(p, bins, cells, cb, 0.0, keep=0.3)
    np.testing.assert_array_equal(ids2, ids[ub < 0.3])
    np.testing.assert_array_equal(X2, X[:, ub < 0.3])


def test_field_is_uniform_in_space():
    p = RainParams(rain_rate=10.0)
    d = dr.box_drops(p, (0, 0, 0), (4, 4, 4), t=0.7)
    # Eight octants of the box hold the same expected count.
    P = d["positions"]
    k = (P[:, 0] > 2).astype(int) * 4 + (P[:, 1] > 2) * 2 + (P[:, 2] > 2)
    c = np.bincount(k, minlength=8)
    assert np.all(np.abs(c - c.mean()) < 4 * np.sqrt(c.mean())), c


def test_coherence_across_frames_with_moving_camera():
    p = RainParams(rain_rate=25.0, wind=(3.0, -1.0), seed=5)
    fps = 24.0
    a = dr.field_drops(p, camera((0, -10, 1.6), res=(1920, 1080)), 40 / fps, 1 / 48)
    b = dr.field_drops(p, camera((0.05, -9.95, 1.6), res=(1920, 1080)), 41 / fps, 1 / 48)
    common, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
    assert len(common) > 0.5 * len(a.ids) > 100
    # The same drop, moved by its velocity over one frame.
    np.testing.assert_allclose(b.positions[ib] - a.positions[ia],
                               a.velocities[ia] / fps, atol=1e-9)
    np.testing.assert_array_equal(a.diameters[ia], b.diameters[ib])
    np.testing.assert_allclose(a.velocities[ia, :2], np.broadcast_to((3.0, -1.0),
                                                                        (len(ia), 2)))


def test_determinism_and_seed():
    p = RainParams(rain_rate=10.0, seed=1)
    c = camera()
    a = dr.field_drops(p, c, 3.0, 0.02)
    b = dr.field_drops(p, c, 3.0, 0.02)
    for k in ("positions", "ids", "diameters"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    other = dr.field_drops(RainParams(rain_rate=10.0, seed=2), c, 3.0, 0.02)
    assert len(np.intersect1d(a.ids, other.ids)) == 0


def test_field_does_not_repeat():
    # Two boxes 100 m apart: no drop of one is a translate of a drop of the other.
    p = RainParams(rain_rate=25.0)
    a = dr.box_drops(p, (0, 0, 0), (2, 2, 2))
    b = dr.box_drops(p, (100, 0, 0), (102, 2, 2))
    fa = np.round(a["positions"] - (0, 0, 0), 6)
    fb = np.round(b["positions"] - (100, 0, 0), 6)
    sa = {tuple(r) for r in fa}
    assert not any(tuple(r) in sa for r in fb)


def test_near_region_culling():
    p = RainParams(rain_rate=25.0)
    c = camera(res=(1280, 720))
    d = dr.field_drops(p, c, 1.0, 0.0)
    depth = -c.to_camera(d.positions)[:, 2]
    far = c.visible_distance(d.diameters)
    assert np.all(depth >= c.clip_start) and np.all(depth <= far)
    # Inside the image up to the streak's own size on screen (zero exposure: D) plus a pixel.
    px, _ = c.project(d.positions)
    slack = (d.diameters / depth) / c.pixel_angle + 1.0
    assert np.all(px[:, 0] >= -slack) and np.all(px[:, 0] <= 1280 + slack)
    # Every drop of the field in that region is found: compare with the box generator.
    lo, hi = c.corners(c.clip_start, c.visible_distance(0.006)).min(0), \
        c.corners(c.clip_start, c.visible_distance(0.006)).max(0)
    allb = dr.box_drops(p, lo - 0.01, hi + 0.01, 1.0)
    dep = -c.to_camera(allb["positions"])[:, 2]
    pxb, _ = c.project(allb["positions"])
    inside = ((dep >= c.clip_start) & (dep <= c.visible_distance(allb["diameters"]))
              & (pxb[:, 0] >= 0) & (pxb[:, 0] <= 1280) & (pxb[:, 1] >= 0) & (pxb[:, 1] <= 720))
    assert set(allb["ids"][inside].tolist()) <= set(d.ids.tolist())
    assert inside.sum() > 50


# --- Budget and streaks ------------------------------------------------------------------------

def test_expected_count_is_the_mean_count():
    # The closed-form volume of the near region (with the streak margin) times Marshall-Palmer,
    # against the mean count over 8 instants 1 s apart (different drops: 1 s moves them 2-9 m).
    p = RainParams(rain_rate=25.0)
    c = camera(res=(1920, 1080))
    T = 1 / 48
    n = [len(dr.field_drops(p, c, 10.0 + k, T).ids) for k in range(8)]
    e = dr.expected_count(dr.field_bins(p), c, T)
    assert e > 3000
    assert abs(np.mean(n) - e) < 4 * np.sqrt(e / len(n)), (np.mean(n), e)


def test_budget_keeps_mean_contribution_and_is_coherent():
    p = RainParams(rain_rate=50.0, drop_budget=10**7)
    c = camera(res=(1280, 720))
    full = dr.streak_layer(p, c, 2.0, 1 / 48)
    n = len(full.ids)
    budget = n // 4
    pb = RainParams(rain_rate=50.0, drop_budget=budget)
    cut = dr.streak_layer(pb, c, 2.0, 1 / 48)
    assert len(cut.ids) == budget
    # Exactly the budget's drops of the full layer: those with the smallest own uniforms.
    order = np.argsort(full.u_keep)[:budget]
    np.testing.assert_array_equal(np.sort(cut.ids), np.sort(full.ids[order]))
    # The field was thinned before culling (keep = 1.25 budget / expected): count_total is
    # the thinned count / keep, Binomial(n, keep) / keep: std sqrt(n (1 - keep) / keep).
    keep = dr.PRETHIN_HEADROOM * budget / dr.expected_count(dr.field_bins(pb), c, 1 / 48)
    assert 0.2 < keep < 0.5
    assert abs(cut.count_total - n) < 4 * np.sqrt(n * (1 - keep) / keep)
    assert cut.budget_scale == pytest.approx(cut.count_total / budget)
    # The summed light (opacity x emission) is kept to sampling accuracy (no opacity clips).
    assert cut.opacity.max() < 1.0
    s_full = (full.opacity[:, None] * full.emission).sum()      # emission is RGB (N, 3)
    s_cut = (cut.opacity[:, None] * cut.emission).sum()
    rel = (np.std(full.opacity) / np.mean(full.opacity) / np.sqrt(budget)
           + np.sqrt((1 - keep) / keep / n))
    assert s_cut == pytest.approx(s_full, rel=4 * rel)
    # The same drops stay chosen from one frame to the next.
    nxt = dr.streak_layer(pb, c, 2.0 + 1 / 24, 1 / 48)
    common_all = np.intersect1d(full.ids, dr.streak_layer(p, c, 2.0 + 1 / 24, 1 / 48).ids)
    kept_both = np.intersect1d(cut.ids, nxt.ids)
    chosen = np.isin(common_all, cut.ids)
    assert len(kept_both) >= 0.95 * chosen.sum()
    # A budget of 0 draws nothing.
    assert len(dr.streak_layer(RainParams(rain_rate=50.0, drop_budget=0), c, 2.0,
                               1 / 48).ids) == 0


def test_opacity_and_time_coverage():
    # Garg & Nayar: 2 mm drop at 6.55 m/s, T = 1/60 s -> D/(vT) = 0.0183.
    v = dr.fall_speed(2.0)
    a = dr.time_coverage(0.002, v, 1 / 60)
    assert a == pytest.approx(0.002 / (v / 60))
    assert a == pytest.approx(0.0183, abs=2e-4)
    assert dr.time_coverage(0.002, v, 0.0) == 1.0                # zero shutter: no division
    assert dr.time_coverage(0.002, 0.0, 1 / 60) == 1.0
    # Alpha = a r (D / width) scale, clipped at 1.
    al = dr.streak_opacity(0.002, v, 0.004, 1 / 60, 0.5, 3.0)
    assert al == pytest.approx(a * 0.5 * 0.5 * 3.0)
    assert dr.streak_opacity(0.002, v, 0.002, 0.0, 1.0, 5.0) == 1.0
    # Conventional (paper Fig. 5b): no time coverage, alpha = r (D / width) scale.
    assert dr.streak_opacity(0.002, v, 0.004, 1 / 60, 0.5, 3.0, coverage=False) == \
        pytest.approx(0.5 * 0.5 * 3.0)
    assert dr.streak_opacity(0.002, v, 0.002, 1 / 60, 0.5, coverage=False) == 0.5
    assert dr.streak_opacity(0.002, v, 0.002, 1 / 60, 0.5, 4.0, coverage=False) == 1.0


def test_streak_quad_geometry():
    c = camera()
    P = np.array([[0.0, -5.0, 1.6], [1.0, -2.0, 2.0]])
    V = np.array([[0.0, 0.0, -6.0], [2.0, 0.0, -8.0]])
    D = np.array([0.002, 0.004])
    W = dr.streak_width(c, P, D)
    # Width: D, but at least a pixel: pixel_angle * depth.
    np.testing.assert_allclose(W, np.maximum(D, c.pixel_angle * np.array([5.0, 8.0])))
    for T in (1 / 48, 0.0):
        Q = dr.streak_quads(c, P, V, D, W, T).astype(np.float64)
        length = np.linalg.norm(0.5 * (Q[:, 2] + Q[:, 3]) - 0.5 * (Q[:, 0] + Q[:, 1]), axis=1)
        speed = np.linalg.norm(V, axis=1)
        np.testing.assert_allclose(length, speed * T + D, atol=1e-6)  # float32 corners
        np.testing.assert_allclose(np.linalg.norm(Q[:, 1] - Q[:, 0], axis=1), W, atol=1e-6)
        np.testing.assert_allclose(Q.mean(axis=1), P, atol=1e-6)
        # Faces the camera: the side is perpendicular to the view ray.
        side = Q[:, 1] - Q[:, 0]
        view = P - c.position
        np.testing.assert_allclose(np.einsum("ij,ij->i", side, view), 0, atol=1e-6)
    # Relative to an origin far away: the same quads, shifted.
    o = np.array([64.0, -64.0, 0.0])
    Qo = dr.streak_quads(c, P, V, D, W, 0.01, origin=o)
    np.testing.assert_allclose(Qo + o, dr.streak_quads(c, P, V, D, W, 0.01), atol=1e-5)


def test_light_modes():
    c = camera()
    amap = AmbientMap(origin=np.array([-20.0, -20.0, -5.0]), spacing=np.array([2.0, 2.0, 2.0]),
                      E=np.zeros((21, 21, 11)), valid=np.ones((21, 21, 11), bool))
    g = amap.points()
    amap.E[:] = (5000 + 100 * g[:, 0] + 300 * g[:, 2]).reshape(amap.E.shape)
    p = RainParams(rain_rate=25.0, sky_illuminance=8000.0, drop_reflectance=0.3)
    L = dr.streak_layer(p, c, 1.0, 0.02, sample_E=amap.sample)
    P = L.positions
    # Trilinear interpolation reproduces a linear field exactly.
    np.testing.assert_allclose(L.E_R, 5000 + 100 * P[:, 0] + 300 * P[:, 2], rtol=1e-9)
    np.testing.assert_allclose(L.emission, 0.13 * L.E_R[:, None] * np.ones(3))  # white RGB
    assert L.light_source == "map"
    pc = RainParams(rain_rate=25.0, sky_illuminance=8000.0, streak_light="CENTER")
    C = dr.streak_layer(pc, c, 1.0, 0.02, sample_E=amap.sample)
    o = C.positions.mean(axis=0)
    np.testing.assert_allclose(C.E_R, 5000 + 100 * o[0] + 300 * o[2], rtol=1e-9)
    conv = RainParams(rain_rate=25.0, sky_illuminance=8000.0, method="CONVENTIONAL",
                      drop_reflectance=0.9)
    K = dr.streak_layer(conv, c, 1.0, 0.02, sample_E=amap.sample)
    assert np.all(K.E_R == 8000.0) and K.light_source == "constant"
    speed = np.linalg.norm(K.velocities, axis=1)
    # r = 0.5 whatever drop_reflectance says, and no Garg & Nayar time coverage: 0.5 D / width
    # (no drop budget binds here: scale 1), against the physical a r D / width.
    assert K.budget_scale == 1.0
    np.testing.assert_allclose(K.opacity, 0.5 * K.diameters / K.widths, rtol=1e-12)
    np.testing.assert_allclose(K.opacity, dr.streak_opacity(
        K.diameters, speed, K.widths, 0.02, 0.5, coverage=False))
    assert K.opacity.max() == pytest.approx(0.5)   # drops wider than a pixel: exactly r
    np.testing.assert_allclose(L.opacity, np.minimum(1, 0.3 * dr.time_coverage(
        L.diameters, np.linalg.norm(L.velocities, axis=1), 0.02)
        * L.diameters / L.widths), rtol=1e-12)
    assert L.opacity.max() < 0.3 * 0.2      # D / (v T) < 0.2 for every drop at T = 0.02 s
    np.testing.assert_array_equal(K.ids, L.ids)


# --- Rain shadow -------------------------------------------------------------------------------

def test_rainshadow_columns_and_lookup():
    d = np.array([0.3, 0.0, -0.9])
    d /= np.linalg.norm(d)
    # A point and the point it reaches falling along d share a column.
    P = np.array([[1.0, 2.0, 5.0]])
    np.testing.assert_allclose(column_coords(P, d), column_coords(P + 7.0 * d, d), atol=1e-12)
    origin, h, shape = grid_for_bounds((-2, -2, 0), (2, 2, 4), d, spacing=0.1)
    assert np.all(np.abs(origin / h - np.round(origin / h)) < 1e-9)        # world aligned
    heights = np.full(shape, NO_BLOCKER)
    q = origin + h * np.indices(shape).reshape(2, -1).T
    roof = (np.abs(q[:, 0]) < 1) & (np.abs(q[:, 1]) < 1)
    heights.ravel()[roof] = 3.0
    sh = RainShadow(origin=origin, spacing=h, heights=heights, direction=d)
    assert not sh.is_open([[0.0, 0.0, 2.0]])[0]
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 3.5], [5.0, 0.0, 0.0], [50.0, 0.0, 0.0]])
    np.testing.assert_array_equal(sh.is_open(pts), [False, True, True, True])
    # The shadow is sheared downwind: at z = 2 the column of q = 0 is at x = 2 * 0.3 / -0.9.
    x = 2 * d[0] / d[2]
    assert not sh.is_open([[x, 0.0, 2.0]])[0]
    assert sh.is_open([[-1.5 + x, 0.0, 2.0]])[0]
    sh2 = RainShadow.from_dict(sh.to_dict())
    np.testing.assert_array_equal(sh2.is_open(pts), sh.is_open(pts))
    assert sh.covers((-1, -1, 0), (1, 1, 3)) and not sh.covers((-1, -1, 0), (30, 1, 3))


def test_direction_classes_and_shadow_set():
    # No wind: one vertical class for every bin.
    V0 = dr.field_bins(RainParams()).velocity
    d, cls = direction_classes(V0)
    np.testing.assert_allclose(d, [[0, 0, -1]])
    assert np.all(cls == 0)
    # Light wind over large drops: classes SLOPE_STEP wide; each bin's slope within half.
    V = dr.field_bins(RainParams(wind=(2.0, 0.0), drop_min_diameter=2.0)).velocity
    d, cls = direction_classes(V)
    s = V[:, 0] / -V[:, 2]
    assert 1 < len(d) == int(np.ceil((s.max() - s.min()) / SLOPE_STEP - 1e-9)) < MAX_CLASSES
    assert np.all(np.abs(d[cls, 0] / -d[cls, 2] - s) <= SLOPE_STEP / 2 + 1e-12)
    # Strong wind: at most MAX_CLASSES.
    d8, _ = direction_classes(dr.field_bins(RainParams(wind=(10.0, 0.0))).velocity)
    assert len(d8) == MAX_CLASSES
    # A set picks each point's map by its bin: a roof at z = 30 over the columns |q| < 1,
    # one map per class.
    maps = []
    for k in range(len(d)):
        o, h, shape = grid_for_bounds((-4, -2, 0), (4, 2, 30), d[k], spacing=0.1)
        q = o + h * np.indices(shape).reshape(2, -1).T
        heights = np.where((np.abs(q[:, 0]) < 1) & (np.abs(q[:, 1]) < 1), 30.0, NO_BLOCKER)
        maps.append(RainShadow(origin=o, spacing=h, heights=heights.reshape(shape),
                               direction=d[k]))
    sset = RainShadowSet(maps=maps, bin_class=cls)
    # A point at height 20 is on column q = x + 20 s (s the slope of its bin's class): with
    # x = 1 - 10 (s_slow + s_fast) the slow drop's column is 0.4 past the roof's edge and the
    # fast drop's 0.4 inside it (the 0.1 grid cannot blur that).
    b_slow, b_fast = 0, len(V) - 1
    s_slow = d[cls[b_slow], 0] / -d[cls[b_slow], 2]
    s_fast = d[cls[b_fast], 0] / -d[cls[b_fast], 2]
    x = 1.0 - 10 * (s_slow + s_fast)
    pts = np.array([[x, 0.0, 20.0], [x, 0.0, 20.0]])
    np.testing.assert_array_equal(sset.is_open(pts, [b_slow, b_fast]), [True, False])
    back = RainShadowSet.from_dict(sset.to_dict())
    np.testing.assert_array_equal(back.is_open(pts, [b_slow, b_fast]), [True, False])
    assert back.matches(d, cls) and not back.matches(d[:1], cls[:1])

"""The scene lights' illuminance at a drop (physics/lights.py) against closed forms, and the
hard cases of issue 15: a drop at the light, zero-size and huge area lights, 0 and 180 degree
cones, zero and NaN power."""

import math

import numpy as np
import pytest

from rain_addon.physics import lights as lt
from rain_addon.physics.errors import RainError

EYE = tuple(np.eye(3).ravel())


def light(kind="POINT", position=(0.0, 0.0, 0.0), axes=EYE, **kw):
    return lt.Light(name="L", kind=kind, position=position, axes=axes, **kw)


def E_at(L, *points):
    return lt.illuminance(L, np.array(points, float))


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


# --- Point and spot lights ----------------------------------------------------------------------

def test_point_light_inverse_square_and_direction():
    L = light(power=1000.0)
    P = np.array([[2.0, 0, 0], [0, -3.0, 4.0], [0.1, 0.2, -0.3]])
    E, w = lt.illuminance(L, P)
    d = np.linalg.norm(P, axis=1)
    np.testing.assert_allclose(E, 1000.0 / (4 * math.pi * d ** 2), rtol=1e-12)
    np.testing.assert_allclose(w, -P / d[:, None], rtol=1e-12)


def test_point_light_radius_soft_hard_and_unnormalized():
    d, r = 0.6, 0.5
    soft = light(power=1000.0, radius=r)
    hard = light(power=1000.0, radius=r, soft_falloff=False)
    raw = light(power=1000.0, radius=r, normalize=False)
    I = 1000.0 / (4 * math.pi)
    # Soft falloff: a disk of radius r facing the point, on axis L pi r^2 / (r^2 + d^2).
    assert E_at(soft, (0, 0, d))[0][0] == pytest.approx(I / (d * d + r * r), rel=1e-12)
    # A Lambertian sphere acts as a point from outside it, and inside it E = pi L = I / r^2.
    assert E_at(hard, (0, 0, d))[0][0] == pytest.approx(I / d ** 2, rel=1e-12)
    assert E_at(hard, (0, 0, 0.2))[0][0] == pytest.approx(I / r ** 2, rel=1e-12)
    # Normalize off: radiance P / pi over the disk pi r^2, intensity P r^2.
    assert E_at(raw, (0, 0, d))[0][0] == pytest.approx(1000.0 * r * r / (d * d + r * r))


def test_drop_at_the_light_is_finite():
    for L in (light(power=1000.0), light(power=1000.0, radius=0.2),
              light("SPOT", power=1000.0, spot_size=1.0)):
        E, w = E_at(L, (0.0, 0.0, 0.0))
        assert np.all(np.isfinite(E)) and np.all(np.isfinite(w))
        assert abs(np.linalg.norm(w[0]) - 1.0) < 1e-12
    # Radius 0: held MIN_DISTANCE away, I / MIN_DISTANCE^2.
    assert E_at(light(power=1000.0), (0, 0, 0))[0][0] == pytest.approx(
        1000.0 / (4 * math.pi) / lt.MIN_DISTANCE ** 2)


def test_spot_cone_blend_and_extreme_cones():
    half = math.radians(30.0)
    S = light("SPOT", power=1000.0, spot_size=2 * half, spot_blend=0.5)
    I = 1000.0 / (4 * math.pi)
    cos_half = math.cos(half)
    width = (1 - cos_half) * 0.5
    # Half way up the blend band, smoothstep(0.5) = 0.5; on the axis 1; outside the cone 0.
    for cos_phi, att in ((cos_half + 0.5 * width, 0.5), (1.0, 1.0), (cos_half - 0.01, 0.0),
                         (cos_half + 0.25 * width, 0.25 ** 2 * (3 - 0.5))):
        phi = math.acos(cos_phi)
        P = (2.0 * math.sin(phi), 0.0, -2.0 * math.cos(phi))       # the spot looks down -z
        assert E_at(S, P)[0][0] == pytest.approx(I / 4.0 * att, rel=1e-9, abs=1e-12)
    hard = light("SPOT", power=1000.0, spot_size=2 * half, spot_blend=0.0)
    assert E_at(hard, (0.0, 0.0, -2.0))[0][0] == pytest.approx(I / 4.0)
    assert E_at(hard, (2.0 * math.tan(half + 0.01), 0.0, -2.0))[0][0] == 0.0
    zero = light("SPOT", power=1000.0, spot_size=0.0)
    assert not zero.emits and E_at(zero, (0, 0, -2.0))[0][0] == 0.0
    full = light("SPOT", power=1000.0, spot_size=math.pi, spot_blend=0.0)
    E = E_at(full, (1.0, 0.0, -0.01), (1.0, 0.0, 0.01))[0]
    assert E[0] == pytest.approx(I / (1 + 1e-4)) and E[1] == 0.0     # a hemisphere


def test_spot_non_uniform_scale_widens_the_cone_along_the_scaled_axis():
    half = math.radians(20.0)
    S = light("SPOT", axes=tuple(np.diag([2.0, 1.0, 1.0]).ravel()), power=1000.0,
              spot_size=2 * half, spot_blend=0.0)
    # In the light's frame the ray (x / 2, y, z): the edge along x is at tan = 2 tan(half).
    t = 2 * math.tan(half)
    E = E_at(S, (0.99 * t, 0, -1.0), (1.01 * t, 0, -1.0), (0, 1.01 * math.tan(half), -1.0))[0]
    assert E[0] > 0 and E[1] == 0 and E[2] == 0


# --- Area lights ---------------------------------------------------------------------------------

def area(shape="SQUARE", size=1.0, size_y=1.0, power=100.0, z=1.0, **kw):
    # At height z, shining down (-z) onto the origin.
    return light("AREA", position=(0.0, 0.0, z), power=power, shape=shape, size=size,
                 size_y=size_y, **kw)


@pytest.mark.parametrize("d", [1e-3, 0.05, 0.5, 2.0, 30.0])
def test_disk_on_axis_closed_form(d):
    r = 0.5
    A = area("DISK", size=2 * r, z=d)
    L = 100.0 / (math.pi * math.pi * r * r)
    # E = L pi r^2 / (r^2 + d^2); the area-preserving polygon and the far field stay within
    # 0.1% (the far field's own error is below (1 / FAR_FIELD)^2 = 0.25%).
    assert E_at(A, (0, 0, 0))[0][0] == pytest.approx(L * math.pi * r * r / (r * r + d * d),
                                                     rel=1e-3)


@pytest.mark.parametrize("d", [0.01, 0.3, 1.0, 4.0])
def test_square_on_axis_and_rectangle_corner_closed_forms(d):
    a = 0.5
    Sq = area("SQUARE", size=2 * a, z=d)
    L = 100.0 / (math.pi * (2 * a) ** 2)
    q = a / math.sqrt(a * a + d * d)
    # Lambert's formula is exact; for a rectangle in closed form in float64 (rounding).
    assert E_at(Sq, (0, 0, 0))[0][0] == pytest.approx(4 * L * q * math.atan(q), rel=1e-13)
    # Above a corner of a 2a x 2b rectangle the plane parallel to it gets
    # (L / 2) [a' atan(b / sqrt(a'^2 ...)) ...]: the unit-square corner view factor.
    A, B = 1.0, 0.4
    R = area("RECTANGLE", size=A, size_y=B, z=d)
    Lr = 100.0 / (math.pi * A * B)
    E, w = E_at(R, (A / 2, B / 2, 0.0))
    normal = E[0] * w[0][2]                      # the component along +z, toward the light
    x, y = A / math.hypot(A, d), B / math.hypot(B, d)
    want = 0.5 * Lr * (x * math.atan(B / math.hypot(A, d)) + y * math.atan(A / math.hypot(B, d)))
    assert normal == pytest.approx(want, rel=1e-13)
    assert E[0] >= normal


def test_ellipse_against_direct_integration():
    A = area("ELLIPSE", size=1.2, size_y=0.5, z=0.4)
    L = 100.0 / (math.pi * math.pi / 4 * 1.2 * 0.5)
    P = np.array([[0.1, 0.05, 0.0], [0.7, 0.0, 0.1]])
    # Midpoint rule over the ellipse in polar form (1200 x 1200 cells), the normal (+z)
    # component of the vector irradiance.
    n = 1200
    s = (np.arange(n) + 0.5) / n
    t = 2 * math.pi * (np.arange(n) + 0.5) / n
    rr, tt = np.meshgrid(np.sqrt(s), t)
    X, Y = 0.6 * rr * np.cos(tt), 0.25 * rr * np.sin(tt)
    dA = (math.pi * 0.6 * 0.25) / (n * n)
    E, w = lt.illuminance(A, P)
    for k, p in enumerate(P):
        v = np.stack([X - p[0], Y - p[1], np.full_like(X, 0.4 - p[2])], axis=-1)
        rho = np.linalg.norm(v, axis=-1)
        want = (L * (0.4 - p[2]) ** 2 / rho ** 4).sum() * dA
        # The 48-gon stands in for the ellipse: 0.2% covers its edge near the second point.
        assert E[k] * w[k][2] == pytest.approx(want, rel=2e-3)


def test_area_light_is_one_sided_and_zero_and_huge_sizes():
    A = area("SQUARE", size=1.0, z=1.0)
    assert E_at(A, (0, 0, 2.0))[0][0] == 0.0                  # behind it
    tiny = area("SQUARE", size=0.0, z=1.0)
    E, w = E_at(tiny, (0, 0, 0), (1.0, 0, 0))
    # A zero-size Lambertian emitter: intensity (P / pi) cos(a).
    assert E[0] == pytest.approx(100.0 / math.pi)
    assert E[1] == pytest.approx(100.0 / math.pi * math.cos(math.pi / 4) / 2.0)
    huge = area("SQUARE", size=1e4, z=1.0)
    L = 100.0 / (math.pi * 1e8)
    # Nearly a half-space of radiance L: E -> pi L (the edge at 5 km removes 1e-8 of it).
    assert E_at(huge, (3.0, -2.0, 0.0))[0][0] == pytest.approx(math.pi * L, rel=1e-6)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("shape,spread", [("RECTANGLE", math.pi), ("DISK", math.pi),
                                          ("SQUARE", 1.0)])
def test_area_light_at_a_point_does_not_depend_on_the_points_beside_it(shape, spread, dtype):
    # Points near it, beyond its far field, behind it and on its plane, evaluated together
    # (mostly near, mostly not) and one by one: the same bits (each takes one path of its own).
    A = area(shape, size=1.0, size_y=0.6, z=1.0, spread=spread)
    rng = np.random.default_rng(7)
    near = rng.uniform([-2, -2, -1.0], [2, 2, 0.99], (40, 3))
    far = rng.uniform([-1, -1, -60.0], [1, 1, -40.0], (10, 3))
    behind = rng.uniform([-2, -2, 1.01], [2, 2, 3.0], (10, 3))
    on = np.c_[rng.uniform(-2, 2, (5, 2)), np.ones(5)]
    o = np.array([0.3, -0.2, 0.1])
    for P, back in ((np.vstack([near, far, behind, on]), slice(50, 60)),
                    (np.vstack([far, behind, on, near[:5]]), slice(10, 20))):
        PT = np.ascontiguousarray((P - o).T, dtype)
        E, W = lt.illuminance_rows(A, PT, o)
        assert E.dtype == dtype and W.dtype == dtype
        assert np.all(E[back] == 0.0)                 # (a spread < 180 deg darkens more)
        assert np.all(E[:back.start] > 0.0) or spread < math.pi
        for k in range(len(P)):
            e, w = lt.illuminance_rows(A, np.ascontiguousarray(PT[:, k:k + 1]), o)
            assert e[0] == E[k] and np.array_equal(w[:, 0], W[:, k])


def test_spread_zero_is_a_beam_and_spread_keeps_the_power():
    beam = area("SQUARE", size=1.0, z=1.0, spread=0.0)
    E = E_at(beam, (0.2, 0.3, -5.0), (0.6, 0.0, 0.0))[0]
    assert E[0] == pytest.approx(100.0) and E[1] == 0.0        # P / A inside, 0 outside
    # Whatever the spread, all the power crosses a plane below the light: the normal
    # components integrate to P. The light is 0.5 m up; a spread of 40 degrees lands within
    # 0.5 + 0.5 tan 20 = 0.68 m of the axis, 100 degrees within 0.5 + 0.5 tan 50 = 1.1 m:
    # midpoint rule over 3 x 3 m (120 x 120 cells), the near field by quadrature.
    for spread in (math.radians(40.0), math.radians(100.0)):
        A = area("SQUARE", size=1.0, z=0.5, spread=spread)
        g = (np.arange(120) + 0.5) / 120 * 3.0 - 1.5
        X, Y = np.meshgrid(g, g)
        P = np.c_[X.ravel(), Y.ravel(), np.full(X.size, 0.0)]
        E, w = lt.illuminance(A, P)
        assert (E * w[:, 2]).sum() * (3.0 / 120) ** 2 == pytest.approx(100.0, rel=0.01)


def test_spread_near_field_against_dense_quadrature_and_far_field():
    A = area("RECTANGLE", size=1.0, size_y=0.6, z=0.5, spread=math.radians(90.0))
    c, u, v, n, lu, lv, Ar, scale = lt.area_frame(A)
    L = 100.0 * scale
    P = np.array([[0.2, 0.1, 0.0], [1.0, 0.0, 0.2]])
    g = (np.arange(800) + 0.5) / 800 - 0.5
    X, Y = np.meshgrid(g * lu, g * lv)
    dA = lu * lv / 800 ** 2
    E, w = lt.illuminance(A, P)
    for k, p in enumerate(P):
        R = np.stack([X - p[0], Y - p[1], np.full_like(X, 0.5 - p[2])], axis=-1)
        rho = np.linalg.norm(R, axis=-1)
        cos_e = (0.5 - p[2]) / rho
        f = lt.spread_factor(A, cos_e)
        J = (L * (f * cos_e / rho ** 3)[..., None] * R).sum(axis=(0, 1)) * dA
        assert E[k] == pytest.approx(np.linalg.norm(J), rel=5e-3)
    # Across the far-field boundary, along one ray from the centre, the two forms agree
    # (E d^2 constant to (half-diagonal / d)^2 = 0.25%).
    d = lt.FAR_FIELD * 0.5 * math.hypot(lu, lv)
    ray = np.array([0.0, 0.3, -1.0]) / math.hypot(0.3, 1.0)
    E2 = lt.illuminance(A, c + np.outer([0.97 * d, 1.03 * d], ray))[0]
    assert E2[0] * 0.97 ** 2 == pytest.approx(E2[1] * 1.03 ** 2, rel=5e-3)


# --- Sun, colour, validation ------------------------------------------------------------------

def test_sun_gives_its_strength_from_its_axis():
    S = light("SUN", axes=tuple(rot_x(math.radians(30.0)).ravel()), power=3.0, angle=0.1)
    E, w = E_at(S, (0, 0, 0), (100.0, -5.0, 3.0))
    np.testing.assert_allclose(E, 3.0)
    np.testing.assert_allclose(w[0], rot_x(math.radians(30.0))[:, 2])


@pytest.mark.parametrize("field,value", [("power", float("nan")), ("power", -1.0),
                                         ("power", float("inf")), ("radius", float("nan")),
                                         ("size", -0.5), ("spot_size", float("nan"))])
def test_bad_light_is_refused_naming_it(field, value):
    with pytest.raises(RainError, match=rf"light 'L': {field}"):
        light(**{field: value})
    with pytest.raises(RainError, match="colour"):
        light(color=(1.0, float("nan"), 0.0))


def test_zero_power_lights_nothing():
    L = light(power=0.0)
    assert not L.emits and E_at(L, (1.0, 0, 0))[0][0] == 0.0


def test_blackbody_on_the_planckian_locus():
    # CIE illuminant A is a 2856 K black body: x = 0.4476, y = 0.4074 (CIE 15). The colour
    # back to XYZ through the inverse of the Rec.709 matrix gives its chromaticity; the CMF fit
    # (Wyman et al. 2013) keeps it within 0.003.
    rgb = lt.blackbody_rgb(2856.0)
    xyz = np.linalg.solve(lt._XYZ_TO_709, rgb)
    assert xyz[0] / xyz.sum() == pytest.approx(0.4476, abs=3e-3)
    assert xyz[1] / xyz.sum() == pytest.approx(0.4074, abs=3e-3)
    assert float(lt.LUMA @ rgb) == pytest.approx(1.0)
    r6, r2 = lt.blackbody_rgb(6500.0), lt.blackbody_rgb(2000.0)
    assert abs(r6[0] - r6[2]) < 0.1 and r2[0] > 2 * r2[2]           # white, and orange


# --- Scene units --------------------------------------------------------------------------------

def _scene_unit_lights():
    """Lights in scene units: one of each model whose power scales with the unit, and those
    whose does not (Normalize off with a size, a sun)."""
    tilt = tuple(rot_x(0.3).ravel())
    return [light("POINT", (1.0, 2.0, 3.0), power=500.0),
            light("POINT", (1.0, 2.0, 3.0), power=500.0, radius=0.4),
            light("POINT", (1.0, 2.0, 3.0), power=50.0, radius=0.4, normalize=False),
            light("POINT", (1.0, 2.0, 3.0), power=50.0, radius=0.4, soft_falloff=False),
            light("SPOT", (0.5, 1.0, 4.0), tilt, power=900.0, radius=0.1, spot_blend=0.3,
                  spot_size=math.radians(100)),
            light("AREA", (0.0, 0.0, 2.0), tilt, power=100.0, shape="RECTANGLE", size=2.0,
                  size_y=0.5),
            light("AREA", (0.0, 0.0, 2.0), power=100.0, shape="DISK", size=1.0,
                  spread=math.radians(60)),
            light("AREA", (0.0, 0.0, 2.0), power=100.0, size=1.0, spread=0.0),
            light("AREA", (0.0, 0.0, 2.0), power=10.0, shape="ELLIPSE", size=1.2, size_y=0.4,
                  normalize=False),
            light("AREA", (0.0, 0.0, 2.0), power=100.0, size=0.0),
            light("SUN", (0.0, 0.0, 9.0), tilt, power=3.0)]


@pytest.mark.parametrize("s", [0.01, 0.3048, 1000.0])
def test_in_metres_lights_as_cycles_does_in_scene_units(s):
    # Cycles computes a light in scene units with these same models: the light read in metres
    # at the points in metres must give what the models give in scene units, E and w.
    P = np.array([(0.3, 0.2, 1.0), (1.2, 0.1, 1.7), (0.2, 0.3, 0.4), (-2.0, 1.0, -3.0)])
    for L in _scene_unit_lights():
        E, w = lt.illuminance(L, P)
        assert E.max() > 0.0, L
        M = lt.in_metres(L, s)
        Em, wm = lt.illuminance(M, P * s)
        # float32 in the polygon formula (1e-6) and rounding of s * x
        np.testing.assert_allclose(Em, E, rtol=1e-5, err_msg=str(L))
        np.testing.assert_allclose(wm, w, atol=1e-5, err_msg=str(L))


def test_a_lamp_of_a_centimetre_scene_in_metres():
    # 1000 W 300 cm above the origin of a scene of 1 cm units: at 3 m, and what Cycles renders,
    # 1000 / (4 pi 300^2) W/m^2 (its falloff is in scene units), so the power in metres is
    # 1000 x 0.01^2; the sun's strength and an unnormalized light's power stay.
    M = lt.in_metres(light("POINT", (0.0, 0.0, 300.0), power=1000.0, radius=10.0), 0.01)
    assert M.position == pytest.approx((0.0, 0.0, 3.0)) and M.radius == pytest.approx(0.1)
    assert M.power == pytest.approx(0.1)
    assert lt.illuminance(M, np.zeros((1, 3)))[0][0] == pytest.approx(
        1000.0 / (4 * math.pi * (300.0 ** 2 + 10.0 ** 2)))
    assert lt.in_metres(light("SUN", power=3.0), 0.01).power == 3.0
    assert lt.in_metres(light("POINT", power=3.0, radius=1.0, normalize=False), 0.01).power == 3.0
    sq = lt.in_metres(light("AREA", size=2.0, size_y=3.0, axes=tuple(2 * np.eye(3).ravel())),
                      0.01)
    assert (sq.size, sq.size_y) == pytest.approx((0.02, 0.03))
    np.testing.assert_array_equal(sq.axes, 2 * np.eye(3).ravel())       # the object's scale


def test_a_disk_lights_a_point_beside_its_plane_from_its_side():
    # A point 10 m off a disk light's axis, 1 mm in front of its plane: Lambert's vector
    # irradiance there lies almost in the plane, toward the disk (its component along the
    # normal, ~1e-4 of it, is lost in the polygon's float32 rounding: the direction must come
    # from the outline's orientation, not from that component's sign).
    D = area("DISK", size=1.0, z=0.0)
    P = np.array([[10.0, 0.0, -0.001], [0.0, -9.0, -0.002], [7.0, 7.0, -0.001]])
    for dtype in (np.float64, np.float32):
        E, W = lt.illuminance_rows(D, np.ascontiguousarray(P.T, dtype))
        toward = -P[:, :2] / np.linalg.norm(P[:, :2], axis=1)[:, None]
        assert np.all(E > 0) and np.all(np.sum(W[:2].T * toward, axis=1) > 0.99)


def test_a_narrow_cone_edge_in_float32():
    # A 1 degree spot with a 1% blend: its smoothstep spans 4e-7 of cos(phi), seven float32
    # steps of cos near 1 (cos(phi) in float32 was 15% off there). Measured as 1 - cos =
    # |v + axis|^2 / 2 the float32 rows stay within 5e-4 of the light's on-axis value of the
    # float64 ones across the edge: what is left is the position's own rounding (3e-8 m of a
    # 0.3 m offset moves the 4e-5 rad wide edge by 1.5e-4 of its width; Cycles shades in
    # float32 too).
    S = light("SPOT", (0.0, 0.0, 5.0), power=1000.0, spot_size=math.radians(1.0),
              spot_blend=0.01)
    a = np.linspace(0.4960, 0.5005, 400) * math.pi / 180.0       # across the blend
    P = np.c_[5.0 * np.tan(a), np.zeros_like(a), np.zeros_like(a)]
    o = np.array([0.3, 0.2, 0.1])
    E64 = lt.illuminance_rows(S, np.ascontiguousarray(P.T))[0]
    E32 = lt.illuminance_rows(S, np.ascontiguousarray((P - o).T, np.float32), o)[0]
    inside = (E64 > 0) & (E64 < E64.max())
    assert E64[0] == E64.max() and E64[-1] == 0.0 and inside.sum() > 50   # (across the edge)
    assert np.max(np.abs(E32 - E64)) < 5e-4 * E64.max()

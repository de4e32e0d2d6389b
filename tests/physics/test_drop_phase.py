"""The water sphere's phase function (physics/drop_phase.py) against closed forms of geometric
optics: energy, the mirror-sphere reflection, the refracted order's Jacobian, the rainbow."""

import math

import numpy as np
import pytest

from rain_addon.physics import drop_phase as dp

N = dp.WATER_IOR


def _solid_angles():
    e = np.linspace(0.0, math.pi, dp.BINS + 1)
    return 2 * math.pi * (np.cos(e[:-1]) - np.cos(e[1:]))


def test_the_phase_function_keeps_the_intercepted_power():
    _, T = dp.phase_table()
    total = (T.sum(axis=1) * _solid_angles()).sum()
    # Without absorption every order's power is scattered; orders p >= P = ORDERS carry the
    # geometric tail sum (1 - R)^2 R^(p - 1) = (1 - R) R^(P - 1) per polarisation, averaged
    # over b^2 (midpoints: uniform in b^2 is uniform in intercepted power).
    b = np.sqrt((np.arange(1 << 18) + 0.5) / (1 << 18))
    Rs, Rp = dp.fresnel(np.sqrt(1 - b * b), N)
    P = dp.ORDERS
    rest = float(np.mean(0.5 * ((1 - Rs) * Rs ** (P - 1) + (1 - Rp) * Rp ** (P - 1))))
    assert total == pytest.approx(1.0 - rest, abs=1e-6)
    assert rest < 2e-4


def test_reflection_is_the_mirror_sphere_closed_form():
    # A specular sphere reflects into Theta from incidence i = (pi - Theta) / 2 with
    # p_0 = R(i) / (4 pi) (van de Hulst sec. 12.2).
    centres, T = dp.phase_table()
    for deg in (20.0, 60.0, 100.0, 150.0):
        k = int(deg / dp.BIN_DEG)
        th = centres[k]
        Rs, Rp = dp.fresnel(math.cos((math.pi - th) / 2), N)
        assert T[k, 0] == pytest.approx(0.5 * (Rs + Rp) / (4 * math.pi), rel=2e-3)


def _jacobian_phase(theta, p):
    """p = eps(b) b / (pi sin Theta |dTheta/db|) for the one branch of order p that reaches
    theta, b found by bisection (Theta falls monotonically with b for p = 1)."""
    lo, hi = 1e-9, 1.0 - 1e-9
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if dp.scattering_angles(mid, N, p) < theta:
            lo = mid
        else:
            hi = mid
    b = 0.5 * (lo + hi)
    h = 1e-6
    dth = (dp.scattering_angles(b + h, N, p) - dp.scattering_angles(b - h, N, p)) / (2 * h)
    return float(dp.order_weights(b, N, p)) * b / (math.pi * math.sin(theta) * abs(float(dth)))


@pytest.mark.parametrize("deg", [5.0, 20.0, 45.0, 70.0])
def test_refracted_order_matches_its_jacobian(deg):
    centres, T = dp.phase_table()
    k = int(deg / dp.BIN_DEG)
    assert T[k, 1] == pytest.approx(_jacobian_phase(centres[k], 1), rel=5e-3)


def test_the_rainbow_sits_at_descartes_angle():
    # Minimum deviation of order 2 at cos i = sqrt((n^2 - 1) / 3): the primary bow.
    i = math.acos(math.sqrt((N * N - 1) / 3))
    t = math.asin(math.sin(i) / N)
    bow = 2 * (i - t) + math.pi - 2 * t                   # D_min, in [0, pi]: Theta itself
    centres, T = dp.phase_table()
    peak = centres[np.argmax(T[:, 2])]
    assert abs(peak - bow) <= math.radians(dp.BIN_DEG)
    assert math.degrees(bow) == pytest.approx(137.97, abs=0.05)   # 42.03 from the antisolar point
    # No light of order 2 scatters inside the bow (Alexander's dark band side): zero beyond.
    assert np.all(T[centres < bow - math.radians(1.0), 2] == 0.0)


def test_backlit_drops_shine_and_sidelit_ones_are_dark():
    fwd, side, back = dp.phase(np.cos(np.radians([0.0, 90.0, 180.0])))
    iso = 1.0 / (4 * math.pi)
    assert fwd > 10 * iso and side < iso / 10 and back < iso / 5


def test_table_resolution_is_converged():
    _, T18 = dp.phase_table()
    _, T20 = dp.phase_table(samples=1 << 20)
    a, b = T18.sum(axis=1), T20.sum(axis=1)
    assert np.max(np.abs(a - b) / b) < 0.01


def test_unpolarised_interfaces_differ_at_the_rainbow_only():
    # A renderer's glass averages R at each face. Forward of 60 degrees (reflection and the
    # refracted order, one or two faces) that changes p by under 2%; at the rainbow the
    # internal reflection is near Brewster's angle (the bow is strongly polarised) and the
    # averaged R is 5-15% off.
    fwd = np.radians([5.0, 20.0, 40.0, 60.0])
    a, b = dp.phase(np.cos(fwd)), dp.phase(np.cos(fwd), polarized=False)
    assert np.all(np.abs(a / b - 1) < 0.02)
    bow = np.radians([138.0, 140.0])
    a, b = dp.phase(np.cos(bow)), dp.phase(np.cos(bow), polarized=False)
    assert np.all((0.05 < np.abs(a / b - 1)) & (np.abs(a / b - 1) < 0.15))


def test_cap_average_of_a_point_is_the_phase():
    th = np.radians([10.0, 60.0, 120.0])
    np.testing.assert_allclose(dp.cap_average(th, 1e-6), dp.phase(np.cos(th)), rtol=1e-6)

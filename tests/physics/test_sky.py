"""CIE overcast sky, extinction, cloud base and attenuation against closed forms."""

import numpy as np
import pytest

from rain_addon.physics import sky
from rain_addon.physics.params import RainParams


def hemisphere_integral(f, n=400):
    """int over the upper hemisphere of f(mu) cos(theta) dw, Gauss-Legendre in mu = cos(theta)."""
    x, w = np.polynomial.legendre.leggauss(n)
    mu, w = 0.5 * (x + 1), 0.5 * w
    return 2 * np.pi * np.sum(f(mu) * mu * w)


@pytest.mark.parametrize("E", [1.0, 2000.0, 10000.0, 123456.0])
def test_overcast_sky_integrates_to_its_illuminance(E):
    got = hemisphere_integral(lambda mu: sky.overcast_luminance(mu, E))
    assert abs(got - E) <= 1e-9 * E


def test_zenith_and_horizon_luminance():
    E = 7 * np.pi
    assert sky.zenith_luminance(E) == pytest.approx(9.0)
    assert sky.overcast_luminance(0.0, E) == pytest.approx(3.0)  # Lz / 3 at the horizon
    assert sky.horizon_luminance(E) == pytest.approx(3.0)
    assert sky.overcast_luminance(1.0, E) == pytest.approx(9.0)


def test_rain_extinction_models():
    p = RainParams(rain_rate=4.0)
    assert sky.rain_extinction_km(p) == pytest.approx(0.312 * 4 ** 0.67)
    lin = RainParams(rain_rate=4.0, extinction_model="LINEAR")
    assert sky.rain_extinction_km(lin) == pytest.approx(0.096 * 4)
    assert sky.rain_extinction_km(RainParams(rain_rate=0.0)) == 0.0
    assert sky.extinction_per_m(p) == pytest.approx((0.26 + 0.312 * 4 ** 0.67) / 1000)


def test_cloud_base_clamps_and_fixed():
    assert sky.cloud_base_height(RainParams(rain_rate=0.0)) == 2000.0
    assert sky.cloud_base_height(RainParams(rain_rate=1.0)) == pytest.approx(1500.0)
    assert sky.cloud_base_height(RainParams(rain_rate=500.0)) == 300.0
    fixed = RainParams(cloud_base_model="FIXED", cloud_base_height=750.0)
    assert sky.cloud_base_height(fixed) == 750.0


def test_transmittance_limits_are_exact_and_finite():
    H = 1000.0
    # sigma = 0: exactly 1 everywhere, grazing included
    assert np.all(sky.transmittance([0.0, 10.0], [0.0, 1e-300], 0.0, H) == 1.0)
    # above the cloud base: no path, tau = 1
    assert sky.transmittance(1500.0, 0.3, 1e-3, H) == 1.0
    # grazing below the cloud base: 0, not NaN
    t = sky.transmittance(0.0, np.array([0.0, 1e-300, 1e-12]), 1e-3, H)
    assert np.all(np.isfinite(t)) and t[0] == 0.0 and t[1] == 0.0 and t[2] == 0.0
    # closed form at the zenith and at 60 degrees
    assert sky.transmittance(0.0, 1.0, 1e-3, H) == pytest.approx(np.exp(-1.0))
    assert sky.transmittance(100.0, 0.5, 1e-3, H) == pytest.approx(np.exp(-1.8))


def test_open_sky_without_extinction_is_exactly_E():
    p = RainParams(rain_rate=0.0, aerosol_extinction=0.0, sky_illuminance=12345.0)
    assert np.all(sky.open_sky_illuminance([0.0, 50.0], p) == 12345.0)


def test_open_sky_with_rain_matches_independent_integral():
    p = RainParams(rain_rate=50.0)
    sigma = sky.extinction_per_m(p)
    H = sky.cloud_base_height(p)
    # independent midpoint rule in zenith angle theta (not mu), 200k intervals
    n = 200_000
    th = (np.arange(n) + 0.5) * (np.pi / 2) / n
    mu = np.cos(th)
    L = sky.overcast_luminance(mu, sky.cloud_base_illuminance(p))
    ref = 2 * np.pi * np.sum(L * np.exp(-sigma * H / mu) * mu * np.sin(th)) * (np.pi / 2) / n
    got = sky.open_sky_illuminance(0.0, p)[0]
    assert got == pytest.approx(ref, rel=1e-6)
    assert got < p.sky_illuminance  # rain dims the sky light


def test_sky_transmittance_per_direction_is_the_maps_tau_and_integrates_to_open_sky():
    """The world's tau(direction) at ground level: the map's transmittance at z = ground_level,
    0 (not NaN) for grazing directions, exactly 1 without extinction, and L tau integrated over
    the hemisphere is open_sky_illuminance(ground_level) (what the world lights a plane with)."""
    p = RainParams(rain_rate=50.0, ground_level=12.0)
    sigma, H = sky.extinction_per_m(p), sky.cloud_base_height(p)
    mu = np.array([1.0, 0.5, 0.1, 1e-3])
    tau = sky.sky_transmittance(mu, p)
    np.testing.assert_allclose(tau, np.exp(-sigma * H / mu), rtol=1e-12)
    np.testing.assert_allclose(tau, sky.transmittance(12.0, mu, sigma, 12.0 + H), rtol=1e-12)
    # 50 mm/h: sigma H = 4.54e-3 * 501 = 2.27, so the zenith keeps e^-2.27 = 0.10
    assert tau[0] == pytest.approx(np.exp(-(0.26 + 0.312 * 50 ** 0.67) * 1500 * 50 ** -0.28
                                          / 1000), rel=1e-12)
    g = sky.sky_transmittance(np.array([0.0, 1e-300, -0.5]), p)
    assert np.all(np.isfinite(g)) and np.all(g == 0.0)
    dry = RainParams(rain_rate=0.0, aerosol_extinction=0.0)
    assert np.all(sky.sky_transmittance(np.array([0.0, 1e-9, 0.7]), dry) == 1.0)
    for q in (p, RainParams(rain_rate=4.0), RainParams(rain_rate=0.0)):
        Ec = sky.cloud_base_illuminance(q)
        got = hemisphere_integral(lambda m: sky.overcast_luminance(m, Ec)
                                  * sky.sky_transmittance(m, q))
        assert got == pytest.approx(sky.open_sky_illuminance(q.ground_level, q)[0], rel=1e-6)
    # the documented open-sky fractions at the ground: 0.46, 0.22, 0.05 of the boundary sky
    fr = [sky.open_sky_illuminance(0.0, RainParams(rain_rate=R, sky_reference="CLOUD_BASE"))[0]
          / 10000 for R in (0, 4, 50)]
    np.testing.assert_allclose(fr, [0.46, 0.22, 0.05], atol=0.006)


def test_sky_reference_ground_means_the_dry_open_ground_gets_E():
    """'GROUND' (default): a lux-meter reading on a dry day; rain dims it by the ratio of the
    attenuated to the dry sky. 'CLOUD_BASE': the boundary sky itself."""
    dry = RainParams(rain_rate=0.0, sky_illuminance=15000.0)
    assert sky.open_sky_illuminance(0.0, dry)[0] == pytest.approx(15000.0, rel=1e-12)
    lit = RainParams(rain_rate=0.0, sky_illuminance=15000.0, sky_reference="CLOUD_BASE")
    ratio = sky.open_sky_illuminance(0.0, lit)[0] / 15000.0
    assert 0.4 < ratio < 0.5  # the aerosol over a 2 km base takes half
    assert sky.cloud_base_illuminance(dry) == pytest.approx(15000.0 / ratio, rel=1e-12)
    wet = RainParams(rain_rate=50.0, sky_illuminance=15000.0)
    wet_lit = RainParams(rain_rate=50.0, sky_illuminance=15000.0, sky_reference="CLOUD_BASE")
    assert sky.open_sky_illuminance(0.0, wet)[0] == pytest.approx(
        sky.open_sky_illuminance(0.0, wet_lit)[0] / ratio, rel=1e-12)
    # no extinction at all: both readings coincide, tau = 1
    clear = RainParams(rain_rate=0.0, aerosol_extinction=0.0, sky_illuminance=15000.0)
    assert sky.cloud_base_illuminance(clear) == 15000.0

"""The haze formula's numpy reference and the photometric scale (no bpy)."""

import math

import numpy as np
import pytest

from rain_addon.physics import haze as hz
from rain_addon.physics import photometry as ph
from rain_addon.physics.params import RainParams
from rain_addon.physics.sky import horizon_luminance, zenith_luminance


def test_k_s_is_isotropic_phase_times_full_sky_radiance_integral():
    # Integral of the CIE overcast luminance over the upper hemisphere (no cosine):
    # 2 pi int_0^1 Lz (1 + 2 mu)/3 dmu = 2 pi Lz (1 + 1)/3 = 4 pi Lz / 3 = 12 E / 7.
    E = 7000.0
    x, w = np.polynomial.legendre.leggauss(64)
    mu, w = 0.5 * (x + 1), 0.5 * w
    integral = 2 * np.pi * np.sum(zenith_luminance(E) * (1 + 2 * mu) / 3 * w)
    assert integral == pytest.approx(12 * E / 7, rel=1e-12)
    assert hz.K_S * E == pytest.approx(integral / (4 * np.pi), rel=1e-12)
    # Deep haze has the horizon luminance L_z / 3.
    assert hz.airlight_luminance(E) == pytest.approx(horizon_luminance(E), rel=1e-12)
    assert hz.airlight(E) == pytest.approx(3 * E / (7 * np.pi) / 110.0, rel=1e-12)


def test_photometric_scale_and_exposure():
    # 110 lm/W, overcast daylight (Littlefair 1985): 10 klx is 10000 / 110 W/m^2
    assert ph.irradiance(10000.0) == pytest.approx(10000 / 110, rel=1e-15)
    L = ph.lambertian_radiance(10000.0)
    assert L == pytest.approx(10000 / 110 / math.pi, rel=1e-12)
    # white plane, 10 klx, after the fixed -5 EV: 28.9 * 2^-5 = 0.904
    assert ph.display_value(L) == pytest.approx(10000 / 110 / math.pi / 32, rel=1e-15)


def test_sigma_zero_is_identity_everywhere():
    rng = np.random.default_rng(1)
    img = rng.random((7, 5, 4)) * 50
    d = np.concatenate([rng.random((7, 4)) * 1e3, np.full((7, 1), 1e10)], axis=1)
    out = hz.apply_haze(img, d, 0.0, 12.0, threshold=999.0)
    np.testing.assert_array_equal(out, img)
    assert not np.isnan(hz.optical_depth(0.0, np.array([np.inf, 1e10]))).any()


def test_tiny_sigma_d_is_accurate_to_float64():
    # 1 - e^-x = x - x^2/2 + x^3/6 - ...: four terms are exact to double precision for x < 1e-5.
    x = np.logspace(-14, -5, 50)
    series = x - x ** 2 / 2 + x ** 3 / 6 - x ** 4 / 24
    np.testing.assert_allclose(hz.haze_fraction(1.0, x), series, rtol=1e-15)
    np.testing.assert_allclose(hz.haze_fraction(1e-9, np.array([7.0])), 7e-9 - 24.5e-18,
                               rtol=1e-15)
    # the naive 1 - exp(-x) loses these digits
    assert abs((1 - np.exp(-1e-12)) - 1e-12) / 1e-12 > 1e-5
    out = hz.apply_haze(np.ones((50, 3)), x, 1.0, 100.0)
    np.testing.assert_allclose(out[:, 0], (1 - series) + 100 * series, rtol=1e-15)


def test_large_sigma_d_and_background_are_pure_airlight_without_nan():
    img = np.full((4, 4), 3.0)
    img[:, 3] = 1.0
    d = np.array([1e3, 1e6, 1e10, np.inf])
    out = hz.apply_haze(img, d, 0.5, 7.5)
    np.testing.assert_array_equal(out[:, :3], 7.5)
    assert np.all(np.isfinite(out))
    # depth 1e10 or >= threshold counts as infinite even for a tiny sigma
    out = hz.apply_haze(np.full((2, 3), 3.0), np.array([1e10, 999.5]), 1e-12, 7.5,
                        threshold=999.0)
    np.testing.assert_array_equal(out, 7.5)
    # below the threshold the real depth counts
    f = hz.haze_fraction(1e-3, np.array([998.0]), threshold=999.0)
    assert f[0] == pytest.approx(1 - math.exp(-0.998), rel=1e-14)


def test_formula_matches_closed_form_and_keeps_alpha():
    img = np.array([[0.8, 0.4, 0.2, 1.0], [0.3, 0.2, 0.1, 0.5], [0.0, 0.0, 0.0, 0.0]])
    d = np.array([10.0, 10.0, 1e10])
    sigma, A = 0.05, 2.0
    T = math.exp(-0.5)
    out = hz.apply_haze(img, d, sigma, A)
    np.testing.assert_allclose(out[0, :3], img[0, :3] * T + A * (1 - T), rtol=1e-14)
    np.testing.assert_allclose(out[1, :3], img[1, :3] * T + 0.5 * A * (1 - T), rtol=1e-14)
    np.testing.assert_array_equal(out[2], [0, 0, 0, 0])  # transparent background stays empty
    np.testing.assert_array_equal(out[:, 3], img[:, 3])
    np.testing.assert_allclose(hz.transmittance(sigma, d), [T, T, 0.0], rtol=1e-15)


def test_extinction_follows_method_and_rain():
    p = RainParams(rain_rate=10.0)
    # sigma_par + Weber 2015's 0.312 R^0.67 per km
    assert hz.haze_extinction(p) == pytest.approx((0.26 + 0.312 * 10 ** 0.67) / 1000, rel=1e-12)
    assert hz.haze_extinction(RainParams(rain_rate=50.0)) > hz.haze_extinction(p)
    assert hz.haze_extinction(RainParams(rain_rate=10.0, method="CONVENTIONAL")) == 0.0


def test_bad_sigma_raises():
    with pytest.raises(ValueError):
        hz.optical_depth(-1.0, np.ones(2))
    with pytest.raises(ValueError):
        hz.optical_depth(float("nan"), np.ones(2))


def test_background_threshold():
    assert hz.background_threshold(1000.0) == pytest.approx(999.0)
    # EEVEE writes about clip_end (1000.07 for clip_end 1000): beyond the threshold
    assert hz.haze_fraction(0.01, np.array([1000.07]), hz.background_threshold(1000.0))[0] == 1.0


def test_float32_node_form_matches_reference():
    # The compositor's f = 2 tanh(x/2) / (1 + tanh(x/2)) in float32, over 30 decades of x.
    x = np.concatenate([np.logspace(-12, 3, 400), [1e10]]).astype(np.float32)
    t = np.tanh(x * np.float32(0.5))
    f32 = (t * np.float32(2)) / (t + np.float32(1))
    f = -np.expm1(-x.astype(np.float64))
    np.testing.assert_allclose(f32, f, rtol=3e-7)
    # the naive float32 1 - exp(-x) is useless for x < 1e-7
    naive = np.float32(1) - np.exp(-x)
    assert np.max(np.abs(naive - f)[x < 1e-6] / f[x < 1e-6]) > 0.1

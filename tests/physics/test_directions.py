"""Direction sets: importance sampling by L cos(theta), low discrepancy, determinism."""

import numpy as np

from rain_addon.physics import directions as dr


def test_inverse_cdf_is_exact():
    y = np.linspace(0, 1, 1001)
    mu = dr._inverse_cdf_mu(y)
    np.testing.assert_allclose((3 * mu ** 2 + 4 * mu ** 3) / 7, y, atol=1e-14)


def test_directions_are_unit_upward_and_seeded():
    d = dr.overcast_directions(500, seed=3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert np.all(d[:, 2] >= 0)
    np.testing.assert_array_equal(d, dr.overcast_directions(500, seed=3))
    assert not np.array_equal(d, dr.overcast_directions(500, seed=4))


def test_density_is_L_cos_theta():
    # Under p(mu) = (6 mu + 12 mu^2) / 7: E[mu] = 5/7, E[mu^2] = (6/4 + 12/5)/7 = 39/70
    d = dr.overcast_directions(4096)
    assert abs(d[:, 2].mean() - 5 / 7) < 1e-4
    assert abs((d[:, 2] ** 2).mean() - 39 / 70) < 1e-4
    # azimuth uniform: first harmonics vanish
    phi = np.arctan2(d[:, 1], d[:, 0])
    assert abs(np.cos(phi).mean()) < 2e-3 and abs(np.sin(phi).mean()) < 2e-3


def test_half_space_fraction_converges_fast():
    # The fraction of directions with y > 0 is what a wall at distance 0 blocks: 1/2.
    for n in (64, 128, 512):
        d = dr.overcast_directions(n)
        assert abs((d[:, 1] > 0).mean() - 0.5) <= 2.0 / n

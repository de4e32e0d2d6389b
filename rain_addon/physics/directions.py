"""Direction sets over the upper hemisphere, importance-sampled by the overcast sky's L cos(theta).

With density p(w) = L(w) cos(theta) / E, the estimator E_h = (E/N) sum tau_j V_j gives each ray
the same weight and is exact for an open sky with tau = 1, whatever N. Directions come from a
Fibonacci (rank-1) lattice on the unit square with a seeded Cranley-Patterson shift, a
low-discrepancy set whose error falls close to N^-1 for smooth and ~N^-3/4 for edged visibility.
"""

from __future__ import annotations

import numpy as np

_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def _inverse_cdf_mu(y: np.ndarray) -> np.ndarray:
    """Solve F(mu) = (3 mu^2 + 4 mu^3) / 7 = y on [0, 1] (mu = cos zenith) by safeguarded Newton."""
    y = np.clip(np.asarray(y, dtype=np.float64), 0.0, 1.0)
    mu = np.sqrt(y)  # F(mu) <= mu^2 on [0,1]: start left of the root; F is convex, Newton converges
    for _ in range(60):
        f = (3.0 * mu * mu + 4.0 * mu ** 3) / 7.0 - y
        df = (6.0 * mu + 12.0 * mu * mu) / 7.0
        step = np.divide(f, df, out=np.zeros_like(f), where=df > 0)
        mu = np.clip(mu - step, 0.0, 1.0)
        if np.max(np.abs(step)) < 1e-15:
            break
    return mu


def square_to_overcast(u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Map points of the unit square to directions with density L cos(theta) / E."""
    mu = _inverse_cdf_mu(u1)
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - mu * mu))
    phi = 2.0 * np.pi * u2
    return np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), mu], axis=-1)


def overcast_directions(n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) unit directions, importance-sampled by L cos(theta), low-discrepancy, seeded.

    Every direction carries the weight E/n. The same (n, seed) always gives the same set.
    """
    if n < 1:
        raise ValueError("direction count must be at least 1")
    rng = np.random.default_rng([0x5EED, int(seed)])
    shift = rng.random(2)
    i = np.arange(n, dtype=np.float64)
    u1 = np.mod((i + 0.5) / n + shift[0], 1.0)
    u2 = np.mod(i * _GOLDEN + shift[1], 1.0)
    return square_to_overcast(u1, u2)


def uniform_random_directions(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Baseline for the benchmarks: uniform random hemisphere directions and their solid-angle
    weights 2 pi / n (multiply by L cos(theta) yourself)."""
    rng = np.random.default_rng([0xBAD, int(seed)])
    mu = rng.random(n)
    phi = 2.0 * np.pi * rng.random(n)
    s = np.sqrt(1.0 - mu * mu)
    d = np.stack([s * np.cos(phi), s * np.sin(phi), mu], axis=-1)
    return d, np.full(n, 2.0 * np.pi / n)

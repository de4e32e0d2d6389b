"""How bright a raindrop looks under one directional light: the phase function of a water sphere.

Pure numpy. Geometric optics of a sphere much larger than the wavelength (a raindrop of
0.5-6 mm against 0.4-0.7 um light), after van de Hulst, *Light Scattering by Small Particles*
(1957), ch. 12, and Bohren & Huffman (1983), sec. 7.2: a ray that meets the sphere at incidence
angle i (impact parameter b = sin i, refraction angle t = asin(b / n)) leaves it as a series of
orders p = 0 (reflected), 1 (refracted twice), 2 (one internal reflection: the primary rainbow),
3 (the secondary), ..., turned through

    D_0 = pi - 2 i,      D_p = 2 (i - t) + (p - 1) (pi - 2 t)   (p >= 1),

with the fraction of its power eps_0 = R, eps_p = (1 - R)^2 R^(p - 1) (Fresnel, each
polarisation separately and then averaged; ``polarized=False`` averages R at each interface, as
a renderer's unpolarised glass does). The scattering angle Theta is D folded into [0, pi]
(Theta = 0: straight on, the light behind the drop). A drop of radius a under irradiance E
intercepts pi a^2 E, and a ray's flux is spread uniformly in b^2, so binning the orders' power
over uniform b^2 gives the phase function p(Theta) in 1/sr, normalised so that its integral
over the sphere is the scattered fraction (1 without absorption; ORDERS orders miss the
remainder, about 1e-4). The drop's radiance averaged over its disk seen from Theta is then

    L = p(Theta) E,

which is what a streak shows of a lamp (each colour channel alike: one refractive index).
Diffraction (as much power again, within ~lambda / D ~ 0.03 degrees of Theta = 0) is left out:
it only shows with the lamp exactly behind the drop, where the lamp outshines the streak anyway.
The rainbow caustics (p = 2 at about 138 degrees, p = 3 at about 129 degrees) are integrable
singularities, spread here over one BIN_DEG bin; dispersion and the range of drop sizes smear
them further in nature. Tabulated once (BINS uniform in Theta, SAMPLES midpoints in b^2) and
read by linear interpolation.
"""

from __future__ import annotations

import functools
import math

import numpy as np

#: Refractive index of water for visible light (20 C, 589 nm).
WATER_IOR = 1.333
#: Orders p = 0 .. ORDERS - 1 are followed.
ORDERS = 12
#: Bin width of the table (degrees) and midpoints in b^2 that fill it (2^18: within 1% of
#: 2^20 in every bin, the rainbow's included; tests/physics/test_drop_phase.py).
BIN_DEG = 0.5
SAMPLES = 1 << 18
BINS = int(round(180.0 / BIN_DEG))


def fresnel(cos_i, n: float):
    """(Rs, Rp): Fresnel power reflectances of a ray entering a medium of relative index n at
    incidence cosine cos_i (the same at the inner face, by reciprocity)."""
    cos_i = np.asarray(cos_i, np.float64)
    sin_t = np.sqrt(np.maximum(1.0 - cos_i ** 2, 0.0)) / n
    cos_t = np.sqrt(np.maximum(1.0 - sin_t ** 2, 0.0))
    rs = (cos_i - n * cos_t) / (cos_i + n * cos_t)
    rp = (n * cos_i - cos_t) / (n * cos_i + cos_t)
    return rs * rs, rp * rp


def scattering_angles(b, n: float, p: int) -> np.ndarray:
    """Theta (rad, in [0, pi]) of the rays of order p at impact parameters b (0..1)."""
    b = np.asarray(b, np.float64)
    i = np.arcsin(np.clip(b, 0.0, 1.0))
    t = np.arcsin(np.clip(b / n, 0.0, 1.0))
    D = math.pi - 2.0 * i if p == 0 else 2.0 * (i - t) + (p - 1) * (math.pi - 2.0 * t)
    return np.abs(np.mod(D + math.pi, 2.0 * math.pi) - math.pi)


def order_weights(b, n: float, p: int, polarized: bool = True) -> np.ndarray:
    """The fraction of a ray's power in order p at impact parameters b."""
    b = np.asarray(b, np.float64)
    Rs, Rp = fresnel(np.sqrt(np.maximum(1.0 - b * b, 0.0)), n)

    def eps(R):
        return R if p == 0 else (1.0 - R) ** 2 * R ** (p - 1)
    if polarized:
        return 0.5 * (eps(Rs) + eps(Rp))
    return eps(0.5 * (Rs + Rp))


@functools.lru_cache(maxsize=8)
def phase_table(n: float = WATER_IOR, polarized: bool = True, orders: int = ORDERS,
                samples: int = SAMPLES) -> tuple[np.ndarray, np.ndarray]:
    """(Theta bin centres in rad (BINS,), p (BINS, orders) in 1/sr per order): each order's
    power binned over Theta, divided by the bins' solid angles. Sum over orders for p."""
    b = np.sqrt((np.arange(samples) + 0.5) / samples)
    edges = np.linspace(0.0, math.pi, BINS + 1)
    omega = 2.0 * math.pi * (np.cos(edges[:-1]) - np.cos(edges[1:]))
    table = np.empty((BINS, orders))
    for p in range(orders):
        th = scattering_angles(b, n, p)
        k = np.minimum((th * (BINS / math.pi)).astype(np.int64), BINS - 1)
        table[:, p] = np.bincount(k, weights=order_weights(b, n, p, polarized),
                                  minlength=BINS) / samples / omega
    return 0.5 * (edges[:-1] + edges[1:]), table


def phase(cos_theta, n: float = WATER_IOR, polarized: bool = True) -> np.ndarray:
    """p(Theta) in 1/sr at scattering-angle cosines cos_theta: cos_theta = 1 when the light
    shines straight through the drop into the camera, -1 when it comes from behind the
    camera. Linear in Theta between bin centres; float32 for float32 cosines (else float64)."""
    c = np.asarray(cos_theta)
    dt = np.float32 if c.dtype == np.float32 else np.float64
    total = _totals(float(n), bool(polarized), dt)
    # Bins are uniform in Theta: index and fraction directly (np.interp's search is slower).
    x = np.maximum(c.reshape(-1).astype(dt, copy=False), -1.0)    # (np.clip, without its
    np.minimum(x, 1.0, out=x)                                     # wrapper's cost)
    np.arccos(x, out=x)
    x *= BINS / math.pi
    x -= 0.5
    np.maximum(x, 0.0, out=x)
    np.minimum(x, BINS - 1.0, out=x)
    i = x.astype(np.int64)
    np.minimum(i, BINS - 2, out=i)
    f = x - i.astype(dt)
    out = total.take(i)
    out *= 1.0 - f
    i += 1
    f *= total.take(i)
    out += f
    return out.reshape(c.shape)[()]


@functools.lru_cache(maxsize=8)
def _totals(n: float, polarized: bool, dtype=np.float64) -> np.ndarray:
    return phase_table(n, polarized)[1].sum(axis=1).astype(dtype)


def cap_average(theta, half_angle: float, n: float = WATER_IOR, polarized: bool = True,
                rings: int = 64, spokes: int = 128) -> np.ndarray:
    """p averaged over a light source of angular radius half_angle (rad) centred at scattering
    angles theta (rad): the phase function a drop shows under a sun of that size (uniform
    over the cap's solid angle; midpoint rule, rings x spokes)."""
    theta = np.atleast_1d(np.asarray(theta, np.float64))
    c = 1.0 - (1.0 - math.cos(half_angle)) * (np.arange(rings) + 0.5) / rings
    s = np.sqrt(1.0 - c * c)
    phi = 2.0 * math.pi * (np.arange(spokes) + 0.5) / spokes
    # Cap directions about the z axis, turned by theta about y: cos of the angle to +z.
    cos_out = (np.cos(theta)[:, None, None] * c[None, :, None]
               - np.sin(theta)[:, None, None] * s[None, :, None] * np.cos(phi)[None, None, :])
    return phase(cos_out, n, polarized).mean(axis=(1, 2))

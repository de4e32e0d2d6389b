"""CIE standard overcast sky, rain extinction, cloud-base height and sky-light attenuation.

Units: illuminance E in lux, luminance in cd/m^2, lengths in metres, extinction in 1/m
unless a name ends in ``_km``. Sources: CIE S 011/E:2003 (overcast sky); Weber et al. 2015
(power-law rain extinction); the paper's linear form; a heuristic cloud base H(R) within the
WMO Cloud Atlas' nimbostratus range (no published H(R) exists).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from .params import RainParams


def zenith_luminance(E: float) -> float:
    """L_z = 9 E / (7 pi) (cd/m^2) of the CIE overcast sky with horizontal illuminance E (lux)."""
    return 9.0 * E / (7.0 * np.pi)


def overcast_luminance(sin_altitude, E: float) -> np.ndarray:
    """CIE overcast luminance L(gamma) = L_z (1 + 2 sin gamma) / 3 (cd/m^2) above the horizon."""
    s = np.clip(np.asarray(sin_altitude, dtype=np.float64), 0.0, 1.0)
    return zenith_luminance(E) * (1.0 + 2.0 * s) / 3.0


def horizon_luminance(E: float) -> float:
    """L at the horizon, L_z / 3 = 3 E / (7 pi): also the airlight of deep isotropic haze."""
    return 3.0 * E / (7.0 * np.pi)


def rain_extinction_km(p: RainParams) -> float:
    """sigma_rain(R) in 1/km: 'POWER' a R^b (Weber 2015), or the paper's 'LINEAR' sigma_rain R."""
    R = p.rain_rate
    if R <= 0.0:
        return 0.0
    if p.extinction_model == "LINEAR":
        return p.extinction_linear * R
    return p.extinction_a * R ** p.extinction_b


def extinction_per_m(p: RainParams) -> float:
    """Total extinction sigma = sigma_par + sigma_rain(R), in 1/m."""
    return (p.aerosol_extinction + rain_extinction_km(p)) / 1000.0


def cloud_base_height(p: RainParams) -> float:
    """Height H(R) (m above ground_level) of the cloud/rain boundary the sky is mapped onto.

    'POWER': 1500 R^-0.28 m clamped to 300..2000 m, a heuristic (no published H(R) exists;
    within the WMO Cloud Atlas' nimbostratus bases); R = 0 gives the 2000 m clamp.
    'FIXED': cloud_base_height.
    """
    if p.cloud_base_model == "FIXED":
        return float(p.cloud_base_height)
    if p.rain_rate <= 0.0:
        return 2000.0
    return float(np.clip(1500.0 * p.rain_rate ** -0.28, 300.0, 2000.0))


def transmittance(z, cos_zenith, sigma: float, H_abs: float) -> np.ndarray:
    """tau = exp(-sigma s) along the path from height z to the cloud base at world height H_abs.

    s = (H_abs - z) / cos(theta). Exact limits: sigma = 0 or z >= H_abs give 1; a grazing
    direction (cos -> 0) below the cloud base gives 0. Broadcasts z against cos_zenith.
    """
    z = np.asarray(z, dtype=np.float64)
    c = np.asarray(cos_zenith, dtype=np.float64)
    shape = np.broadcast_shapes(z.shape, c.shape)
    if sigma <= 0.0:
        return np.ones(shape)
    dz = np.broadcast_to(np.maximum(H_abs - z, 0.0), shape)
    c = np.broadcast_to(np.maximum(c, 0.0), shape)
    out = np.ones(shape)
    below = dz > 0.0
    with np.errstate(divide="ignore", over="ignore"):
        s = np.where(below, dz / np.where(c > 0.0, c, 1.0), 0.0)
        out = np.where(below & (c > 0.0), np.exp(-sigma * s), out)
    out = np.where(below & (c <= 0.0), 0.0, out)
    return out


#: Smallest direction z the sky's path length divides by: grazing rays give tau = exp(-sigma H
#: / 1e-6), 0 in floating point for any rain, never a division by zero (blender/world.py uses it).
GRAZING_Z = 1.0e-6


def sky_transmittance(dir_z, p: RainParams, z=None) -> np.ndarray:
    """tau of the sky light reaching height z (default p.ground_level) from a direction whose
    z component (sin of the altitude gamma) is dir_z: the same tau as the map,

        tau = exp(-sigma (H_abs - z) / max(dir_z, GRAZING_Z)),  H_abs = ground_level + H(R),

    sigma = extinction_per_m(p). 1 for sigma = 0 (exactly) and at or above the cloud base,
    0 for grazing and downward directions below it, never NaN or inf. The world shows the sky
    L(gamma) tau / 110 (blender/world.py), so its light on a horizontal plane at ground level is
    open_sky_illuminance(ground_level, p) / 110, the E the map holds in the open.
    """
    d = np.asarray(dir_z, dtype=np.float64)
    zz = float(p.ground_level) if z is None else np.asarray(z, dtype=np.float64)
    shape = np.broadcast_shapes(d.shape, np.shape(zz))
    sigma = extinction_per_m(p)
    if sigma <= 0.0:
        return np.ones(shape)
    dz = np.maximum(p.ground_level + cloud_base_height(p) - zz, 0.0)
    with np.errstate(over="ignore", under="ignore"):
        tau = np.exp(-sigma * dz / np.maximum(d, GRAZING_Z))
    out = np.where(d > 0.0, tau, np.where(dz > 0.0, 0.0, 1.0))
    return np.array(np.broadcast_to(out, shape))


def _open_fraction(z, p: RainParams, n_quad: int = 256) -> np.ndarray:
    """E_open / E_cloud: the fraction of the boundary sky's illuminance an unobstructed point at
    height z receives through the rain layer (1 exactly when sigma = 0)."""
    z = np.atleast_1d(np.asarray(z, dtype=np.float64))
    sigma = extinction_per_m(p)
    if sigma <= 0.0:
        return np.ones(z.shape)
    H_abs = p.ground_level + cloud_base_height(p)
    # E = int_0^1 L(mu) tau(mu) mu dmu * 2 pi, mu = cos(zenith) = sin(altitude)
    mu, w = _gauss_legendre_01(n_quad)
    L = overcast_luminance(mu, 1.0)
    tau = transmittance(z[:, None], mu[None, :], sigma, H_abs)
    return 2.0 * np.pi * (tau * (L * mu * w)[None, :]).sum(axis=1)


def cloud_base_illuminance(p: RainParams) -> float:
    """E_cloud (lux): the illuminance of the CIE sky on the cloud/rain boundary, whose luminance
    L_z = 9 E_cloud / (7 pi) the rain layer then attenuates.

    ``sky_reference`` says what the user's sky_illuminance E_soc means:
    'GROUND' (default): the horizontal illuminance an unobstructed surface at ground level gets
    on a dry overcast day (rain_rate 0, aerosol only): a lux-meter reading, what design values
    and the presets give. The boundary sky is scaled so that the dry open ground receives exactly
    E_soc, and rain then dims it (at the default aerosol: 0.48 E_soc at 4 mm/h, 0.11 at 50).
    'CLOUD_BASE': E_soc is the boundary sky itself (the paper read literally): even a dry day's
    ground then gets less than E_soc (0.46 E_soc at the default aerosol and 2 km cloud base).
    """
    E = float(p.sky_illuminance)
    if p.sky_reference == "CLOUD_BASE" or E == 0.0:
        return E
    dry = dataclasses.replace(p, rain_rate=0.0)
    return E / float(_open_fraction(p.ground_level, dry)[0])


def open_sky_illuminance(z, p: RainParams, n_quad: int = 256) -> np.ndarray:
    """E_h (lux) of an unobstructed point at height z: the attenuated sky integrated in closed form
    over azimuth and by Gauss-Legendre over the zenith angle (exactly E_soc when sigma = 0, and
    at ground level on a dry day with sky_reference 'GROUND').

    Used where no ray can hit anything ("no rays where the answer is known").
    """
    return cloud_base_illuminance(p) * _open_fraction(z, p, n_quad)


def open_sky_sampler(p: RainParams, step: float = 0.25):
    """``sky_E(z) -> lux``: open_sky_illuminance linear between heights at multiples of
    ``step`` metres (the closed form costs a quadrature per point; world-fixed nodes keep a
    drop's value independent of which other drops are in the frame)."""
    def sky_E(z):
        z = np.asarray(z, np.float64)
        if len(z) == 0:
            return z
        k0, k1 = int(np.floor(z.min() / step)), int(np.ceil(z.max() / step)) + 1
        zs = np.arange(k0, k1 + 1) * step
        return np.interp(z, zs, open_sky_illuminance(zs, p))
    return sky_E


@functools.lru_cache(maxsize=8)
def _gauss_legendre_01(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w

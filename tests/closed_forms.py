"""Independent references for the sky light at a point: quadrature of the CIE overcast sky seen
through the rain layer over the part of the sky a simple occluder leaves visible.

Written from the model's definitions, not from rain_addon's code (nothing here imports
rain_addon.physics): the CIE overcast luminance L(mu) = L_z (1 + 2 mu) / 3 with mu = cos(zenith)
= sin(altitude) (CIE S 011/E:2003), normalised so that the boundary sky gives E_cloud on a
horizontal plane, L_z = 9 E_cloud / (7 pi); the rain layer's transmittance from the cloud base
at ground_level + H down to height z, tau = exp(-sigma (H_abs - z) / mu) with
sigma = (sigma_par + a R^b) / 1000 1/m (Weber 2015, or sigma_rain R for 'LINEAR') and
H = clip(1500 R^-0.28, 300, 2000) m (2000 m at R = 0; 'FIXED': the setting); and the GROUND
reference: E_soc is what an open point at ground level receives on a dry day (R = 0, aerosol
only), so E_cloud = E_soc / F_dry with F_dry = E_open,dry / E_cloud.

E_h(z) = E_cloud * 2 pi * int_0^1 l(mu) tau(mu, z) mu v(mu) dmu, l = L / E_cloud, where v(mu) is
the fraction of the azimuth circle that is visible at that zenith angle. For the occluders here
(half-plane roofs, long walls, canyons, discs, square openings) v(mu) is exact in closed form,
so the integral is one-dimensional; it is done by Gauss-Legendre on the pieces between the kinks
of v (where an occluder edge starts or stops hiding some azimuth) with the square-root
behaviour at each kink removed by a substitution: 64 nodes a half-piece (the default) agree
with 512 to 1e-9 of E (tests/blender/test_references.py checks it).
"""

from __future__ import annotations

import numpy as np


class Sky:
    """The attenuated CIE overcast sky of a settings object with the add-on's field names
    (rain_rate, sky_illuminance, sky_reference, aerosol_extinction, extinction_model,
    extinction_a, extinction_b, extinction_linear, cloud_base_model, cloud_base_height,
    ground_level), e.g. RainParams or Scene.rain."""

    def __init__(self, s, n: int = 64):
        self.n = n
        R = float(s.rain_rate)
        if R <= 0.0:
            rain_km = 0.0
        elif s.extinction_model == "LINEAR":
            rain_km = s.extinction_linear * R
        else:
            rain_km = s.extinction_a * R ** s.extinction_b
        self.sigma = (s.aerosol_extinction + rain_km) / 1000.0            # 1/m
        self.sigma_dry = s.aerosol_extinction / 1000.0
        if s.cloud_base_model == "FIXED":
            H = H_dry = float(s.cloud_base_height)
        else:
            H = 2000.0 if R <= 0.0 else float(np.clip(1500.0 * R ** -0.28, 300.0, 2000.0))
            H_dry = 2000.0
        self.H_abs = s.ground_level + H
        self.H_abs_dry = s.ground_level + H_dry
        self.ground = float(s.ground_level)
        if s.sky_reference == "CLOUD_BASE":
            self.E_cloud = float(s.sky_illuminance)
        else:
            f_dry = self._integral(lambda mu: np.ones_like(mu), self.ground, [],
                                   self.sigma_dry, self.H_abs_dry)
            self.E_cloud = float(s.sky_illuminance) / f_dry

    @staticmethod
    def luminance(mu):
        """L / E_cloud (1/sr) of the CIE overcast sky at mu = sin(altitude)."""
        return 9.0 / (7.0 * np.pi) * (1.0 + 2.0 * mu) / 3.0

    @staticmethod
    def transmittance(mu, z, sigma, H_abs):
        if sigma <= 0.0 or z >= H_abs:
            return np.ones_like(mu)
        with np.errstate(divide="ignore", over="ignore", under="ignore"):
            return np.where(mu > 0, np.exp(-sigma * (H_abs - z) / np.where(mu > 0, mu, 1.0)),
                            0.0)

    def _integral(self, visible, z, kinks, sigma, H_abs):
        """2 pi int_0^1 l tau mu v dmu over the pieces between the kinks (fraction of E_cloud).

        On each piece [a, b] mu = a + (b - a) t^2 near a kink at a and mu = b - (b - a) t^2 near
        one at b (both substitutions on the two halves), so that a sqrt(mu - kink) factor in v
        becomes smooth in t and Gauss-Legendre converges fast."""
        x, w = np.polynomial.legendre.leggauss(self.n)
        t, w = 0.5 * (x + 1.0), 0.5 * w                       # on [0, 1]
        edges = np.unique(np.clip(np.concatenate([[0.0, 1.0], np.asarray(kinks, float)]),
                                  0.0, 1.0))
        total = 0.0
        for a, b in zip(edges[:-1], edges[1:]):
            if b - a <= 0.0:
                continue
            m = 0.5 * (a + b)
            for lo, hi, from_lo in ((a, m, True), (m, b, False)):
                d = hi - lo
                if from_lo:
                    mu, jac = lo + d * t * t, 2.0 * d * t
                else:
                    mu, jac = hi - d * t * t, 2.0 * d * t
                f = (self.luminance(mu) * self.transmittance(mu, z, sigma, H_abs) * mu
                     * visible(mu))
                total += float(np.sum(f * jac * w))
        return 2.0 * np.pi * total

    def E(self, z, visible=None, kinks=()):
        """E_h (lux) at height z with the visible azimuth fraction v(mu) (None: the open sky)."""
        if visible is None:
            visible = np.ones_like
        return self.E_cloud * self._integral(visible, float(z), kinks, self.sigma, self.H_abs)

    def E_open(self, z):
        return self.E(z)


def _tan_zenith(mu):
    return np.sqrt(np.maximum(1.0 - mu * mu, 0.0)) / np.maximum(mu, 1e-300)


def half_plane(h, d):
    """A horizontal half-plane roof h > 0 above the point, over the side y > d of it (d > 0:
    the point is outside, d < 0 under the roof). A ray (mu, phi) meets the roof's plane at
    horizontal offset h tan(theta) (cos phi, sin phi): blocked where h tan(theta) sin(phi) > d.
    Returns (v(mu), kinks)."""
    def v(mu):
        with np.errstate(divide="ignore", invalid="ignore"):
            c = np.clip(d / (h * _tan_zenith(mu)), -1.0, 1.0)
        return 0.5 + np.arcsin(c) / np.pi       # visible: sin(phi) < c
    return v, [h / np.hypot(h, d)]


def wall(x, hw):
    """A long vertical wall at horizontal distance x > 0 whose top is hw above the point
    (hw <= 0: it hides nothing of the sky). In the azimuth phi from its normal it rises to
    tan(altitude) = hw cos(phi) / x: blocked where cos(phi) > x tan(altitude) / hw.
    Returns (blocked fraction b(mu), kinks)."""
    def b(mu):
        if hw <= 0.0:
            return np.zeros_like(mu)
        with np.errstate(divide="ignore", invalid="ignore"):
            c = np.clip(x / (hw * _tan_zenith(mu)), -1.0, 1.0)
        return np.arccos(c) / np.pi
    return b, ([hw / np.hypot(hw, x)] if hw > 0 else [])


def walls(*pairs):
    """Several walls at distinct azimuths that never overlap (e.g. a canyon's two facades):
    ((x1, h1), (x2, h2), ...). Returns (v(mu), kinks)."""
    parts = [wall(x, h) for x, h in pairs]
    return (lambda mu: 1.0 - sum(b(mu) for b, _ in parts)), [k for _, ks in parts for k in ks]


def disc(a, h):
    """A disc of radius a centred h > 0 straight above the point: blocked where mu > mu0."""
    mu0 = h / np.hypot(a, h)
    return (lambda mu: (mu <= mu0).astype(float)), [mu0]


def square_opening(w, h):
    """The point on the axis of a square opening of half-width w, h > 0 above it, in an
    otherwise closed shaft (the open-topped well): a ray leaves through the opening where
    h tan(theta) (cos phi, sin phi) lies in the square; per octant that is phi beyond
    acos(w / r), r = h tan(theta)."""
    def v(mu):
        with np.errstate(divide="ignore", invalid="ignore"):
            r = h * _tan_zenith(mu)
            inner = np.clip(w / np.maximum(r, 1e-300), -1.0, 1.0)
        out = 1.0 - 4.0 * np.arccos(inner) / np.pi
        return np.clip(out, 0.0, 1.0)
    return v, [h / np.hypot(h, w), h / np.hypot(h, w * np.sqrt(2.0))]

"""Shadow rays toward the scene's lights: where on each light a drop's visibility is sampled.

Pure numpy. A point-like light (radius 0, a sun of angle 0, a zero-size area light) takes one
ray; a light with a size takes rays to n sample points spread evenly over it (a sunflower on
the disk a point or spot light shows the drop, on the sun's disk, or over an area light's
shape), each weighted by its share of the illuminance on the plane facing the light, so the
visible fraction sum(weight x unblocked) / sum(weight) is what multiplies the unoccluded
illuminance of lights.py.
"""

from __future__ import annotations

import math

import numpy as np

from .area_lights import _area, area_frame, spread_factor, sunflower, surface_samples
from .lights import Light, _default_dirs, _point, illuminance


def is_point_like(light: Light) -> bool:
    """True when one shadow ray decides the light's visibility (no size to see in part)."""
    if light.kind in ("POINT", "SPOT"):
        return light.radius <= 0.0
    if light.kind == "SUN":
        return light.angle <= 0.0
    _, _, _, _, lu, lv, _, _ = area_frame(light)
    return lu <= 0.0 and lv <= 0.0


def shadow_rays(light: Light, points, n: int):
    """Shadow rays from points (N, 3) to n sample points of the light: unit directions
    (N, M, 3), lengths (N, M) (inf toward a sun) and weights (N, M), each sample's share of
    the light's irradiance on the plane facing it (M = 1 for a point-like light). The
    visible fraction is sum(weight x unblocked) / sum(weight)."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    if is_point_like(light) or n <= 1:
        _, w = illuminance(light, P) if light.emits else (None, _default_dirs(light, len(P)))
        if light.kind == "SUN":
            return w[:, None, :], np.full((len(P), 1), np.inf), np.ones((len(P), 1))
        T = np.broadcast_to(light.centre, P.shape)
        return _rays_to(P[:, None, :], T[:, None, :]) + (np.ones((len(P), 1)),)
    if light.kind == "SUN":
        return _sun_rays(light, P, n)
    if light.kind == "AREA":
        return _area_rays(light, P, n)
    return _disk_rays(light, P, n)


def _rays_to(P, T):
    v = T - P
    L = np.linalg.norm(v, axis=-1)
    dirs = v / np.where(L > 0, L, 1.0)[..., None]
    if (L <= 0).any():
        dirs[L <= 0] = (0.0, 0.0, 1.0)
    return dirs, L


def _perpendicular_basis(w: np.ndarray):
    """Unit vectors e1, e2 (N, 3) perpendicular to unit w (N, 3) and to each other."""
    a = np.where(np.abs(w[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(w, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(w, e1)


def _disk_rays(light: Light, P: np.ndarray, n: int):
    """A point or spot light of radius r: a disk of radius r at its centre facing the point."""
    _, w = _point(light, P)
    d = np.linalg.norm(light.centre - P, axis=1)
    e1, e2 = _perpendicular_basis(w)
    xy = float(light.radius) * sunflower(n)
    T = (light.centre[None, None, :] + xy[None, :, :1] * e1[:, None, :]
         + xy[None, :, 1:] * e2[:, None, :])
    dirs, L = _rays_to(P[:, None, :], T)
    wts = d[:, None] ** 2 / np.maximum(L, 1e-12) ** 4
    return dirs, L, wts


def _sun_rays(light: Light, P: np.ndarray, n: int):
    """Directions evenly over the sun's disk (a cap of half its angle), toward the sun."""
    z = light.matrix[:, 2] / np.linalg.norm(light.matrix[:, 2])
    e1, e2 = _perpendicular_basis(z[None, :])
    xy = sunflower(n)
    one_minus_cos = (1.0 - math.cos(0.5 * light.angle)) * np.einsum("ij,ij->i", xy, xy)
    cos_t = 1.0 - one_minus_cos
    s = np.sqrt(np.maximum(1.0 - cos_t ** 2, 0.0)) / np.maximum(np.linalg.norm(xy, axis=1),
                                                                 1e-12)
    D = cos_t[:, None] * z + s[:, None] * (xy[:, :1] * e1 + xy[:, 1:] * e2)
    N = len(P)
    return (np.broadcast_to(D, (N, n, 3)).copy(), np.full((N, n), np.inf),
            np.broadcast_to(cos_t, (N, n)).copy())


def _area_rays(light: Light, P: np.ndarray, n: int):
    """Rays to n points spread over an area light, weighted by their irradiance share."""
    Y, dA = surface_samples(light, n)
    _, _, _, nrm, _, _, _, _ = area_frame(light)
    _, w = _area(light, P)
    dirs, L = _rays_to(P[:, None, :], np.broadcast_to(Y, (len(P),) + Y.shape))
    cos_e = -(dirs @ nrm)
    cos_r = np.maximum(np.einsum("nmj,nj->nm", dirs, w), 0.0)
    wts = spread_factor(light, cos_e) * np.maximum(cos_e, 0.0) * cos_r * dA / np.maximum(
        L, 1e-12) ** 2
    return dirs, L, wts

"""The light a drop gets from the scene's lights, and how bright that makes it (pure numpy).

For drops at P (N, 3) seen from a camera at C, and lights i (physics/lights.py):

    E_lights = sum_i V_i E_i c_i                      (N, 3) lux, per colour channel
    I_lights = sum_i V_i E_i c_i p(Theta_i)           (N, 3) cd/m^2, the drop's radiance

E_i is the light's unoccluded illuminance at the drop (lights.illuminance times
LUMINOUS_EFFICACY: the world's and the map's lux scale), c_i its linear colour, V_i in [0, 1]
the visible fraction (shadow rays, from the caller's ``visibility``), and p the water sphere's
phase function (drop_phase.py) at the scattering angle Theta_i between the light's direction of
travel and the direction from the drop to the camera.

Skipping: at each drop the lights whose unoccluded shares are smallest are left out while their
sum stays within ``threshold`` x E_R, E_R being the drop's sky illuminance plus every light's
unoccluded share (luminances, Rec.709 Y). So the lights skipped at a drop change its E_R by at
most that fraction: the same kind of bound as the map's tolerance, a fraction of the light the
drop is lit by. A light that adds nothing (zero power, outside its cone, behind an area light)
is always skipped, and no shadow ray is cast for a skipped pair.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .drop_phase import phase
from .lights import LUMA, Light, illuminance_rows
from .photometry import LUMINOUS_EFFICACY


@dataclasses.dataclass
class DropLight:
    """The lights' part of the streak light of N drops."""

    E: np.ndarray         # (N, 3) lux per channel
    I: np.ndarray         # (N, 3) cd/m^2 per channel, the drops' radiance toward the camera
    pairs: int = 0        # drop-light pairs that reached the visibility test
    skipped: int = 0      # pairs left out by the threshold (or adding nothing)

    @classmethod
    def none(cls, n: int) -> "DropLight":
        return cls(E=np.zeros((n, 3)), I=np.zeros((n, 3)))


def unoccluded(lights, P: np.ndarray) -> np.ndarray:
    """(N, L) lux of white light: each light's unoccluded share at points P."""
    return _unoccluded(lights, P, None)[0]


def _unoccluded(lights, P: np.ndarray, view):
    """unoccluded, and with the unit directions ``view`` (3, N) from the points to the camera
    the cosines (N, L) of the scattering angles (each light's direction of travel against the
    view; None without)."""
    PT = np.ascontiguousarray(np.asarray(P, np.float64).reshape(-1, 3).T)
    E = np.empty((len(lights), PT.shape[1]))            # rows per light, (N, L) views out
    C = None if view is None else np.empty(E.shape)
    for i, light in enumerate(lights):
        e, w = illuminance_rows(light, PT)
        np.multiply(e, LUMINOUS_EFFICACY, out=E[i])
        if view is not None:
            C[i] = -(w[0] * view[0] + w[1] * view[1] + w[2] * view[2])
    return E.T, (None if C is None else C.T)


def skipped(E: np.ndarray, E_sky: np.ndarray, threshold: float) -> np.ndarray:
    """(N, L) True where a light is left out at a drop: its share E (N, L) (luminance, lux) is
    among the smallest whose running sum stays within threshold x (E_sky + sum of E), and
    wherever a share is 0."""
    if E.shape[1] == 0:
        return np.zeros(E.shape, bool)
    total = np.asarray(E_sky, np.float64).reshape(-1) + E @ np.ones(E.shape[1])
    order = np.argsort(E, axis=1, kind="stable")
    run = np.cumsum(np.take_along_axis(E, order, axis=1), axis=1)
    k = (run <= float(threshold) * total[:, None]).sum(axis=1)       # a prefix: run grows
    # The k-th smallest share and its light (ties in the stable order, by light index).
    rows = np.arange(len(E))
    last = order[rows, np.maximum(k - 1, 0)]
    t = np.where(k > 0, E[rows, last], -np.inf)
    idx = np.arange(E.shape[1])[None, :]
    out = (E < t[:, None]) | ((E == t[:, None]) & (idx <= last[:, None]))
    return out | (E <= 0.0)


def drop_light(lights: list[Light], P, camera_position, E_sky, threshold: float,
               visibility=None) -> DropLight:
    """The lights' part of the light of drops at P (N, 3) seen from camera_position, with the
    drops' sky illuminance E_sky (N,) lux for the skipping rule. ``visibility(i, points)`` ->
    (n,) visible fractions of light i at those points (None: nothing blocks)."""
    P = np.asarray(P, np.float64).reshape(-1, 3)
    n = len(P)
    if n == 0 or not lights:
        return DropLight.none(n)
    view = np.asarray(camera_position, np.float64)[:, None] - P.T
    view /= np.maximum(np.sqrt(view[0] ** 2 + view[1] ** 2 + view[2] ** 2), 1e-12)
    E, cos_theta = _unoccluded(lights, P, view)
    colours = np.array([lt.color for lt in lights], np.float64)        # (L, 3)
    skip = skipped(E * (colours @ LUMA), E_sky, threshold)
    E[skip] = 0.0
    pairs = 0
    for i in range(len(lights)):
        keep = np.nonzero(~skip[:, i])[0]
        pairs += len(keep)
        if len(keep) and visibility is not None:
            E[keep, i] *= np.asarray(visibility(i, P[keep]), np.float64)
    # The sums over lights per channel: E c and E p(Theta) c, as (N, L) @ (L, 3).
    lit = E > 0.0
    ph = np.zeros_like(E)
    ph[lit] = phase(cos_theta[lit])
    out = DropLight(E=E @ colours, I=(E * ph) @ colours, pairs=pairs, skipped=int(skip.sum()))
    return out


def strength_and_colour(emission) -> tuple[np.ndarray, np.ndarray]:
    """Emission (N, 3) as its largest channel (N,) times a colour (N, 3) with that channel 1:
    exactly white (1, 1, 1) where the channels are equal (a streak lit by the sky alone)."""
    E = np.asarray(emission, np.float64).reshape(-1, 3)
    m = E.max(axis=1)
    rgb = np.where(m[:, None] > 0, E / np.where(m > 0, m, 1.0)[:, None], 1.0)
    return m, rgb

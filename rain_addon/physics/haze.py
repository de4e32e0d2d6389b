"""Rain haze (paper section 3): extinction, airlight and the haze formula as the numpy reference.

The paper's equation (2), I = I0 e^(-sigma d) + (Is/sigma)(1 - e^(-sigma d)), with Is the sky
light scattered into the path per unit length. Is is proportional to the scattering coefficient:
Is = sigma * k_s * E_hv, where E_hv is the horizontal sky illuminance at the viewpoint and

    k_s = 3 / (7 pi) sr^-1  =  (1 / (4 pi)) * (12 / 7),

an isotropic phase function 1/(4 pi) times the integral of the CIE overcast sky radiance over the
full sphere of directions (the upper hemisphere gives 12 E / 7, with E the horizontal
illuminance). So the airlight at infinity is Is / sigma = k_s E_hv = 3 E_hv / (7 pi) = L_z / 3,
the CIE horizon luminance: deep haze merges into the horizon, as a real overcast horizon does.
With T = e^(-sigma d):

    I = I0 T + A (1 - T),      A = k_s E_hv / LUMINOUS_EFFICACY   (Blender radiance)

There is no division by sigma: sigma = 0 gives T = 1 and I = I0 exactly. E_hv comes from the
ambient-light map (or a direct ray cast), which includes the rain's attenuation of the sky light,
so heavier rain gives a darker airlight. The haze is white (Mie scattering by drops is nearly
wavelength independent). Numerically, 1 - T = -expm1(-sigma d) keeps its relative precision for
tiny sigma d; sigma d -> inf gives T = 0 exactly and no NaN. The compositor evaluates the same
formula in float32 with 1 - T = 2t / (1 + t), t = tanh(sigma d / 2) (blender/compositor.py).

Alpha: with a transparent film the Render Layers image is premultiplied; the output is
I0 (1 - f) + A alpha f with f = 1 - T and alpha unchanged, which is the formula for alpha = 1 and
keeps premultiplied pixels consistent (a pixel of coverage alpha gets alpha times the airlight).
"""

from __future__ import annotations

import numpy as np

from .params import RainParams
from .photometry import LUMINOUS_EFFICACY
from .sky import extinction_per_m

#: sr^-1: in-scattered airlight per lux of horizontal sky illuminance (isotropic phase function
#: times the full-sphere CIE overcast radiance integral 12 E / 7): Is / sigma = k_s E_hv.
K_S = 3.0 / (7.0 * np.pi)

#: Depth the compositor adds to background pixels so that they count as infinitely far.
BACKGROUND_DEPTH = 1.0e10

#: Fraction of the camera's clip_end from which a depth counts as background (EEVEE writes about
#: clip_end for the world; Cycles writes 1e10).
BACKGROUND_FRACTION = 0.999


def haze_extinction(p: RainParams) -> float:
    """sigma (1/m) the haze uses: sigma_par + sigma_rain(R); 0 for the 'CONVENTIONAL' method
    (the paper's Fig. 5b has no haze)."""
    if p.method == "CONVENTIONAL":
        return 0.0
    return extinction_per_m(p)


def airlight_luminance(E_hv) -> np.ndarray:
    """Airlight at infinite distance k_s E_hv (cd/m^2) for horizontal sky illuminance E_hv (lux)."""
    return K_S * np.asarray(E_hv, dtype=np.float64)


def airlight(E_hv) -> np.ndarray:
    """The airlight A = k_s E_hv / 110 in Blender radiance units."""
    return airlight_luminance(E_hv) / LUMINOUS_EFFICACY


def background_threshold(clip_end: float) -> float:
    """Depth from which a pixel is background: 0.999 clip_end (EEVEE writes ~clip_end)."""
    return BACKGROUND_FRACTION * float(clip_end)


def optical_depth(sigma: float, depth, threshold: float = np.inf) -> np.ndarray:
    """x = sigma d, with d >= threshold (the background) counted as infinitely far.

    sigma = 0 gives x = 0 everywhere, the background included (no 0 * inf NaN)."""
    d = np.asarray(depth, dtype=np.float64)
    if sigma < 0 or not np.isfinite(sigma):
        raise ValueError(f"sigma must be finite and >= 0, got {sigma}")
    if sigma == 0.0:
        return np.zeros_like(d)
    bg = (d >= threshold) | ~np.isfinite(d)
    with np.errstate(over="ignore", invalid="ignore"):
        x = sigma * np.where(bg, np.inf, np.maximum(d, 0.0))
    return x


def haze_fraction(sigma: float, depth, threshold: float = np.inf) -> np.ndarray:
    """f = 1 - e^(-sigma d) = -expm1(-sigma d), accurate for tiny sigma d, exactly 1 at infinity."""
    return -np.expm1(-optical_depth(sigma, depth, threshold))


def transmittance(sigma: float, depth, threshold: float = np.inf) -> np.ndarray:
    """T = e^(-sigma d) along a view ray (exactly 1 for sigma = 0, 0 for the background)."""
    return np.exp(-optical_depth(sigma, depth, threshold))


def apply_haze(image, depth, sigma: float, A: float, alpha=None,
               threshold: float = np.inf) -> np.ndarray:
    """The numpy reference of the haze: rgb' = rgb T + A alpha (1 - T), alpha kept.

    image (..., 3) or (..., 4) linear premultiplied RGB(A); depth (...) in metres (sigma in 1/m)
    or both in scene units; alpha (...) defaults to image[..., 3] or 1. Returns float64 with the
    same channels as image.
    """
    im = np.asarray(image, dtype=np.float64)
    x = optical_depth(sigma, depth, threshold)
    T, f = np.exp(-x), -np.expm1(-x)
    if alpha is None:
        alpha = im[..., 3] if im.shape[-1] == 4 else np.ones(im.shape[:-1])
    a = np.asarray(alpha, dtype=np.float64)
    out = im.copy()
    out[..., :3] = im[..., :3] * T[..., None] + (A * a * f)[..., None]
    return out

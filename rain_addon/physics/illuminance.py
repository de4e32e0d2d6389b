"""E_h = sum tau L V cos(theta) dw from ray visibility, with an error estimate (pure numpy).

With directions importance-sampled by L cos(theta) (directions.py) each ray weighs E/N. We
estimate only the blocked part and subtract it from the exact open-sky value,
E_h = E_open(z) - (E/N) sum_j tau_j B_j, so points with nothing in the way are exact and the
estimator's noise lives only where geometry blocks the sky.
"""

from __future__ import annotations

import numpy as np

from .params import RainParams
from .sky import cloud_base_height, extinction_per_m, open_sky_illuminance, transmittance

#: Interleaved subsets used for the per-point error estimate.
ERROR_SUBSETS = 4


def illuminance(z, dirs: np.ndarray, blocked: np.ndarray, p: RainParams,
                open_E: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """E_h (lux) at points of height z (N,) from blocked flags (N, M), and its standard error.

    The error comes from ERROR_SUBSETS interleaved subsets of the directions: the spread of
    their estimates over sqrt(K). For a low-discrepancy set this overstates the error of the
    full set (its error falls faster than 1/sqrt(N)), so it is a conservative estimate.
    """
    z = np.asarray(z, np.float64).reshape(-1)
    M = dirs.shape[0]
    if open_E is None:
        open_E = open_sky_illuminance(z, p)
    sigma = extinction_per_m(p)
    H_abs = p.ground_level + cloud_base_height(p)
    tau = transmittance(z[:, None], dirs[None, :, 2], sigma, H_abs)
    seen = tau * ~blocked
    # Ratio estimator: exact for an open sky (ratio 1) and exactly 0 when every ray is blocked.
    tsum = tau.sum(axis=1)
    E = open_E * np.divide(seen.sum(axis=1), tsum, out=np.zeros(len(z)), where=tsum > 0)
    K = ERROR_SUBSETS
    if M >= 2 * K:
        sub = np.stack([
            np.divide(seen[:, k::K].sum(axis=1), tau[:, k::K].sum(axis=1),
                      out=np.zeros(len(z)), where=tau[:, k::K].sum(axis=1) > 0)
            for k in range(K)], axis=1) * open_E[:, None]
        err = sub.std(axis=1, ddof=1) / np.sqrt(K)
    else:
        err = np.full(len(z), np.nan)
    return E, err

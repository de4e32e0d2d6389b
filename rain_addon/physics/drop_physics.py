"""Raindrop sizes and fall speeds: Marshall-Palmer diameters, Atlas fall speed, size bins.

Pure numpy. Units: diameters in mm where a name says ``_mm`` and in mm for the bin edges,
speeds in m/s, rain rates in mm/h.
"""

from __future__ import annotations

import numpy as np

#: Marshall & Palmer (1948) intercept, m^-3 mm^-1.
N0 = 8000.0
#: Widest fall-speed spread inside one diameter bin (m/s): per-drop speed error <= BIN_DV / 2.
BIN_DV = 0.25
#: Widest diameter bin (mm): bounds the culling waste of a bin's far distance.
BIN_MAX_DD = 0.5


def mp_lambda(rain_rate) -> np.ndarray:
    """Marshall-Palmer slope Lambda = 4.1 R^-0.21 (1/mm), R in mm/h (> 0)."""
    return 4.1 * np.asarray(rain_rate, np.float64) ** -0.21


def mp_density(rain_rate: float, d0_mm, d1_mm) -> np.ndarray:
    """Drops per m^3 with diameters in [d0, d1] mm: N0/Lambda (e^-Lambda d0 - e^-Lambda d1)."""
    if rain_rate <= 0.0:
        return np.zeros(np.broadcast(np.asarray(d0_mm), np.asarray(d1_mm)).shape)
    lam = float(mp_lambda(rain_rate))
    return N0 / lam * (np.exp(-lam * np.asarray(d0_mm, np.float64))
                       - np.exp(-lam * np.asarray(d1_mm, np.float64)))


def fall_speed(d_mm) -> np.ndarray:
    """Terminal fall speed (m/s) of Atlas, Srivastava & Sekhon (1973), clipped at 0:
    v = 9.65 - 10.3 exp(-0.6 D), D in mm (sea-level air)."""
    return np.maximum(0.0, 9.65 - 10.3 * np.exp(-0.6 * np.asarray(d_mm, np.float64)))


def diameter_for_speed(v) -> np.ndarray:
    """Inverse of fall_speed for 0 <= v < 9.65 m/s (mm)."""
    return -np.log((9.65 - np.asarray(v, np.float64)) / 10.3) / 0.6


def size_bins(d_min_mm: float, d_max_mm: float) -> np.ndarray:
    """Bin edges (mm) from d_min to d_max, uniform in fall speed, at most BIN_DV m/s and
    BIN_MAX_DD mm wide."""
    v0, v1 = float(fall_speed(d_min_mm)), float(fall_speed(d_max_mm))
    n = max(1, int(np.ceil((v1 - v0) / BIN_DV - 1e-9)))
    inner = diameter_for_speed(np.linspace(v0, v1, n + 1)[1:-1]) if n > 1 else np.zeros(0)
    edges = np.concatenate([[d_min_mm], inner[inner > d_min_mm], [d_max_mm]])
    out = [edges[0]]
    for e in edges[1:]:
        k = int(np.ceil((e - out[-1]) / BIN_MAX_DD - 1e-9))
        out.extend(np.linspace(out[-1], e, k + 1)[1:])
    return np.asarray(out)


def sample_diameter(u, lam: float, d0, d1) -> np.ndarray:
    """Inverse CDF of exp(-lam D) truncated to [d0, d1] (mm) at uniforms u in [0, 1)."""
    u = np.asarray(u, np.float64)
    a = np.exp(-lam * np.asarray(d0, np.float64))
    b = np.exp(-lam * np.asarray(d1, np.float64))
    return -np.log(a - u * (a - b)) / lam


def mean_fall_velocity(p) -> np.ndarray:
    """Velocity (m/s) of the drops one sees, weighted by N(D) D^3 (the near region of a drop
    reaches to a depth proportional to D, so its volume grows as D^3): the direction the
    rain-shadow map is baked along."""
    d = np.linspace(p.drop_min_diameter, p.drop_max_diameter, 512)
    lam = float(mp_lambda(max(p.rain_rate, 1e-6)))
    w = np.exp(-lam * d) * d ** 3
    v = float((fall_speed(d) * w).sum() / w.sum())
    return np.array([p.wind[0], p.wind[1], -v])

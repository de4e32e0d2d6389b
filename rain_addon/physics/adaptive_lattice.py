"""The adaptive map's lattice: integer vertex keys, cell point offsets, the cell error
indicator, and the plan of root cells and levels for a region (see adaptive_map).

Every vertex lives on the finest integer lattice (unit = root / 2^D), so a vertex is one
int64 key, shared by all the cells that touch it.
"""

from __future__ import annotations

import numpy as np

from . import settings_table
from .errors import RainError


def setting_label(name: str) -> str:
    return settings_table.get(name).label


def choice_label(name: str, choice: str) -> str:
    return next(c.label for c in settings_table.get(name).choices if c.id == choice)


#: What to change when a map would be too large, in the panel's own words.
SIZE_ADVICE = (f"raise {setting_label('lattice_spacing')} or "
               f"{setting_label('max_lattice_points')}, or bake a smaller region "
               f"({setting_label('map_bounds_mode')}: "
               f"{choice_label('map_bounds_mode', 'CUSTOM')}, or a shorter frame range)")

#: Corner offsets of a cell, x slowest (same order as the uniform map's trilinear loop).
_C8 = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.int64)
#: The 3x3x3 half-spacing points of a cell, x slowest.
_P27 = np.array([[i, j, k] for i in (0, 1, 2) for j in (0, 1, 2) for k in (0, 1, 2)], np.int64)
_CORNER27 = np.array([i * 9 + j * 3 + k for i in (0, 2) for j in (0, 2) for k in (0, 2)])
_NEW27 = np.setdiff1d(np.arange(27), _CORNER27)


class _Keys:
    """Packs integer lattice coordinates (N, 3) into sortable int64 keys."""

    def __init__(self, nf: np.ndarray):
        self.n = np.asarray(nf, np.int64) + 1  # vertices per axis
        if float(np.prod(self.n.astype(np.float64))) >= 2.0 ** 62:
            raise RainError("the adaptive map's finest lattice is too large to index: "
                            f"{SIZE_ADVICE}")

    def __call__(self, ijk: np.ndarray) -> np.ndarray:
        ijk = np.asarray(ijk, np.int64)
        return (ijk[..., 0] * self.n[1] + ijk[..., 1]) * self.n[2] + ijk[..., 2]

    def unpack(self, key: np.ndarray) -> np.ndarray:
        key = np.asarray(key, np.int64)
        k = key % self.n[2]
        r = key // self.n[2]
        return np.stack([r // self.n[1], r % self.n[1], k], axis=-1)


def _find(sorted_keys: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of keys in a sorted key array, and whether each was found."""
    if len(sorted_keys) == 0:
        z = np.zeros(np.shape(keys), np.int64)
        return z, np.zeros(np.shape(keys), bool)
    idx = np.searchsorted(sorted_keys, keys)
    idx = np.minimum(idx, len(sorted_keys) - 1)
    return idx, sorted_keys[idx] == keys


def _trilinear27(c: np.ndarray) -> np.ndarray:
    """Trilinear prediction at the 27 half-spacing points from 8 corner values (..., 8)."""
    a = c.reshape(c.shape[:-1] + (2, 2, 2))
    for ax in (-3, -2, -1):
        lo = np.take(a, [0], axis=ax)
        hi = np.take(a, [1], axis=ax)
        a = np.concatenate([lo, 0.5 * (lo + hi), hi], axis=ax)
    return a.reshape(c.shape[:-1] + (27,))


#: The indicator's differences are reduced by this many standard errors of their points, so
#: estimator noise alone does not split. 2 passed the kink below an eave line (E's slope
#: changes 7x across it) by 4% of E between test points; 1 holds the worst point near 1.5%
#: (bench/report.md, "The default bake against the uniform lattice").
NOISE_ALLOWANCE = 1.0

_X27 = np.concatenate([np.ones((27, 1)), _P27 / 2.0], axis=1)  # design matrix [1, x, y, z]


def cell_indicator(E27: np.ndarray, valid27: np.ndarray, noise27: np.ndarray | None = None
                   ) -> np.ndarray:
    """Error indicator (lux) of cells from their 27 half-spacing values (C, 27).

    All valid: max |E - trilinear(corners)| over the 19 new points. Cut by geometry: max residual
    of a least-squares linear fit over the valid points (the ghost values extrapolate linearly,
    so a cell where the outside field is linear is resolved); fewer than 4 valid points: inf.
    No valid point (inside geometry): 0. ``noise27`` (lux, standard errors of the values): each
    difference is reduced by NOISE_ALLOWANCE times its point's noise first.
    """
    E27 = np.asarray(E27, np.float64)
    v = np.asarray(valid27, bool)
    nz = np.zeros(E27.shape) if noise27 is None else NOISE_ALLOWANCE * np.asarray(noise27,
                                                                               np.float64)
    out = np.zeros(len(E27))
    full = v.all(axis=1)
    if full.any():
        pred = _trilinear27(E27[full][:, _CORNER27])
        out[full] = np.maximum(np.abs(E27[full] - pred) - nz[full], 0.0)[:, _NEW27].max(axis=1)
    cut = ~full & v.any(axis=1)
    if cut.any():
        w = v[cut].astype(np.float64)
        y = E27[cut] * w
        A = np.einsum("ki,ck,kj->cij", _X27, w, _X27)
        b = np.einsum("ki,ck->ci", _X27, y)
        nv = w.sum(axis=1)
        ok = (nv >= 4) & (np.linalg.matrix_rank(A) == 4)
        res = np.full(len(w), np.inf)
        if ok.any():
            coef = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
            r = (np.einsum("ki,ci->ck", _X27, coef) - E27[cut][ok]) * w[ok]
            res[ok] = np.maximum(np.abs(r) - nz[cut][ok] * w[ok], 0.0).max(axis=1)
        out[cut] = res
    return out




def plan(lo, hi, root: float, min_cell: float):
    """Root cells per axis, root cell size per axis (the bounds divided evenly, each at most
    ``root``), the number of levels D (root / 2^D <= min_cell) and the origin."""
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise RainError("map bounds must be finite")
    if not np.all(hi > lo):
        raise RainError(f"map bounds are empty: min {tuple(lo)} must be below max {tuple(hi)}")
    for name, v in (("root cell", root), ("minimum cell", min_cell)):
        if not (np.isfinite(v) and v > 0):
            raise RainError(f"adaptive map {name} must be a positive length, got {v}")
    if min_cell > root:
        raise RainError("adaptive map minimum cell must not exceed the root cell")
    dimsf = np.maximum(np.ceil((hi - lo) / root - 1e-9), 1.0)
    if float(np.prod(dimsf)) > 1e9:
        raise RainError(f"the adaptive map would need {np.prod(dimsf):.3g} root cells: "
                        f"{SIZE_ADVICE}")
    dims = dimsf.astype(np.int64)
    rvec = (hi - lo) / dims
    D = max(0, int(np.ceil(np.log2(rvec.max() / min_cell) - 1e-9)))
    return dims, rvec, D, lo


def check_size(lo, hi, root: float, min_cell: float, max_points: int) -> None:
    """Refuse (RainError) bounds whose root lattice alone exceeds max_points."""
    if np.all(np.isfinite(np.r_[lo, hi])) and np.isfinite(root) and root > 0:
        ext = np.asarray(hi, np.float64) - np.asarray(lo, np.float64)
        nf = float(np.prod(np.maximum(np.ceil(ext / root - 1e-9), 1.0) + 1.0))
        check_root_points(nf, max_points)
    dims = plan(lo, hi, root, min_cell)[0]
    check_root_points(float(np.prod(dims + 1)), max_points)


def check_root_points(n: float, max_points: int) -> None:
    """Refuse (RainError) a root lattice of n points when that exceeds max_points."""
    if n > max_points:
        raise RainError(f"the adaptive map would start with {n:,.0f} root points, more than "
                        f"{setting_label('max_lattice_points')} ({max_points:,}): {SIZE_ADVICE}")

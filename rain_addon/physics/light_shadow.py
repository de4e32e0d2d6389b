"""Whether a drop sees a light: shadow rays, and a lattice of visibility that spares most of them.

Pure numpy; the rays are cast by the caller's ``blocked(origins, dirs, lengths) -> bool`` (the
scene's BVHTree on the Blender side, a closed-form occluder in the tests).

The estimator at a point (``exact``): a point-like light takes one ray; a light with a size
first COARSE_RAYS rays to points spread over it (light_rays.py), and when those disagree (the
point is in the penumbra) FULL_RAYS more, whose weighted unblocked share is the visible
fraction. COARSE_RAYS rays that all agree are taken as the answer (fully lit or fully dark): a
blocker that hides less of the light than the gaps between them can be missed.

The lattice (``LightShadow``): nodes at integer multiples of ``spacing`` in world space hold the
coarse answer at the node (1 fully lit, 0 fully dark, else a fraction), computed the first time
a drop needs them and kept while the light and the geometry stay the same. A drop whose eight
surrounding nodes are all 1 (or all 0) takes 1 (or 0) without a ray: "no rays where the answer
is known". Any other cell is cut by a shadow's edge and the drop gets ``exact``. A node's value
depends only on its place, so any process, any frame order and any camera give the same answer
(a blocker thinner than the spacing that misses all eight nodes of a cell is missed too, as by
the ambient map). A light that casts no shadow (or a scene without geometry) is visible
everywhere.
"""

from __future__ import annotations

import numpy as np

from .light_rays import is_point_like, shadow_rays
from .lights import Light

COARSE_RAYS = 16
FULL_RAYS = 128
#: A lattice that would grow past this many nodes starts again over the frame's drops only.
MAX_NODES = 4_000_000


def visible_fraction(light: Light, P: np.ndarray, blocked, n: int):
    """(fraction (N,), all rays agree (N,)) of the light seen from points P with n rays each."""
    dirs, L, w = shadow_rays(light, P, n)
    N, M = L.shape
    if N == 0:
        return np.zeros(0), np.zeros(0, bool)
    b = np.asarray(blocked(np.repeat(P, M, axis=0), dirs.reshape(-1, 3), L.ravel()),
                   bool).reshape(N, M)
    tot = w.sum(axis=1)
    frac = np.where(tot > 0, (w * ~b).sum(axis=1) / np.where(tot > 0, tot, 1.0), 1.0)
    return frac, b.all(axis=1) | ~b.any(axis=1)


def coarse(light: Light, P: np.ndarray, blocked) -> np.ndarray:
    """The lattice nodes' estimator: COARSE_RAYS rays (1 for a point-like light)."""
    return visible_fraction(light, P, blocked, 1 if is_point_like(light) else COARSE_RAYS)[0]


def exact(light: Light, P: np.ndarray, blocked) -> np.ndarray:
    """The visible fraction (N,) at points P (the estimator the module docstring describes)."""
    P = np.asarray(P, np.float64).reshape(-1, 3)
    if is_point_like(light):
        return visible_fraction(light, P, blocked, 1)[0]
    frac, agree = visible_fraction(light, P, blocked, COARSE_RAYS)
    mixed = np.nonzero(~agree)[0]
    if len(mixed):
        frac[mixed] = visible_fraction(light, P[mixed], blocked, FULL_RAYS)[0]
    return frac


class LightShadow:
    """One light's visibility at drops, through the lattice (see the module docstring).
    ``counts`` tallies the drops answered by the lattice ('known') and by rays ('exact'), and
    the lattice nodes computed ('nodes')."""

    def __init__(self, light: Light, spacing: float, blocked):
        self.light, self.h, self.blocked = light, float(spacing), blocked
        self.lo = None                 # int (3,): the lattice index of grid[0, 0, 0]
        self.grid = np.zeros((0, 0, 0), np.float32)
        self.counts = {"known": 0, "exact": 0, "nodes": 0}

    def __call__(self, P) -> np.ndarray:
        P = np.asarray(P, np.float64).reshape(-1, 3)
        if not self.light.cast_shadow or self.blocked is None or len(P) == 0:
            return np.ones(len(P))
        g = P / self.h
        i0 = np.floor(g).astype(np.int64)
        self._cover(i0.min(axis=0), i0.max(axis=0) + 1)
        corners = self._corners(i0)
        out = np.empty(len(P))
        lit, dark = (corners == 1.0).all(axis=1), (corners == 0.0).all(axis=1)
        out[lit], out[dark] = 1.0, 0.0
        cut = np.nonzero(~(lit | dark))[0]
        if len(cut):
            out[cut] = exact(self.light, P[cut], self.blocked)
        self.counts["known"] += len(P) - len(cut)
        self.counts["exact"] += len(cut)
        return out

    def _cover(self, lo, hi) -> None:
        """Grow the grid (unknown nodes NaN) to hold lattice indices lo..hi."""
        if self.lo is not None:
            old_hi = self.lo + np.array(self.grid.shape) - 1
            if np.all(lo >= self.lo) and np.all(hi <= old_hi):
                return
            nlo, nhi = np.minimum(lo, self.lo), np.maximum(hi, old_hi)
            if np.prod(nhi - nlo + 1) <= MAX_NODES:
                grid = np.full(tuple(nhi - nlo + 1), np.nan, np.float32)
                o = self.lo - nlo
                grid[o[0]:o[0] + self.grid.shape[0], o[1]:o[1] + self.grid.shape[1],
                     o[2]:o[2] + self.grid.shape[2]] = self.grid
                self.lo, self.grid = nlo, grid
                return
        self.lo = lo.copy()
        self.grid = np.full(tuple(hi - lo + 1), np.nan, np.float32)

    def _corners(self, i0: np.ndarray) -> np.ndarray:
        """(N, 8) node values around each drop, computing the nodes not yet known."""
        offs = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)])
        idx = (i0 - self.lo)[:, None, :] + offs[None, :, :]          # (N, 8, 3)
        flat = np.ravel_multi_index((idx[..., 0], idx[..., 1], idx[..., 2]), self.grid.shape)
        vals = self.grid.ravel()[flat]
        todo = np.unique(flat[np.isnan(vals)])
        if len(todo):
            ijk = np.stack(np.unravel_index(todo, self.grid.shape), axis=1) + self.lo
            self.grid.ravel()[todo] = coarse(self.light, ijk * self.h, self.blocked)
            self.counts["nodes"] += len(todo)
            vals = self.grid.ravel()[flat]
        return vals

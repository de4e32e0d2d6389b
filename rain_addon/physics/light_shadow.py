"""Whether a drop sees a light: shadow rays, and a lattice of visibility that spares most of them.

Pure numpy; the rays are cast by the caller's ``blocked(origins, dirs, lengths) -> bool`` (the
scene's BVHTree on the Blender side, a closed-form occluder in the tests).

The estimator at a point (``exact``): a point-like light takes one ray; a light with a size
first COARSE_RAYS rays to points spread over it (light_rays.py), and when those disagree (the
point is in the penumbra) FULL_RAYS more, whose weighted unblocked share is the visible
fraction. COARSE_RAYS rays that all agree are taken as the answer (fully lit or fully dark): a
blocker that hides less of the light than the gaps between them can be missed.

The lattice (``LightShadow``): nodes at integer multiples of ``spacing`` in world space hold
``exact`` at the node, computed the first time a drop needs them and kept while the light and
the geometry stay the same. A drop whose eight surrounding nodes are all 1 (or all 0) takes 1
(or 0) without a ray: "no rays where the answer is known". A cell with other corners is cut by
a shadow's edge or lies in a penumbra: its drops take the answer of its finer nodes
(shadow_refine: a descent into the cell's halves, tested as the sky map's cells are), or, with
``exact_edges``, ``exact`` at the drop (a ray or more per drop and frame). A
node's value depends only on its place, so any process, any frame order and any camera give
the same answer (a blocker thinner than the spacing that misses all eight nodes of a cell is
missed too, as by the ambient map). A light that casts no shadow (or a scene without
geometry) is visible everywhere.
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np

from . import shadow_refine
from .light_rays import is_point_like, shadow_rays
from .lights import Light

COARSE_RAYS = 16
FULL_RAYS = 128
#: A lattice that would grow past this many nodes starts again over the frame's drops only.
MAX_NODES = 4_000_000
#: The cells' agreed values (one look-up a drop) are kept while the grid has at most this many
#: nodes per drop asking (they are redone, over the whole grid, after nodes are added).
STATE_NODES_PER_DROP = 32
#: The cells' state of a cut cell whose own corners' blend is the answer (shadow_refine SELF).
WHOLE = 2.0
#: The eight corners of a lattice cell, in the order of LightShadow's corner arrays.
_OFFSETS = tuple((a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1))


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
    ``counts`` tallies the drops answered by the lattice ('known': all corners agree;
    'interpolated': a cut cell) and by rays ('exact'), and the lattice nodes computed."""

    def __init__(self, light: Light, spacing: float, blocked, exact_edges: bool = False):
        self.light, self.h, self.blocked = light, float(spacing), blocked
        self.exact_edges = bool(exact_edges)
        self.lo = None                 # int (3,): the lattice index of grid[0, 0, 0]
        self.grid = np.zeros((0, 0, 0), np.float32)
        self.counts = {"known": 0, "interpolated": 0, "exact": 0, "nodes": 0, "fine": 0}
        self.fine = shadow_refine.Refinement()   # nodes inside cut cells (shadow_refine)
        #: ``cast_nodes(points) -> values``: ``exact`` for many nodes at once (e.g. in forked
        #: workers, while rain is set up); None: in this process.
        self.cast_nodes = None
        self._state = None             # the cells' agreed value (see _cell_state)
        self._whole = np.zeros((0, 3), np.int64)   # cut cells blended as they are (WHOLE)
        self._whole_keys = np.zeros(0, np.int64)   # their keys (shadow_refine), sorted
        self.refine = True             # False: cut cells blend their corners (a comparison)
        self.serial, self.version = next(_SERIALS), 0    # which lattice, which of its states

    def __call__(self, P) -> np.ndarray:
        P = np.asarray(P, np.float64).reshape(-1, 3)
        if not self.light.cast_shadow or self.blocked is None or len(P) == 0:
            return np.ones(len(P))
        g = P * (1.0 / self.h)
        i0 = np.floor(g).astype(np.int64)
        lo, hi = i0.min(axis=0), i0.max(axis=0) + 1
        self._cover(lo, hi)
        return self._answer(P, g, i0, None, shadow_refine.fits(lo, hi))

    def _answer(self, P, g, i0, flat, keyed: bool) -> np.ndarray:
        """The answer at drops P (n, 3) with lattice coordinates g and cells i0 inside the grid
        (their flat indices, None: found here); ``keyed``: the refinement can key them."""
        self.counts["known"] += len(P)
        if self.grid.size > STATE_NODES_PER_DROP * len(P):     # the cells' values cost more
            return self._corner_answer(P, g, i0, keyed, flat)
        # Most drops lie in cells whose eight known corners agree: one look-up each; cut cells
        # found smooth as they are (WHOLE) blend their corners.
        if flat is None:
            flat = self._flat(i0)
        out = self._cell_state()[flat].astype(np.float64)
        w = np.nonzero(out == WHOLE)[0]
        if len(w):
            out[w] = _trilinear(g[w] - i0[w], self._corners(i0[w], flat.take(w)))
            self.counts["interpolated"] += len(w)
            self.counts["known"] -= len(w)
        rest = np.nonzero(np.isnan(out))[0]
        if len(rest):
            out[rest] = self._corner_answer(P[rest], g[rest], i0[rest], keyed, flat.take(rest))
        return out

    def _corner_answer(self, P, g, i0, keyed: bool, flat=None) -> np.ndarray:
        """The answer at drops in cells whose corners disagree or are not all known yet
        (``keyed``: the refinement can key their cells; ``flat``: the cells' flat indices,
        None: found here)."""
        corners = self._corners(i0, flat)                             # (8, n)
        lo, hi = np.minimum.reduce(corners), np.maximum.reduce(corners)
        out = (lo == 1.0).astype(np.float64)
        cut = np.nonzero((lo < 1.0) & (hi > 0.0))[0]
        if len(cut) and self.exact_edges:
            out[cut] = exact(self.light, P[cut], self.blocked)
            self.counts["exact"] += len(cut)
        elif len(cut) and self.refine and keyed:
            if len(self.fine) > shadow_refine.MAX_SLOTS:   # a long camera move: start again
                self.fine = shadow_refine.Refinement()
            every = len(cut) == len(out)          # (the usual case: no copies)
            vals, whole = self.fine.answer(g if every else g[cut], i0 if every else i0[cut],
                                           corners if every else corners[:, cut],
                                           self._fine_nodes)
            if whole.any():                      # smooth as they are: their corners' blend
                w = cut[whole]
                vals[whole] = _trilinear(g[w] - i0[w], corners[:, w])
                self._add_whole(i0[w])
            out[cut] = vals
            self.counts["interpolated"] += len(cut)
        elif len(cut):
            out[cut] = _trilinear(g[cut] - i0[cut], corners[:, cut])
            self.counts["interpolated"] += len(cut)
        self.counts["known"] -= len(cut)          # __call__ counted every drop as known
        return out

    def _fine_nodes(self, cells: np.ndarray, local: np.ndarray) -> np.ndarray:
        """``exact`` at finest-lattice nodes: lattice cells (m, 3), local ijk (m, 3)."""
        d = 1 << shadow_refine.REFINE_LEVELS
        self.counts["fine"] += len(cells)
        return (self.cast_nodes or self._exact)((cells * d + local) * (self.h / d))

    def _exact(self, P: np.ndarray) -> np.ndarray:
        return exact(self.light, P, self.blocked)

    def _add_whole(self, i0: np.ndarray) -> None:
        """Cut cells i0 (m, 3) the refinement found smooth as they are: marked WHOLE in the
        cells' state (kept across grid changes: a fact about the nodes' values); the usual
        case, cells marked on an earlier frame, costs a look-up."""
        keys = shadow_refine._cell_keys(i0)
        j = np.searchsorted(self._whole_keys, keys)
        known = j < len(self._whole_keys)
        known[known] = self._whole_keys[j[known]] == keys[known]
        if known.all():
            return
        i0 = i0[~known]
        self._whole_keys = np.unique(np.concatenate([self._whole_keys, keys[~known]]))
        self._whole = np.unique(np.concatenate([self._whole, i0]), axis=0)
        if self._state is not None:
            self._mark_whole(self._state, i0)

    def _mark_whole(self, state: np.ndarray, i0: np.ndarray) -> None:
        r = i0 - self.lo
        inside = np.all((r >= 0) & (r < np.array(self.grid.shape) - 1), axis=1)
        if inside.any():
            state[self._flat(i0[inside])] = WHOLE

    def changed(self) -> None:
        """Nodes were written into the grid (the cells' agreed values are out of date)."""
        self._state = None
        self.version += 1

    def _flat(self, i0: np.ndarray) -> np.ndarray:
        sy, sz = self.grid.shape[1], self.grid.shape[2]
        r = i0 - self.lo
        return (r[:, 0] * sy + r[:, 1]) * sz + r[:, 2]

    def _cell_state(self) -> np.ndarray:
        """Per cell, flat by its lowest corner's node: 1 where its eight corners are all 1, 0
        where all 0, WHOLE where the refinement found a cut cell smooth as it is, NaN where they
        differ otherwise or one is not known (float32, grid-sized)."""
        if self._state is None:
            G = self.grid
            lo, hi = G.copy(), G.copy()
            X, Y, Z = G.shape
            for a, b, c in _OFFSETS[1:]:
                v = np.full(G.shape, np.nan, np.float32)
                v[:X - a, :Y - b, :Z - c] = G[a:, b:, c:]
                np.minimum(lo, v, out=lo)
                np.maximum(hi, v, out=hi)
            self._state = np.where(lo == 1.0, 1.0, np.where(hi == 0.0, 0.0, np.nan)).astype(
                np.float32).reshape(-1)
            if len(self._whole):
                self._mark_whole(self._state, self._whole)
        return self._state

    def bake(self, lo, hi, blocked=None) -> int:
        """Compute every node not yet known in the world box lo..hi (with ``blocked``, e.g. a
        parallel caster, instead of the shadow's own); returns how many."""
        a = np.floor(np.asarray(lo, np.float64) / self.h).astype(np.int64)
        b = np.floor(np.asarray(hi, np.float64) / self.h).astype(np.int64) + 1
        if not self.light.cast_shadow or np.prod(b - a + 1) > MAX_NODES:
            return 0
        self._cover(a, b)
        o = a - self.lo
        sub = self.grid[o[0]:o[0] + b[0] - a[0] + 1, o[1]:o[1] + b[1] - a[1] + 1,
                        o[2]:o[2] + b[2] - a[2] + 1]
        todo = np.argwhere(np.isnan(sub))
        if len(todo):
            vals = exact(self.light, (todo + a) * self.h, blocked or self.blocked)
            sub[tuple(todo.T)] = vals
            self.counts["nodes"] += len(todo)
            self.changed()
        return len(todo)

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
                self.changed()
                return
        self.lo = lo.copy()
        self.grid = np.full(tuple(hi - lo + 1), np.nan, np.float32)
        self.changed()

    def _corners(self, i0: np.ndarray, flat=None) -> np.ndarray:
        """(8, N) node values around each drop (``flat``: its cell's flat index, None: found
        here), computing the nodes not yet known."""
        flat = _corner_offsets(self.grid.shape)[:, None] + (
            self._flat(i0) if flat is None else flat)[None, :]
        grid = self.grid.reshape(-1)
        vals = grid.take(flat)
        missing = np.isnan(vals)
        if missing.any():
            todo = np.unique(flat[missing])
            ijk = np.stack(np.unravel_index(todo, self.grid.shape), axis=1) + self.lo
            grid[todo] = exact(self.light, ijk * self.h, self.blocked)
            self.counts["nodes"] += len(todo)
            self.changed()
            vals = grid[flat]
        return vals


class FrameLookup:
    """Several lights' lattices (one spacing) at one frame's drops P (N, 3), world: every grid
    grown to one box, the drops' cells found once, and for each cell one word whose bit i says
    that light i's eight corners there are all 1 (another: all 0). ``at(i, keep)`` then reads
    light i at the drops keep (indices, None: all) from those words, and asks its lattice only
    at the drops of its other cells: the numbers its own call gives. Past 63 lights, or grids
    that would pass MAX_NODES together, each light is asked alone."""

    def __init__(self, shadows, P):
        self.shadows = shadows
        self.P = np.asarray(P, np.float64).reshape(-1, 3)
        self.lit = None
        live = [i for i, s in enumerate(shadows[:63]) if s.light.cast_shadow
                and s.blocked is not None]
        if not live or not len(self.P) or len({shadows[i].h for i in live}) != 1:
            return
        self.inv_h = inv_h = 1.0 / shadows[live[0]].h
        P = self.P                        # (the rounding is monotonic: the cells' range first)
        # The box in plain Python (a few numbers per light: numpy's per-call cost would count).
        lo = [math.floor(v * inv_h) for v in P.min(axis=0).tolist()]
        hi = [math.floor(v * inv_h) + 1 for v in P.max(axis=0).tolist()]
        for s in (shadows[i] for i in live):
            if s.lo is not None:
                slo = s.lo.tolist()
                lo = [min(a, b) for a, b in zip(lo, slo)]
                hi = [max(a, b + m - 1) for a, b, m in zip(hi, slo, s.grid.shape)]
        shape = tuple(b - a + 1 for a, b in zip(lo, hi))
        if math.prod(shape) > MAX_NODES:
            return
        box = np.array(lo, np.int64), np.array(hi, np.int64)
        for i in live:                            # every grid: exactly the box lo..hi
            s = shadows[i]
            if s.lo is None or s.grid.shape != shape or s.lo.tolist() != lo:
                s._cover(*box)
        lo, hi = box
        self.keyed = shadow_refine.fits(lo, hi)
        _, sy, sz = shadows[live[0]].grid.shape
        flat = np.zeros(len(P), np.int64)            # column by column: no (N, 3) arrays
        for c, stride in ((0, sy), (1, sz), (2, 1)):
            flat += np.floor(P[:, c] * inv_h).astype(np.int64) - lo[c]
            if stride > 1:
                flat *= stride
        self.flat = flat
        lit, dark = _agreed_words(shadows, live)
        self.lit, self.dark = lit.take(self.flat), dark.take(self.flat)

    def at(self, i: int, keep=None) -> np.ndarray:
        sh = self.shadows[i]
        if self.lit is None or i >= 63 or not sh.light.cast_shadow or sh.blocked is None:
            return sh(self.P if keep is None else self.P[keep])
        bit = self.lit.dtype.type(1 << i)
        lit = self.lit if keep is None else self.lit.take(keep)
        known = (lit | (self.dark if keep is None else self.dark.take(keep))) & bit
        out = ((lit & bit) != 0).astype(np.float64)
        rest = np.flatnonzero(known == 0)
        sh.counts["known"] += len(out) - len(rest)
        if len(rest):
            idx = rest if keep is None else keep.take(rest)
            P = self.P[idx]
            g = P * self.inv_h                    # (as the cells were found above)
            out[rest] = sh._answer(P, g, np.floor(g).astype(np.int64), self.flat.take(idx),
                                   self.keyed)
        return out


_SERIALS = itertools.count()
#: The words of agreed cells: {"grid": (lo, shape, (i, serial) of each light), "versions":
#: {i: the lattice version its bits were made from}, "lit", "dark"}.
_WORDS: dict = {}


def _agreed_words(shadows, live) -> tuple[np.ndarray, np.ndarray]:
    """Per cell of the (common) grid, words (int32 for up to 31 lights, else int64): bit i
    set where light i's cell state is 1 (lit) or 0 (dark); a light's bits are redone when its
    lattice changes, all of them when the grid or the lights do."""
    s0 = shadows[live[0]]
    grid = (tuple(s0.lo), s0.grid.shape, tuple((i, shadows[i].serial) for i in live))
    if _WORDS.get("grid") != grid:
        dtype = np.int32 if live[-1] < 31 else np.int64
        _WORDS.update(grid=grid, versions={}, lit=np.zeros(s0.grid.size, dtype),
                      dark=np.zeros(s0.grid.size, dtype))
    lit, dark, versions = _WORDS["lit"], _WORDS["dark"], _WORDS["versions"]
    for i in live:
        if versions.get(i) != shadows[i].version:
            st = shadows[i]._cell_state()
            bit = lit.dtype.type(1 << i)
            lit &= ~bit
            dark &= ~bit
            lit |= np.where(st == 1.0, bit, lit.dtype.type(0))
            dark |= np.where(st == 0.0, bit, lit.dtype.type(0))
            versions[i] = shadows[i].version
    return lit, dark


@functools.lru_cache(maxsize=64)
def _corner_offsets(shape) -> np.ndarray:
    """The eight corners' offsets in a grid of this shape, flat, in _OFFSETS' order."""
    sy, sz = shape[1], shape[2]
    return np.array([(a * sy + b) * sz + c for a, b, c in _OFFSETS], np.int64)


def _trilinear(f: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Trilinear interpolation at fractions f (n, 3) in [0, 1) of corner values (8, n)."""
    return shadow_refine.lerp8(f, corners)

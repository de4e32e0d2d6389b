"""The adaptive ambient-light map: an octree of trilinear cells refined only where E_h varies.

Structure. The region is tiled by root cells of size ``root``; each may be split into 8 down to
``max_level`` levels. Every vertex lives on the finest integer lattice (unit = root / 2^D), so a
vertex is one int64 key and shared by all the cells that touch it. Leaves tile the region.

Refinement (``refine_iter``). A cell is tested by evaluating E at its 27 half-spacing points
(19 new ones, shared with neighbours): the error indicator is the largest difference between
those values and the cell's own trilinear prediction (or, for a cell cut by geometry, the
residual of a linear fit to its valid points). Cells above the indicator tolerance are split;
the others keep their 8 children as leaves, so no evaluation is ever wasted and every leaf is
one level finer than the level the indicator was measured at (a coarse-fine difference).

Continuity. Inside geometry a vertex is invalid; it gets a ghost value extrapolated linearly
from its valid neighbours, so a cell cut by a wall interpolates the outside field instead of
dropping corners. A vertex that lies on a face or edge of a coarser leaf ("hanging") takes that
leaf's interpolated value, resolved from the coarsest level up: trilinear interpolation of a
cell restricted to a face is bilinear and fixed by the face's corners, so both sides of every
face agree and the interpolant is continuous across cell sizes (tested numerically).

Hard leaves. Next to a convex edge (a roof edge, a building corner) E depends on the angle
around the edge, not on the distance to it, so no trilinear cell that holds the edge is right
close to it, whatever its size: a point 2 cm from a wall 15 cm below the roof edge sees half
the sky on the wall's side, the lattice points around it see all of it. A leaf whose test
points straddle geometry (any of its 27 points inside), or whose indicator was still above the
tolerance when refinement stopped, is *hard*: it keeps its interpolant, and when an evaluator
is attached (``attach_exact``: direct casts in the add-on) queries in it are answered by the
evaluator instead. With ``split_cut=False`` such cut cells are not refined at all, since
refining them would only buy accuracy the exact answers already have.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .errors import RainError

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
            raise RainError("the adaptive map's finest lattice is too large to index: use a "
                            "larger minimum cell or smaller bounds")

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


_X27 = np.concatenate([np.ones((27, 1)), _P27 / 2.0], axis=1)  # design matrix [1, x, y, z]


def cell_indicator(E27: np.ndarray, valid27: np.ndarray, noise27: np.ndarray | None = None
                   ) -> np.ndarray:
    """Error indicator (lux) of cells from their 27 half-spacing values (C, 27).

    All valid: max |E - trilinear(corners)| over the 19 new points. Cut by geometry: max residual
    of a least-squares linear fit over the valid points (the ghost values extrapolate linearly,
    so a cell where the outside field is linear is resolved); fewer than 4 valid points: inf.
    No valid point (inside geometry): 0. ``noise27`` (lux, standard errors of the values): each
    difference is reduced by twice its point's noise first, so estimator noise does not split.
    """
    E27 = np.asarray(E27, np.float64)
    v = np.asarray(valid27, bool)
    nz = np.zeros(E27.shape) if noise27 is None else 2.0 * np.asarray(noise27, np.float64)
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


#: The finest lattice is resampled for fast queries when it has at most this many points
#: (8 bytes each), and used for batches of at least DENSE_MIN_QUERIES points.
DENSE_MAX_POINTS = 4_000_000
DENSE_MIN_QUERIES = 2048


@dataclasses.dataclass
class AdaptiveMap:
    """E_h (lux) on the leaves of an octree; see the module docstring."""

    origin: np.ndarray       # (3,) m, min corner of the region
    root: np.ndarray         # (3,) m, root cell size per axis (fitted to the bounds)
    dims: np.ndarray         # (3,) root cells per axis
    max_level: int           # D: the finest cell is root / 2^D
    leaf_level: np.ndarray   # (K,) level of each leaf
    leaf_ijk: np.ndarray     # (K, 3) min corner of each leaf in finest units
    vkeys: np.ndarray        # (V,) sorted vertex keys
    vE: np.ndarray           # (V,) lux: final (ghost-filled, hanging-constrained) values
    vvalid: np.ndarray       # (V,) bool: False inside closed geometry
    info: dict = dataclasses.field(default_factory=dict)
    #: (K,) bool: leaves the lattice could not resolve (cut by geometry, or still above the
    #: tolerance when refinement stopped). With an ``exact`` evaluator attached, queries in
    #: them are answered by it instead of the interpolant (see ``sample``).
    leaf_hard: np.ndarray | None = None

    def __post_init__(self):
        self.origin = np.asarray(self.origin, np.float64)
        self.root = np.broadcast_to(np.asarray(self.root, np.float64), (3,)).copy()
        self.dims = np.asarray(self.dims, np.int64)
        self.leaf_level = np.asarray(self.leaf_level, np.int64)
        self.leaf_ijk = np.asarray(self.leaf_ijk, np.int64).reshape(-1, 3)
        self.vkeys = np.asarray(self.vkeys, np.int64)
        self.vE = np.asarray(self.vE, np.float64)
        self.vvalid = np.asarray(self.vvalid, bool)
        self.leaf_hard = (np.zeros(len(self.leaf_level), bool) if self.leaf_hard is None
                          else np.asarray(self.leaf_hard, bool).reshape(-1))
        if len(self.leaf_hard) != len(self.leaf_level):
            raise RainError("adaptive map is corrupt: one hard-leaf flag per leaf expected")
        self._keys = _Keys(self.nf)
        self._by_level = None
        self._dense = None
        self._dense_hard = None
        self.exact = None

    def attach_exact(self, fn) -> None:
        """Answer queries in hard leaves with ``fn(points (N, 3)) -> E (N,)`` (lux), e.g. direct
        ray casts with the bake's directions; None detaches it."""
        self.exact = fn

    def hard(self, points) -> np.ndarray:
        """(N,) bool: which world points lie in a hard leaf (outside the region: none)."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        if len(P) == 0 or not self.leaf_hard.any():
            return np.zeros(len(P), bool)
        lo, hi = self.bounds
        inb = np.all((P >= lo) & (P <= hi), axis=1)
        grid = self._hard_grid()
        if grid is not None:
            c = np.clip(np.floor((P - self.origin) / self.unit).astype(np.int64), 0, self.nf - 1)
            return grid[c[:, 0], c[:, 1], c[:, 2]] & inb
        leaf, _ = self.locate(P)
        return self.leaf_hard[leaf] & inb

    def _hard_grid(self):
        """Hard flags per finest cell (built once), or None when that grid is too large."""
        if self._dense_hard is None:
            nf = self.nf
            if float(np.prod(nf.astype(np.float64))) > DENSE_MAX_POINTS:
                self._dense_hard = False
            else:
                g = np.zeros(tuple(int(v) for v in nf), bool)
                D = int(self.max_level)
                for L in np.unique(self.leaf_level[self.leaf_hard]):
                    s = 2 ** (D - int(L))
                    c = self.leaf_ijk[self.leaf_hard & (self.leaf_level == L)]
                    off = np.stack(np.meshgrid(*[np.arange(s)] * 3, indexing="ij"), -1)
                    idx = (c[:, None, :] + off.reshape(1, -1, 3)).reshape(-1, 3)
                    g[idx[:, 0], idx[:, 1], idx[:, 2]] = True
                self._dense_hard = g
        return self._dense_hard if self._dense_hard is not False else None

    @property
    def unit(self) -> np.ndarray:
        return self.root / 2 ** int(self.max_level)

    @property
    def spacing(self) -> np.ndarray:
        """(3,) m, the finest cell size (what a tolerance should scale with)."""
        return self.unit

    @property
    def nf(self) -> np.ndarray:
        return self.dims * 2 ** int(self.max_level)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.origin, self.origin + self.nf * self.unit

    @property
    def shape(self) -> tuple[int]:
        return (len(self.vkeys),)

    def points(self) -> np.ndarray:
        """(V, 3) world positions of the vertices (the sample positions)."""
        return self.origin + self._keys.unpack(self.vkeys) * self.unit

    def leaf_sizes(self) -> np.ndarray:
        """(K, 3) edge lengths of the leaves (m)."""
        return self.root[None, :] / 2.0 ** self.leaf_level[:, None]

    def _levels(self):
        if self._by_level is None:
            out = []
            for L in range(int(self.max_level) + 1):
                idx = np.nonzero(self.leaf_level == L)[0]
                k = self._keys(self.leaf_ijk[idx])
                o = np.argsort(k)
                out.append((k[o], idx[o]))
            self._by_level = out
        return self._by_level

    def locate(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Leaf index of each world point (clamped into the region), and the point in fine units."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        nf = self.nf
        f = np.clip((P - self.origin) / self.unit, 0.0, nf)
        leaf = np.full(len(P), -1, np.int64)
        D = int(self.max_level)
        for L in range(D, -1, -1):
            keys, idx = self._levels()[L]
            if len(keys) == 0:
                continue
            todo = np.nonzero(leaf < 0)[0]
            if len(todo) == 0:
                break
            s = 2 ** (D - L)
            c = np.minimum(np.floor(f[todo] / s).astype(np.int64) * s, nf - s)
            j, hit = _find(keys, self._keys(c))
            leaf[todo[hit]] = idx[j[hit]]
        if np.any(leaf < 0):
            raise RainError("adaptive map is corrupt: its leaves do not tile the region")
        return leaf, f

    def _corner_index(self, leaf: np.ndarray) -> np.ndarray:
        s = 2 ** (int(self.max_level) - self.leaf_level[leaf])
        ijk = self.leaf_ijk[leaf][:, None, :] + s[:, None, None] * _C8[None]
        j, hit = _find(self.vkeys, self._keys(ijk))
        if not hit.all():
            raise RainError("adaptive map is corrupt: a leaf corner has no value")
        return j

    def sample(self, points, exact: bool = True) -> np.ndarray:
        """E (lux) at world points (N, 3): the interpolant, clamped to the region outside it,
        except in hard leaves when an ``exact`` evaluator is attached (and ``exact`` is True):
        there the evaluator's value. Each point's value depends only on the point itself.

        The interpolant is continuous everywhere; inside geometry it holds the ghost values (0
        deep inside). The exact answers are the direct estimate at the point; where a hard leaf
        meets an interpolated one the two differ by the interpolation error there.

        Leaves are trilinear and aligned to the finest lattice, and a trilinear function
        restricted to a sub-cell is the trilinear interpolant of its own corner values: so the
        octree's interpolant, resampled once on the finest lattice (when that has at most
        DENSE_MAX_POINTS points), is reproduced exactly, to rounding, by plain trilinear
        interpolation there. Large batches (the streaks' drops, every frame) take that path.
        """
        P = np.asarray(points, np.float64).reshape(-1, 3)
        if len(P) == 0:
            return np.zeros(0)
        out = None
        if len(P) >= DENSE_MIN_QUERIES:
            dense = self._dense_map()
            if dense is not None:
                out = dense.sample(P)
        if out is None:
            out = self._sample_octree(P)
        if exact and self.exact is not None:
            m = self.hard(P)
            if m.any():
                out[m] = np.asarray(self.exact(P[m]), np.float64)
        return out

    def _sample_octree(self, P: np.ndarray) -> np.ndarray:
        leaf, f = self.locate(P)
        j = self._corner_index(leaf)
        s = (2 ** (int(self.max_level) - self.leaf_level[leaf])).astype(np.float64)
        t = (f - self.leaf_ijk[leaf]) / s[:, None]
        w = np.ones((len(P), 8))
        for a in range(3):
            ta = t[:, a][:, None]
            w *= np.where(_C8[None, :, a] == 1, ta, 1.0 - ta)
        return (w * self.vE[j]).sum(axis=1)

    def _dense_map(self):
        """The interpolant resampled on the finest lattice, as a uniform AmbientMap with every
        point valid (built once per map object), or None when that lattice is too large."""
        if self._dense is None:
            from .ambient_map import AmbientMap, lattice_points
            n = self.nf + 1
            if float(np.prod(n.astype(np.float64))) > DENSE_MAX_POINTS:
                self._dense = False
            else:
                shape = tuple(int(v) for v in n)
                E = self._sample_octree(lattice_points(self.origin, self.unit, shape))
                self._dense = AmbientMap(origin=self.origin.copy(), spacing=self.unit.copy(),
                                         E=E.reshape(shape), valid=np.ones(shape, bool))
        return self._dense or None

    # Storage as plain arrays (an ID-property group inside the .blend)
    def to_dict(self) -> dict:
        return {
            "kind": "adaptive",
            "origin": np.asarray(self.origin, np.float64),
            "root": np.asarray(self.root, np.float64),
            "dims": np.asarray(self.dims, np.int32),
            "max_level": int(self.max_level),
            "leaf_level": np.asarray(self.leaf_level, np.int32),
            "leaf_ijk": np.ascontiguousarray(self.leaf_ijk, np.int32).ravel(),
            # keys can exceed int32: store as two int32 halves
            "vkeys_hi": np.asarray(self.vkeys >> 31, np.int32),
            "vkeys_lo": np.asarray(self.vkeys & 0x7FFFFFFF, np.int32),
            "vE": np.asarray(self.vE, np.float32),
            "vvalid": np.asarray(self.vvalid, np.int32),
            "leaf_hard": np.asarray(self.leaf_hard, np.int32),
            "info": dict(self.info),
        }

    @classmethod
    def from_dict(cls, d) -> "AdaptiveMap":
        from .ambient_map import _plain
        hi = np.array(d["vkeys_hi"], np.int64)
        lo = np.array(d["vkeys_lo"], np.int64)
        return cls(
            origin=np.array(d["origin"], np.float64), root=np.array(d["root"], np.float64),
            dims=np.array(d["dims"], np.int64), max_level=int(d["max_level"]),
            leaf_level=np.array(d["leaf_level"], np.int64),
            leaf_ijk=np.array(d["leaf_ijk"], np.int64).reshape(-1, 3),
            vkeys=(hi << 31) | lo, vE=np.array(d["vE"], np.float64),
            vvalid=np.array(d["vvalid"]).astype(bool),
            leaf_hard=(np.array(d["leaf_hard"]).astype(bool) if "leaf_hard" in d else None),
            info={k: _plain(v) for k, v in dict(d.get("info", {})).items()},
        )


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
        raise RainError(f"the adaptive map would need {np.prod(dimsf):.3g} root cells: use a "
                        "larger root cell or smaller bounds")
    dims = dimsf.astype(np.int64)
    rvec = (hi - lo) / dims
    D = max(0, int(np.ceil(np.log2(rvec.max() / min_cell) - 1e-9)))
    return dims, rvec, D, lo


def check_size(lo, hi, root: float, min_cell: float, max_points: int) -> None:
    """Refuse (RainError) bounds whose root lattice alone exceeds max_points."""
    if np.all(np.isfinite(np.r_[lo, hi])) and np.isfinite(root) and root > 0:
        ext = np.asarray(hi, np.float64) - np.asarray(lo, np.float64)
        nf = float(np.prod(np.maximum(np.ceil(ext / root - 1e-9), 1.0) + 1.0))
        if nf > max_points:
            raise RainError(f"the adaptive map would start with {nf:,.0f} root points, more "
                            f"than the limit of {max_points:,}: use a larger root cell or "
                            "smaller bounds")
    dims = plan(lo, hi, root, min_cell)[0]
    n_root = int(np.prod(dims + 1))
    if n_root > max_points:
        raise RainError(f"the adaptive map would start with {n_root:,} root points, more than "
                        f"the limit of {max_points:,}: use a larger root cell or smaller bounds")


def refine_iter(lo, hi, root: float, min_cell: float, tol: float, exact_above: float = np.inf,
                max_points: int = 2_000_000, budget: float | None = None,
                force_size: float = 0.0, force_shade: float = 1.0, surface: bool = False,
                screen: bool = False, split_cut: bool = True):
    """Generator building an AdaptiveMap: yields world points (N, 3) to evaluate and receives
    (E, valid) or (E, valid, standard error) for them; returns the map.

    ``tol`` (lux): cells whose indicator exceeds it are split. Cells whose bottom is at or above
    ``exact_above`` (the top of all geometry) are known exactly (E_open(z)) and never split.
    ``max_points``: refuse (RainError) a root lattice larger than this. ``budget``: stop
    splitting (worst indicator first) once the evaluations have cost this much (the reply's 5th
    array gives each point's cost, e.g. rays cast; 1 per point without it).
    ``force_size``, ``force_shade``: a cell larger than force_size (m) is split whatever its
    indicator when one of its valid points has more than force_shade of its sky blocked (the
    reply's 4th array; a point inside geometry counts as fully blocked): between buildings a
    dark gap, or free space between walls, can hide between test points.
    ``surface``: after refining, yield ("segments", U, V): the leaf edges from a valid point U
    to an invalid one V (world, (S, 3) each), and receive (t, E_w): the fraction of the way to
    the surface (1 if none is found) and E just outside it. Ghost values then extrapolate
    linearly through the surface value instead of from the outside points alone.
    ``screen``: each level's new test points are first yielded as ("screen", P) for a cheap
    estimate (e.g. fewer directions: reply as for points); the indicator is measured on those,
    a cell that passes stays one leaf (its corners are already known), and only the test points
    of the cells that refine are then yielded again for their full values. Without it every
    test point is a full evaluation and a passing cell's 8 children are the leaves.
    ``split_cut``: refine cells whose test points straddle geometry like any other (True), or
    leave them as hard leaves (False, for maps whose hard leaves are answered exactly).
    """
    dims, rvec, D, origin = plan(lo, hi, root, min_cell)
    nf = dims * 2 ** D
    keys = _Keys(nf)
    unit = rvec / 2 ** D
    check_size(lo, hi, root, min_cell, max_points)
    budget = np.inf if budget is None else float(budget)
    spent = 0.0
    last_cost = 1.0  # mean cost of a point at the latest level

    def world(ijk):
        return origin + ijk * unit

    def evaluate(ks):
        """Full values for the points of keys ks, added to the store."""
        nonlocal spent, last_cost, store_k, store_E, store_v, store_n, store_s
        E, v, nz, sh, cost = _reply((yield world(keys.unpack(ks))))
        spent += cost.sum()
        last_cost = max(float(cost.mean()), 1e-9)
        eval_order.append(ks)
        store_k, store_E, store_v, store_n, store_s = _merge(
            (store_k, store_E, store_v, store_n, store_s), (ks, E, v, nz, sh))

    # Root vertices
    s0 = 2 ** D
    g = np.stack(np.meshgrid(*[np.arange(n + 1) * s0 for n in dims], indexing="ij"), -1)
    rv = g.reshape(-1, 3)
    E, v, nz, sh, cost = _reply((yield world(rv)))
    spent += cost.sum()
    k = keys(rv)
    eval_order = [k]
    o = np.argsort(k)
    store_k, store_E, store_v, store_n, store_s = k[o], E[o], v[o], nz[o], sh[o]

    g = np.stack(np.meshgrid(*[np.arange(n) * s0 for n in dims], indexing="ij"), -1)
    active = g.reshape(-1, 3)
    leaves_l: list[np.ndarray] = []
    leaves_ijk: list[np.ndarray] = []
    leaves_hard: list[np.ndarray] = []  # per leaf: hard (cut, or still above tol)
    ind_cells: list[tuple[np.ndarray, np.ndarray]] = []  # (indicator, level) of tested cells
    zexact = (exact_above - origin[2]) / unit[2]
    for L in range(D):
        s = 2 ** (D - L)
        if len(active) == 0:
            break
        above = active[:, 2] >= zexact
        if above.any():
            leaves_l.append(np.full(int(above.sum()), L))
            leaves_ijk.append(active[above])
            leaves_hard.append(np.zeros(int(above.sum()), bool))
            active = active[~above]
            if len(active) == 0:
                break
        pts = active[:, None, :] + (s // 2) * _P27[None]
        pk = keys(pts)
        uk = np.unique(pk)
        _, known = _find(store_k, uk)
        new = uk[~known]
        if len(store_k) + len(new) > max_points:
            raise RainError(f"the adaptive map would need more than {max_points:,} points: "
                            "raise the tolerance or the minimum cell, or use smaller bounds")
        scr = None
        if len(new) and screen:
            # Screen the new test points cheaply first: only the cells that refine need them
            # at full precision (they become vertices); an accepted cell stays one leaf.
            E, v, nz, sh, cost = _reply((yield ("screen", world(keys.unpack(new)))))
            spent += cost.sum()
            scr = (new, E, v, nz, sh)
        elif len(new):
            yield from evaluate(new)
        j, hit = _find(store_k, pk)
        E27, v27, n27, s27 = store_E[j], store_v[j], store_n[j], store_s[j]
        if scr is not None:
            i2, _ = _find(scr[0], pk)
            E27, v27, n27, s27 = (np.where(hit, a, b[i2]) for a, b in
                                  zip((E27, v27, n27, s27), scr[1:]))
        ind = cell_indicator(E27, v27, n27)
        ind_cells.append((ind, np.full(len(ind), L)))
        cut27 = ~v27.all(axis=1)
        hard = (ind > tol) | cut27  # what a leaf here could not resolve
        split = ind > tol
        if not split_cut:
            split &= ~cut27
        if float(np.max(unit * s)) > force_size:
            # a point inside geometry counts as fully shaded: free space may hide beside it
            split |= (np.where(v27, s27, 1.0) > force_shade).any(axis=1)
        if L + 1 >= D and not screen:
            split[:] = False
        if split.any() and np.isfinite(budget):
            # A split cell's 8 children test 125 - 27 = 98 new points, ~60 with shared faces.
            room = max(0, int((budget - spent) / (60 * last_cost)))
            cand = np.nonzero(split)[0]
            if len(cand) > room:
                keep = cand[np.argsort(-ind[cand], kind="stable")[:room]]
                split[:] = False
                split[keep] = True
        h = s // 2
        children = (active[:, None, :] + h * _C8[None]).reshape(-1, 8, 3)
        if scr is not None and split.any():
            # Full precision for the test points of the refined cells (their children's
            # corners); the screened values of the others are dropped.
            need = np.unique(pk[split])
            _, known = _find(store_k, need)
            need = need[~known]
            if len(need):
                yield from evaluate(need)
        acc = ~split
        if screen:
            if acc.any():  # an accepted cell is one leaf: its corners are known
                leaves_l.append(np.full(int(acc.sum()), L))
                leaves_ijk.append(active[acc])
                leaves_hard.append(hard[acc])
            if L + 1 >= D:  # the finest level: the refined cells' children are the leaves
                if split.any():
                    leaves_l.append(np.full(int(split.sum()) * 8, L + 1))
                    leaves_ijk.append(children[split].reshape(-1, 3))
                    leaves_hard.append(np.repeat(hard[split], 8))
                active = np.zeros((0, 3), np.int64)
            else:
                active = children[split].reshape(-1, 3)
            continue
        if acc.any():
            leaves_l.append(np.full(int(acc.sum()) * 8, L + 1))
            leaves_ijk.append(children[acc].reshape(-1, 3))
            leaves_hard.append(np.repeat(hard[acc], 8))
        active = children[split].reshape(-1, 3)
    if D == 0 and len(active):
        leaves_l.append(np.zeros(len(active), np.int64))
        leaves_ijk.append(active)
        leaves_hard.append(np.zeros(len(active), bool))
    leaf_level = np.concatenate(leaves_l) if leaves_l else np.zeros(0, np.int64)
    leaf_ijk = np.concatenate(leaves_ijk) if leaves_ijk else np.zeros((0, 3), np.int64)
    cut = None
    if surface:
        ui, vi = cut_edges(keys, D, leaf_level, leaf_ijk, store_k, store_v)
        if len(ui):
            U = world(keys.unpack(store_k[ui]))
            V = world(keys.unpack(store_k[vi]))
            t, Ew = (yield ("segments", U, V))
            cut = (ui, vi, np.asarray(t, np.float64), np.asarray(Ew, np.float64))
    vE = finalize(keys, D, leaf_level, leaf_ijk, store_k, store_E, store_v, cut)
    hard = np.concatenate(leaves_hard) if leaves_hard else np.zeros(0, bool)
    amap = AdaptiveMap(origin=origin, root=rvec, dims=dims, max_level=D,
                       leaf_level=leaf_level, leaf_ijk=leaf_ijk, vkeys=store_k, vE=vE,
                       vvalid=store_v, leaf_hard=hard)
    ind = np.concatenate([c[0] for c in ind_cells]) if ind_cells else np.zeros(0)
    lev = np.concatenate([c[1] for c in ind_cells]) if ind_cells else np.zeros(0, np.int64)
    amap.info = {"points": int(len(store_k)), "cost": float(spent), "leaves": int(len(leaf_level)),
                 "max_level": int(D), "root_cell": float(rvec.max()),
                 "min_cell": float(unit.max())}
    amap._indicators = (ind, lev)
    amap._eval_keys = np.concatenate(eval_order)
    return amap


def _merge(store: tuple, add: tuple) -> tuple:
    """The evaluated-point store (keys, E, valid, noise, shade), sorted by key, with new
    points added."""
    o = np.argsort(np.concatenate([store[0], add[0]]), kind="stable")
    return tuple(np.concatenate([a, b])[o] for a, b in zip(store, add))


def _reply(r):
    E = np.asarray(r[0], np.float64)
    v = np.asarray(r[1], bool)
    nz = np.asarray(r[2], np.float64) if len(r) > 2 else np.zeros(len(E))
    sh = np.asarray(r[3], np.float64) if len(r) > 3 else np.zeros(len(E))
    cost = np.asarray(r[4], np.float64) if len(r) > 4 else np.ones(len(E))
    return E, v, np.nan_to_num(nz), sh, cost


def cut_edges(keys: _Keys, D: int, leaf_level, leaf_ijk, vk, vvalid):
    """Unique leaf edges (u valid, v invalid) as vertex index pairs."""
    s_leaf = 2 ** (D - np.asarray(leaf_level, np.int64))
    corners = leaf_ijk[:, None, :] + s_leaf[:, None, None] * _C8[None]
    cj, _ = _find(vk, keys(corners))
    v = np.asarray(vvalid, bool)[cj]
    mixed = v.any(axis=1) & ~v.all(axis=1)
    cj, v = cj[mixed], v[mixed]
    pairs = []
    for a in range(8):
        for b in range(8):
            if a < b and np.abs(_C8[a] - _C8[b]).sum() == 1:
                m = v[:, a] != v[:, b]
                u = np.where(v[m, a], cj[m, a], cj[m, b])
                w = np.where(v[m, a], cj[m, b], cj[m, a])
                pairs.append(np.stack([u, w], axis=1))
    if not pairs:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pr = np.unique(np.concatenate(pairs), axis=0)
    return pr[:, 0], pr[:, 1]


#: Smallest surface fraction used in the ghost extrapolation E_u + (E_w - E_u) / t.
_T_MIN = 1.0


def finalize(keys: _Keys, D: int, leaf_level, leaf_ijk, vk, vE, vvalid, cut=None) -> np.ndarray:
    """Final vertex values: ghost values inside geometry, then hanging vertices constrained."""
    E = np.array(vE, np.float64)
    valid = np.asarray(vvalid, bool)
    s_leaf = 2 ** (D - np.asarray(leaf_level, np.int64))
    corners = leaf_ijk[:, None, :] + s_leaf[:, None, None] * _C8[None]
    cj, hit = _find(vk, keys(corners))
    if not hit.all():
        raise RainError("internal error: a leaf corner was never evaluated")
    # Finest incident leaf size per vertex: the spacing its ghost neighbours are taken at.
    smin = np.full(len(vk), np.iinfo(np.int64).max)
    np.minimum.at(smin, cj.ravel(), np.repeat(s_leaf, 8))
    ijk = keys.unpack(vk)
    nmax = keys.n - 1
    E = _ghost_fill(keys, vk, ijk, E, valid, smin, nmax)
    if cut is not None:
        # Through the surface: the line from E_u at u to E_w at the wall, continued to v.
        ui, vi, t, Ew = cut
        t = np.clip(np.nan_to_num(t, nan=1.0), _T_MIN, 1.0)
        g = E[ui] + (Ew - E[ui]) / t
        acc = np.zeros(len(vk))
        cnt = np.zeros(len(vk))
        np.add.at(acc, vi, g)
        np.add.at(cnt, vi, 1.0)
        has = cnt > 0
        E[has] = np.maximum(acc[has] / cnt[has], 0.0)
    # Hanging vertices, coarsest leaves first.
    lk_sorted = []
    for L in range(D + 1):
        idx = np.nonzero(leaf_level == L)[0]
        k = keys(leaf_ijk[idx])
        o = np.argsort(k)
        lk_sorted.append((k[o], idx[o]))
    for L in range(D):
        lkeys, lidx = lk_sorted[L]
        if len(lkeys) == 0:
            continue
        s = 2 ** (D - L)
        r = ijk % s
        cand = np.nonzero((r != 0).any(axis=1))[0]  # not a vertex of the level-L grid
        if len(cand) == 0:
            continue
        base = ijk[cand] - r[cand]
        aligned = r[cand] == 0
        owner = np.full(len(cand), -1, np.int64)
        for off in _C8:
            use = ~(off[None, :].astype(bool) & ~aligned).any(axis=1)  # shift only aligned axes
            c = base - s * off[None, :]
            ok = use & (owner < 0) & (c >= 0).all(axis=1) & (c + s <= nmax).all(axis=1)
            if not ok.any():
                continue
            j, h = _find(lkeys, keys(c[ok]))
            sel = np.nonzero(ok)[0][h]
            owner[sel] = lidx[j[h]]
        m = owner >= 0
        if not m.any():
            continue
        vi = cand[m]
        lf = owner[m]
        t = (ijk[vi] - leaf_ijk[lf]) / float(s)
        w = np.ones((len(vi), 8))
        for a in range(3):
            ta = t[:, a][:, None]
            w *= np.where(_C8[None, :, a] == 1, ta, 1.0 - ta)
        E[vi] = (w * E[cj[lf]]).sum(axis=1)
    return E


def _ghost_fill(keys, vk, ijk, E, valid, smin, nmax, passes: int = 4) -> np.ndarray:
    """Invalid vertices: linear extrapolation 2 E(v+s) - E(v+2s) from valid axis neighbours at
    their finest leaf spacing s (constant E(v+s) where v+2s is not valid), averaged over the
    directions available; left-over ones take the mean of filled 26-neighbours, a few passes."""
    E = E.copy()
    bad = np.nonzero(~valid)[0]
    if len(bad) == 0:
        return E
    filled = valid.copy()
    s = smin[bad][:, None]
    acc = np.zeros(len(bad))
    cnt = np.zeros(len(bad))
    lin = np.zeros(len(bad), bool)
    for a in range(3):
        for sg in (-1, 1):
            e = np.zeros(3, np.int64)
            e[a] = sg
            n1 = ijk[bad] + s * e
            n2 = ijk[bad] + 2 * s * e
            j1, h1 = _lookup_valid(keys, vk, valid, n1, nmax)
            j2, h2 = _lookup_valid(keys, vk, valid, n2, nmax)
            both = h1 & h2
            val = np.where(both, 2 * E[j1] - E[j2], E[j1])
            # prefer linear extrapolations when any direction offers one
            acc += np.where(h1, val, 0.0)
            cnt += h1
            lin |= both
    got = cnt > 0
    E[bad[got]] = acc[got] / cnt[got]
    filled[bad[got]] = True
    offs = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                     if (i, j, k) != (0, 0, 0)], np.int64)
    for _ in range(passes):
        todo = np.nonzero(~filled)[0]
        if len(todo) == 0:
            break
        s = smin[todo][:, None]
        acc = np.zeros(len(todo))
        cnt = np.zeros(len(todo))
        for off in offs:
            j, h = _lookup_valid(keys, vk, filled, ijk[todo] + s * off, nmax)
            acc += np.where(h, E[j], 0.0)
            cnt += h
        got = cnt > 0
        E[todo[got]] = acc[got] / cnt[got]
        filled[todo[got]] = True
    E[~filled] = 0.0
    return np.maximum(E, 0.0)


def _lookup_valid(keys, vk, valid, ijk, nmax):
    inb = (ijk >= 0).all(axis=1) & (ijk <= nmax).all(axis=1)
    j, h = _find(vk, keys(np.clip(ijk, 0, nmax)))
    h = h & inb
    h &= valid[j]
    return j, h

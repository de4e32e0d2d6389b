"""The adaptive ambient-light map: an octree of trilinear cells refined only where E_h varies.

Structure. The region is tiled by root cells of size ``root``; each may be split into 8 down to
``max_level`` levels. Every vertex lives on the finest integer lattice (unit = root / 2^D), so a
vertex is one int64 key and shared by all the cells that touch it (adaptive_lattice). Leaves
tile the region.

Refinement (``refine_iter``, adaptive_refine) tests each cell at its 27 half-spacing points and
splits the cells whose error indicator exceeds the tolerance. Continuity (adaptive_finalize):
inside geometry a vertex gets a ghost value extrapolated from its valid neighbours, and a
vertex hanging on a face or edge of a coarser leaf takes that leaf's interpolated value, so the
interpolant is continuous across cell sizes (tested numerically).

Hard leaves. Next to a convex edge (a roof edge, a building corner) E depends on the angle
around the edge, not on the distance to it, so no trilinear cell that holds the edge is right
close to it, whatever its size: a point 2 cm from a wall 15 cm below the roof edge sees half
the sky on the wall's side, the lattice points around it see all of it. A leaf whose test
points straddle geometry (any of its 27 points inside), or whose indicator was still above the
tolerance when refinement stopped, is *hard*: it keeps its interpolant, and when an evaluator
is attached (``attach_exact``: direct casts in the add-on) queries in it are answered by the
evaluator instead. With ``split_cut=False`` such cut cells are not refined at all, since
refining them would only buy accuracy the exact answers already have.

Holes. A bake of the camera's near region refines only the root cells that meet it; the other
root cells of the box hold no leaf. A query in such a hole takes the exact evaluator's answer
when one is attached, else the open-sky value E_open(z) of the map's ``open_z``/``open_E``
profile (no drop of the shot falls there). ``covers`` tells the two apart.

The names of the lattice, refinement and finalize modules are re-exported here.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .adaptive_finalize import cut_edges, finalize  # noqa: F401
from .adaptive_lattice import (_C8, _CORNER27, _NEW27, _P27, _find, _Keys,  # noqa: F401
                               cell_indicator, check_size, plan)
from .errors import RainError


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
    #: (Z,) m and (Z,) lux: E_open at heights over the box, the value of the holes.
    open_z: np.ndarray | None = None
    open_E: np.ndarray | None = None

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
        self._roots = None
        self.exact = None

    def attach_exact(self, fn) -> None:
        """Answer queries in hard leaves with ``fn(points (N, 3)) -> E (N,)`` (lux), e.g. direct
        ray casts with the bake's directions; None detaches it."""
        self.exact = fn

    def hard(self, points) -> np.ndarray:
        """(N,) bool: which world points lie in a hard leaf or in a hole (outside the box:
        none)."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        if len(P) == 0 or not (self.leaf_hard.any() or self.has_holes):
            return np.zeros(len(P), bool)
        lo, hi = self.bounds
        inb = np.all((P >= lo) & (P <= hi), axis=1)
        grid = self._hard_grid()
        if grid is not None:
            c = np.clip(np.floor((P - self.origin) / self.unit).astype(np.int64), 0, self.nf - 1)
            return grid[c[:, 0], c[:, 1], c[:, 2]] & inb
        leaf, _ = self.locate(P)
        return np.where(leaf >= 0, self.leaf_hard[np.maximum(leaf, 0)], True) & inb

    def _hard_grid(self):
        """Hard (or hole) flags per finest cell (built once), or None when that grid is too
        large."""
        if self._dense_hard is None:
            nf = self.nf
            if float(np.prod(nf.astype(np.float64))) > DENSE_MAX_POINTS:
                self._dense_hard = False
            else:
                D = int(self.max_level)
                g = ~self._root_mask()
                for a in range(3):
                    g = np.repeat(g, 2 ** D, axis=a)
                for L in np.unique(self.leaf_level[self.leaf_hard]):
                    s = 2 ** (D - int(L))
                    c = self.leaf_ijk[self.leaf_hard & (self.leaf_level == L)]
                    off = np.stack(np.meshgrid(*[np.arange(s)] * 3, indexing="ij"), -1)
                    idx = (c[:, None, :] + off.reshape(1, -1, 3)).reshape(-1, 3)
                    g[idx[:, 0], idx[:, 1], idx[:, 2]] = True
                self._dense_hard = g
        return self._dense_hard if self._dense_hard is not False else None

    def _root_keys(self) -> np.ndarray:
        """Sorted flat indices (x slowest) of the root cells that hold leaves."""
        if self._roots is None:
            r = self.leaf_ijk // 2 ** int(self.max_level)
            d = self.dims
            self._roots = np.unique((r[:, 0] * d[1] + r[:, 1]) * d[2] + r[:, 2])
        return self._roots

    def _root_mask(self) -> np.ndarray:
        m = np.zeros(int(np.prod(self.dims)), bool)
        m[self._root_keys()] = True
        return m.reshape(tuple(int(v) for v in self.dims))

    @property
    def has_holes(self) -> bool:
        return len(self._root_keys()) < int(np.prod(self.dims))

    def covers(self, points) -> np.ndarray:
        """(N,) bool: which world points (clamped into the box) lie in a refined root cell,
        not in a hole."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        r = np.clip(np.floor((P - self.origin) / self.root).astype(np.int64), 0, self.dims - 1)
        d = self.dims
        return _find(self._root_keys(), (r[:, 0] * d[1] + r[:, 1]) * d[2] + r[:, 2])[1]

    def _hole_values(self, P: np.ndarray) -> np.ndarray:
        if self.open_z is None or len(self.open_z) == 0:
            return np.zeros(len(P))
        return np.interp(P[:, 2], self.open_z, self.open_E)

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
        """Leaf index of each world point (clamped into the region; -1 in a hole), and the point
        in fine units."""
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
        if np.any(leaf < 0) and self.covers(P[leaf < 0]).any():
            raise RainError("adaptive map is corrupt: its leaves do not tile the region")
        return leaf, f

    def _corner_index(self, leaf: np.ndarray) -> np.ndarray:
        s = 2 ** (int(self.max_level) - self.leaf_level[leaf])
        ijk = self.leaf_ijk[leaf][:, None, :] + s[:, None, None] * _C8[None]
        j, hit = _find(self.vkeys, self._keys(ijk))
        if not hit.all():
            raise RainError("adaptive map is corrupt: a leaf corner has no value")
        return j

    def outside(self, points) -> np.ndarray:
        """(N,) bool: which world points (N, 3) lie outside the map's region (beyond rounding)."""
        from .ambient_map import outside_box
        return outside_box(points, *self.bounds)

    def sample(self, points, exact: bool = True, return_outside: bool = False):
        """E (lux) at world points (N, 3): the interpolant, clamped to the region outside it
        (a point outside takes the value at the nearest point of the region), except in hard
        leaves when an ``exact`` evaluator is attached (and ``exact`` is True): there the
        evaluator's value. Each point's value depends only on the point itself. With
        ``return_outside``, (E, outside): outside (N,) bool says which points lay outside.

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
        E = self._evaluate(P, exact)
        return (E, self.outside(P)) if return_outside else E

    def _evaluate(self, P: np.ndarray, exact: bool) -> np.ndarray:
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
        out = np.empty(len(P))
        hole = leaf < 0
        if hole.any():
            out[hole] = self._hole_values(P[hole])
            leaf, f = leaf[~hole], f[~hole]
        j = self._corner_index(leaf)
        s = (2 ** (int(self.max_level) - self.leaf_level[leaf])).astype(np.float64)
        t = (f - self.leaf_ijk[leaf]) / s[:, None]
        w = np.ones((len(leaf), 8))
        for a in range(3):
            ta = t[:, a][:, None]
            w *= np.where(_C8[None, :, a] == 1, ta, 1.0 - ta)
        out[~hole] = (w * self.vE[j]).sum(axis=1)
        return out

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
        } | ({} if self.open_z is None else {"open_z": np.asarray(self.open_z, np.float64),
                                             "open_E": np.asarray(self.open_E, np.float64)})

    @classmethod
    def from_dict(cls, d) -> "AdaptiveMap":
        from .ambient_map import _plain
        from .map_check import check_fields
        check_fields(d, "adaptive")   # map_check.CorruptMap, saying why, when d is not a map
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
            open_z=np.array(d["open_z"], np.float64) if "open_z" in d else None,
            open_E=np.array(d["open_E"], np.float64) if "open_E" in d else None,
            info={k: _plain(v) for k, v in dict(d.get("info", {})).items()},
        )

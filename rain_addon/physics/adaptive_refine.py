"""Refinement of the adaptive map: a generator that asks for E at lattice points and returns
an AdaptiveMap (see adaptive_map for the structure).

A cell is tested by evaluating E at its 27 half-spacing points (19 new ones, shared with
neighbours): the error indicator is the largest difference between those values and the cell's
own trilinear prediction (or, for a cell cut by geometry, the residual of a linear fit to its
valid points). Cells above the indicator tolerance are split; the others keep their 8 children
as leaves, so no evaluation is ever wasted and every leaf is one level finer than the level
the indicator was measured at (a coarse-fine difference).

The protocol. ``refine_iter`` yields requests and receives replies:
PointRequest(points, screen) -> PointReply(E, valid, noise, cost), and (with the
``surface`` option, once, after refining) SurfaceRequest(outside, inside) ->
SurfaceReply(t, E). Its return value (StopIteration.value) is the map.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .adaptive_finalize import cut_edges, finalize
from .adaptive_lattice import (_C8, _P27, SIZE_ADVICE, _find, _Keys, cell_indicator,
                               check_root_points, plan)
from .errors import RainError

#: Indices (8, 8) into a cell's 27 test points of each child's corners (children and corners
#: in _C8 order): the 27 points are exactly the union of the children's corners.
_CHILD27 = ((_C8[:, None, :] + _C8[None, :, :]) @ np.array([9, 3, 1]))


@dataclasses.dataclass(frozen=True)
class PointRequest:
    """Evaluate E at these points (in full, or a cheap estimate when ``screen``)."""

    points: np.ndarray     # (N, 3) world m
    #: True: a cheap estimate (e.g. fewer directions) is enough; a level's test points are
    #: screened with it first when the ``screen`` option is on.
    screen: bool = False


@dataclasses.dataclass
class PointReply:
    """The answer to a PointRequest; missing arrays take their defaults (arrays after init)."""

    E: np.ndarray                    # (N,) lux
    valid: np.ndarray                # (N,) bool: False inside closed geometry
    noise: np.ndarray | None = None  # (N,) lux, standard errors of E (None or NaN: 0)
    cost: np.ndarray | None = None   # (N,) cost of each point, e.g. rays cast (None: 1)

    def __post_init__(self):
        self.E = np.asarray(self.E, np.float64)
        self.valid = np.asarray(self.valid, bool)
        n = len(self.E)
        self.noise = np.nan_to_num(np.zeros(n) if self.noise is None
                                   else np.asarray(self.noise, np.float64))
        self.cost = np.ones(n) if self.cost is None else np.asarray(self.cost, np.float64)


@dataclasses.dataclass(frozen=True)
class SurfaceRequest:
    """Locate the geometry's surface on leaf edges from a valid point to an invalid one."""

    outside: np.ndarray    # (S, 3) world m, the valid ends
    inside: np.ndarray     # (S, 3) world m, the invalid ends


@dataclasses.dataclass
class SurfaceReply:
    """The answer to a SurfaceRequest."""

    t: np.ndarray   # (S,) fraction of the way from outside to inside where the surface is (1: none)
    E: np.ndarray   # (S,) lux just outside the surface

    def __post_init__(self):
        self.t = np.asarray(self.t, np.float64)
        self.E = np.asarray(self.E, np.float64)


@dataclasses.dataclass(frozen=True)
class RefineOptions:
    """refine_iter's options (keywords)."""

    #: m: cells whose bottom is at or above it (the top of all geometry) are known exactly
    #: (E_open(z)) and never split.
    exact_above: float = np.inf
    #: Refuse (RainError) a root lattice, or a refinement, of more points than this.
    max_points: int = 2_000_000
    #: Stop splitting (worst indicator first) once the evaluations have cost this much (the
    #: replies' cost); None: no limit.
    budget: float | None = None
    #: After refining, ask where the surface is on the leaf edges that cross it (one
    #: SurfaceRequest): ghost values then extrapolate linearly through the surface value
    #: instead of from the outside points alone.
    surface: bool = False
    #: Each level's new test points are first asked for as a cheap screen; the indicator is
    #: measured on those, a cell that passes stays one leaf (its corners are already known),
    #: and only the test points of the cells that refine are then asked for in full. Without
    #: it every test point is a full evaluation and a passing cell's 8 children are the leaves.
    screen: bool = False
    #: Refine cells whose test points straddle geometry like any other (True), or leave them
    #: as hard leaves (False, for maps whose hard leaves are answered exactly).
    split_cut: bool = True
    #: A cut cell whose linear fit to its valid test points is within the tolerance makes hard
    #: leaves only of its children with a corner inside geometry (the 27 test points are the
    #: children's corners); False: all 8 children of a cut cell are hard.
    cut_children: bool = False
    #: (K, 3) int: the root cells (indices per axis) to refine, e.g. those meeting the camera's
    #: near region; None: every root cell of the box. The others are holes of the map.
    root_cells: np.ndarray | None = None
    #: Points evaluated before, on the same lattice (``PointStore.arrays()`` of an earlier
    #: refinement): they are not asked for again.
    known: tuple | None = None
    #: Return the evaluated points (PointStore) instead of building the map.
    raw: bool = False


class PointStore:
    """The evaluated lattice points, sorted by key, and their keys in evaluation order."""

    def __init__(self):
        self.keys = np.zeros(0, np.int64)
        self.E = np.zeros(0)        # lux
        self.valid = np.zeros(0, bool)
        self.noise = np.zeros(0)    # lux
        self.cost = np.zeros(0)
        self.order: list[np.ndarray] = []

    def __len__(self) -> int:
        return len(self.keys)

    def add(self, keys: np.ndarray, reply: PointReply) -> None:
        """Add the points of keys (none of them stored yet) with their reply."""
        o = np.argsort(np.concatenate([self.keys, keys]), kind="stable")
        for name, new in (("keys", keys), ("E", reply.E), ("valid", reply.valid),
                          ("noise", reply.noise), ("cost", reply.cost)):
            setattr(self, name, np.concatenate([getattr(self, name), new])[o])
        self.order.append(keys)

    def find(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices of keys in the store, and whether each is stored."""
        return _find(self.keys, keys)

    def values(self, j: np.ndarray) -> tuple[np.ndarray, ...]:
        """E, valid and noise at store indices j."""
        return self.E[j], self.valid[j], self.noise[j]

    def arrays(self) -> tuple[np.ndarray, ...]:
        """(keys, E, valid, noise, cost), sorted by key: RefineOptions.known of a later run."""
        return self.keys, self.E, self.valid, self.noise, self.cost


class _Leaves:
    """The leaves chosen so far: level, min corner (finest units) and hard flag of each, and
    the indicator (lux) of the cell whose test made it (0: known exactly, never tested)."""

    def __init__(self):
        self.level: list[np.ndarray] = []
        self.ijk: list[np.ndarray] = []
        self.hard: list[np.ndarray] = []
        self.ind: list[np.ndarray] = []

    def add(self, level: int, ijk: np.ndarray, hard: np.ndarray | None = None,
            ind: np.ndarray | None = None) -> None:
        self.level.append(np.full(len(ijk), level))
        self.ijk.append(ijk)
        self.hard.append(np.zeros(len(ijk), bool) if hard is None else hard)
        self.ind.append(np.zeros(len(ijk)) if ind is None else ind)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.level:
            return np.zeros(0, np.int64), np.zeros((0, 3), np.int64), np.zeros(0, bool)
        return (np.concatenate(self.level), np.concatenate(self.ijk),
                np.concatenate(self.hard))


def refine_iter(lo, hi, root: float, min_cell: float, tol: float, **options):
    """Generator building an AdaptiveMap over the box [lo, hi] (m) with root cells of at most
    ``root`` and finest cells of at most ``min_cell`` (m): yields PointRequest (and, with the
    ``surface`` option, one SurfaceRequest), receives PointReply (SurfaceReply); returns the
    map. ``tol`` (lux): cells whose indicator exceeds it are split. ``options``: the fields
    of RefineOptions."""
    return _Refinement(lo, hi, root, min_cell, tol, RefineOptions(**options)).run()


class _Refinement:
    """One refinement: the lattice, the evaluated points, the leaves so far and the cost."""

    def __init__(self, lo, hi, root, min_cell, tol, opts: RefineOptions):
        self.args = (lo, hi, root, min_cell)
        self.tol = tol
        self.opts = opts

    def run(self):
        """The generator: plans the lattice (errors surface at the first next()), then refines
        level by level."""
        lo, hi, root, min_cell = self.args
        self.dims, self.rvec, self.D, self.origin = plan(lo, hi, root, min_cell)
        self.keys = _Keys(self.dims * 2 ** self.D)
        self.unit = self.rvec / 2 ** self.D
        self.budget = np.inf if self.opts.budget is None else float(self.opts.budget)
        self.spent = 0.0
        self.last_cost = 1.0  # mean cost of a point at the latest level
        self.store = PointStore()
        self.leaves = _Leaves()
        active = yield from self._root_level()
        for L in range(self.D):
            if len(active) == 0:
                break
            active = yield from self._level(L, active)
        if self.D == 0 and len(active):
            self.leaves.add(0, active)
        leaves = self.leaves.arrays()
        cut = (yield from self._surface(leaves)) if self.opts.surface else None
        return self.store if self.opts.raw else self._build(leaves, cut)

    def _world(self, ijk: np.ndarray) -> np.ndarray:
        return self.origin + ijk * self.unit

    def _ask(self, ks: np.ndarray, screen: bool = False):
        """The reply for the points of keys ks: the known ones from RefineOptions.known, the
        others asked for (one PointRequest, or none when all are known)."""
        kn = self.opts.known
        hit = np.zeros(len(ks), bool)
        if kn is not None and len(kn[0]):
            j, hit = _find(kn[0], ks)
        if hit.all() and len(ks):
            reply = PointReply(*(a[j] for a in kn[1:]))
        else:
            reply = yield PointRequest(self._world(self.keys.unpack(ks[~hit])), screen)
            if not isinstance(reply, PointReply):
                raise TypeError(f"refine_iter expects a PointReply, got {type(reply).__name__}")
            if hit.any():
                parts = (reply.E, reply.valid, reply.noise, reply.cost)
                full = [np.empty(len(ks), a.dtype) for a in parts]
                for f, a, k in zip(full, parts, kn[1:]):
                    f[~hit], f[hit] = a, k[j[hit]]
                reply = PointReply(*full)
        self.spent += reply.cost.sum()
        return reply

    def _evaluate(self, ks: np.ndarray, level: bool = True):
        """Full values for the points of keys ks, added to the store; ``level``: they are a
        level's test points (their mean cost prices the next splits)."""
        reply = yield from self._ask(ks)
        if level:
            self.last_cost = max(float(reply.cost.mean()), 1e-9)
        self.store.add(ks, reply)

    def _root_level(self):
        """Evaluate the root lattice of the root cells; returns them (min corners)."""
        s0 = 2 ** self.D
        cells = self.opts.root_cells
        if cells is None:
            check_root_points(float(np.prod(self.dims + 1)), self.opts.max_points)
            g = np.stack(np.meshgrid(*[np.arange(n) for n in self.dims], indexing="ij"), -1)
            cells = g.reshape(-1, 3)
        cells = np.asarray(cells, np.int64).reshape(-1, 3) * s0
        ks = np.unique(self.keys((cells[:, None, :] + s0 * _C8[None]).reshape(-1, 3)))
        check_root_points(len(ks), self.opts.max_points)
        yield from self._evaluate(ks, level=False)
        return cells

    def _level(self, L: int, active: np.ndarray):
        """Test the cells of level L (min corners ``active``), record the leaves they make and
        return the cells of level L + 1 to test."""
        s = 2 ** (self.D - L)
        zexact = (self.opts.exact_above - self.origin[2]) / self.unit[2]
        above = active[:, 2] >= zexact
        if above.any():
            self.leaves.add(L, active[above])
            active = active[~above]
            if len(active) == 0:
                return active
        pk = self.keys(active[:, None, :] + (s // 2) * _P27[None])
        E27, v27, n27 = yield from self._test_values(pk)
        ind = cell_indicator(E27, v27, n27)
        cut27 = ~v27.all(axis=1)
        # What the children could not resolve, (C, 8): the cell's indicator above the
        # tolerance, or geometry cutting the cell (or, with cut_children, the child itself).
        cut8 = (~v27[:, _CHILD27].all(axis=2) if self.opts.cut_children
                else np.repeat(cut27[:, None], 8, axis=1))
        hard = (ind > self.tol)[:, None] | cut8
        split = self._split(L, ind, cut27)
        if self.opts.screen and split.any():
            # Full precision for the test points of the refined cells (their children's
            # corners); the screened values of the others are dropped.
            need = np.unique(pk[split])
            _, known = self.store.find(need)
            if (~known).any():
                yield from self._evaluate(need[~known])
        return self._add_leaves(L, active, split, hard, ind)

    def _test_values(self, pk: np.ndarray):
        """E, valid and noise (C, 27) at the cells' test points (keys pk): the new ones
        evaluated in full, or screened (cheap values, not stored) with the screen option."""
        uk = np.unique(pk)
        _, known = self.store.find(uk)
        new = uk[~known]
        if len(self.store) + len(new) > self.opts.max_points:
            raise RainError(f"the adaptive map would need more than {self.opts.max_points:,} "
                            f"points: {SIZE_ADVICE}")
        scr = None
        if len(new) and self.opts.screen:
            # Screen the new test points cheaply first: only the cells that refine need them
            # at full precision (they become vertices); an accepted cell stays one leaf.
            scr = yield from self._ask(new, screen=True)
        elif len(new):
            yield from self._evaluate(new)
        j, hit = self.store.find(pk)
        vals = self.store.values(j)
        if scr is None:
            return vals
        i2, _ = _find(new, pk)
        return tuple(np.where(hit, a, b[i2]) for a, b in
                     zip(vals, (scr.E, scr.valid, scr.noise)))

    def _split(self, L, ind, cut27) -> np.ndarray:
        """Which cells of level L to split (indicators ind, cut cells cut27), within the budget
        (worst indicator first)."""
        o = self.opts
        split = ind > self.tol
        if not o.split_cut:
            split &= ~cut27
        if L + 1 >= self.D and not o.screen:
            split[:] = False
        if split.any() and np.isfinite(self.budget):
            # A split cell's 8 children test 125 - 27 = 98 new points, ~60 with shared faces.
            room = max(0, int((self.budget - self.spent) / (60 * self.last_cost)))
            cand = np.nonzero(split)[0]
            if len(cand) > room:
                keep = cand[np.argsort(-ind[cand], kind="stable")[:room]]
                split[:] = False
                split[keep] = True
        return split

    def _add_leaves(self, L, active, split, hard, ind) -> np.ndarray:
        """Record the leaves level L's cells make and return the cells to test next.

        Screened: an accepted cell is one leaf (its corners are known); at the finest level the
        refined cells' children are leaves. Otherwise an accepted cell's 8 children are."""
        h = 2 ** (self.D - L) // 2
        children = (active[:, None, :] + h * _C8[None]).reshape(-1, 8, 3)
        acc = ~split
        if not self.opts.screen:
            if acc.any():
                self.leaves.add(L + 1, children[acc].reshape(-1, 3), hard[acc].reshape(-1),
                                np.repeat(ind[acc], 8))
            return children[split].reshape(-1, 3)
        if acc.any():
            self.leaves.add(L, active[acc], hard[acc].any(axis=1), ind[acc])
        if L + 1 < self.D:
            return children[split].reshape(-1, 3)
        if split.any():
            self.leaves.add(L + 1, children[split].reshape(-1, 3), hard[split].reshape(-1),
                            np.repeat(ind[split], 8))
        return np.zeros((0, 3), np.int64)

    def _surface(self, leaves):
        """Where the surface is on the leaf edges from a valid vertex to an invalid one:
        (ui, vi, t, E_w) for finalize, or None when no edge is cut."""
        ui, vi = cut_edges(self.keys, self.D, leaves[0], leaves[1], self.store.keys,
                           self.store.valid)
        if not len(ui):
            return None
        U = self._world(self.keys.unpack(self.store.keys[ui]))
        V = self._world(self.keys.unpack(self.store.keys[vi]))
        reply = yield SurfaceRequest(outside=U, inside=V)
        if not isinstance(reply, SurfaceReply):
            raise TypeError(f"refine_iter expects a SurfaceReply, got {type(reply).__name__}")
        return ui, vi, reply.t, reply.E

    def _build(self, leaves, cut):
        from .adaptive_map import AdaptiveMap
        leaf_level, leaf_ijk, hard = leaves
        st = self.store
        vE = finalize(self.keys, self.D, leaf_level, leaf_ijk, st.keys, st.E, st.valid, cut)
        amap = AdaptiveMap(origin=self.origin, root=self.rvec, dims=self.dims,
                           max_level=self.D, leaf_level=leaf_level, leaf_ijk=leaf_ijk,
                           vkeys=st.keys, vE=vE, vvalid=st.valid, leaf_hard=hard)
        amap.info = {"points": int(len(st)), "cost": float(self.spent),
                     "leaves": int(len(leaf_level)), "max_level": int(self.D),
                     "root_cell": float(self.rvec.max()), "min_cell": float(self.unit.max())}
        # Diagnostics (not stored): per leaf, the indicator (lux) of the test that made it.
        amap._leaf_indicator = np.concatenate(self.leaves.ind) if self.leaves.ind else np.zeros(0)
        amap._eval_keys = np.concatenate(st.order)
        return amap

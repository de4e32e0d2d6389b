"""Finer visibility nodes inside the lattice cells a shadow's edge cuts (pure numpy).

A cell of the visibility lattice (light_shadow.LightShadow) whose eight corners disagree is
tested like a cell of the adaptive ambient map: its 19 other half-spacing points (the 27 of
its 2 x 2 x 2 children, less the corners) are computed and compared with the corners'
trilinear interpolant there. Where every one lies within SMOOTH_TOL of it (a penumbra wider
than the cell) the drop takes that interpolant (the caller's, SELF), a sub-cell's drop the
trilinear value of its child. Otherwise (a shadow's
edge narrower than the cell: a lamp post, an eave, a small light's penumbra) the drop's child
cell is taken in turn: corners all 1 (or all 0) answer at once, the others are tested again, down to
REFINE_LEVELS halvings, where the finest cell's trilinear value is the answer. So the error
stays within about SMOOTH_TOL wherever the shadow varies smoothly at the finest cell's size,
and a hard edge is blurred over at most spacing / 2**REFINE_LEVELS.

Each cut cell a drop meets gets a slot: its (2^D + 1)^3 finest-lattice nodes (D =
REFINE_LEVELS; world-fixed points, each value the light's visible fraction there,
light_shadow.exact), computed the first time a drop (or the set-up) needs them and kept, and
the verdicts of its sub-cells, kept as a table of its finest cells that says which verdict
(level and kind) answers there once it is known: a drop whose verdict is known takes one
look-up, not a walk down the levels. A drop's answer depends only on its position, whatever
was computed before, in any process.
"""

from __future__ import annotations

import numpy as np

from .adaptive_lattice import _C8, _P27, _trilinear27
from .adaptive_lattice import _CORNER27 as _CORNERS   # the eight corners among the 27

#: Halvings of a cut lattice cell: its finest cells are spacing / 2**REFINE_LEVELS wide.
REFINE_LEVELS = 4
#: A cut cell is interpolated when its 19 test points lie this close to its corners'
#: interpolant (visible fraction: a fraction of the light's unoccluded illuminance). About
#: the shadow rays' own error in a penumbra (128 points on the light): a tighter test refines
#: on that noise (bench_lights --spacing compares).
SMOOTH_TOL = 0.02
#: Verdicts on sub-cells met by drops: SPLIT (descend to the drop's child), CHILD (answer
#: the child's trilinear value), SELF (a lattice cell that is smooth as it is: the caller
#: blends its corners), or the value all eight corners agree on (0 or 1: corners that agree on
#: another value, a light partly hidden from the whole cell, are tested like any other).
SPLIT, CHILD, SELF, UNKNOWN = 2, 3, 4, -1
#: A light's slots are dropped (and made again as drops need them) past this many: about
#: 14 KB each (float16 node values: 1/2048 of the light, far below the lattice's error; one
#: byte per finest cell for the table of verdicts).
MAX_SLOTS = 4096

_D = REFINE_LEVELS
_N = (1 << _D) + 1                               # nodes per axis in a slot
_CHILD = np.array([[(o + c) @ np.array([9, 3, 1]) for c in _C8] for o in _C8])
_STRIDE = np.array([_N * _N, _N, 1])
_CORNER_FLAT = _C8 @ _STRIDE                      # the corners' offsets, in unit steps
#: Each level's sub-cell size (finest units) and sub-cells per axis.
_SIZE = 1 << (_D - np.arange(_D))
_BITS = 18          # per axis for cell keys; node keys take _BITS + _D (63 bits in all)
_CELLS = 1 << (3 * _D)                           # finest cells per slot
#: A finest cell's entry in the table: level * _LEVEL + verdict (0, 1, CHILD, SELF), or -1.
_LEVEL = 8


def _cell_keys(i0: np.ndarray) -> np.ndarray:
    k = i0 + (1 << (_BITS - 1))
    return (k[:, 0] << (2 * _BITS)) | (k[:, 1] << _BITS) | k[:, 2]


def _node_keys(ijk: np.ndarray) -> np.ndarray:
    """Keys of finest-lattice nodes (world-fixed integer coordinates)."""
    k = ijk + (1 << (_BITS + _D - 1))
    b = _BITS + _D
    return (k[:, 0] << (2 * b)) | (k[:, 1] << b) | k[:, 2]


def fits(i_lo, i_hi) -> bool:
    """Whether lattice cells i_lo..i_hi (indices) can be keyed."""
    lim = (1 << (_BITS - 1)) - 2
    return bool(np.all(np.asarray(i_lo) > -lim) and np.all(np.asarray(i_hi) < lim))


class Refinement:
    """The slots of one light's cut cells (see the module docstring)."""

    def __init__(self):
        self.keys = np.zeros(0, np.int64)         # sorted cell keys
        self.slot_of = np.zeros(0, np.int64)      # the slot of each key
        self.nodes = np.zeros((0, _N ** 3), np.float16)   # NaN: not known yet
        self.table = np.zeros((0, _CELLS), np.int8)   # the answering verdict per finest cell
        self.used = 0

    def __len__(self) -> int:
        return self.used

    def answer(self, g: np.ndarray, i0: np.ndarray, corners: np.ndarray, compute):
        """The visible fraction (n,) at drops with lattice coordinates g (n, 3) in cut cells
        i0 (n, 3) with corner values corners (8, n) (light_shadow's order);
        ``compute(cells i0 (m, 3), local ijk (m, 3)) -> (m,)`` gives new nodes' values.
        Verdicts already known answer by the same arithmetic as the descent: the same bits.
        Returns (values, whole): ``whole`` (n,) bool marks drops of cells whose own blend is
        the answer (SELF; their values NaN, for the caller's blend)."""
        slot = self._slots(i0, corners)
        lf = (g - i0) * float(1 << _D)            # in finest units within the cell: [0, 2^D)
        out = np.full(len(g), np.nan)
        # Level by level over the drops still SPLIT (floor(lf / size) by shifts: lf >= 0,
        # sizes powers of 2); the first verdict that is not SPLIT answers.
        li = np.minimum(lf.astype(np.int64), (1 << _D) - 1)
        level, vt = self._levels(slot, li)
        const = (vt == 0.0) | (vt == 1.0)
        out[const] = vt[const]
        kid = np.nonzero(vt == CHILD)[0]
        if len(kid):                   # the sub-cell's corner: li with its low bits cleared
            size = _SIZE[level[kid]][:, None]
            out[kid] = self._child_value(slot[kid], lf[kid], li[kid] & -size, size)
        whole = vt == SELF
        rest = np.nonzero(np.isnan(out) & ~whole)[0]
        if len(rest):
            out[rest] = self._descend(slot[rest], lf[rest], i0[rest], compute)
            whole[rest] = np.isnan(out[rest])
        return out, whole

    def _levels(self, slot, li):
        """(level, verdict) (n,) each: the first level whose sub-cell at the finest-unit
        position li (n, 3) in each drop's slot is not SPLIT (its entry in the table; UNKNOWN
        where that sub-cell is not judged yet)."""
        c = 1 << _D
        code = self.table.reshape(-1).take(slot * _CELLS + (li[:, 0] * c + li[:, 1]) * c
                                           + li[:, 2]).astype(np.int64)
        known = code >= 0
        return np.where(known, code // _LEVEL, 0), np.where(known, code % _LEVEL, UNKNOWN)

    def _slots(self, i0, corners) -> np.ndarray:
        """Each drop's slot, making slots (the eight corners filled in) for new cells."""
        keys = _cell_keys(i0)
        j = np.minimum(np.searchsorted(self.keys, keys), max(len(self.keys) - 1, 0))
        hit = (self.keys[j] == keys) if len(self.keys) else np.zeros(len(keys), bool)
        if not hit.all():
            new, first = np.unique(keys[~hit], return_index=True)
            idx = np.nonzero(~hit)[0][first]
            slots = np.arange(self.used, self.used + len(new))
            self._grow(self.used + len(new))
            self.used += len(new)
            corner_local = _C8 @ _STRIDE * (1 << _D)
            self.nodes[slots[:, None], corner_local[None, :]] = corners[:, idx].T
            pos = np.searchsorted(self.keys, new)
            self.keys = np.insert(self.keys, pos, new)
            self.slot_of = np.insert(self.slot_of, pos, slots)
            j = np.searchsorted(self.keys, keys)
        return self.slot_of[j]

    def _grow(self, n: int) -> None:
        if n > len(self.nodes):
            m = max(n, len(self.nodes) * 3 // 2, 64)
            for name, fill in (("nodes", np.nan), ("table", -1)):
                old = getattr(self, name)
                new = np.full((m, old.shape[1]), fill, old.dtype)
                new[:len(old)] = old
                setattr(self, name, new)

    def _values(self, slot, local, i0, compute) -> np.ndarray:
        """Node values at (slot, local (m, 3)), computing the unknown ones once."""
        flat = slot * _N ** 3 + local @ _STRIDE
        nodes = self.nodes.reshape(-1)
        v = nodes[flat]
        miss = np.isnan(v)
        if miss.any():
            self._from_neighbours(flat, local, i0, v)
            miss = np.isnan(v)
        if miss.any():
            m = np.nonzero(miss)[0]
            world = i0[m] * (_N - 1) + local[m]   # one node shared by cells: computed once
            _, first, inv = np.unique(_node_keys(world), return_index=True,
                                      return_inverse=True)
            new = np.asarray(compute(i0[m[first]], local[m[first]]), np.float32)
            nodes[flat[m]] = new[inv.reshape(-1)]
            v = nodes[flat]
        return v.astype(np.float64)

    def _from_neighbours(self, flat, local, i0, v) -> None:
        """Fill v (and the slots) where a missing node on a cell's face is known in the
        slot of the cell across that face (the same world point: the same value)."""
        nodes = self.nodes.reshape(-1)
        for ax in range(3):
            sel = np.nonzero(np.isnan(v) & ((local[:, ax] == 0) | (local[:, ax] == _N - 1)))[0]
            if not len(sel):
                continue
            step = np.where(local[sel, ax] == 0, -1, 1)
            cell, loc = i0[sel].copy(), local[sel].copy()
            cell[:, ax] += step
            loc[:, ax] -= step * (_N - 1)
            keys = _cell_keys(cell)
            j = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
            found = np.nonzero(self.keys[j] == keys)[0]
            if len(found):
                got = nodes[self.slot_of[j[found]] * _N ** 3 + loc[found] @ _STRIDE]
                v[sel[found]] = got
                nodes[flat[sel[found]]] = got

    def _child_value(self, slot, lf, base, s) -> np.ndarray:
        """The trilinear value in each drop's child of the sub-cells at ``base`` of size s
        (m, 1)."""
        f = (lf - base) / s * 2.0
        o = np.minimum(f.astype(np.int64), 1)
        half = s // 2
        kid = base + o * half
        k = slot * _N ** 3 + (kid[:, 0] * _N + kid[:, 1]) * _N + kid[:, 2]
        flat = _CORNER_FLAT[:, None] * half[:, 0] + k                  # (8, m)
        # (f - o is in [0, 1] already: lf in [0, 2^D], base <= lf, o = 1 where f reaches 2)
        return lerp8(f - o, self.nodes.reshape(-1).take(flat).astype(np.float64))

    def _descend(self, slot, lf, i0, compute) -> np.ndarray:
        n = len(lf)
        out = np.empty(n)
        active = np.arange(n)
        for level in range(_D):
            if not len(active):
                break
            s = 1 << (_D - level)                 # the sub-cell's size, finest units
            last = level == _D - 1
            sl = slot[active]
            q = np.minimum(np.floor(lf[active] / s).astype(np.int64), (1 << level) - 1)
            base = q * s
            local = (base[:, None, :] + _P27[None, :, :] * (s // 2)).reshape(-1, 3)
            V = self._values(np.repeat(sl, 27), local, np.repeat(i0[active], 27, axis=0),
                             compute).reshape(len(active), 27)
            agree = _agreed(V[:, _CORNERS].min(axis=1), V[:, _CORNERS].max(axis=1))
            smooth = np.abs(V - _trilinear27(V[:, _CORNERS])).max(axis=1) <= SMOOTH_TOL
            verdict = np.where(agree, V[:, 0], np.where(
                smooth, SELF if level == 0 else CHILD, np.where(last, CHILD, SPLIT)))
            self._record(sl, level, q, verdict)
            out[active[agree]] = V[agree, 0]
            if level == 0:                        # smooth as it is: the caller blends it
                whole = smooth & ~agree
                out[active[whole]] = np.nan
                keep = ~whole
                active, V, sl, q, base, agree, smooth = (
                    active[keep], V[keep], sl[keep], q[keep], base[keep], agree[keep],
                    smooth[keep])
            f = (lf[active] - base) / s * 2.0
            o = np.minimum(f.astype(np.int64), 1)
            corners = np.take_along_axis(V, _CHILD[o @ np.array([4, 2, 1])], axis=1)
            lo, hi = corners.min(axis=1), corners.max(axis=1)
            done = ~agree & (smooth | last)
            out[active[done]] = _blend(f[done], o[done], corners[done])
            split = ~agree & ~done
            kid_agree = split & _agreed(lo, hi)   # the child's verdict: its corners' value
            if kid_agree.any():
                self._record(sl[kid_agree], level + 1, 2 * q[kid_agree] + o[kid_agree],
                             lo[kid_agree])
                out[active[kid_agree]] = lo[kid_agree]
            active = active[split & ~kid_agree]
        return out

    def _record(self, slot, level: int, q, verdict) -> None:
        """Verdicts on the level's sub-cells at integer positions q (m, 3) of their slots: in
        the table, those that answer (a SPLIT one is the deeper verdicts under it), as first
        given (a sub-cell's verdict depends only on its nodes: the same whenever made)."""
        s, c = 1 << (_D - level), 1 << _D
        first = slot * _CELLS + (q * s) @ np.array([c * c, c, 1])
        table = self.table.reshape(-1)
        end = np.flatnonzero((verdict != SPLIT) & (table.take(first) < 0))
        if len(end):
            a = np.arange(s)
            block = ((a[:, None, None] * c + a[None, :, None]) * c + a[None, None, :]).ravel()
            code = (level * _LEVEL + verdict[end]).astype(np.int8)
            table[first[end][:, None] + block[None, :]] = code[:, None]


def _agreed(lo, hi) -> np.ndarray:
    """Values whose least and greatest (n,) are both 1 or both 0."""
    return (lo == hi) & ((lo == 0.0) | (lo == 1.0))


def _blend(f, o, corners) -> np.ndarray:
    """Trilinear value (n,) of corners (n, 8) in the child octant o at the cell's
    half-coordinates f (n, 3)."""
    return lerp8(np.clip(f - o, 0.0, 1.0), np.ascontiguousarray(corners.T))


def lerp8(t: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Trilinear value (n,) at fractions t (n, 3) of corner values c (8, n), corner j =
    4a + 2b + c (x slowest): lerps along z, then y, then x."""
    tz = t[:, 2]
    z = c[0::2] + tz * (c[1::2] - c[0::2])            # (4, n): (a, b)
    y = z[0::2] + t[:, 1] * (z[1::2] - z[0::2])       # (2, n): a
    return y[0] + t[:, 0] * (y[1] - y[0])

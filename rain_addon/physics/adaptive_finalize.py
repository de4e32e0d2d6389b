"""The adaptive map's final vertex values, once refinement has chosen the leaves.

Continuity. Inside geometry a vertex is invalid; it gets a ghost value extrapolated linearly
from its valid neighbours (or, where the surface was located on a cut leaf edge, through the
value just outside the surface), so a cell cut by a wall interpolates the outside field
instead of dropping corners. A vertex that lies on a face or edge of a coarser leaf
("hanging") takes that leaf's interpolated value, resolved from the coarsest level up:
trilinear interpolation of a cell restricted to a face is bilinear and fixed by the face's
corners, so both sides of every face agree and the interpolant is continuous across cell sizes.
"""

from __future__ import annotations

import numpy as np

from .adaptive_lattice import _C8, _find, _Keys
from .errors import RainError

#: Smallest surface fraction used in the ghost extrapolation E_u + (E_w - E_u) / t.
_T_MIN = 1.0


def _leaf_corners(keys: _Keys, D: int, leaf_level, leaf_ijk, vk):
    """Vertex index (K, 8) of every leaf corner, whether each was found, and the leaf sizes
    (K,) in finest units."""
    s_leaf = 2 ** (D - np.asarray(leaf_level, np.int64))
    corners = leaf_ijk[:, None, :] + s_leaf[:, None, None] * _C8[None]
    cj, hit = _find(vk, keys(corners))
    return cj, hit, s_leaf


def cut_edges(keys: _Keys, D: int, leaf_level, leaf_ijk, vk, vvalid):
    """Unique leaf edges (u valid, v invalid) as vertex index pairs."""
    cj, _, _ = _leaf_corners(keys, D, leaf_level, leaf_ijk, vk)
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


def finalize(keys: _Keys, D: int, leaf_level, leaf_ijk, vk, vE, vvalid, cut=None) -> np.ndarray:
    """Final vertex values: ghost values inside geometry, then hanging vertices constrained.

    ``cut``: (ui, vi, t, E_w) from the surface search on the cut edges (see cut_edges), or None.
    """
    E = np.array(vE, np.float64)
    valid = np.asarray(vvalid, bool)
    cj, hit, s_leaf = _leaf_corners(keys, D, leaf_level, leaf_ijk, vk)
    if not hit.all():
        raise RainError("internal error: a leaf corner was never evaluated")
    # Finest incident leaf size per vertex: the spacing its ghost neighbours are taken at.
    smin = np.full(len(vk), np.iinfo(np.int64).max)
    np.minimum.at(smin, cj.ravel(), np.repeat(s_leaf, 8))
    ijk = keys.unpack(vk)
    nmax = keys.n - 1
    E = _ghost_fill(keys, vk, ijk, E, valid, smin, nmax)
    if cut is not None:
        _through_surface(E, cut)
    _constrain_hanging(keys, D, leaf_level, leaf_ijk, ijk, E, cj, nmax)
    return E


def _through_surface(E: np.ndarray, cut) -> None:
    """Ghost values of the inner ends of cut edges, in place: the line from E_u at u to E_w at
    the wall, continued to v (averaged over a vertex's cut edges, at least 0)."""
    ui, vi, t, Ew = cut
    t = np.clip(np.nan_to_num(t, nan=1.0), _T_MIN, 1.0)
    g = E[ui] + (Ew - E[ui]) / t
    acc = np.zeros(len(E))
    cnt = np.zeros(len(E))
    np.add.at(acc, vi, g)
    np.add.at(cnt, vi, 1.0)
    has = cnt > 0
    E[has] = np.maximum(acc[has] / cnt[has], 0.0)


def _constrain_hanging(keys, D, leaf_level, leaf_ijk, ijk, E, cj, nmax) -> None:
    """Hanging vertices take the interpolated value of the coarser leaf they lie on, in place,
    coarsest leaves first."""
    for L in range(D):
        idx = np.nonzero(leaf_level == L)[0]
        k = keys(leaf_ijk[idx])
        o = np.argsort(k)
        lkeys, lidx = k[o], idx[o]
        if len(lkeys) == 0:
            continue
        s = 2 ** (D - L)
        r = ijk % s
        cand = np.nonzero((r != 0).any(axis=1))[0]  # not a vertex of the level-L grid
        if len(cand) == 0:
            continue
        owner = _owner_leaf(keys, lkeys, lidx, ijk[cand] - r[cand], r[cand] == 0, s, nmax)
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


def _owner_leaf(keys, lkeys, lidx, base, aligned, s, nmax) -> np.ndarray:
    """The level's leaf (size s, sorted keys lkeys of leaves lidx) that holds each vertex on
    the face or edge it lies on (base: the vertex rounded down to the level's grid; aligned:
    the axes it is on that grid), or -1."""
    owner = np.full(len(base), -1, np.int64)
    for off in _C8:
        use = ~(off[None, :].astype(bool) & ~aligned).any(axis=1)  # shift only aligned axes
        c = base - s * off[None, :]
        ok = use & (owner < 0) & (c >= 0).all(axis=1) & (c + s <= nmax).all(axis=1)
        if not ok.any():
            continue
        j, h = _find(lkeys, keys(c[ok]))
        sel = np.nonzero(ok)[0][h]
        owner[sel] = lidx[j[h]]
    return owner


#: The 26 neighbour offsets of a vertex.
_OFFS26 = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                    if (i, j, k) != (0, 0, 0)], np.int64)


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
    for a in range(3):
        for sg in (-1, 1):
            e = np.zeros(3, np.int64)
            e[a] = sg
            j1, h1 = _lookup_valid(keys, vk, valid, ijk[bad] + s * e, nmax)
            j2, h2 = _lookup_valid(keys, vk, valid, ijk[bad] + 2 * s * e, nmax)
            val = np.where(h1 & h2, 2 * E[j1] - E[j2], E[j1])
            acc += np.where(h1, val, 0.0)
            cnt += h1
    got = cnt > 0
    E[bad[got]] = acc[got] / cnt[got]
    filled[bad[got]] = True
    for _ in range(passes):
        if not _fill_from_neighbours(keys, vk, ijk, E, filled, smin, nmax):
            break
    E[~filled] = 0.0
    return np.maximum(E, 0.0)


def _fill_from_neighbours(keys, vk, ijk, E, filled, smin, nmax) -> bool:
    """One pass, in place: unfilled vertices with filled 26-neighbours (at their finest leaf
    spacing) take their mean. False when nothing was left to fill."""
    todo = np.nonzero(~filled)[0]
    if len(todo) == 0:
        return False
    s = smin[todo][:, None]
    acc = np.zeros(len(todo))
    cnt = np.zeros(len(todo))
    for off in _OFFS26:
        j, h = _lookup_valid(keys, vk, filled, ijk[todo] + s * off, nmax)
        acc += np.where(h, E[j], 0.0)
        cnt += h
    got = cnt > 0
    E[todo[got]] = acc[got] / cnt[got]
    filled[todo[got]] = True
    return True


def _lookup_valid(keys, vk, valid, ijk, nmax):
    inb = (ijk >= 0).all(axis=1) & (ijk <= nmax).all(axis=1)
    j, h = _find(vk, keys(np.clip(ijk, 0, nmax)))
    h = h & inb
    h &= valid[j]
    return j, h

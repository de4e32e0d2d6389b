"""The ambient-light map: E_h (lux) on a regular 3D lattice, and its interpolation.

Lattice points inside closed geometry are marked invalid when baked: interpolation drops them
and renormalises the trilinear weights over the valid corners, so a drop just outside a wall
is not darkened by a corner buried in the wall.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .errors import RainError


def lattice_shape(lo, hi, spacing: float) -> tuple[int, int, int]:
    """Points per axis covering [lo, hi] at the given spacing (at least 2 per axis)."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise RainError("map bounds must be finite")
    if not np.all(hi > lo):
        raise RainError(f"map bounds are empty: min {tuple(lo)} must be below max {tuple(hi)}")
    if not (np.isfinite(spacing) and spacing > 0):
        raise RainError(f"lattice spacing must be a positive length, got {spacing}")
    n = np.ceil((hi - lo) / spacing - 1e-9) + 1
    # exact Python ints (a huge box must read as a huge count, not wrap around in int64)
    return tuple(max(int(v), 2) for v in n)


def outside_box(points, lo, hi) -> np.ndarray:
    """(N,) bool: which points (N, 3) lie outside the box [lo, hi] by more than float rounding
    (1e-9 of the box's size and distance from the origin)."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    tol = 1e-9 * max(1.0, float(np.max(np.abs(lo))), float(np.max(np.abs(hi))))
    return np.any((P < lo - tol) | (P > hi + tol), axis=1)


def lattice_points(origin, spacing, shape) -> np.ndarray:
    """(nx*ny*nz, 3) world points, x slowest, z fastest (C order of an (nx, ny, nz) array)."""
    axes = [origin[i] + spacing[i] * np.arange(shape[i]) for i in range(3)]
    g = np.meshgrid(*axes, indexing="ij")
    return np.stack([a.ravel() for a in g], axis=-1)


@dataclasses.dataclass
class AmbientMap:
    """E_h on a lattice: ``E[ix, iy, iz]`` at ``origin + spacing * (ix, iy, iz)``."""

    origin: np.ndarray            # (3,) m
    spacing: np.ndarray           # (3,) m
    E: np.ndarray                 # (nx, ny, nz) lux
    valid: np.ndarray             # (nx, ny, nz) bool; False inside closed geometry
    info: dict = dataclasses.field(default_factory=dict)  # bake time, error estimate, hashes
    #: (nx, ny, nz, 3) bool or None: links[i, j, k, a] is True when the segment from the point to
    #: its +a neighbour crosses no geometry. Interpolation then uses only the corners connected
    #: to the query's nearest valid corner through open cell edges, so light does not leak
    #: through a roof or wall lying between lattice points.
    links: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.E.shape)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.origin, self.origin + self.spacing * (np.array(self.shape) - 1)

    def points(self) -> np.ndarray:
        return lattice_points(self.origin, self.spacing, self.shape)

    def outside(self, points) -> np.ndarray:
        """(N,) bool: which world points (N, 3) lie outside the map's box (beyond rounding)."""
        return outside_box(points, *self.bounds)

    def sample(self, points, return_outside: bool = False):
        """Trilinear E (lux) at world points (N, 3), clamped to the lattice outside it: a point
        outside the box takes the value at the nearest point of the box. With
        ``return_outside``, (E, outside): outside (N,) bool says which points lay outside."""
        E = self._interpolate(points)
        return (E, self.outside(points)) if return_outside else E

    def _interpolate(self, points) -> np.ndarray:
        """Trilinear E (lux) at world points (N, 3), clamped to the lattice outside it.

        Invalid corners get weight zero and the rest are renormalised; where all eight corners
        are invalid the point is inside geometry and gets 0.

        Points whose cell has eight valid corners (and, with ``links``, twelve open edges) take
        a separable trilinear path (z, then y, then x: the same value to float rounding, since
        the weights sum to one); only the others go through the renormalised, connectivity-
        masked interpolation.
        """
        P = np.asarray(points, np.float64).reshape(-1, 3)
        shape = np.array(self.shape)
        # (3, N) rows: per-axis arithmetic on contiguous arrays.
        f = np.empty((3, len(P)))
        origin = np.asarray(self.origin, np.float64)
        spacing = np.asarray(self.spacing, np.float64)
        for a in range(3):
            np.subtract(P[:, a], origin[a], out=f[a])
            f[a] /= spacing[a]
            np.clip(f[a], 0.0, shape[a] - 1, out=f[a])
        i0 = np.floor(f).astype(np.int64)
        for a in range(3):
            np.minimum(i0[a], shape[a] - 2, out=i0[a])
        f -= i0                                   # t, the position in the cell
        sy, sz = int(shape[1] * shape[2]), int(shape[2])
        base = i0[0] * sy
        base += i0[1] * sz
        base += i0[2]
        Ef = np.ascontiguousarray(self.E, np.float64).ravel()
        simple = self._simple_cells()
        if simple is None:
            return _trilinear(Ef, base, f, sy, sz)
        ok = np.take(simple, base)
        out = np.empty(len(P))
        s = np.nonzero(ok)[0]
        if len(s) == len(P):
            return _trilinear(Ef, base, f, sy, sz)
        out[s] = _trilinear(Ef, base[s], f[:, s], sy, sz)
        h = np.nonzero(~ok)[0]
        if len(h):
            out[h] = self._sample_masked(Ef, base[h], f[:, h].T, sy, sz)
        return out

    def _simple_cells(self) -> np.ndarray | None:
        """Flat (nx*ny*nz,) bool: the cell whose low corner is this point has eight valid
        corners and (with links) twelve open edges; None when every cell is such a cell."""
        V = np.asarray(self.valid, bool)
        all_valid = bool(V.all())
        if all_valid and (self.links is None or bool(np.all(self.links))):
            return None
        nx, ny, nz = self.shape
        ok = np.zeros((nx, ny, nz), bool)
        core = ok[:-1, :-1, :-1]
        core[...] = True
        if not all_valid:
            for dx, dy, dz in _CORNERS:
                core &= V[dx:nx - 1 + dx, dy:ny - 1 + dy, dz:nz - 1 + dz]
        if self.links is not None:
            Lk = np.asarray(self.links, bool)
            for a, _b, axis in _EDGES:
                dx, dy, dz = _CORNERS[a]
                core &= Lk[dx:nx - 1 + dx, dy:ny - 1 + dy, dz:nz - 1 + dz, axis]
        return ok.ravel()

    def _sample_masked(self, Ef, base, t, sy, sz) -> np.ndarray:
        """Renormalised trilinear interpolation over the valid (and, with links, connected)
        corners of each point's cell: base (N,) flat low corner, t (N, 3) in-cell position."""
        Vf = np.asarray(self.valid, bool).ravel()
        idx = np.empty((len(base), 8), np.int64)
        w = np.empty((len(base), 8))
        for c, (dx, dy, dz) in enumerate(_CORNERS):
            idx[:, c] = base + dx * sy + dy * sz + dz
            w[:, c] = ((t[:, 0] if dx else 1.0 - t[:, 0]) * (t[:, 1] if dy else 1.0 - t[:, 1])
                       * (t[:, 2] if dz else 1.0 - t[:, 2]))
        w *= Vf[idx]
        if self.links is not None:
            w *= self._connected(idx, w)
        num = (w * Ef[idx]).sum(axis=1)
        den = w.sum(axis=1)
        return np.divide(num, den, out=np.zeros_like(num), where=den > 1e-12)

    def _connected(self, idx: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(N, 8) mask of the cell corners reachable from each query's heaviest valid corner
        through the cell's unobstructed edges (the cube graph has diameter 3): the cell's
        12 open-edge bits index a table of _reach_table's propagation."""
        Lf = self.links.reshape(-1, 3)
        code = np.zeros(len(w), np.int64)
        for e, (a, _b, axis) in enumerate(_EDGES):
            code |= Lf[idx[:, a], axis].astype(np.int64) << e
        bits = _reach_table()[np.argmax(w, axis=1), code]
        return ((bits[:, None] >> np.arange(8, dtype=np.uint8)) & 1).astype(bool)

    # Storage as plain arrays (an ID-property group inside the .blend)
    def to_dict(self) -> dict:
        return {
            "kind": "uniform",
            "origin": np.asarray(self.origin, np.float64),
            "spacing": np.asarray(self.spacing, np.float64),
            "shape": np.asarray(self.shape, np.int32),
            "E": np.ascontiguousarray(self.E, np.float32).ravel(),
            "valid": np.ascontiguousarray(self.valid, np.int32).ravel(),
            "info": dict(self.info),
            **({} if self.links is None else
               {"links": np.ascontiguousarray(self.links, np.int32).ravel()}),
        }

    @classmethod
    def from_dict(cls, d) -> "AmbientMap":
        """The map stored by to_dict; map_check.CorruptMap (a RainError saying why) when ``d``
        is not one (checked in bounded work before any array is converted)."""
        from .map_check import check_fields
        check_fields(d, "uniform")
        shape = tuple(int(v) for v in np.asarray(d["shape"]))
        return cls(
            origin=np.array(d["origin"], dtype=np.float64),
            spacing=np.array(d["spacing"], dtype=np.float64),
            E=np.array(d["E"], dtype=np.float64).reshape(shape),
            valid=np.array(d["valid"]).astype(bool).reshape(shape),
            info={k: _plain(v) for k, v in dict(d.get("info", {})).items()},
            links=(np.array(d["links"]).astype(bool).reshape(shape + (3,))
                   if "links" in d else None),
        )


#: Cell corners (dx, dy, dz) and the 12 cell edges (corner a, corner b = a + axis, axis).
_CORNERS = [(dx, dy, dz) for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]
_EDGES = [(a, _CORNERS.index(tuple(c + (i == ax) for i, c in enumerate(_CORNERS[a]))), ax)
          for a in range(8) for ax in range(3) if _CORNERS[a][ax] == 0]


_REACH: list = []


def _reach_table() -> np.ndarray:
    """(8, 4096) uint8: bit c set when corner c is reached from start corner s with the
    open-edge mask m (bit e: edge _EDGES[e] open), by three passes over the 12 edges, each
    spreading reach along open edges in order (the reference procedure, run once on every
    start and mask)."""
    if not _REACH:
        s = np.repeat(np.arange(8), 4096)
        m = np.tile(np.arange(4096), 8)
        reach = np.zeros((len(s), 8), bool)
        reach[np.arange(len(s)), s] = True
        ok = [((m >> e) & 1).astype(bool) for e in range(len(_EDGES))]
        for _ in range(3):
            for e, (a, b, _axis) in enumerate(_EDGES):
                r = (reach[:, a] | reach[:, b]) & ok[e]
                reach[:, a] |= r
                reach[:, b] |= r
        bits = (reach.astype(np.uint8) << np.arange(8, dtype=np.uint8)).sum(axis=1)
        _REACH.append(bits.astype(np.uint8).reshape(8, 4096))
    return _REACH[0]


def _trilinear(Ef: np.ndarray, base: np.ndarray, t: np.ndarray, sy: int, sz: int) -> np.ndarray:
    """Trilinear interpolation of the flat lattice Ef at cells with flat low corner ``base``
    (N,) and in-cell positions t (3, N), all eight corners valid: along z, then y, then x."""
    tx, ty, tz = t
    out = None
    for dx in (0, 1):
        ey = None
        for dy in (0, 1):
            i = base + (dx * sy + dy * sz)
            e0 = np.take(Ef, i)
            i += 1
            e1 = np.take(Ef, i)
            e1 -= e0
            e1 *= tz
            e1 += e0                     # E at (dx, dy, tz)
            if ey is None:
                ey = e1
            else:
                e1 -= ey
                e1 *= ty
                ey += e1                 # E at (dx, ty, tz)
        if out is None:
            out = ey
        else:
            ey -= out
            ey *= tx
            out += ey                    # E at (tx, ty, tz)
    return out


def _plain(v):
    if hasattr(v, "to_list"):
        return v.to_list()
    if hasattr(v, "to_dict"):
        return v.to_dict()
    return v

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
    n = np.ceil((hi - lo) / spacing - 1e-9).astype(np.int64) + 1
    return tuple(int(v) for v in np.maximum(n, 2))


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

    def sample(self, points) -> np.ndarray:
        """Trilinear E (lux) at world points (N, 3), clamped to the lattice outside it.

        Invalid corners get weight zero and the rest are renormalised; where all eight corners
        are invalid the point is inside geometry and gets 0.
        """
        P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        shape = np.array(self.shape)
        f = (P - self.origin) / self.spacing
        f = np.clip(f, 0.0, shape - 1)
        i0 = np.minimum(np.floor(f).astype(np.int64), shape - 2)
        t = f - i0
        Ef = self.E.ravel()
        Vf = self.valid.ravel()
        sy, sz = shape[1] * shape[2], shape[2]
        base = i0[:, 0] * sy + i0[:, 1] * sz + i0[:, 2]
        idx = np.empty((len(P), 8), np.int64)
        w = np.empty((len(P), 8))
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
        through the cell's unobstructed edges (the cube graph has diameter 3)."""
        Lf = self.links.reshape(-1, 3)
        reach = np.zeros(w.shape, bool)
        reach[np.arange(len(w)), np.argmax(w, axis=1)] = True
        open_edges = [(a, b, Lf[idx[:, a], axis]) for a, b, axis in _EDGES]
        for _ in range(3):
            for a, b, ok in open_edges:
                r = (reach[:, a] | reach[:, b]) & ok
                reach[:, a] |= r
                reach[:, b] |= r
        return reach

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


def _plain(v):
    if hasattr(v, "to_list"):
        return v.to_list()
    if hasattr(v, "to_dict"):
        return v.to_dict()
    return v

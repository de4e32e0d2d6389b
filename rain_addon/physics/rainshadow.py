"""The rain-shadow map: the highest occluder on each fall column, so no rain falls under roofs.

Pure numpy. A fall column is the line through a point along the fall direction d (a unit
vector with d_z < 0). Columns are named by where they cross the plane z = Z_REF: a point P lies
on the column q = P_xy - (d_xy / d_z) (P_z - Z_REF) (a shear; vertical columns without wind).
The map stores, on a square grid of q, the height of the first hit of a ray cast down the
column from above the scene: the highest occluder on the column. A drop at P exists only if
P_z is above that height: otherwise its upstream ray (against its velocity) hits geometry.

The grid is aligned to multiples of its spacing in a world-fixed frame, so a column's height
does not depend on the bounds a map was baked over: two bakes over different regions agree
wherever they overlap (frames rendered in any order or process see the same rain).
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: Height of a column with nothing on it.
NO_BLOCKER = -1.0e30
#: World z of the plane that names the columns.
Z_REF = 0.0
#: Finest grid spacing (m); coarser by powers of two when the region needs more than MAX_CELLS.
SPACING = 0.05
MAX_CELLS = 1 << 20
#: With wind, drops of different sizes fall at different slopes |v_xy / v_z|: one map per
#: class of slopes at most SLOPE_STEP wide (so a drop's column is off by at most SLOPE_STEP/2
#: metres per metre below its occluder), and at most MAX_CLASSES maps.
SLOPE_STEP = 0.05
MAX_CLASSES = 8


def column_coords(points, direction) -> np.ndarray:
    """(N, 2) column coordinates q of world points along the fall direction."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    d = np.asarray(direction, np.float64)
    slope = d[:2] / d[2]
    return P[:, :2] - slope[None, :] * (P[:, 2:3] - Z_REF)


def fall_direction(velocity) -> np.ndarray:
    """Unit fall direction of a velocity; straight down when it does not fall (v_z >= 0)."""
    v = np.asarray(velocity, np.float64)
    if not v[2] < -1e-9:
        return np.array([0.0, 0.0, -1.0])
    return v / np.linalg.norm(v)


def grid_for_bounds(lo, hi, direction, spacing: float = SPACING,
                    max_cells: int = MAX_CELLS) -> tuple[np.ndarray, float, tuple[int, int]]:
    """(origin (2,), spacing, shape) of a world-aligned grid covering the columns of the box
    [lo, hi]. The spacing doubles until the grid has at most max_cells cells."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    q = column_coords(corners, direction)
    qlo, qhi = q.min(axis=0), q.max(axis=0)
    h = float(spacing)
    while True:
        i0 = np.floor(qlo / h).astype(np.int64)
        i1 = np.ceil(qhi / h).astype(np.int64)
        shape = tuple(int(v) for v in (i1 - i0 + 1))
        if shape[0] * shape[1] <= max_cells:
            return i0 * h, h, shape
        h *= 2.0


def column_centres(origin, spacing: float, shape) -> np.ndarray:
    """(nx*ny, 2) column coordinates of the cell centres (x slowest)."""
    ax = [origin[i] + spacing * np.arange(shape[i]) for i in range(2)]
    g = np.meshgrid(*ax, indexing="ij")
    return np.stack([g[0].ravel(), g[1].ravel()], axis=1)


def column_rays(q, direction, z_top: float) -> np.ndarray:
    """(N, 3) starts, at height z_top, of rays cast down the columns q along the direction."""
    d = np.asarray(direction, np.float64)
    q = np.asarray(q, np.float64).reshape(-1, 2)
    xy = q + (d[:2] / d[2])[None, :] * (z_top - Z_REF)
    return np.concatenate([xy, np.full((len(q), 1), z_top)], axis=1)


@dataclasses.dataclass
class RainShadow:
    """Highest blocker height (world z) on each fall column of a grid."""

    origin: np.ndarray      # (2,) column coordinates of cell [0, 0] (its centre)
    spacing: float          # m
    heights: np.ndarray     # (nx, ny) world z (float32 when loaded), NO_BLOCKER when open
    direction: np.ndarray   # (3,) unit fall direction
    info: dict = dataclasses.field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.heights.shape)

    def blocker_height(self, points) -> np.ndarray:
        """Height of the highest blocker on each point's column (nearest cell); NO_BLOCKER
        outside the grid."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        d = self.direction
        nx, ny = self.shape
        inside = np.ones(len(P), bool)
        flat = np.zeros(len(P), np.int64)
        for axis, n in ((0, nx), (1, ny)):
            # Nearest cell of the column coordinate q = p - (d_xy / d_z) (z - Z_REF).
            q = P[:, 2] - Z_REF
            q *= -d[axis] / d[2]
            q += P[:, axis]
            q -= self.origin[axis]
            q *= 1.0 / self.spacing
            i = np.rint(q).astype(np.int64)
            inside &= (i >= 0) & (i < n)
            np.clip(i, 0, n - 1, out=i)
            flat = flat * n + i if axis else i
        return np.where(inside, np.take(self.heights.ravel(), flat), NO_BLOCKER)

    def is_open(self, points, bins=None) -> np.ndarray:
        """True where nothing is above the point on its fall column (rain can be there)."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        return P[:, 2] > self.blocker_height(P)

    def covers(self, lo, hi) -> bool:
        """Whether the grid holds every column of the box [lo, hi]."""
        o, h, shape = grid_for_bounds(lo, hi, self.direction, self.spacing, 1 << 62)
        i0 = np.rint((o - self.origin) / self.spacing)
        return bool(np.all(i0 >= 0) and np.all(i0 + np.array(shape) <= np.array(self.shape)))

    def to_dict(self) -> dict:
        return {"origin": np.asarray(self.origin, np.float64),
                "spacing": float(self.spacing),
                "shape": np.asarray(self.shape, np.int32),
                "heights": np.ascontiguousarray(self.heights, np.float32).ravel(),
                "direction": np.asarray(self.direction, np.float64),
                "info": dict(self.info)}

    @classmethod
    def from_dict(cls, d) -> "RainShadow":
        shape = tuple(int(v) for v in np.asarray(d["shape"]))
        info = {}
        for k, v in dict(d.get("info", {})).items():
            info[k] = v.to_list() if hasattr(v, "to_list") else v
        return cls(origin=np.array(d["origin"], np.float64), spacing=float(d["spacing"]),
                   heights=np.array(d["heights"], np.float32).reshape(shape),
                   direction=np.array(d["direction"], np.float64), info=info)


def direction_classes(velocities, step: float = SLOPE_STEP,
                      max_classes: int = MAX_CLASSES) -> tuple[np.ndarray, np.ndarray]:
    """Group fall velocities (B, 3) by shear slope: (K, 3) unit fall directions, one per
    class (the middle slope of the class), and the class (B,) of each velocity. Without wind
    every velocity is vertical and there is one class. Wind is one vector, so all slopes lie
    on one line and are classed by their length."""
    V = np.asarray(velocities, np.float64).reshape(-1, 3)
    falls = V[:, 2] < -1e-9
    slope = np.zeros((len(V), 2))
    slope[falls] = V[falls, :2] / -V[falls, 2:3]
    mag = np.linalg.norm(slope, axis=1)
    lo, hi = float(mag.min()), float(mag.max())
    k = int(np.clip(np.ceil((hi - lo) / step - 1e-9), 1, max_classes))
    edges = np.linspace(lo, hi, k + 1)
    cls = np.clip(np.searchsorted(edges, mag, side="right") - 1, 0, k - 1)
    used, cls = np.unique(cls, return_inverse=True)
    unit = slope[np.argmax(mag)] / hi if hi > 0 else np.zeros(2)
    mid = 0.5 * (edges[used] + edges[used + 1])
    d = np.concatenate([mid[:, None] * unit[None, :], -np.ones((len(used), 1))], axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True), cls.astype(np.int64)


@dataclasses.dataclass
class RainShadowSet:
    """One RainShadow per fall-direction class; each size bin uses its class's map."""

    maps: list
    bin_class: np.ndarray      # (B,) class of each size bin
    info: dict = dataclasses.field(default_factory=dict)

    @property
    def directions(self) -> np.ndarray:
        return np.array([m.direction for m in self.maps])

    def matches(self, directions, bin_class) -> bool:
        """Whether this set was baked for these classes (else it is stale)."""
        d = np.asarray(directions, np.float64)
        return (d.shape == self.directions.shape and np.allclose(d, self.directions, atol=1e-9)
                and np.array_equal(np.asarray(bin_class), self.bin_class))

    def is_open(self, points, bins=None) -> np.ndarray:
        """True where nothing is above each point on its own bin's fall column."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        if len(self.maps) == 1:
            return self.maps[0].is_open(P)
        if bins is None:
            raise ValueError("several fall directions: give each point's size bin")
        cls = self.bin_class[np.asarray(bins)]
        out = np.empty(len(P), bool)
        for k, m in enumerate(self.maps):
            sel = np.nonzero(cls == k)[0]
            if len(sel):
                out[sel] = m.is_open(P[sel])
        return out

    def covers(self, lo, hi) -> bool:
        return all(m.covers(lo, hi) for m in self.maps)

    def to_dict(self) -> dict:
        d = {f"map_{k}": m.to_dict() for k, m in enumerate(self.maps)}
        d.update(count=len(self.maps), bin_class=np.asarray(self.bin_class, np.int32),
                 info=dict(self.info))
        return d

    @classmethod
    def from_dict(cls, d) -> "RainShadowSet":
        info = {}
        for k, v in dict(d.get("info", {})).items():
            info[k] = v.to_list() if hasattr(v, "to_list") else v
        return cls(maps=[RainShadow.from_dict(d[f"map_{k}"]) for k in range(int(d["count"]))],
                   bin_class=np.array(d["bin_class"], np.int64), info=info)

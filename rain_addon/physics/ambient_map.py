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
        num = np.zeros(len(P))
        den = np.zeros(len(P))
        for dx in (0, 1):
            wx = t[:, 0] if dx else 1.0 - t[:, 0]
            for dy in (0, 1):
                wy = t[:, 1] if dy else 1.0 - t[:, 1]
                for dz in (0, 1):
                    wz = t[:, 2] if dz else 1.0 - t[:, 2]
                    idx = base + dx * sy + dy * sz + dz
                    w = wx * wy * wz * Vf[idx]
                    num += w * Ef[idx]
                    den += w
        out = np.divide(num, den, out=np.zeros_like(num), where=den > 1e-12)
        return out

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
        )


def _plain(v):
    if hasattr(v, "to_list"):
        return v.to_list()
    if hasattr(v, "to_dict"):
        return v.to_dict()
    return v

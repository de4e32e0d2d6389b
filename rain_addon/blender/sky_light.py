"""E_h at world points by direct sky ray casts with the scene's settings (no map)."""

from __future__ import annotations

import numpy as np

from ..physics.directions import overcast_directions
from ..physics.errors import RainError
from ..physics.illuminance import illuminance
from .geometry import Occluder, scene_triangles
from .settings import params_from_scene


def as_points(points) -> np.ndarray:
    """``points`` as a finite (N, 3) float64 array (one 3-vector is one point), else RainError."""
    try:
        P = np.asarray(points, np.float64)
    except (TypeError, ValueError):
        raise RainError(f"points must be numbers of shape (N, 3), got {type(points).__name__} "
                        "that is not one") from None
    if P.ndim == 1 and P.shape == (3,):
        P = P.reshape(1, 3)
    if P.ndim != 2 or P.shape[1] != 3:
        raise RainError(f"points must have shape (N, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise RainError("points must be finite (no NaN or infinity)")
    return P


def occluder(scene) -> Occluder:
    """A BVHTree occluder of the scene's evaluated, rendered geometry."""
    V, T = scene_triangles(scene)
    return Occluder(V, T)


def sky_illuminance(scene, points, directions=None, occ: Occluder | None = None) -> np.ndarray:
    """E_h (lux) at world points (N, 3) by direct ray casting with the scene's settings
    (``directions`` rays a point instead of Scene.rain.direction_count)."""
    import dataclasses
    p = params_from_scene(scene)
    if directions is not None:
        p = dataclasses.replace(p, direction_count=directions)
    P = as_points(points)
    occ = occ or occluder(scene)
    dirs = overcast_directions(int(p.direction_count), p.seed)
    blocked, _ = occ.visibility(P, dirs)
    E, _ = illuminance(P[:, 2], dirs, blocked, p)
    return E

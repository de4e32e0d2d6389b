"""E_h at world points by direct sky ray casts with the scene's settings (no map).

``sky_illuminance`` takes points in scene units (what the API is given); ``illuminance_at`` in
metres (what the rest of the add-on holds: blender/units.py).
"""

from __future__ import annotations

import numpy as np

from ..log import LOG
from ..physics.directions import overcast_directions
from ..physics.errors import RainError
from ..physics.illuminance import illuminance
from . import ground, units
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
    """E_h (lux) at world points (N, 3) in scene units, by direct ray casting with the scene's
    settings (``directions`` rays a point instead of Scene.rain.direction_count). With Ground
    Level on Auto the ground is detected now, from the geometry under the camera."""
    return illuminance_at(scene, units.to_m(scene, as_points(points)), directions, occ,
                          detect_ground=True)


def illuminance_at(scene, points_m, directions=None, occ: Occluder | None = None,
                   detect_ground: bool = False) -> np.ndarray:
    """E_h (lux) at world points (N, 3) in metres by direct ray casting, on the scene's Ground
    Level as set (what the world and the haze use), or with ``detect_ground`` on the ground
    detected now when Ground Level is on Auto (ground.params_on_ground)."""
    import dataclasses
    p = params_from_scene(scene)
    if directions is not None:
        p = dataclasses.replace(p, direction_count=directions)
    P = as_points(points_m)
    occ = occ or occluder(scene)
    if detect_ground:
        p, _ = ground.params_on_ground(scene, p, occ)
    dirs = overcast_directions(int(p.direction_count), p.seed)
    blocked, _ = occ.visibility(P, dirs)
    E, _ = illuminance(P[:, 2], dirs, blocked, p)
    return E


#: Per scene: (the map's identity, the direct evaluator) for drops outside the map's box.
_DIRECT: dict = {}
_WARNED: set = set()


def map_light(scene, amap, p):
    """``sample(points (N, 3) m) -> E (N,) lux`` from the map ``amap``, where points outside its
    box are cast directly (on the scene's geometry, with the settings ``p``), never given the
    value at the box's edge; a warning says so once per map."""
    def sample(P):
        E, out = amap.sample(P, return_outside=True)
        if out.any():
            E[out] = _direct(scene, amap, p)(np.asarray(P, np.float64).reshape(-1, 3)[out])
            key = (scene.as_pointer(), id(amap))
            if key not in _WARNED:
                _WARNED.add(key)
                LOG.warning(f"{int(out.sum()):,} of {len(E):,} drops lie outside the ambient "
                            "map's box: lit by direct sky rays (bake the map over the camera's "
                            "near region to avoid the cost)")
        return E
    return sample


def _direct(scene, amap, p):
    from .bake_adaptive import exact_evaluator
    key = (id(amap), str(amap.info.get("baked_at")), str(amap.info.get("bake_seconds")),
           p.digest())
    hit = _DIRECT.get(scene.as_pointer())
    if hit is None or hit[0] != key:
        dirs = overcast_directions(int(p.direction_count), p.seed)
        hit = (key, exact_evaluator(occluder(scene), dirs, p))
        _DIRECT[scene.as_pointer()] = hit
    return hit[1]

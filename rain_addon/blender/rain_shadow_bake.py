"""The rain-shadow maps of the streak layer: baked by column ray casts, stored in the scene.

One map per class of fall directions (with wind, small drops fall more slanted than large ones),
baked once (build_streaks, or when missing or stale) and saved in the scene as an ID property;
physics/rainshadow.py holds the grids and the culling.
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from ..log import LOG
from ..physics import drops as drops_mod
from ..physics.map_check import CorruptMap, check_shadow
from ..physics.rainshadow import (NO_BLOCKER, RainShadow, RainShadowSet, column_centres,
                                  column_rays, direction_classes, grid_for_bounds)
from . import camera as cam_mod
from . import keys
from .bake_common import near_box
from .geometry import Occluder, _worker_count, geometry_digest, scene_triangles
from .settings import params_from_scene

#: Per scene: (bake id, RainShadowSet) of the last loaded rain-shadow maps.
_SHADOW_CACHE: dict = {}
_BAKE_COUNT = itertools.count()


def _bake_tag(d) -> str:
    """The stored maps' bake id ('' when there is none to trust)."""
    info = d.get("info") if hasattr(d, "get") else None
    return str(info.get("bake_id", "")) if hasattr(info, "get") else ""


def clear_cache() -> None:
    _SHADOW_CACHE.clear()


def load_shadow(scene) -> RainShadowSet | None:
    """The scene's rain-shadow maps (kept in memory between frames until the next bake); None
    when there are none or the stored ones are corrupt (a warning says why; shadow_for bakes
    them again)."""
    d = scene.get(keys.RAINSHADOW)
    if d is None:
        return None
    hit = _SHADOW_CACHE.get(scene.as_pointer())
    tag = _bake_tag(d)
    if hit is not None and hit[0] == tag and tag:
        return hit[1]
    try:
        check_shadow(d)
    except CorruptMap as e:   # a cache of the geometry: never used, baked again when needed
        LOG.warning(f"the stored rain-shadow map is corrupt ({e.reason}): baked again")
        return None
    sh = RainShadowSet.from_dict(d)
    _SHADOW_CACHE[scene.as_pointer()] = (tag, sh)
    return sh


def shadow_classes(p) -> tuple[np.ndarray, np.ndarray]:
    """Fall directions the rain-shadow maps are baked along, and the class of each size bin."""
    return direction_classes(drops_mod.field_bins(p).velocity)


_JOB = None


def _cast_span(span) -> np.ndarray:
    """Local z of the first hit of rays [s, e) of the current job (NaN: no hit)."""
    from mathutils import Vector

    occ, starts, direction, dist = _JOB
    s, e = span
    d = Vector(direction)
    rc = occ.bvh.ray_cast
    out = np.full(e - s, np.nan)
    for i, o in enumerate(starts[s:e].tolist()):
        loc = rc(Vector(o), d, dist)[0]
        if loc is not None:
            out[i] = loc.z
    return out


def _cast_columns(occ: Occluder, starts: np.ndarray, direction, dist: float,
                  parallel: bool = False) -> np.ndarray:
    """Cast the column rays; with ``parallel``, in forked workers that inherit the tree when
    there are many (BVHTree cannot be pickled; geometry.py does the same for the sky rays).
    Never parallel from a frame handler: no fork in the middle of a render."""
    import multiprocessing


    global _JOB
    n = len(starts)
    workers = _worker_count(None, n) if parallel else 1
    chunk = 50_000
    spans = [(s, min(n, s + chunk)) for s in range(0, n, chunk)]
    _JOB = (occ, starts, np.asarray(direction, np.float64), float(dist))
    try:
        if workers <= 1 or len(spans) < 2:
            parts = [_cast_span(sp) for sp in spans]
        else:
            with multiprocessing.get_context("fork").Pool(min(workers, len(spans))) as pool:
                parts = pool.map(_cast_span, spans)
    finally:
        _JOB = None
    return np.concatenate(parts) if parts else np.zeros(0)


def _bake_one(occ: Occluder, direction, bounds, parallel: bool = False) -> RainShadow:
    """Cast one ray down each fall column of a grid over the columns of ``bounds``: the
    height of its first hit is the highest occluder on the column."""
    origin, h, shape = grid_for_bounds(bounds[0], bounds[1], direction)
    heights = np.full(shape, NO_BLOCKER)
    if occ.bvh is not None:
        q = column_centres(origin, h, shape)
        z_top = occ.hi[2] + 1.0
        starts = column_rays(q, direction, z_top)
        # Only columns that pass through the geometry's box can hit it.
        end = column_rays(q, direction, occ.lo[2] - 1.0)
        lo_xy, hi_xy = occ.lo[:2] - 1e-6, occ.hi[:2] + 1e-6
        cand = np.nonzero(np.all(np.maximum(starts[:, :2], end[:, :2]) >= lo_xy, axis=1)
                          & np.all(np.minimum(starts[:, :2], end[:, :2]) <= hi_xy, axis=1))[0]
        dist = (z_top - occ.lo[2] + 1.0) / -direction[2]
        hit = _cast_columns(occ, starts[cand] - occ.origin, direction, dist, parallel)
        flat = heights.ravel()
        flat[cand] = np.where(np.isnan(hit), NO_BLOCKER, hit + occ.origin[2])
        heights = flat.reshape(shape)
    return RainShadow(origin=origin, spacing=h, heights=heights, direction=np.asarray(direction))


def bake_shadow(scene, p, bounds, depsgraph=None, parallel: bool = False) -> RainShadowSet:
    """Bake one rain-shadow map per fall-direction class over the columns of ``bounds`` and
    store them in the scene (one direction without wind)."""
    directions, bin_class = shadow_classes(p)
    V, T = scene_triangles(scene, depsgraph)
    occ = Occluder(V, T)
    sh = RainShadowSet(maps=[_bake_one(occ, d, bounds, parallel) for d in directions],
                       bin_class=bin_class,
                       info={"geometry_digest": geometry_digest(V, T),
                             "bounds_min": [float(v) for v in bounds[0]],
                             "bounds_max": [float(v) for v in bounds[1]],
                             "bake_id": f"{time.time_ns()}-{next(_BAKE_COUNT)}"})
    scene[keys.RAINSHADOW] = sh.to_dict()
    _SHADOW_CACHE.pop(scene.as_pointer(), None)
    return sh


def shadow_for(scene, p, cam=None, depsgraph=None) -> RainShadowSet:
    """The stored rain-shadow maps, re-baked when the fall directions changed or the camera's
    near region leaves them (the grids are world-aligned, so a re-bake changes no column)."""
    sh = load_shadow(scene)
    fresh = sh is not None and sh.matches(*shadow_classes(p))
    if fresh and (cam is None or sh.covers(*near_box(cam, p))):
        return sh
    if cam is None:
        cam = cam_mod.camera_model(scene, depsgraph=depsgraph)
    lo, hi = near_box(cam, p)
    if fresh:
        lo = np.minimum(lo, sh.info.get("bounds_min", lo))
        hi = np.maximum(hi, sh.info.get("bounds_max", hi))
    return bake_shadow(scene, p, (lo, hi), depsgraph)


def shadow_status(scene) -> str:
    """'missing', 'fresh' or 'stale' (fall directions or geometry changed since the bake)."""
    sh = load_shadow(scene)
    if sh is None:
        return "missing"
    if not sh.matches(*shadow_classes(params_from_scene(scene))):
        return "stale"
    V, T = scene_triangles(scene)
    return "fresh" if sh.info.get("geometry_digest") == geometry_digest(V, T) else "stale"

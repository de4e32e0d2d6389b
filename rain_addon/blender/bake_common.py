"""What the uniform and the adaptive bake share: the region, the inside test, the time
estimate and the bake's info record."""

from __future__ import annotations

import dataclasses
import datetime
import os
import time

import numpy as np

from ..physics.errors import RainError
from ..physics.params import MAP_FIELDS, RainParams
from . import camera as cam_mod
from . import units
from .geometry import Occluder

#: Random points at which each bake checks its interpolation against direct ray casts.
CHECK_POINTS = 1024


def bake_bounds(scene, p: RainParams, bounds=None) -> tuple[np.ndarray, np.ndarray]:
    """The box (m) a bake covers: ``bounds`` (two 3-vectors in scene units) or the camera's
    near region."""
    if bounds is None:
        return near_region_bounds(scene, p)
    return units.to_m(scene, bounds[0]), units.to_m(scene, bounds[1])


def near_box(cam, p: RainParams, pad: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Box over one camera's near region: from its clip start (or half the far end) to where the
    largest drop covers one pixel (at most clip_end), padded by ``pad`` (m)."""
    far = float(min(cam.clip_end, cam.visible_distance(p.drop_max_diameter / 1000.0)))
    c = cam.corners(min(cam.clip_start, far * 0.5), far)
    return c.min(axis=0) - pad, c.max(axis=0) + pad


def near_region_bounds(scene, p: RainParams) -> tuple[np.ndarray, np.ndarray]:
    """Box over the camera's near region across the frame range, padded by
    Scene.rain.map_padding."""
    pad = units.to_m(scene, float(scene.rain.map_padding))
    boxes = [near_box(m, p, pad) for m in cam_mod.camera_models_over_frames(scene)]
    return (np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0))


#: Horizontal directions that confirm a point is inside closed geometry (horizontal: a floor
#: coplanar with the ground would make downward rays ambiguous).
_SIDE = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0],
                  [0.6, 0.8, 0.0], [-0.6, -0.8, 0.0]])
_DOWN = np.array([[0.0, 0.0, -1.0]])


def confirm_inside(occ: Occluder, P: np.ndarray, candidates: np.ndarray,
                   ground_level: float | None = None) -> np.ndarray:
    """Of the points whose sky rays call them inside (all blocked, most from behind), those
    that are buried: their horizontal rays are blocked, most from behind, too (inside a closed
    box), or, below ground_level, nothing faces them from below (under a single-sided ground
    plane, whose back face is all they see above). A point under a lone single-sided roof
    (normal up) also sees only back faces above, but has open sides: not inside."""
    out = np.asarray(candidates, bool).copy()
    idx = np.nonzero(out)[0]
    if len(idx) and occ.bvh is not None:
        Pi = np.asarray(P, np.float64)[idx]
        b, bk = occ.visibility(Pi, _SIDE)
        boxed = b.all(axis=1) & (bk.sum(axis=1) > 0.5 * len(_SIDE))
        underground = np.zeros(len(idx), bool)
        if ground_level is not None:
            low = Pi[:, 2] < ground_level
            if low.any():
                bd, bkd = occ.visibility(Pi[low], _DOWN)
                underground[low] = ~(bd & ~bkd)[:, 0]
        out[idx] = boxed | underground
    return out


#: Rays per second and core assumed when estimating a bake's time (bench/bench_map.py measures it).
RAYS_PER_SECOND_PER_CORE = 5e5


def cores() -> int:
    return os.cpu_count() or 1


def rays_per_second() -> float:
    """The casting speed the time estimates and limits assume, on all cores."""
    return RAYS_PER_SECOND_PER_CORE * cores()


def refuse_if_too_long(rays: float, max_minutes: float) -> float:
    """Seconds a bake casting ``rays`` would take; RainError if over ``max_minutes``."""
    seconds = rays / rays_per_second()
    if seconds > max_minutes * 60.0:
        raise RainError(f"the bake would cast about {rays:,.0f} rays, roughly {seconds / 60:.0f} "
                        f"min on this machine, more than the limit of {max_minutes:g} min: use a "
                        "larger lattice spacing, fewer directions or smaller bounds")
    return seconds


def check_time(occ: Occluder, P: np.ndarray, dirs: np.ndarray, max_minutes: float) -> float:
    """Estimate the bake's casting time from a sample of points; refuse if over the limit."""
    if occ.bvh is None or len(P) == 0:
        return 0.0
    sample = P[np.linspace(0, len(P) - 1, min(len(P), 512)).astype(np.int64)]
    frac = float(occ.candidate_distances(sample - occ.origin, dirs).astype(bool).mean())
    return refuse_if_too_long(frac * len(P) * len(dirs), max_minutes)


def bake_info(t0: float, p: RainParams, directions: int, rays: int, triangles: int,
              geometry_digest: str, lo, hi) -> dict:
    """The info record both bakes store with their map (the panel and map_status read it)."""
    return {
        "baked_at": datetime.datetime.now().isoformat(timespec="seconds"),
        "bake_seconds": time.perf_counter() - t0,
        "directions": int(directions),
        "rays_cast": int(rays),
        "triangles": int(triangles),
        "settings_digest": dataclasses.replace(p, direction_count=int(directions)).digest(
            MAP_FIELDS),
        "geometry_digest": geometry_digest,
        "bounds_min": [float(v) for v in lo],
        "bounds_max": [float(v) for v in hi],
    }

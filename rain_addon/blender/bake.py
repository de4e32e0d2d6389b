"""The ambient-light map bake: lattice over the near region, sky ray casts, storage in the .blend."""

from __future__ import annotations

import dataclasses
import datetime
import time

import numpy as np

from ..physics.ambient_map import AmbientMap, lattice_points, lattice_shape
from ..physics.directions import overcast_directions
from ..physics.errors import RainError
from ..physics.illuminance import illuminance
from ..physics.params import MAP_FIELDS, RainParams
from ..physics.sky import open_sky_illuminance
from . import camera as cam_mod
from .geometry import Occluder, geometry_digest, scene_triangles

MAP_KEY = "ambient_rain_map"
#: Random points at which each bake checks its interpolation against direct ray casts.
CHECK_POINTS = 1024
#: Bytes of working memory a bake may use per lattice point and ray (flags and weights).
_BYTES_PER_RAY = 24


def near_region_bounds(scene, p: RainParams) -> tuple[np.ndarray, np.ndarray]:
    """Box over the camera's near region (clip_start to where the largest drop covers one pixel)
    across the frame range, padded by Scene.rain.map_padding."""
    models = cam_mod.camera_models_over_frames(scene)
    pts = []
    for m in models:
        far = float(min(m.clip_end, m.visible_distance(p.drop_max_diameter / 1000.0)))
        near = min(m.clip_start, far * 0.5)
        pts.append(m.corners(near, far))
    pts = np.concatenate(pts)
    pad = float(scene.rain.map_padding)
    return pts.min(axis=0) - pad, pts.max(axis=0) + pad


def bake_iter(scene, p: RainParams, bounds=None, spacing=None, directions=None):
    """Generator: yields (fraction done, message) while baking; returns the AmbientMap.

    Nothing is stored here (see store_map), so closing the generator early leaves the scene's
    previous map untouched.
    """
    t0 = time.perf_counter()
    spacing = float(p.lattice_spacing if spacing is None else spacing)
    M = int(p.direction_count if directions is None else directions)
    if M < 1:
        raise RainError("direction count must be at least 1")
    lo, hi = near_region_bounds(scene, p) if bounds is None else (np.asarray(bounds[0], float),
                                                                   np.asarray(bounds[1], float))
    shape = lattice_shape(lo, hi, spacing)
    n = int(np.prod(shape))
    if n > p.max_lattice_points:
        raise RainError(f"the map would have {n:,} lattice points ({shape[0]}x{shape[1]}x"
                        f"{shape[2]}), more than the limit of {p.max_lattice_points:,}: use a "
                        "larger lattice spacing or smaller bounds")
    V, T = scene_triangles(scene)
    occ = Occluder(V, T)
    dirs = overcast_directions(M, p.seed)
    origin = np.asarray(lo, np.float64)
    sp = np.full(3, spacing)
    P = lattice_points(origin, sp, shape)
    check_time(occ, P, dirs, p.max_bake_minutes)
    E = np.empty(n)
    err = np.empty(n)
    valid = np.ones(n, bool)
    open_E = open_sky_illuminance(P[:, 2], p)
    yield 0.0, f"baking {n:,} points x {M} directions"
    for s, e, blocked, back in occ.visibility_chunks(P, dirs):
        E[s:e], err[s:e] = illuminance(P[s:e, 2], dirs, blocked, p, open_E[s:e])
        # Inside closed geometry: every ray blocked, most of them by back faces.
        inside = blocked.all(axis=1) & (back.sum(axis=1) > 0.5 * M)
        valid[s:e] = ~inside
        yield e / n * 0.95, f"{e:,}/{n:,} points"
    # ... and sideways: a point under a lone single-sided roof is not inside.
    valid = ~confirm_inside(occ, P, ~valid, p.ground_level)
    # Which lattice edges cross geometry (3 short segments a point): interpolation does not
    # carry light through a roof or wall lying between two lattice points.
    cut, _ = occ.visibility(P, np.eye(3), max_dist=spacing)
    amap = AmbientMap(origin=origin, spacing=sp, E=E.reshape(shape), valid=valid.reshape(shape),
                      links=~cut.reshape(shape + (3,)))
    # Check the interpolation at random points against direct casts: a measured error.
    rng = np.random.default_rng([p.seed, 7])
    Q = lo + rng.random((CHECK_POINTS, 3)) * (np.asarray(hi) - lo)
    bq, backq = occ.visibility(Q, dirs)
    Eq, _ = illuminance(Q[:, 2], dirs, bq, p)
    Ei = amap.sample(Q)
    ok = ~confirm_inside(occ, Q, bq.all(axis=1) & (backq.sum(axis=1) > 0.5 * M),
                         p.ground_level)
    Es = max(p.sky_illuminance, 1e-12)
    interp_rms = float(np.sqrt(np.mean(((Ei - Eq)[ok] / Es) ** 2))) if ok.any() else 0.0
    qmc_rms = float(np.sqrt(np.nanmean((err[valid] / Es) ** 2))) if valid.any() else 0.0
    amap.info = {
        "baked_at": datetime.datetime.now().isoformat(timespec="seconds"),
        "bake_seconds": time.perf_counter() - t0,
        "points": n,
        "directions": M,
        "rays_cast": occ.rays_cast,
        "triangles": occ.n_triangles,
        "error_sampling_rms": qmc_rms,
        "error_interp_rms": interp_rms,
        "error_rms": float(np.hypot(qmc_rms, interp_rms)),
        "settings_digest": dataclasses.replace(p, lattice_spacing=spacing,
                                               direction_count=M).digest(MAP_FIELDS),
        "geometry_digest": geometry_digest(V, T),
        "bounds_min": [float(v) for v in lo],
        "bounds_max": [float(v) for v in hi],
    }
    yield 1.0, "done"
    return amap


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


#: Rays per second and core assumed when estimating a bake's time (measured: ~0.7-1.1 M/s).
RAYS_PER_SECOND_PER_CORE = 5e5


def check_time(occ: Occluder, P: np.ndarray, dirs: np.ndarray, max_minutes: float) -> float:
    """Estimate the bake's casting time from a sample of points; refuse if over the limit."""
    if occ.bvh is None or len(P) == 0:
        return 0.0
    sample = P[np.linspace(0, len(P) - 1, min(len(P), 512)).astype(np.int64)]
    frac = float(occ.candidate_distances(sample - occ.origin, dirs).astype(bool).mean())
    rays = frac * len(P) * len(dirs)
    import os
    seconds = rays / (RAYS_PER_SECOND_PER_CORE * (os.cpu_count() or 1))
    if seconds > max_minutes * 60.0:
        raise RainError(f"the bake would cast about {rays:,.0f} rays, roughly {seconds / 60:.0f} "
                        f"min on this machine, more than the limit of {max_minutes:g} min: use a "
                        "larger lattice spacing, fewer directions or smaller bounds")
    return seconds


#: The last map read per scene, with the identity of the bake it came from: the streaks read
#: the map every frame, and an adaptive map builds its fast lookup lattice once per object.
_LOADED: dict = {}


def store_map(scene, amap: AmbientMap) -> None:
    """Write the map into the scene (saved with the .blend) in one assignment."""
    scene[MAP_KEY] = amap.to_dict()
    _LOADED.pop(scene.as_pointer(), None)


def _bake_identity(d) -> tuple:
    info = d.get("info", {})
    return tuple(str(info.get(k)) for k in ("kind", "baked_at", "bake_seconds", "rays_cast",
                                            "settings_digest", "geometry_digest")) + (
        str(d.get("kind")), len(d.get("vE", d.get("E", ()))))


def load_map(scene) -> AmbientMap | None:
    d = scene.get(MAP_KEY)
    if d is None:
        _LOADED.pop(scene.as_pointer(), None)
        return None
    ident = _bake_identity(d)
    hit = _LOADED.get(scene.as_pointer())
    if hit is not None and hit[0] == ident:
        return hit[1]
    if d.get("kind") == "adaptive":
        from . import settings
        from ..physics.adaptive_map import AdaptiveMap
        from .bake_adaptive import attach_scene_exact
        amap = AdaptiveMap.from_dict(d)
        try:
            attach_scene_exact(amap, scene, settings.params_from_scene(scene))
        except RainError:
            pass  # settings typed wrong: the panel says so; the interpolant still reads
    else:
        amap = AmbientMap.from_dict(d)
    _LOADED[scene.as_pointer()] = (ident, amap)
    return amap


def clear_map(scene) -> None:
    _LOADED.pop(scene.as_pointer(), None)
    if MAP_KEY in scene:
        del scene[MAP_KEY]

"""The uniform ambient-light map bake (the paper's lattice): sky ray casts at lattice points."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ..physics.ambient_map import AmbientMap, lattice_points, lattice_shape
from ..physics.directions import overcast_directions
from ..physics.errors import RainError
from ..physics.illuminance import illuminance
from ..physics.params import RainParams
from ..physics.sky import open_sky_illuminance
from . import ground
from .bake_common import CHECK_POINTS, bake_bounds, bake_info, check_time, confirm_inside
from .geometry import Occluder, geometry_digest, scene_triangles


def bake_iter(scene, p: RainParams, bounds=None):
    """Generator: yields (fraction done, message) while baking; returns the AmbientMap at
    p.lattice_spacing with p.direction_count rays a point.

    Nothing is stored here (map_store.store_map does that), so closing the generator early
    leaves the scene's previous map untouched.
    """
    t0 = time.perf_counter()
    spacing, M = float(p.lattice_spacing), int(p.direction_count)
    lo, hi = bake_bounds(scene, p, bounds)
    shape = lattice_shape(lo, hi, spacing)
    n = math.prod(shape)   # exact: np.prod wraps around in int64 for a huge box
    if n > p.max_lattice_points:
        raise RainError(f"the map would have {n:,} lattice points ({shape[0]}x{shape[1]}x"
                        f"{shape[2]}), more than the limit of {p.max_lattice_points:,}: use a "
                        "larger lattice spacing or smaller bounds")
    V, T = scene_triangles(scene)
    occ = Occluder(V, T)
    p, detected = ground.params_on_ground(scene, p, occ)
    dirs = overcast_directions(M, p.seed)
    origin = np.asarray(lo, np.float64)
    sp = np.full(3, spacing)
    P = lattice_points(origin, sp, shape)
    check_time(occ, P, dirs, p.max_bake_minutes)
    E, err, valid = np.empty(n), np.empty(n), np.ones(n, bool)
    open_E = open_sky_illuminance(P[:, 2], p)
    yield 0.0, f"baking {n:,} points x {M} directions"
    for s, e, blocked, back in occ.visibility_chunks(P, dirs):
        E[s:e], err[s:e] = illuminance(P[s:e, 2], dirs, blocked, p, open_E[s:e])
        # Inside closed geometry: every ray blocked, most of them by back faces.
        valid[s:e] = ~(blocked.all(axis=1) & (back.sum(axis=1) > 0.5 * M))
        yield e / n * 0.95, f"{e:,}/{n:,} points"
    # ... and sideways: a point under a lone single-sided roof is not inside.
    valid = ~confirm_inside(occ, P, ~valid, p.ground_level)
    # Which lattice edges cross geometry (3 short segments a point): interpolation does not
    # carry light through a roof or wall lying between two lattice points.
    cut, _ = occ.visibility(P, np.eye(3), max_dist=spacing)
    amap = AmbientMap(origin=origin, spacing=sp, E=E.reshape(shape), valid=valid.reshape(shape),
                      links=~cut.reshape(shape + (3,)))
    errors = error_estimate(amap, occ, dirs, p, lo, hi, err[valid])
    amap.info = bake_info(t0, dataclasses.replace(p, lattice_spacing=spacing), M,
                          occ.rays_cast, occ.n_triangles, geometry_digest(V, T), lo, hi)
    amap.info.update(points=n, **errors, **ground.record(p, detected))
    yield 1.0, "done"
    return amap


def error_estimate(amap: AmbientMap, occ: Occluder, dirs, p: RainParams, lo, hi,
                   point_err) -> dict:
    """The map's error as fractions of E_soc: the interpolation measured at CHECK_POINTS random
    points against direct casts, the sampling error from the lattice points' standard errors
    (``point_err``, lux), and the two in quadrature."""
    M = len(dirs)
    rng = np.random.default_rng([p.seed, 7])
    Q = lo + rng.random((CHECK_POINTS, 3)) * (np.asarray(hi) - lo)
    bq, backq = occ.visibility(Q, dirs)
    Eq, _ = illuminance(Q[:, 2], dirs, bq, p)
    Ei = amap.sample(Q)
    ok = ~confirm_inside(occ, Q, bq.all(axis=1) & (backq.sum(axis=1) > 0.5 * M),
                         p.ground_level)
    Es = max(p.sky_illuminance, 1e-12)
    interp_rms = float(np.sqrt(np.mean(((Ei - Eq)[ok] / Es) ** 2))) if ok.any() else 0.0
    qmc_rms = float(np.sqrt(np.nanmean((point_err / Es) ** 2))) if len(point_err) else 0.0
    return {"error_sampling_rms": qmc_rms, "error_interp_rms": interp_rms,
            "error_rms": float(np.hypot(qmc_rms, interp_rms)), "check_points": int(ok.sum())}

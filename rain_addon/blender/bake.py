"""The uniform ambient-light map bake (the paper's lattice): sky ray casts at lattice points.

With the camera's near region as the map region, only the lattice points of the cells that
meet it are cast; the others hold the open-sky value E_open(z) (nothing baked there, and no
drop of the shot is drawn there). Casting goes in paced steps (bake_common.Pace): a progress
update at least every STEP_SECONDS or so, and at most STEP_PAIRS point-direction pairs in
memory at a time.
"""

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
from .bake_common import (CHECK_POINTS, SIZE_ADVICE, Pace, bake_info, bake_region,
                          confirm_inside, finish_threads, minutes, refuse_if_too_long,
                          sample_cells, sample_casts, threaded)
from .geometry import Occluder, geometry_digest, scene_triangles

#: The bake casts a random sample of its points taking about this long first (at the speed
#: measured on the estimate's sample) and times it: the time estimate, and the refusal when
#: that is over the limit.
PILOT_SECONDS = 1.0


def bake_iter(scene, p: RainParams, bounds=None):
    """Generator: yields (fraction done, message) while baking; returns the AmbientMap at
    p.lattice_spacing with p.direction_count rays a point.

    Nothing is stored here (map_store.store_map does that), so closing the generator early
    leaves the scene's previous map untouched.
    """
    t0 = time.perf_counter()
    spacing, M = float(p.lattice_spacing), int(p.direction_count)
    lo, hi, region = bake_region(scene, p, bounds)
    shape = lattice_shape(lo, hi, spacing)
    n = math.prod(shape)   # exact: np.prod wraps around in int64 for a huge box
    if n > p.max_lattice_points:
        raise RainError(f"the map would have {n:,} lattice points ({shape[0]}x{shape[1]}x"
                        f"{shape[2]}), more than Max Map Points ({p.max_lattice_points:,}): "
                        f"{SIZE_ADVICE}")
    V, T = scene_triangles(scene)
    occ = Occluder(V, T)
    p, detected = ground.params_on_ground(scene, p, occ)
    origin = np.asarray(lo, np.float64)
    sp = np.full(3, spacing)
    finish_threads()
    yield 0.0, "the region's lattice points"
    cells, idx, P = yield from threaded(lambda: _points(region, origin, sp, shape), 0.0,
                                        "the region's lattice points")
    # E_open on the lattice's heights (z fastest): each point's quadrature would take ~10 kB.
    E = np.tile(open_sky_illuminance(origin[2] + spacing * np.arange(shape[2]), p),
                shape[0] * shape[1])
    out = (E, np.zeros(n), np.ones(n, bool), np.zeros((n, 3), bool))  # E, err, valid, cut
    frac, rate = sample_casts(occ, P[idx], M, p.seed)
    # Refused before the direction set is made when the casts alone are too long.
    refuse_if_too_long(frac * (len(idx) + CHECK_POINTS) * M + 3 * len(idx),
                       p.max_bake_minutes, rate)
    with occ.pool():  # one fork for every step
        dirs = overcast_directions(M, p.seed)
        pace = Pace(rate)
        # A random PILOT_SECONDS' worth of the points first: their time is the estimate's.
        k = int(np.clip(rate * PILOT_SECONDS / (M + 3), min(len(idx), 256), len(idx)))
        first = np.sort(np.random.default_rng([p.seed, 5]).choice(len(idx), k, replace=False))
        order = np.concatenate([idx[first], np.delete(idx, first)])
        yield 0.0, f"baking {len(idx):,} points x {M} directions"
        t1 = time.perf_counter()
        yield from _cast(occ, P, order[:k], dirs, p, out, pace, (0.0, 0.95 * k / len(idx)),
                        spacing)
        per = (time.perf_counter() - t1) / k
        est = refuse_if_too_long(0.0, p.max_bake_minutes, spent=time.perf_counter() - t0
                                 + per * (len(idx) - k + CHECK_POINTS))
        yield 0.95 * k / len(idx), f"baking {len(idx):,} points (about {minutes(est)})"
        yield from _cast(occ, P, order[k:], dirs, p, out, pace, (0.95 * k / len(idx), 0.95),
                        spacing)
        E, err, valid, cut = out
        amap = AmbientMap(origin=origin, spacing=sp, E=E.reshape(shape),
                          valid=valid.reshape(shape), links=~cut.reshape(shape + (3,)))
        errors = yield from error_estimate(amap, occ, dirs, p, (lo, hi, cells),
                                           err[idx][valid[idx]], pace)
    amap.info = bake_info(t0, dataclasses.replace(p, lattice_spacing=spacing), M,
                          occ.rays_cast, occ.n_triangles, geometry_digest(V, T), lo, hi)
    amap.info.update(points=n, baked_points=int(len(idx)), estimated_seconds=est, **errors,
                     **ground.record(p, detected))
    yield 1.0, "done"
    return amap


def _cast(occ: Occluder, P, idx, dirs, p: RainParams, out, pace: Pace, span, spacing):
    """Generator: bake the lattice points idx (of P, ``spacing`` m apart) into ``out`` = (E,
    err, valid, cut) in paced steps, yielding progress within ``span``."""
    E, err, valid, cut = out
    M = len(dirs)
    for s, e in pace.spans(len(idx), M + 3):
        t, r0 = time.perf_counter(), occ.rays_cast
        j = idx[s:e]
        blocked, back = occ.visibility(P[j], dirs)
        E[j], err[j] = illuminance(P[j, 2], dirs, blocked, p, E[j])
        # Inside closed geometry: every ray blocked, most of them by back faces; and
        # sideways: a point under a lone single-sided roof is not inside.
        valid[j] = ~confirm_inside(occ, P[j], blocked.all(axis=1)
                                   & (back.sum(axis=1) > 0.5 * M), p.ground_level)
        # Which lattice edges cross geometry (3 short segments a point): interpolation does
        # not carry light through a roof or wall lying between two lattice points.
        cut[j], _ = occ.visibility(P[j], np.eye(3), max_dist=spacing)
        pace.record(occ.rays_cast - r0, time.perf_counter() - t)
        if pace.due():
            yield span[0] + (span[1] - span[0]) * e / len(idx), f"{e:,}/{len(idx):,} points"


def _points(region, origin, sp, shape):
    """The cells meeting the region (None: all), the flat indices of the points to cast and
    every lattice point (n, 3)."""
    cells = None if region is None else region.cells(origin, sp, np.array(shape) - 1)
    return cells, _baked_points(shape, cells), lattice_points(origin, sp, shape)


def _baked_points(shape, cells) -> np.ndarray:
    """Flat indices of the lattice points to cast: all, or the corners of the listed cells
    (flat indices in the (shape - 1) grid of cells)."""
    n = int(np.prod(shape))
    if cells is None:
        return np.arange(n)
    nc = np.array(shape) - 1
    ijk = np.stack([cells // (nc[1] * nc[2]), cells // nc[2] % nc[1], cells % nc[2]], axis=1)
    c8 = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    pts = (ijk[:, None, :] + c8[None]).reshape(-1, 3)
    return np.unique((pts[:, 0] * shape[1] + pts[:, 1]) * shape[2] + pts[:, 2])


def error_estimate(amap: AmbientMap, occ: Occluder, dirs, p: RainParams, where, point_err,
                   pace: Pace):
    """Generator (progress from 0.95) returning the map's error as fractions of E_soc: the
    interpolation measured at CHECK_POINTS random points of the baked cells (``where`` = (lo,
    hi, cells or None)) against direct casts, the sampling error from the lattice points'
    standard errors (``point_err``, lux), and the two in quadrature."""
    M = len(dirs)
    rng = np.random.default_rng([p.seed, 7])
    lo, hi, cells = where
    Q = sample_cells(rng, CHECK_POINTS, lo, hi, amap.spacing, np.array(amap.shape) - 1, cells)
    d, ok = np.zeros(len(Q)), np.zeros(len(Q), bool)
    for s, e in pace.spans(len(Q), M):
        bq, backq = occ.visibility(Q[s:e], dirs)
        Eq, _ = illuminance(Q[s:e, 2], dirs, bq, p)
        d[s:e] = amap.sample(Q[s:e]) - Eq
        ok[s:e] = ~confirm_inside(occ, Q[s:e], bq.all(axis=1)
                                  & (backq.sum(axis=1) > 0.5 * M), p.ground_level)
        if pace.due():
            yield 0.95 + 0.05 * e / len(Q), "checking the map against direct ray casts"
    Es = max(p.sky_illuminance, 1e-12)
    interp_rms = float(np.sqrt(np.mean((d[ok] / Es) ** 2))) if ok.any() else 0.0
    qmc_rms = float(np.sqrt(np.nanmean((point_err / Es) ** 2))) if len(point_err) else 0.0
    return {"error_sampling_rms": qmc_rms, "error_interp_rms": interp_rms,
            "error_rms": float(np.hypot(qmc_rms, interp_rms)), "check_points": int(ok.sum())}

"""The adaptive ambient-light map bake: octree refinement driven by sky ray casts.

Same shape as bake.bake_iter: a generator yielding (fraction, message) that returns the map and
stores nothing. Where the answer is known no ray is cast: points at or above the top of all
geometry get E_open(z) analytically, cells there are never split, and rays that cannot reach the
geometry's box are skipped (Occluder). Points inside closed geometry are found with a sixteenth
of the directions first and get no further rays. Only the root cells that meet the camera's
near region are refined (the others are holes of the map, see adaptive_map).

Every evaluation goes in paced steps (bake_common.Pace: progress at least every few tenths of a
second, at most STEP_PAIRS point-direction pairs in memory). The time estimate first casts a
fixed sample (refusing, before any direction set is made, a root lattice over the time limit),
then refines a random sample of the root cells (PILOT_SHARE), timing them, and extrapolates;
the bake reuses their points.
"""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np

from ..physics.adaptive_lattice import _C8, _Keys, check_root_points, plan
from ..physics.adaptive_map import AdaptiveMap
from ..physics.ambient_map import lattice_shape
from ..physics.adaptive_refine import refine_iter
from ..physics.directions import overcast_directions
from ..physics.errors import RainError
from ..physics.params import MAP_FIELDS, RainParams
from ..physics.sky import open_sky_illuminance
from . import ground
from .bake_common import (CHECK_POINTS, ESTIMATE_POINTS, SIZE_ADVICE, Pace, bake_info,
                          bake_region, finish_threads, minutes, refuse_if_too_long,
                          sample_casts, sample_cells, threaded)
from .bake_paced import INSIDE_STRIDE, drive, evaluate, evaluate_paced  # noqa: F401
from .geometry import Occluder, geometry_digest, scene_triangles

#: Defaults relative to the lattice spacing h: root cells 2h, whose 27-point tests are the
#: points of the uniform lattice at h (so the first test costs what that lattice does), finest
#: cells h/2. Cells cut by geometry are refined (worst first) while the budget lasts; what the
#: lattice still cannot resolve is answered by direct casts (Exact Near Walls): a cast where
#: refining would cost more. A root of 4h misses eaves between its test points; bench/report.md
#: ("The default bake against the uniform lattice") measures the choice.
ROOT_FACTOR = 2.0
MIN_FACTOR = 1.0 / 2.0
#: Split a cell when its coarse-fine difference exceeds this fraction of E_open(ground).
#: A leaf that passes still errs by up to about this plus its vertices' noise (~1% of E at the
#: default 384 directions), so 0.5% keeps the worst interpolated point near 2%.
TOLERANCE = 0.005
#: The default budget: at most this many times the rays of the uniform lattice at the lattice
#: spacing, root lattice and tests included (the pilot's surplus and the error check come on
#: top, ~0.3-0.5x): refinement stops there and the cells left unresolved are hard leaves.
BUDGET = 1.4
#: budget="uniform": refinement at the cost of the uniform lattice at the lattice spacing: this
#: share of its rays for refinement (the root tests and the error check take the rest).
UNIFORM_BUDGET = 0.6


#: Screen each level's test points with SCREEN_FRACTION (bake_paced) of the directions first; a
#: cell that passes stays one leaf, only refining cells get their test points at full precision.
#: Off by default: the screened values' noise allowance passes cells that err by several percent
#: of E_open between their test points (bench/report.md).
SCREEN = False
#: Ghost values through the surface value on each cut leaf edge (one more point per edge). Only
#: without exact answers (map_exact off): a cut leaf is hard, and its queries are cast directly.
SURFACE = True
#: Refine cells cut by geometry (within the budget) rather than leave them hard: each drop in
#: a hard leaf casts the map's directions every frame, each point refined is cast once.
SPLIT_CUT = True
#: A cut cell that passes its test makes hard leaves only of the children with a corner inside
#: geometry (adaptive_refine.RefineOptions.cut_children); False: of all 8.
CUT_CHILDREN = True
#: The error check measures the exact answers of hard points at this share of them.
HARD_CHECK_FRACTION = 0.25
HARD_CHECK_MIN = 32
#: The time estimate refines PILOT_SHARE of the region's root cells first, chosen at random,
#: at least PILOT_CELLS and at most PILOT_MAX_CELLS (a large bake's pilot is ~1% of its rays).
PILOT_CELLS = 64
PILOT_SHARE = 1.0 / 500.0
PILOT_MAX_CELLS = 1024


def root_cells(region, origin, rvec, dims, max_points: int):
    """Flat indices (x slowest) of the root cells to refine: those meeting the region (a
    FrustumUnion), or None for every cell of the box."""
    if region is None:
        return None
    return region.cells(origin, rvec, dims, max_cells=8.0 * max_points,
                        advice=f": {SIZE_ADVICE}")


def _region_cells(region, origin, rvec, dims, p: RainParams):
    """The root cells to refine (root_cells) and their root points (_root_points)."""
    cells = root_cells(region, origin, rvec, dims, p.max_lattice_points)
    return cells, _root_points(cells, dims)


def _unravel(flat, dims) -> np.ndarray:
    d = np.asarray(dims, np.int64)
    flat = np.asarray(flat, np.int64)
    return np.stack([flat // (d[1] * d[2]), flat // d[2] % d[1], flat % d[2]], axis=1)


def _root_points(cells, dims):
    """Flat indices (in the (dims + 1) lattice) of the cells' corners, sorted; None: all."""
    if cells is None:
        return None
    ijk = _unravel(cells, dims)
    n = np.asarray(dims, np.int64) + 1
    return np.unique(np.concatenate([((ijk[:, 0] + a) * n[1] + ijk[:, 1] + b) * n[2]
                                     + ijk[:, 2] + c for a, b, c in _C8]))


def _sample_points(rp, origin, rvec, dims) -> np.ndarray:
    """World positions of ESTIMATE_POINTS root lattice points spread over rp (None: all)."""
    n = int(np.prod(np.asarray(dims) + 1)) if rp is None else len(rp)
    pick = np.unique(np.linspace(0, n - 1, ESTIMATE_POINTS).astype(np.int64))
    return origin + _unravel(pick if rp is None else rp[pick], np.asarray(dims) + 1) * rvec


def bake_iter(scene, p: RainParams, bounds=None, directions=None, tolerance=None, root=None,
              min_cell=None, occluder=None, budget="default", screen=None, split_cut=None,
              cut_children=None):
    """Generator: yields (fraction done, message) while baking; returns the AdaptiveMap.

    tolerance: fraction of E_open at ground level (default TOLERANCE); root / min_cell: cell
    sizes in m (default ROOT_FACTOR and MIN_FACTOR times the lattice spacing). budget: rays
    the bake may cast while refining: 'default' is BUDGET times what a uniform lattice at the
    lattice spacing would cast over the same region, 'uniform' UNIFORM_BUDGET times it (with
    root 2h and min_cell h: about the cost of that lattice), a number that many rays, None no
    limit; the time limit (max_bake_minutes, at the speed measured) caps all of them. A bake
    estimated to take longer than max_bake_minutes is refused after the estimate.
    split_cut: refine cells cut by geometry (default SPLIT_CUT): with p.map_exact on, the
    cells left cut at the finest level, or by the budget, are hard leaves answered by direct
    casts (see exact_evaluator); refining shrinks that volume, which every frame's drops in it
    pay for. Nothing is stored here (see map_store.store_map).
    """
    t0 = time.perf_counter()
    M, h, root, min_cell, tol = _options(p, directions, root, min_cell, tolerance)
    lo, hi, region = bake_region(scene, p, bounds)
    if region is None and np.all(np.isfinite(hi - lo)) and root > 0:   # a box: counted exactly
        check_root_points(float(np.prod(np.maximum(np.ceil((hi - lo) / root - 1e-9), 1.0) + 1)),
                          p.max_lattice_points)
    dims, rvec, D, origin = plan(lo, hi, root, min_cell)
    finish_threads()
    yield 0.0, "adaptive bake: the region's root cells"
    cells, rp = yield from threaded(lambda: _region_cells(region, origin, rvec, dims, p), 0.0,
                                    "adaptive bake: the region's root cells")
    n_root = float(np.prod(dims + 1)) if rp is None else len(rp)
    check_root_points(n_root, p.max_lattice_points)
    occ, gdig = _occluder(scene, occluder)
    p, detected = ground.params_on_ground(scene, p, occ)
    # The tolerance is a fraction of E_open at the ground: the largest E the map holds here.
    Es = max(float(open_sky_illuminance(p.ground_level, p)[0]), 1e-12)
    opts = dict(exact_above=occ.top, surface=SURFACE and not p.map_exact,
                max_points=p.max_lattice_points,
                root_cells=None if cells is None else _unravel(cells, dims),
                screen=bool(SCREEN if screen is None else screen),
                split_cut=bool(SPLIT_CUT if split_cut is None else split_cut),
                cut_children=bool(CUT_CHILDREN if cut_children is None else cut_children))
    args = (lo, hi, root, min_cell, tol * Es)
    rays0 = occ.rays_cast
    frac, rate = sample_casts(occ, _sample_points(rp, origin, rvec, dims), M, p.seed, occ.top)
    check_rays = frac * CHECK_POINTS * M  # CHECK_POINTS / 2 points, 2 M directions
    # Refused before the direction set is made when the root lattice alone is too long.
    refuse_if_too_long(frac * n_root * M + check_rays, p.max_bake_minutes, rate)
    with occ.pool():  # one fork for the pilot, all the levels and the check
        dirs = overcast_directions(M, p.seed)
        pace = Pace(rate)
        n_uniform = (float(np.prod(lattice_shape(lo, hi, h))) if region is None
                     else n_root * float(np.prod(rvec)) / h ** 3)
        ucost = frac * M * n_uniform
        pilot = yield from _pilot(args, opts, (_Keys(dims * 2 ** D), D, dims), occ, dirs, p,
                                  pace, _ray_budget(ucost, budget, np.inf))
        bud = _ray_budget(ucost, budget, p.max_bake_minutes * 60.0 * pilot["rate"])
        est_rays = min(pilot["rays"], bud) + check_rays
        est = refuse_if_too_long(est_rays, p.max_bake_minutes, pilot["rate"],
                                 time.perf_counter() - t0)
        yield 0.1, f"adaptive bake: about {minutes(est)}"
        gen = refine_iter(*args, budget=bud, known=pilot["known"], **opts)
        amap, errs, _ = yield from drive(gen, occ, dirs, p, pace, D, (0.1, 0.9))
        verr = yield from threaded(lambda: _finish_map(amap, occ, dirs, p, region, errs,
                                                       pilot["known"]),
                                   0.9, "adaptive bake: finishing the map")
        info = yield from error_estimate(amap, occ, dirs, p, (lo, hi, rvec, dims, cells), verr,
                                         pace)
    amap.info.update(info)
    amap.info.update(bake_info(t0, p, M, occ.rays_cast - rays0, occ.n_triangles, gdig, lo, hi))
    amap.info.update({
        "kind": "adaptive",
        "tolerance": tol,
        "exact": bool(p.map_exact),
        # what the exact answers need to match the bake when the map is read back
        "map_params": json.dumps({k: getattr(p, k) for k in MAP_FIELDS}),
        "hard_leaves": int(amap.leaf_hard.sum()),
        **ground.record(p, detected),
        "root_cells": int(np.prod(dims)) if cells is None else len(cells),
        "estimated_seconds": float(est), "estimated_rays": float(est_rays),
    })
    yield 1.0, "done"
    return amap


def _options(p: RainParams, directions, root, min_cell, tolerance):
    """(M, h, root, min_cell, tol) of bake_iter's arguments, with their defaults."""
    M = int(p.direction_count if directions is None else directions)
    if M < 1:
        raise RainError("direction count must be at least 1")
    h = float(p.lattice_spacing)
    root = float(ROOT_FACTOR * h if root is None else root)
    min_cell = float(MIN_FACTOR * h if min_cell is None else min_cell)
    tol = float(TOLERANCE if tolerance is None else tolerance)
    if not (np.isfinite(tol) and tol > 0):
        raise RainError(f"adaptive map tolerance must be positive, got {tol}")
    return M, h, root, min_cell, tol


def _occluder(scene, occluder):
    if occluder is not None:
        return occluder, getattr(occluder, "digest", "")
    V, T = scene_triangles(scene)
    return Occluder(V, T), geometry_digest(V, T)


def _finish_map(amap: AdaptiveMap, occ, dirs, p: RainParams, region, errs, known):
    """The holes' open-sky profile (a region bake) and the exact answers (map_exact); returns
    the vertices' standard errors in map order (_reorder_errors)."""
    if region is not None and amap.has_holes:
        lo, hi = amap.bounds
        amap.open_z = np.linspace(lo[2], hi[2], 65)
        amap.open_E = open_sky_illuminance(amap.open_z, p)
    if p.map_exact:
        amap.attach_exact(exact_evaluator(occ, dirs, p))
    return _reorder_errors(amap, errs, known)


def _pilot(args, opts: dict, geo, occ: Occluder, dirs, p: RainParams, pace: Pace,
           budget: float):
    """Generator: refine a random sample of the region's root cells (see PILOT_SHARE; all of
    them in a small region) within their share of the bake's ``budget`` (rays), timing their
    casts; returns {'rays': the bake's refinement
    extrapolated (points on a cell's faces, edges and corners counted a half, a quarter and an
    eighth: their neighbours share them), 'rate': rays/s measured, 'known': the points, for
    the bake}."""
    keys, D, dims = geo
    cells = opts["root_cells"]
    K = int(np.prod(dims)) if cells is None else len(cells)
    pick = np.arange(K)
    k = int(np.clip(K * PILOT_SHARE, PILOT_CELLS, PILOT_MAX_CELLS))
    if K > k:
        pick = np.sort(np.random.default_rng([p.seed, 13]).choice(K, k, replace=False))
    pick = _unravel(pick, dims) if cells is None else cells[pick]
    share = budget * len(pick) / K if np.isfinite(budget) else None
    gen = refine_iter(*args, **{**opts, "root_cells": pick, "raw": True, "budget": share})
    n0, t = occ.rays_cast, time.perf_counter()
    store, _, surface_rays = yield from drive(gen, occ, dirs, p, pace, D, (0.0, 0.1),
                                               "estimating the bake time")
    rays, dt = occ.rays_cast - n0, time.perf_counter() - t
    known = store.arrays()
    if len(pick) == K:
        total = rays
    else:
        on_face = (keys.unpack(known[0]) % 2 ** D == 0).sum(axis=1)
        total = K / len(pick) * (float(np.sum(0.5 ** on_face * (known[4] - 1.0)))
                                 + surface_rays)
    rate = rays / dt if rays >= 10_000 else pace.rate
    return {"rays": float(total), "rate": float(rate), "known": known}


def _ray_budget(ucost: float, budget, limit_rays: float) -> float:
    """The rays refinement may cast (see bake_iter's ``budget``; ``ucost``: what the uniform
    lattice at the lattice spacing would cast), at most ``limit_rays`` (the time limit at the
    speed measured): refinement refines the worst cells first until it is spent."""
    if isinstance(budget, str):
        if budget not in ("default", "uniform"):
            raise RainError(f"unknown adaptive budget {budget!r}")
        budget = (BUDGET if budget == "default" else UNIFORM_BUDGET) * ucost
    return limit_rays if budget is None else min(float(budget), limit_rays)


def exact_evaluator(occ: Occluder, dirs: np.ndarray, p: RainParams):
    """The direct answer for an adaptive map's hard leaves: E (lux) at points (N, 3) from the
    same directions and rules as the bake's own points (inside geometry: 0)."""
    def exact(P):
        return evaluate(occ, np.asarray(P, np.float64).reshape(-1, 3), dirs, p)[0]
    return exact


def attach_scene_exact(amap: AdaptiveMap, scene, p: RainParams) -> None:
    """Attach the direct answer for a stored map's hard leaves, built from the scene's current
    geometry on first use (a map read for the panel never builds it), with the settings the
    map was baked with (a stale map stays consistent until it is baked again)."""
    if not (amap.info.get("exact") and (amap.leaf_hard.any() or amap.has_holes)):
        return
    p = dataclasses.replace(p, **json.loads(amap.info.get("map_params", "{}")))
    dirs = overcast_directions(int(amap.info.get("directions", p.direction_count)), p.seed)
    state = {}

    def exact(P):
        if "fn" not in state:
            V, T = scene_triangles(scene)
            state["fn"] = exact_evaluator(Occluder(V, T), dirs, p)
        return state["fn"](P)
    amap.attach_exact(exact)


def _reorder_errors(amap, errs, known):
    """The vertices' standard errors in map order: the refinement asked for new keys in
    evaluation order (amap._eval_keys, the known ones included in place), the replies' errors
    came in that order for the keys that were not known."""
    order = getattr(amap, "_eval_keys", None)
    out = np.zeros(len(amap.vkeys))
    if order is None:
        return out
    kk, kn = known[0], known[3]
    j, hit = _find_sorted(kk, order)
    err_all = np.concatenate(errs) if errs else np.zeros(0)
    if (~hit).sum() != len(err_all):
        return out
    e = np.empty(len(order))
    e[~hit] = err_all
    e[hit] = kn[j[hit]]
    out[np.searchsorted(amap.vkeys, order)] = e
    return out


def _find_sorted(sorted_keys, keys):
    if len(sorted_keys) == 0:
        return np.zeros(len(keys), np.int64), np.zeros(len(keys), bool)
    j = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    return j, sorted_keys[j] == keys


def error_estimate(amap: AdaptiveMap, occ, dirs, p, where, verr, pace: Pace):
    """Generator (progress from 0.92) returning the bake's error estimate, as fractions of
    E_soc, at CHECK_POINTS / 2 random points of the baked root cells (``where`` = (lo, hi,
    root cell size, root cells per axis, flat indices of the baked ones or None: all)) outside
    geometry.

    error_rms: at points the interpolant answers, the map against direct casts with twice the
    directions (a different lattice): unbiased for sampling and interpolation together (the
    reference's own noise, ~0.7x the map's sampling noise, adds in quadrature); at points in
    hard leaves when the map answers them exactly (an exact evaluator is attached), the direct
    answer against the same reference at HARD_CHECK_FRACTION of them (at least HARD_CHECK_MIN),
    their mean square standing for all of them (the others are only tested for being inside
    geometry; their error is the direct estimator's alone). error_max_check: the largest
    difference measured. hard_fraction: the share of the points answered by direct casts.
    error_sampling_rms: the standard error of the vertices, averaged over the region by leaf
    volume; error_interp_rms: what remains of error_rms after it.
    """
    Es = max(p.sky_illuminance, 1e-12)
    rng = np.random.default_rng([p.seed, 11])
    Q = sample_cells(rng, CHECK_POINTS // 2, *where)
    ex = amap.hard(Q) if amap.exact is not None else np.zeros(len(Q), bool)
    dirs2 = overcast_directions(2 * len(dirs), p.seed + 1)
    msg = "checking the map against direct ray casts"
    Eq, vq, _, _ = yield from evaluate_paced(occ, Q[~ex], dirs2, p, pace, (0.92, 0.97), msg)
    d = (amap.sample(Q[~ex], exact=False) - Eq)[vq] / Es
    # Hard points: the exact answer against the reference at a subsample, validity at the rest.
    Qh = Q[ex]
    pick = np.zeros(len(Qh), bool)
    if len(Qh):
        k = min(len(Qh), max(HARD_CHECK_MIN, int(np.ceil(HARD_CHECK_FRACTION * len(Qh)))))
        pick[np.unique(np.linspace(0, len(Qh) - 1, k).round().astype(np.int64))] = True
    Er, vr, _, _ = yield from evaluate_paced(occ, Qh[pick], dirs2, p, pace, (0.97, 0.99), msg)
    dh = ((np.asarray(amap.exact(Qh[pick])) - Er)[vr] / Es) if pick.any() else np.zeros(0)
    _, vo, _, _ = evaluate(occ, Qh[~pick], dirs[::INSIDE_STRIDE], p)  # inside geometry or not
    n_hard = int(vr.sum() + vo.sum())
    n = len(d) + n_hard
    hard_frac = n_hard / n if n else 0.0
    mh2 = float(np.mean(dh ** 2)) if len(dh) else 0.0
    rms = float(np.sqrt((np.sum(d ** 2) + n_hard * mh2) / n)) if n else 0.0
    worst = float(max(np.abs(d).max(initial=0.0), np.abs(dh).max(initial=0.0)))
    samp = yield from threaded(lambda: _sampling_error(amap, verr) / Es, 0.99, msg)
    return {"error_rms": rms, "error_max_check": worst, "error_sampling_rms": samp,
            "error_interp_rms": float(np.sqrt(max(rms ** 2 - samp ** 2, 0.0))),
            "check_points": int(n), "hard_fraction": hard_frac}


def _sampling_error(amap: AdaptiveMap, verr) -> float:
    """The vertices' standard error (lux), averaged by volume over the leaves with a valid
    corner."""
    j = amap._corner_index(np.arange(len(amap.leaf_level)))
    vol = amap.leaf_sizes().prod(axis=1)
    ok = amap.vvalid[j].any(axis=1)
    e2 = (verr[j] ** 2).mean(axis=1)
    return float(np.sqrt((vol * e2)[ok].sum() / vol[ok].sum())) if ok.any() else 0.0

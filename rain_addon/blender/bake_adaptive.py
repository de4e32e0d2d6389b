"""The adaptive ambient-light map bake: octree refinement driven by sky ray casts.

Same shape as bake.bake_iter: a generator yielding (fraction, message) that returns the map and
stores nothing. Where the answer is known no ray is cast: points at or above the top of all
geometry get E_open(z) analytically, cells there are never split, and rays that cannot reach the
geometry's box are skipped (Occluder). Points inside closed geometry are found with a sixteenth
of the directions first and get no further rays.
"""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np

from ..physics.adaptive_lattice import check_size
from ..physics.adaptive_map import AdaptiveMap
from ..physics.adaptive_refine import PointReply, SurfaceReply, SurfaceRequest, refine_iter
from ..physics.directions import overcast_directions
from ..physics.errors import RainError
from ..physics.illuminance import illuminance
from ..physics.params import MAP_FIELDS, RainParams
from ..physics.sky import open_sky_illuminance
from . import ground
from .bake_common import (CHECK_POINTS, bake_bounds, bake_info, confirm_inside, cores,
                          rays_per_second, refuse_if_too_long)
from .geometry import Occluder, geometry_digest, scene_triangles

#: Defaults relative to the lattice spacing h: root cells h, finest cells h/4. A root of 2h
#: misses eaves between its test points, and cells below h/4 cost more rays than the
#: interpolation error they remove (bench/report.md measures both).
ROOT_FACTOR = 1.0
MIN_FACTOR = 1.0 / 4.0
#: Split a cell when its coarse-fine difference exceeds this fraction of E_open(ground).
TOLERANCE = 0.02
#: The default budget: at most this many times the rays of the uniform lattice at the lattice
#: spacing (the refinement normally stops on its tolerance first).
BUDGET = 16.0
#: budget="uniform": refinement at the cost of the uniform lattice at the lattice spacing: this
#: share of its rays for refinement (the root tests and the error check take the rest).
UNIFORM_BUDGET = 0.6


#: Screen each level's test points with SCREEN_FRACTION of the directions first; a cell that
#: passes stays one leaf, only refining cells get their test points at full precision. Off by
#: default: the screened values' noise allowance passes cells that err by several percent of
#: E_open between their test points (bench/report.md).
SCREEN = False
SCREEN_FRACTION = 1.0 / 4.0
#: Ghost values through the surface value on each cut leaf edge (one more point per edge). Only
#: without exact answers (map_exact off): a cut leaf is hard, and its queries are cast directly.
SURFACE = True
#: Inside-geometry pre-test: every INSIDE_STRIDE-th direction.
INSIDE_STRIDE = 16
#: The error check measures the exact answers of hard points at this share of them.
HARD_CHECK_FRACTION = 0.25
HARD_CHECK_MIN = 32


def evaluate(occ: Occluder, P: np.ndarray, dirs: np.ndarray, p: RainParams, workers=None,
             per_point=False):
    """E (lux), valid flag, standard error (lux) and rays cast (total, or per point) at world
    points P (N, 3)."""
    P = np.asarray(P, np.float64).reshape(-1, 3)
    N, M = len(P), len(dirs)
    E = open_sky_illuminance(P[:, 2], p)
    err = np.zeros(N)
    valid = np.ones(N, bool)
    rays = np.zeros(N)
    todo = np.nonzero(P[:, 2] < occ.top)[0] if occ.bvh is not None else np.zeros(0, np.int64)
    if len(todo) == 0:
        return E, valid, err, (rays if per_point else 0)
    blocked = np.zeros((len(todo), M), bool)
    back = np.zeros((len(todo), M), bool)
    first = np.arange(0, M, INSIDE_STRIDE) if M >= 2 * INSIDE_STRIDE else np.arange(M)
    rest = np.setdiff1d(np.arange(M), first)
    Pt = P[todo]
    # The pre-test is short per point: use every core once it is worth a fork.
    w1 = workers if workers is not None else (1 if len(Pt) * len(first) < 40_000
                                              else cores())
    n0 = occ.rays_cast
    b, bk = occ.visibility(Pt, dirs[first], w1)
    blocked[:, first], back[:, first] = b, bk
    rays[todo] += (occ.rays_cast - n0) / max(len(Pt), 1)
    pre = b.all(axis=1) & (bk.sum(axis=1) > 0.5 * len(first))
    go = np.nonzero(~pre)[0]
    if len(rest) and len(go):
        n0 = occ.rays_cast
        b2, bk2 = occ.visibility(Pt[go], dirs[rest], workers)
        blocked[np.ix_(go, rest)] = b2
        back[np.ix_(go, rest)] = bk2
        rays[todo[go]] += (occ.rays_cast - n0) / len(go)
    inside = confirm_inside(occ, Pt, pre | (blocked.all(axis=1) & (back.sum(axis=1) > 0.5 * M)),
                            p.ground_level)
    if np.any(pre & ~inside):  # under a lone roof after all: cast the rest of its rays
        redo = np.nonzero(pre & ~inside)[0]
        n0 = occ.rays_cast
        b2, bk2 = occ.visibility(Pt[redo], dirs[rest], workers)
        blocked[np.ix_(redo, rest)] = b2
        back[np.ix_(redo, rest)] = bk2
        rays[todo[redo]] += (occ.rays_cast - n0) / len(redo)
    blocked[inside] = True  # inside: the rest of its rays would all be blocked too
    Et, et = illuminance(Pt[:, 2], dirs, blocked, p, E[todo])
    E[todo] = Et
    err[todo] = np.nan_to_num(et)
    valid[todo] = ~inside
    return E, valid, err, (rays if per_point else int(rays.sum()))


def surface_points(occ: Occluder, U: np.ndarray, V: np.ndarray):
    """For segments from an outside point U to an inside point V: the fraction t of the way
    where the first surface is (1 if none), and a point just on U's side of it."""
    from mathutils import Vector
    U = np.asarray(U, np.float64)
    V = np.asarray(V, np.float64)
    d = V - U
    L = np.linalg.norm(d, axis=1)
    t = np.ones(len(U))
    if occ.bvh is not None:
        Ul = U - occ.origin
        rc = occ.bvh.ray_cast
        for i in range(len(U)):
            if L[i] <= 0:
                continue
            hit = rc(Vector(Ul[i]), Vector(d[i] / L[i]), float(L[i]))
            if hit[0] is not None:
                t[i] = hit[3] / L[i]
    back = np.minimum(1e-3 * L, 0.5 * t * L)  # stay on the outside of the surface
    W = U + d * t[:, None] - d / np.maximum(L, 1e-300)[:, None] * back[:, None]
    return t, W


def _rays(occ, P, D, chunk=4096):
    """Rays each point casts (those that can reach the geometry's box), (N,)."""
    n = np.zeros(len(P))
    for s in range(0, len(P), chunk):
        n[s:s + chunk] = occ.candidate_distances(P[s:s + chunk] - occ.origin, D).astype(bool).sum(1)
    return n


def uniform_cost(occ, lo, hi, spacing: float, dirs, sample: int = 512, seed: int = 0) -> float:
    """Rays a uniform lattice of this spacing over [lo, hi] would cast (estimated from a random
    subset of its points): the adaptive bake's default budget."""
    from ..physics.ambient_map import lattice_shape
    shape = lattice_shape(lo, hi, spacing)
    n = float(np.prod(np.asarray(shape, np.float64)))
    if occ.bvh is None:
        return 0.0
    rng = np.random.default_rng(seed)
    ijk = np.stack([rng.integers(0, k, sample) for k in shape], axis=1)
    P = np.asarray(lo, float) + spacing * ijk
    return float(_rays(occ, P, dirs).mean() * n)


def bake_iter(scene, p: RainParams, bounds=None, directions=None, tolerance=None, root=None,
              min_cell=None, occluder=None, budget="default", screen=None, split_cut=None):
    """Generator: yields (fraction done, message) while baking; returns the AdaptiveMap.

    tolerance: fraction of E_open at ground level (default TOLERANCE); root / min_cell: cell
    sizes in m (default ROOT_FACTOR and MIN_FACTOR times the lattice spacing). budget: rays
    the bake may cast while refining: 'default' is BUDGET times what a uniform lattice at the
    lattice spacing would cast over the same bounds, 'uniform' UNIFORM_BUDGET times it (with
    root 2h and min_cell h: about the cost of that lattice), a number that many rays, None no
    limit; the time limit (max_bake_minutes) caps all of them. split_cut: refine cells cut by
    geometry (default: only when p.map_exact is off; with it on, the map answers queries in
    its hard leaves by direct casts, see exact_evaluator, so refining them buys nothing).
    Nothing is stored here (see map_store.store_map).
    """
    t0 = time.perf_counter()
    M = int(p.direction_count if directions is None else directions)
    if M < 1:
        raise RainError("direction count must be at least 1")
    h = float(p.lattice_spacing)
    root = float(ROOT_FACTOR * h if root is None else root)
    min_cell = float(MIN_FACTOR * h if min_cell is None else min_cell)
    tol = float(TOLERANCE if tolerance is None else tolerance)
    if not (np.isfinite(tol) and tol > 0):
        raise RainError(f"adaptive map tolerance must be positive, got {tol}")
    lo, hi = bake_bounds(scene, p, bounds)
    check_size(lo, hi, root, min_cell, p.max_lattice_points)
    if occluder is None:
        V, T = scene_triangles(scene)
        occ, gdig = Occluder(V, T), geometry_digest(V, T)
    else:
        occ, gdig = occluder, getattr(occluder, "digest", "")
    p, detected = ground.params_on_ground(scene, p, occ)
    dirs = overcast_directions(M, p.seed)
    # The tolerance is a fraction of E_open at the ground: the largest E the map holds here.
    Es = max(float(open_sky_illuminance(p.ground_level, p)[0]), 1e-12)
    gen = refine_iter(lo, hi, root, min_cell, tol * Es, exact_above=occ.top,
                      surface=SURFACE and not p.map_exact, max_points=p.max_lattice_points,
                      budget=_ray_budget(occ, lo, hi, h, dirs, p, budget),
                      screen=bool(SCREEN if screen is None else screen),
                      split_cut=bool(not p.map_exact if split_cut is None else split_cut))
    levels = max(1, int(np.ceil(np.log2(root / min_cell) - 1e-9)))
    rays0 = occ.rays_cast
    with occ.pool():  # one fork for all the levels and the check
        amap, verr = yield from _drive(gen, occ, dirs, p, levels)
        if p.map_exact:
            amap.attach_exact(exact_evaluator(occ, dirs, p))
        yield 0.92, "checking the map against direct ray casts"
        info = error_estimate(amap, occ, dirs, p, lo, hi, verr)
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
    })
    yield 1.0, "done"
    return amap


def _ray_budget(occ, lo, hi, h: float, dirs, p: RainParams, budget) -> float:
    """The rays refinement may cast (see bake_iter's ``budget``), refusing a bake whose root
    lattice alone would exceed the time limit."""
    ucost = uniform_cost(occ, lo, hi, h, dirs)
    refuse_if_too_long(ucost, p.max_bake_minutes)
    if isinstance(budget, str):
        if budget not in ("default", "uniform"):
            raise RainError(f"unknown adaptive budget {budget!r}")
        budget = (BUDGET if budget == "default" else UNIFORM_BUDGET) * ucost
    # Refinement also stops at the time limit (in rays at the assumed speed): the root lattice
    # was checked against it above, the rest refines worst cells first until it is spent.
    limit_rays = p.max_bake_minutes * 60.0 * rays_per_second()
    return limit_rays if budget is None else min(float(budget), limit_rays)


def _drive(gen, occ: Occluder, dirs, p: RainParams, levels: int):
    """Answer refine_iter's requests with ray casts, yielding progress; returns the map and its
    vertices' standard errors (lux, in map order)."""
    sdirs = overcast_directions(max(1, int(round(len(dirs) * SCREEN_FRACTION))), p.seed + 7)
    errs: list[np.ndarray] = []
    step = 0
    yield 0.0, "adaptive bake: root lattice"
    try:
        req = next(gen)
        while True:
            if isinstance(req, SurfaceRequest):  # where the surface is on the cut edges
                yield 0.85, f"surface values on {len(req.outside):,} cut edges"
                t, W = surface_points(occ, req.outside, req.inside)
                Ew, _, _, _ = evaluate(occ, W, dirs, p)
                req = gen.send(SurfaceReply(t=t, E=Ew))
                continue
            pts = req.points
            if req.screen:  # a level's test points, with a few directions
                yield min(0.9, (step + 0.5) / (levels + 2)), f"screening {len(pts):,} points"
                E, valid, err, r = evaluate(occ, pts, sdirs, p, per_point=True)
            else:
                E, valid, err, r = evaluate(occ, pts, dirs, p, per_point=True)
                errs.append(err)
                step += 1
                yield min(0.9, step / (levels + 2)), f"level {step - 1}: {len(pts):,} points"
            req = gen.send(PointReply(E=E, valid=valid, noise=err, cost=r + 1.0))
    except StopIteration as stop:
        amap: AdaptiveMap = stop.value
    # Per-point sampling error, in the order the points were evaluated -> map order.
    err_all = np.concatenate(errs) if errs else np.zeros(0)
    return amap, _reorder_errors(amap, err_all, errs)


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
    if not (amap.info.get("exact") and amap.leaf_hard.any()):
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


def _reorder_errors(amap, err_all, errs):
    """Errors were produced in evaluation order; the map's vertices are key-sorted. The refine
    generator appends new keys in evaluation order before sorting, so rebuild that order."""
    order = getattr(amap, "_eval_keys", None)
    if order is None or len(order) != len(err_all):
        return np.zeros(len(amap.vkeys))
    j = np.searchsorted(amap.vkeys, order)
    out = np.zeros(len(amap.vkeys))
    out[j] = err_all
    return out


def error_estimate(amap: AdaptiveMap, occ, dirs, p, lo, hi, verr) -> dict:
    """The bake's error estimate, as fractions of E_soc, at CHECK_POINTS / 2 random points of
    the region outside geometry.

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
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    Q = lo + rng.random((CHECK_POINTS // 2, 3)) * (hi - lo)
    ex = amap.hard(Q) if amap.exact is not None else np.zeros(len(Q), bool)
    dirs2 = overcast_directions(2 * len(dirs), p.seed + 1)
    Eq, vq, _, _ = evaluate(occ, Q[~ex], dirs2, p)
    d = (amap.sample(Q[~ex], exact=False) - Eq)[vq] / Es
    # Hard points: the exact answer against the reference at a subsample, validity at the rest.
    Qh = Q[ex]
    pick = np.zeros(len(Qh), bool)
    if len(Qh):
        k = min(len(Qh), max(HARD_CHECK_MIN, int(np.ceil(HARD_CHECK_FRACTION * len(Qh)))))
        pick[np.unique(np.linspace(0, len(Qh) - 1, k).round().astype(np.int64))] = True
    Er, vr, _, _ = evaluate(occ, Qh[pick], dirs2, p)
    dh = ((np.asarray(amap.exact(Qh[pick])) - Er)[vr] / Es) if pick.any() else np.zeros(0)
    _, vo, _, _ = evaluate(occ, Qh[~pick], dirs[::INSIDE_STRIDE], p)  # inside geometry or not
    n_hard = int(vr.sum() + vo.sum())
    n = len(d) + n_hard
    hard_frac = n_hard / n if n else 0.0
    mh2 = float(np.mean(dh ** 2)) if len(dh) else 0.0
    rms = float(np.sqrt((np.sum(d ** 2) + n_hard * mh2) / n)) if n else 0.0
    worst = float(max(np.abs(d).max(initial=0.0), np.abs(dh).max(initial=0.0)))
    # Volume-weighted sampling error over leaves that have a valid corner.
    j = amap._corner_index(np.arange(len(amap.leaf_level)))
    vol = amap.leaf_sizes().prod(axis=1)
    ok = amap.vvalid[j].any(axis=1)
    e2 = (verr[j] ** 2).mean(axis=1)
    samp = float(np.sqrt((vol * e2)[ok].sum() / vol[ok].sum()) / Es) if ok.any() else 0.0
    return {"error_rms": rms, "error_max_check": worst, "error_sampling_rms": samp,
            "error_interp_rms": float(np.sqrt(max(rms ** 2 - samp ** 2, 0.0))),
            "check_points": int(n), "hard_fraction": hard_frac}

"""Paced casting for the adaptive bake: E at points (evaluate), the surface on cut edges
(surface_points), and the driver that answers the refinement's requests in paced steps
(bake_common.Pace), yielding progress now and then.
"""

from __future__ import annotations

import time

import numpy as np

from ..physics.adaptive_refine import PointReply, SurfaceReply, SurfaceRequest
from ..physics.directions import overcast_directions
from ..physics.illuminance import illuminance
from ..physics.params import RainParams
from ..physics.sky import open_sky_illuminance
from .bake_common import Pace, confirm_inside, cores, threaded
from .geometry import Occluder

#: Inside-geometry pre-test: every INSIDE_STRIDE-th direction.
INSIDE_STRIDE = 16
#: Screened evaluations (the refinement's ``screen`` option) use this share of the directions.
SCREEN_FRACTION = 1.0 / 4.0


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


def evaluate_paced(occ: Occluder, P: np.ndarray, dirs: np.ndarray, p: RainParams, pace: Pace,
                   span=(0.0, 0.0), msg: str = "evaluating"):
    """Generator: evaluate() at P in paced steps, yielding (fraction in ``span``, message) now
    and then; returns E, valid, standard error and rays cast per point."""
    N = len(P)
    E, valid, err, rays = np.empty(N), np.ones(N, bool), np.zeros(N), np.zeros(N)
    for s, e in pace.spans(N, len(dirs)):
        n0, t = occ.rays_cast, time.perf_counter()
        E[s:e], valid[s:e], err[s:e], rays[s:e] = evaluate(occ, P[s:e], dirs, p, per_point=True)
        pace.record(occ.rays_cast - n0, time.perf_counter() - t)
        if pace.due():
            yield span[0] + (span[1] - span[0]) * e / N, f"{msg}: {e:,}/{N:,} points"
    return E, valid, err, rays


def surface_paced(occ: Occluder, req: SurfaceRequest, dirs, p: RainParams, pace: Pace, f):
    """Generator: surface_points on the request's edges and E just outside each surface, in
    paced steps (progress fraction f); returns (t, E_w)."""
    U, V = req.outside, req.inside
    t, W = np.ones(len(U)), np.array(U, np.float64)
    for s, e in pace.spans(len(U), 1):
        t[s:e], W[s:e] = surface_points(occ, U[s:e], V[s:e])
        if pace.due():
            yield f, f"locating the surface on {len(U):,} cut edges"
    Ew, _, _, _ = yield from evaluate_paced(occ, W, dirs, p, pace, (f, f), "surface values")
    return t, Ew


def drive(gen, occ: Occluder, dirs, p: RainParams, pace: Pace, levels: int, span,
          label: str = "level"):
    """Answer refine_iter's requests with paced ray casts, yielding progress within ``span``;
    returns what the generator returns, the standard errors of its full evaluations (lux, in
    order) and the rays the surface search cast."""
    sdirs = overcast_directions(max(1, int(round(len(dirs) * SCREEN_FRACTION))), p.seed + 7)
    errs: list[np.ndarray] = []
    step, surface_rays = 0, 0

    def at(x):
        return span[0] + (span[1] - span[0]) * min(1.0, x / (max(levels, 1) + 1))
    arrange = f"adaptive bake: {label}, arranging the cells"
    yield span[0], f"adaptive bake: {label}"
    kind, req = yield from threaded(lambda: _step(gen, None), span[0], arrange)
    while kind == "request":
        if isinstance(req, SurfaceRequest):  # where the surface is on the cut edges
            n0 = occ.rays_cast
            t, Ew = yield from surface_paced(occ, req, dirs, p, pace, at(levels + 0.5))
            surface_rays += occ.rays_cast - n0
            reply = SurfaceReply(t=t, E=Ew)
        else:
            d, msg = (sdirs, "screening") if req.screen else (dirs, f"{label}, level {step}")
            E, valid, err, r = yield from evaluate_paced(occ, req.points, d, p, pace,
                                                         (at(step), at(step + 1)), msg)
            if not req.screen:
                errs.append(err)
                step += 1
            reply = PointReply(E=E, valid=valid, noise=err, cost=r + 1.0)
        # The refinement's own array work (sorting, testing, finalizing) runs in a thread:
        # for a million points it takes seconds.
        kind, req = yield from threaded(lambda r=reply: _step(gen, r), at(step), arrange)
    return req, errs, surface_rays


def _step(gen, value):
    """("request", the next request) or ("done", the return value) of gen.send(value)."""
    try:
        return "request", gen.send(value)
    except StopIteration as stop:
        return "done", stop.value

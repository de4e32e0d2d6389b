"""Shadow rays toward the scene's lights through the scene's BVHTree, and the per-scene cache of
each light's visibility lattice (physics/light_shadow.py).

The occluder holds the geometry that casts shadows in Cycles: what renders, less objects whose
Shadow ray visibility is off (a lamp's glass, a window pane) and the add-on's own. It is built
the first time a frame needs a shadow ray and kept, with every light's lattice, while the
geometry's token (each shadow-casting object's name, data and world matrix) stays the same; a
light's lattice is kept while the light does not move or change shape. Geometry deformed
without moving (an armature, a shape key) keeps the old token: set the streaks up again.
Frames are answered in-process (no fork from a frame handler).
"""

from __future__ import annotations

import contextlib
import hashlib

import numpy as np

from ..physics.drop_lighting import skipped, unoccluded
from ..physics.light_shadow import MAX_NODES, FrameLookup, LightShadow, exact
from ..physics.lights import LUMA
from . import units
from .geometry import (GEOMETRY_TYPES, Occluder, _worker_count, is_own, own_objects,
                       scene_depsgraph, scene_triangles)
from .lights import light_digest, scene_lights

#: m: a shadow ray stops this short of its point on the light (a light on a wall, a shop
#: window's light flush with its glass, must not be shadowed by that surface).
END_MARGIN = 1e-3

#: The visibility lattice's spacing, as a fraction of the map's lattice spacing (bench_lights
#: compares 0.5 and 1: about the same share of drops in cut cells, eight times the nodes).
SPACING_FACTOR = 1.0

#: scene pointer -> {"token", "occ", "shadows": {digest: LightShadow}}
_CACHE: dict = {}


def clear_cache() -> None:
    _CACHE.clear()


def geometry_token(scene, depsgraph) -> str:
    """A cheap hash of where the shadow-casting geometry is (names, data and world matrices,
    and the unit scale that turns them into the occluder's metres)."""
    h = hashlib.sha1(repr(units.scale(scene)).encode())
    own = own_objects()
    for inst in depsgraph.object_instances:
        ob = inst.object
        if ob.type not in GEOMETRY_TYPES:
            continue
        orig = ob.original
        if orig.hide_render or is_own(orig, own) or not getattr(orig, "visible_shadow", True):
            continue
        h.update(f"{orig.name}|{ob.data.name if ob.data else ''}|{inst.is_instance}".encode())
        h.update(np.asarray(inst.matrix_world, np.float64).tobytes())
    return h.hexdigest()[:16]


def blocked_by(occ: Occluder):
    """``blocked(origins, dirs, lengths) -> (K,) bool``: does each segment from an origin
    along a unit direction, up to its length (inf: a ray), stop short of END_MARGIN before its
    end, hit the occluder? Rays that miss the geometry's box are not cast."""
    def blocked(O, D, L):
        O = np.asarray(O, np.float64).reshape(-1, 3)
        D = np.asarray(D, np.float64).reshape(-1, 3)
        L = np.asarray(L, np.float64).reshape(-1)
        out = np.zeros(len(O), bool)
        if occ.bvh is None or len(O) == 0:
            return out
        seg = np.minimum(L - END_MARGIN - 1e-6 * np.where(np.isfinite(L), L, 0.0),
                         _box_exit(occ, O, D))
        idx = np.nonzero(seg > 0.0)[0]
        out[idx] = _cast(occ, (O[idx] - occ.origin).tolist(), D[idx].tolist(),
                         seg[idx].tolist())
        return out
    return blocked


def _cast(occ: Occluder, O: list, D: list, S: list) -> list:
    """Segments in the tree's local frame: hit or not. Hits nearer than occ.eps (the surface a
    drop or a node lies on) are stepped over, at most a few times."""
    from mathutils import Vector

    rc, eps = occ.bvh.ray_cast, occ.eps
    out = []
    for o, d, dist in zip(O, D, S):
        dv = Vector(d)
        loc, _, _, t = rc(Vector(o), dv, dist)
        steps = 0
        while loc is not None and t < eps and steps < 4:
            dist -= t + eps
            if dist <= 0:
                loc = None
                break
            loc, _, _, t = rc(loc + dv * eps, dv, dist)
            steps += 1
        out.append(loc is not None)
    return out


def _box_exit(occ: Occluder, O, D) -> np.ndarray:
    """How far each ray runs inside the geometry's box (0 where it misses it)."""
    lo, hi = occ.lo - 2 * occ.eps, occ.hi + 2 * occ.eps
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / D
        t1, t2 = (lo - O) * inv, (hi - O) * inv
    t1 = np.nan_to_num(t1, nan=-np.inf)
    t2 = np.nan_to_num(t2, nan=np.inf)
    zero = D == 0
    outside = (O < lo) | (O > hi)
    tmin = np.where(zero, np.where(outside, np.inf, -np.inf), np.minimum(t1, t2)).max(axis=1)
    tmax = np.where(zero, np.where(outside, -np.inf, np.inf), np.maximum(t1, t2)).min(axis=1)
    return np.where(tmax > np.maximum(tmin, 0.0), tmax, 0.0)


def for_frame(scene, p, depsgraph=None):
    """(lights, visibility) for this frame: the lights that light the rain and
    ``visibility(i, points) -> fractions`` through each light's cached lattice."""
    if depsgraph is None:
        depsgraph = scene_depsgraph(scene)
    lights = scene_lights(scene, depsgraph)
    if not lights:
        return [], None
    token = geometry_token(scene, depsgraph)
    spacing = SPACING_FACTOR * float(p.lattice_spacing)
    entry = _CACHE.get(scene.as_pointer())
    if entry is None or entry["token"] != token or entry["spacing"] != spacing:
        entry = _entry(scene, token, spacing)
        _CACHE[scene.as_pointer()] = entry
    shadows = {}
    keys = [light_digest(light) for light in lights]
    for light, key in zip(lights, keys):
        sh = entry["shadows"].get(key)
        if sh is None:
            sh = LightShadow(light, spacing, entry["blocked"])
        sh.exact_edges = bool(p.light_exact)
        sh.cast_nodes = _parallel_nodes(entry, light) if _PARALLEL else None
        shadows[key] = sh
    entry["shadows"] = shadows
    order = [shadows[key] for key in keys]

    def visibility(i, P):
        return order[i](P)
    visibility.shadows = order
    visibility.frame = lambda P: FrameLookup(order, P)
    return lights, visibility


def _entry(scene, token: str, spacing: float) -> dict:
    """A cache entry whose occluder is built by the first shadow ray that needs it."""
    entry = {"token": token, "spacing": spacing, "occ": None, "shadows": {}}

    def blocked(O, D, L):
        if entry["occ"] is None:
            occ = Occluder(*scene_triangles(scene, casts_shadow=True))
            entry["occ"], entry["cast"] = occ, blocked_by(occ)
        return entry["cast"](O, D, L)
    entry["blocked"] = blocked
    return entry


_JOB = None
#: True while rain is set up (not in a frame handler): new nodes are cast in forked workers.
_PARALLEL = False


@contextlib.contextmanager
def parallel_nodes():
    """Within the block, the visibility nodes a frame needs (the lattice's finer nodes in cut
    cells) are cast in forked workers: for Set Up, never for a frame handler."""
    global _PARALLEL
    _PARALLEL = True
    try:
        yield
    finally:
        _PARALLEL = False


def _parallel_nodes(entry, light):
    def cast(P):
        entry["blocked"](P[:1], np.array([[0.0, 0.0, 1.0]]), np.array([1.0]))  # the tree
        return _cast_nodes(light, P, entry["cast"])
    return cast


def _bake_chunk(span):
    light, nodes, blocked = _JOB
    return exact(light, nodes[span[0]:span[1]], blocked)


def prebake(scene, p, bounds, sample_E=None, depsgraph=None) -> int:
    """Cast the visibility lattice's nodes over the box ``bounds`` ahead of the frames, for
    each light where the skipping rule (drop_lighting.skipped, with the sky's E from
    ``sample_E``, 0 without) keeps it at a node or a neighbour, in forked workers (never from
    a frame handler). Frames then read the lattice. Returns the nodes cast."""
    if p.method != "PHYSICAL":
        return 0
    lights, vis = for_frame(scene, p, depsgraph)
    if not lights:
        return 0
    entry = _CACHE[scene.as_pointer()]
    h = entry["spacing"]
    a = np.floor(np.asarray(bounds[0]) / h).astype(np.int64)
    b = np.floor(np.asarray(bounds[1]) / h).astype(np.int64) + 1
    shape = tuple(b - a + 1)
    if np.prod(shape) > MAX_NODES:
        return 0
    P = (np.indices(shape).reshape(3, -1).T + a) * h
    E = unoccluded(lights, P)
    sky = np.zeros(len(P)) if sample_E is None else np.asarray(sample_E(P), np.float64)
    luma = np.array([float(LUMA @ np.asarray(lt.color)) for lt in lights])
    keep = ~skipped(E * luma, sky, float(p.light_threshold))
    entry["blocked"](P[:1], np.array([[0.0, 0.0, 1.0]]), np.array([1.0]))   # build the tree
    total = 0
    for i, light in enumerate(lights):
        sh = vis.shadows[i]
        if not light.cast_shadow:
            continue
        sh._cover(a, b)
        o = a - sh.lo
        sub = sh.grid[o[0]:o[0] + shape[0], o[1]:o[1] + shape[1], o[2]:o[2] + shape[2]]
        todo = np.argwhere(_dilate(keep[:, i].reshape(shape)) & np.isnan(sub))
        if len(todo):
            sub[tuple(todo.T)] = _cast_nodes(light, (todo + a) * h, entry["cast"])
            sh.counts["nodes"] += len(todo)
            sh.changed()
            total += len(todo)
    return total


def _cast_nodes(light, nodes: np.ndarray, blocked) -> np.ndarray:
    """``exact`` at the nodes, in forked workers that inherit the tree when there are many."""
    import multiprocessing

    global _JOB
    spans = [(s, min(len(nodes), s + 2000)) for s in range(0, len(nodes), 2000)]
    workers = _worker_count(None, 1 << 30)
    _JOB = (light, nodes, blocked)
    try:
        if workers > 1 and len(spans) > 1:
            with multiprocessing.get_context("fork").Pool(min(workers, len(spans))) as pool:
                return np.concatenate(pool.map(_bake_chunk, spans))
        return np.concatenate([_bake_chunk(sp) for sp in spans])
    finally:
        _JOB = None


def _dilate(m: np.ndarray) -> np.ndarray:
    """A boolean grid grown by one node along each axis (a drop's cell needs all 8 corners)."""
    out = m.copy()
    for ax in range(3):
        for shift in (1, -1):
            out |= np.roll(m, shift, axis=ax) & _not_wrapped(m.shape, ax, shift)
    return out


def _not_wrapped(shape, ax: int, shift: int) -> np.ndarray:
    edge = np.ones(shape, bool)
    idx = [slice(None)] * 3
    idx[ax] = 0 if shift > 0 else -1
    edge[tuple(idx)] = False
    return edge


def frame_stats(scene) -> dict:
    """The cached lattices' tallies: drop-light answers read from the lattice ('known'),
    interpolated in cut cells, cast ('exact'), and lattice nodes cast."""
    entry = _CACHE.get(scene.as_pointer())
    out = {"known": 0, "interpolated": 0, "exact": 0, "nodes": 0, "fine": 0, "lights": 0}
    if entry is not None:
        for sh in entry["shadows"].values():
            out["lights"] += 1
            for k in ("known", "interpolated", "exact", "nodes", "fine"):
                out[k] += sh.counts[k]
    return out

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

import hashlib

import numpy as np

from ..physics.light_shadow import LightShadow
from .geometry import GEOMETRY_TYPES, Occluder, is_own, scene_triangles
from .lights import light_digest, scene_lights

#: m: a shadow ray stops this short of its point on the light (a light on a wall, a shop
#: window's light flush with its glass, must not be shadowed by that surface).
END_MARGIN = 1e-3

#: scene pointer -> {"token", "occ", "shadows": {digest: LightShadow}}
_CACHE: dict = {}


def clear_cache() -> None:
    _CACHE.clear()


def geometry_token(scene, depsgraph) -> str:
    """A cheap hash of where the shadow-casting geometry is (names, data and world matrices)."""
    h = hashlib.sha1()
    for inst in depsgraph.object_instances:
        ob = inst.object
        if ob.type not in GEOMETRY_TYPES:
            continue
        orig = ob.original
        if orig.hide_render or is_own(orig) or not getattr(orig, "visible_shadow", True):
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
        for k in np.nonzero(seg > 0.0)[0].tolist():
            out[k] = _hits(occ, O[k] - occ.origin, D[k], float(seg[k]))
        return out
    return blocked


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


def _hits(occ: Occluder, o, d, dist: float) -> bool:
    """One segment in the tree's local frame; hits nearer than occ.eps (the surface a drop or
    a node lies on) are stepped over, at most a few times."""
    from mathutils import Vector

    o, d = Vector(o), Vector(d)
    rc = occ.bvh.ray_cast
    loc, _, _, t = rc(o, d, dist)
    steps = 0
    while loc is not None and t < occ.eps and steps < 4:
        dist -= t + occ.eps
        if dist <= 0:
            return False
        o = loc + d * occ.eps
        loc, _, _, t = rc(o, d, dist)
        steps += 1
    return loc is not None


def for_frame(scene, p, depsgraph=None):
    """(lights, visibility) for this frame: the lights that light the rain and
    ``visibility(i, points) -> fractions`` through each light's cached lattice."""
    import bpy

    if depsgraph is None:
        depsgraph = bpy.context.evaluated_depsgraph_get()
    lights = scene_lights(scene, depsgraph)
    if not lights:
        return [], None
    token = geometry_token(scene, depsgraph)
    entry = _CACHE.get(scene.as_pointer())
    if entry is None or entry["token"] != token or entry["spacing"] != p.lattice_spacing:
        entry = _entry(scene, token, float(p.lattice_spacing))
        _CACHE[scene.as_pointer()] = entry
    shadows = {}
    for light in lights:
        key = light_digest(light)
        shadows[key] = entry["shadows"].get(key) or LightShadow(light, entry["spacing"],
                                                                 entry["blocked"])
    entry["shadows"] = shadows
    order = [shadows[light_digest(lt)] for lt in lights]

    def visibility(i, P):
        return order[i](P)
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


def frame_stats(scene) -> dict:
    """The cached lattices' tallies: drops answered by the lattice and by rays, nodes cast."""
    entry = _CACHE.get(scene.as_pointer())
    out = {"known": 0, "exact": 0, "nodes": 0, "lights": 0}
    if entry is not None:
        for sh in entry["shadows"].values():
            out["lights"] += 1
            for k in ("known", "exact", "nodes"):
                out[k] += sh.counts[k]
    return out

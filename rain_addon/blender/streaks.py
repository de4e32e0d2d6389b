"""The per-frame raindrop streak layer: its collection, view layer, mesh, material and handler.

The physics is in physics/drops.py (the rain field and the streaks) and physics/rainshadow.py
(no rain under roofs); this module only reads the scene and writes Blender data:

- One mesh object in the scene's own add-on collection (named geometry.RAIN_COLLECTION, with
  a number in a second scene; flagged OWNED_KEY and found by its role property), rendered
  only in the view layer "Ambient Rain Streaks". In that layer every other top-level
  collection is a holdout, and the objects linked directly to the scene collection (whose
  layer collection cannot be a holdout) are also linked into an add-on collection that is,
  so the scene occludes the streaks exactly. The user's view layers exclude both collections.
  The compositor (blender/compositor.py) alpha-overs the layer onto the hazed picture.
- The mesh has a fixed capacity of quads (doubling when it must grow, halved back when a
  frame needs less than a quarter of it); a frame writes only the
  ``position`` attribute and two FACE attributes (rain_alpha, rain_emission), unused quads
  collapsed to a point. The material mixes Transparent and Emission by rain_alpha.
- A @persistent frame_change_post handler updates it for the evaluated camera of the frame
  (post, not pre: before the frame's evaluation the camera is still where it was on the last
  frame; what the handler changes is evaluated in the same frame update, in the viewport and
  in render(animation=True) alike). Subframes (motion-blur steps) are skipped, so every
  motion step sees the integer frame's streaks (a streak already is the drop's motion over
  the shutter; Cycles does not blur a mesh moved by a handler).
- The rain-shadow maps (one per class of fall directions: with wind, small drops fall more
  slanted than large ones) are baked once (build_streaks, or when missing or stale) and saved
  in the scene as an ID property.
"""

from __future__ import annotations

import itertools
import time

import bpy
import numpy as np

from ..physics import drops as drops_mod
from ..physics.camera import CameraModel
from ..physics.errors import RainError
from ..physics.rainshadow import (NO_BLOCKER, RainShadow, RainShadowSet, column_centres,
                                  column_rays, direction_classes, grid_for_bounds)
from ..physics.sky import open_sky_illuminance
from . import camera as cam_mod
from .geometry import OWNED_KEY, RAIN_COLLECTION, Occluder, geometry_digest, scene_triangles

try:  # the project's one photometric scale (lux -> Blender units)
    from ..physics.photometry import LUMINOUS_EFFICACY
except ImportError:  # pragma: no cover - kept equal to physics/photometry.py
    LUMINOUS_EFFICACY = 110.0

VIEW_LAYER = "Ambient Rain Streaks"
HOLDOUT_COLLECTION = "Ambient Rain Holdout"
OBJECT_NAME = "Ambient Rain Streaks"
MATERIAL_NAME = "Ambient Rain Streaks"
ALPHA_ATTR, EMISSION_ATTR = "rain_alpha", "rain_emission"
OBJECT_KEY = "ambient_rain_streaks_object"     # scene -> the streak object
SHADOW_KEY = "ambient_rain_rainshadow"         # scene -> the rain-shadow map
STATE_KEY = "ambient_rain_streaks_state"       # scene -> what build_streaks changed
#: Cycles transparent bounces needed where streaks overlap (raised, never lowered). Also the
#: minimum transparent bounces: Cycles' Russian roulette on transparent bounces (its default
#: min_transparent_bounces = 0) ends some paths behind a half-opaque streak, which with a
#: transparent film overstates the layer's alpha against its emission (measured: rgb / (e alpha)
#: down to 0.83 for opacity-0.5 streaks, tests/blender/test_streaks.py conventional test).
TRANSPARENT_BOUNCES = 64
MIN_CAPACITY = 1024

#: Timings (s) of the last update, for the benchmark.
LAST_TIMINGS: dict = {}
#: What the mesh of each scene was last written for: frame_set() and renders run the frame
#: handlers once per depsgraph (one per view layer), and one write per frame is enough.
_WRITTEN: dict = {}
#: Per streak mesh: reusable upload buffers (positions, alpha, emission, quads in use).
_BUFFERS: dict = {}
#: Per scene: (bake id, RainShadowSet) of the last loaded rain-shadow maps.
_SHADOW_CACHE: dict = {}
_BAKE_COUNT = itertools.count()


# --- Reading the scene -----------------------------------------------------------------------

def _camera_model(scene, depsgraph=None):
    """CameraModel of the scene camera evaluated in ``depsgraph`` (default: the context's)."""
    cam = scene.camera
    if cam is None:
        raise RainError("the scene has no camera: add one and make it the scene camera")
    if cam.type != "CAMERA" or cam.data.type != "PERSP":
        raise RainError(f"camera '{cam.name}' must be a perspective camera for rain streaks")
    dg = depsgraph or bpy.context.evaluated_depsgraph_get()
    ev = cam.evaluated_get(dg)
    c = np.array([tuple(v) for v in ev.data.view_frame(scene=scene)])
    zc = -c[:, 2]
    sx, sy = c[:, 0] / zc, c[:, 1] / zc
    return CameraModel(
        matrix=np.array(ev.matrix_world, np.float64),
        frame=(float(sx.min()), float(sx.max()), float(sy.min()), float(sy.max())),
        resolution=cam_mod.render_resolution(scene), clip_start=float(ev.data.clip_start),
        clip_end=float(ev.data.clip_end))


def frame_time(scene, frame) -> float:
    """Seconds of a frame: frame / (fps / fps_base)."""
    r = scene.render
    return float(frame) * float(r.fps_base) / float(r.fps)


def exposure(scene) -> float:
    """Shutter time T (s) = motion_blur_shutter (frames) / fps; 0 is allowed."""
    r = scene.render
    return max(0.0, float(r.motion_blur_shutter)) * float(r.fps_base) / float(r.fps)


# --- The rain-shadow map ---------------------------------------------------------------------

def load_shadow(scene) -> RainShadowSet | None:
    """The scene's rain-shadow maps (kept in memory between frames until the next bake)."""
    d = scene.get(SHADOW_KEY)
    if d is None or "count" not in d:
        return None
    tag = str(d["info"].get("bake_id", "")) if "info" in d else ""
    hit = _SHADOW_CACHE.get(scene.as_pointer())
    if hit is not None and hit[0] == tag and tag:
        return hit[1]
    sh = RainShadowSet.from_dict(d)
    _SHADOW_CACHE[scene.as_pointer()] = (tag, sh)
    return sh


def _shadow_classes(p) -> tuple[np.ndarray, np.ndarray]:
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

    from .geometry import _worker_count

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
    directions, bin_class = _shadow_classes(p)
    V, T = scene_triangles(scene, depsgraph)
    occ = Occluder(V, T)
    sh = RainShadowSet(maps=[_bake_one(occ, d, bounds, parallel) for d in directions],
                       bin_class=bin_class,
                       info={"geometry_digest": geometry_digest(V, T),
                             "bounds_min": [float(v) for v in bounds[0]],
                             "bounds_max": [float(v) for v in bounds[1]],
                             "bake_id": f"{time.time_ns()}-{next(_BAKE_COUNT)}"})
    scene[SHADOW_KEY] = sh.to_dict()
    _SHADOW_CACHE.pop(scene.as_pointer(), None)
    return sh


def _near_box(cam, p):
    far = float(min(cam.clip_end, cam.visible_distance(p.drop_max_diameter / 1000.0)))
    c = cam.corners(cam.clip_start, far)
    return c.min(axis=0) - 1.0, c.max(axis=0) + 1.0


def shadow_for(scene, p, cam=None, depsgraph=None) -> RainShadowSet:
    """The stored rain-shadow maps, re-baked when the fall directions changed or the camera's
    near region leaves them (the grids are world-aligned, so a re-bake changes no column)."""
    sh = load_shadow(scene)
    fresh = sh is not None and sh.matches(*_shadow_classes(p))
    if fresh and (cam is None or sh.covers(*_near_box(cam, p))):
        return sh
    if cam is None:
        cam = _camera_model(scene, depsgraph)
    lo, hi = _near_box(cam, p)
    if fresh:
        lo = np.minimum(lo, sh.info.get("bounds_min", lo))
        hi = np.maximum(hi, sh.info.get("bounds_max", hi))
    return bake_shadow(scene, p, (lo, hi), depsgraph)


def shadow_status(scene) -> str:
    """'missing', 'fresh' or 'stale' (fall directions or geometry changed since the bake)."""
    from . import settings
    sh = load_shadow(scene)
    if sh is None:
        return "missing"
    if not sh.matches(*_shadow_classes(settings.params_from_scene(scene))):
        return "stale"
    V, T = scene_triangles(scene)
    return "fresh" if sh.info.get("geometry_digest") == geometry_digest(V, T) else "stale"


# --- The drops of a frame --------------------------------------------------------------------

def _sky_sampler(p, step: float = 0.25):
    """Open-sky E(z) (lux), linear between heights at multiples of ``step`` metres (the closed
    form costs a quadrature per point; world-fixed nodes keep a drop's value independent of
    which other drops are in the frame)."""
    def sky_E(z):
        z = np.asarray(z, np.float64)
        if len(z) == 0:
            return z
        k0, k1 = int(np.floor(z.min() / step)), int(np.ceil(z.max() / step)) + 1
        zs = np.arange(k0, k1 + 1) * step
        return np.interp(z, zs, open_sky_illuminance(zs, p))
    return sky_E


def _layer(scene, frame, depsgraph=None, cam=None) -> dict:
    from .. import api
    from . import settings
    t0 = time.perf_counter()
    p = settings.params_from_scene(scene)
    cam = cam or _camera_model(scene, depsgraph)
    sh = shadow_for(scene, p, cam, depsgraph)
    amap = api.ambient_map(scene) if p.method == "PHYSICAL" else None
    t1 = time.perf_counter()
    L = drops_mod.streak_layer(p, cam, frame_time(scene, frame), exposure(scene), shadow=sh,
                               sample_E=amap.sample if amap is not None else None,
                               sky_E=_sky_sampler(p), timings=LAST_TIMINGS)
    L["camera"] = cam
    LAST_TIMINGS.update(inputs=t1 - t0, layer=time.perf_counter() - t1)
    return L


def streaks_for_frame(scene, frame) -> dict:
    """The drops of ``frame`` as numpy arrays: positions (N, 3) m at the frame's time (the middle
    of the shutter), velocities (N, 3) m/s, diameters (N,) m, E_R (N,) lux, opacity (N,),
    emission (N,) cd/m^2 (k E_R), widths (N,) m, ids (N,) uint64, bins (N,) size bins,
    depth (N,) m, and time (s), exposure (s), count_total (resolvable drops before the drop
    budget; an unbiased float estimate when the budget thinned the field), budget_scale
    (count_total / N, the opacity factor) and light_source ('map', 'open sky' or 'constant').

    The scene's current frame is left as it is (it is stepped to ``frame`` and back with the
    add-on's handlers quiet when the camera is animated)."""
    frame = int(frame)
    if frame == scene.frame_current or not _camera_animated(scene):
        return _strip(_layer(scene, frame))
    with cam_mod.frames_sampled(scene):
        scene.frame_set(frame)
        cam = _camera_model(scene)
    return _strip(_layer(scene, frame, cam=cam))


def _strip(L: dict) -> dict:
    L.pop("camera", None)
    L.pop("u_keep", None)
    return L


def _camera_animated(scene) -> bool:
    cam = scene.camera
    return cam is not None and (cam_mod._is_animated(cam) or (
        cam.data is not None and cam.data.animation_data is not None))


# --- Blender data ----------------------------------------------------------------------------

def _material():
    mat = bpy.data.materials.get(MATERIAL_NAME)
    if mat is not None and mat.get(OWNED_KEY):
        return mat
    mat = bpy.data.materials.new(MATERIAL_NAME)
    mat[OWNED_KEY] = True
    if hasattr(mat, "surface_render_method"):
        mat.surface_render_method = "BLENDED"
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    mix = nt.nodes.new("ShaderNodeMixShader")
    tr = nt.nodes.new("ShaderNodeBsdfTransparent")
    em = nt.nodes.new("ShaderNodeEmission")
    a = nt.nodes.new("ShaderNodeAttribute")
    e = nt.nodes.new("ShaderNodeAttribute")
    a.attribute_type = e.attribute_type = "GEOMETRY"
    a.attribute_name, e.attribute_name = ALPHA_ATTR, EMISSION_ATTR
    tr.inputs["Color"].default_value = (1, 1, 1, 1)
    em.inputs["Color"].default_value = (1, 1, 1, 1)
    for n, x, y in ((a, -600, 200), (e, -600, -200), (tr, -300, 100), (em, -300, -100),
                    (mix, 0, 0), (out, 250, 0)):
        n.location = (x, y)
    L = nt.links
    L.new(a.outputs["Fac"], mix.inputs["Fac"])
    L.new(e.outputs["Fac"], em.inputs["Strength"])
    L.new(tr.outputs["BSDF"], mix.inputs[1])
    L.new(em.outputs["Emission"], mix.inputs[2])
    L.new(mix.outputs["Shader"], out.inputs["Surface"])
    return mat


ROLE_KEY = "ambient_rain_role"
_COLLECTION_NAMES = {"rain": RAIN_COLLECTION, "holdout": HOLDOUT_COLLECTION}


def _find_collection(scene, role: str):
    """This scene's own collection of a role ('rain' or 'holdout'), or None. Each scene has
    its own (a shared one would put one scene's streaks and objects into another scene)."""
    for coll in scene.collection.children:
        if coll.get(ROLE_KEY) == role and coll.get(OWNED_KEY):
            return coll
    return None


def _collection(scene, role: str):
    coll = _find_collection(scene, role)
    if coll is None:
        # The first gets RAIN_COLLECTION's exact name; Blender numbers the ones of other scenes.
        coll = bpy.data.collections.new(_COLLECTION_NAMES[role])
        coll[OWNED_KEY] = True
        coll[ROLE_KEY] = role
        scene.collection.children.link(coll)
    return coll


def _set_capacity(me, n_quads: int) -> None:
    """Rebuild the mesh as n_quads separate quads (4 vertices each) at the origin."""
    me.clear_geometry()
    me.vertices.add(4 * n_quads)
    me.loops.add(4 * n_quads)
    me.polygons.add(n_quads)
    me.loops.foreach_set("vertex_index", np.arange(4 * n_quads, dtype=np.int32))
    me.polygons.foreach_set("loop_start", np.arange(0, 4 * n_quads, 4, dtype=np.int32))
    me.update(calc_edges=True)
    for name in (ALPHA_ATTR, EMISSION_ATTR):
        if me.attributes.get(name) is None:
            me.attributes.new(name, "FLOAT", "FACE")
    me[OWNED_KEY] = True


def _object(scene, create: bool = False):
    ob = scene.get(OBJECT_KEY)
    if ob is not None and isinstance(ob, bpy.types.Object) and ob.name in bpy.data.objects:
        return ob
    if not create:
        return None
    me = bpy.data.meshes.new(OBJECT_NAME)
    _set_capacity(me, MIN_CAPACITY)
    me.materials.append(_material())
    ob = bpy.data.objects.new(OBJECT_NAME, me)
    ob[OWNED_KEY] = True
    # Streaks are seen by the camera only: no shadows, no light on anything else.
    for flag in ("visible_shadow", "visible_diffuse", "visible_glossy", "visible_transmission",
                 "visible_volume_scatter"):
        if hasattr(ob, flag):
            setattr(ob, flag, False)
    _collection(scene, "rain").objects.link(ob)
    scene[OBJECT_KEY] = ob
    return ob


def write_mesh(ob, L: dict) -> None:
    """Upload one frame's streaks: positions and the two face attributes (the mesh grows by
    doubling when needed, shrinking below a quarter; unused quads collapse onto the object's
    origin)."""
    t0 = time.perf_counter()
    me = ob.data
    cam = L["camera"]
    origin = np.round(cam.position / 64.0) * 64.0  # float32 precision far from the origin
    n = len(L["positions"])
    cap = len(me.polygons)
    if n > cap or (cap > MIN_CAPACITY and 4 * n < cap):
        # Grow by doubling; shrink only below a quarter (no rebuild back and forth), so
        # the renderer is not left with a large mesh of collapsed quads.
        new = MIN_CAPACITY
        while new < n:
            new *= 2
        _set_capacity(me, max(new, MIN_CAPACITY))
        cap = len(me.polygons)
    buf = _BUFFERS.get(me.as_pointer())
    if buf is None or len(buf[1]) != cap:
        buf = [np.zeros((cap, 4, 3), np.float32), np.zeros(cap, np.float32),
               np.zeros(cap, np.float32), cap]
        _BUFFERS.clear()          # one streak mesh per scene; stale buffers are dropped
        _BUFFERS[me.as_pointer()] = buf
    pos, alpha, emis, used = buf
    drops_mod.streak_quads(cam, L["positions"], L["velocities"], L["diameters"],
                           L["widths"], L["exposure"], origin, out=pos)
    t1 = time.perf_counter()
    if used > n:                  # collapse the quads the last frame used and this one does not
        pos[n:used] = 0.0
        alpha[n:used] = 0.0
        emis[n:used] = 0.0
    buf[3] = n
    alpha[:n] = L["opacity"]
    np.multiply(L["emission"], 1.0 / LUMINOUS_EFFICACY, out=emis[:n], casting="unsafe")
    me.attributes["position"].data.foreach_set("vector", pos.ravel())
    me.attributes[ALPHA_ATTR].data.foreach_set("value", alpha)
    me.attributes[EMISSION_ATTR].data.foreach_set("value", emis)
    me.update_tag()
    if tuple(ob.location) != tuple(origin):
        ob.location = tuple(float(v) for v in origin)
    LAST_TIMINGS.update(quads=t1 - t0, upload=time.perf_counter() - t1, count=n)


def _key(scene, ob, cam) -> tuple:
    return (scene.as_pointer(), ob.as_pointer(), ob.data.as_pointer(), scene.frame_current,
            np.asarray(cam.matrix).tobytes(), cam.frame, cam.resolution, cam.clip_start,
            cam.clip_end, scene.render.fps, scene.render.fps_base,
            scene.render.motion_blur_shutter)


def update(scene, depsgraph=None, force: bool = True) -> bool:
    """Write the current frame's streaks into the scene's streak mesh (if it was built).
    With force=False nothing is done when the mesh already holds this frame for this camera
    (the frame handler runs once per view layer's depsgraph)."""
    ob = _object(scene)
    if ob is None:
        return False
    cam = _camera_model(scene, depsgraph)
    key = _key(scene, ob, cam)
    if not force and _WRITTEN.get(scene.as_pointer()) == key:
        return False
    _WRITTEN.pop(scene.as_pointer(), None)
    if not scene.rain.use_streaks:
        L = {"camera": cam, "positions": np.zeros((0, 3)),
             "velocities": np.zeros((0, 3)), "diameters": np.zeros(0), "widths": np.zeros(0),
             "exposure": 0.0, "opacity": np.zeros(0), "emission": np.zeros(0)}
    else:
        L = _layer(scene, scene.frame_current, depsgraph, cam=cam)
    write_mesh(ob, L)
    _WRITTEN[scene.as_pointer()] = key
    return True


# --- View layers -----------------------------------------------------------------------------

def _layer_collection(root, name: str):
    for lc in root.children:
        if lc.name == name:
            return lc
        found = _layer_collection(lc, name)
        if found is not None:
            return found
    return None


def _main_view_layer(scene):
    """The user's picture layer: the compositor's, else the first rendered other layer."""
    others = [v for v in scene.view_layers if v.name != VIEW_LAYER]
    for v in others:
        if v.use:
            return v
    return others[0] if others else None


def _mirror_exclude(lc, main_root) -> None:
    """Give a user collection, and its children, the exclusion it has in the user's layer: a
    collection left out of the picture must not hold out the rain either."""
    ref = _layer_collection(main_root, lc.name)
    if ref is not None:
        _set(lc, "exclude", ref.exclude)
    for child in lc.children:
        _mirror_exclude(child, main_root)


def _setup_view_layers(scene) -> None:
    """Streak layer: everything the user's layer renders is a holdout, the rain is not. Other
    layers: no rain collections."""
    hold = _collection(scene, "holdout")
    rain = _collection(scene, "rain")
    own = {rain.name, hold.name}
    top = {o.name for o in scene.collection.objects if not o.get(OWNED_KEY)}
    for ob in list(hold.objects):
        if ob.name not in top:            # moved away or unlinked from the scene since
            hold.objects.unlink(ob)
    for ob in scene.collection.objects:
        if ob.name in top and ob.name not in hold.objects:
            hold.objects.link(ob)
    vl = scene.view_layers.get(VIEW_LAYER)
    if vl is None:
        vl = scene.view_layers.new(VIEW_LAYER)
    _set(vl, "use", True)
    main = _main_view_layer(scene)
    for lc in vl.layer_collection.children:
        _set(lc, "holdout", lc.name != rain.name)
        if lc.name in own:
            _set(lc, "exclude", False)
        elif main is not None:
            _mirror_exclude(lc, main.layer_collection)
    for other in scene.view_layers:
        if other.name == VIEW_LAYER:
            continue
        for name in own:
            lc = _layer_collection(other.layer_collection, name)
            if lc is not None:
                _set(lc, "exclude", True)


def _set(owner, attr: str, value) -> None:
    """Assign only a changed value (render_init runs this: no needless depsgraph rebuild)."""
    if getattr(owner, attr) != value:
        setattr(owner, attr, value)


def _set_render_flags(scene, state: dict) -> None:
    """Cycles transparent bounces for overlapping streaks, and a locked interface while
    rendering (the frame handler writes a mesh; Blender's advice for handlers that change
    data during renders from the UI). The old values go into ``state`` for removal."""
    cy = getattr(scene, "cycles", None)
    if cy is not None and hasattr(cy, "transparent_max_bounces"):
        state.setdefault("transparent_max_bounces", int(cy.transparent_max_bounces))
        if cy.transparent_max_bounces < TRANSPARENT_BOUNCES:
            cy.transparent_max_bounces = TRANSPARENT_BOUNCES
    if cy is not None and hasattr(cy, "min_transparent_bounces"):
        state.setdefault("min_transparent_bounces", int(cy.min_transparent_bounces))
        if cy.min_transparent_bounces < TRANSPARENT_BOUNCES:
            cy.min_transparent_bounces = TRANSPARENT_BOUNCES
    state.setdefault("use_lock_interface", bool(scene.render.use_lock_interface))
    scene.render.use_lock_interface = True


def _restore_render_flags(scene, state) -> None:
    cy = getattr(scene, "cycles", None)
    if cy is not None and "transparent_max_bounces" in state:
        cy.transparent_max_bounces = int(state["transparent_max_bounces"])
    if cy is not None and "min_transparent_bounces" in state:
        cy.min_transparent_bounces = int(state["min_transparent_bounces"])
    if "use_lock_interface" in state:
        scene.render.use_lock_interface = bool(state["use_lock_interface"])


# --- Build and remove ------------------------------------------------------------------------

def build_streaks(scene):
    """Create (or refresh) the streak layer: collection, object, material, view layer with the
    scene as holdout, compositor slot, rain-shadow map; then draw the current frame.
    Returns the streak object. Raises RainError (before changing anything) on bad settings or
    a missing or non-perspective camera."""
    from . import settings
    p = settings.params_from_scene(scene)
    cam = _camera_model(scene)
    from .bake import near_region_bounds
    lo, hi = near_region_bounds(scene, p)
    lo = np.minimum(lo, _near_box(cam, p)[0])
    hi = np.maximum(hi, _near_box(cam, p)[1])
    bake_shadow(scene, p, (lo, hi), parallel=True)
    state = dict(scene.get(STATE_KEY, {}))
    ob = _object(scene, create=True)
    _setup_view_layers(scene)
    _set_render_flags(scene, state)
    scene[STATE_KEY] = state
    _compositor(scene, VIEW_LAYER)
    update(scene)
    return ob


def _compositor(scene, layer) -> None:
    try:
        from . import compositor
    except ImportError:
        return
    fn = getattr(compositor, "set_streak_layer", None)
    if fn is not None:
        fn(scene, layer)


def remove_streaks(scene) -> None:
    """Remove everything build_streaks made and restore what it changed."""
    _compositor(scene, None)
    ob = _object(scene)
    if ob is not None:
        me = ob.data
        bpy.data.objects.remove(ob)
        if me is not None and me.users == 0:
            bpy.data.meshes.remove(me)
    for key in (OBJECT_KEY, SHADOW_KEY):
        if key in scene:
            del scene[key]
    vl = scene.view_layers.get(VIEW_LAYER)
    if vl is not None and len(scene.view_layers) > 1:
        scene.view_layers.remove(vl)
    for role in ("holdout", "rain"):
        coll = _find_collection(scene, role)
        if coll is None:
            continue
        if role == "holdout":
            for o in list(coll.objects):
                coll.objects.unlink(o)
        if len(coll.objects) == 0 and len(coll.children) == 0:
            bpy.data.collections.remove(coll)
        else:
            scene.collection.children.unlink(coll)
    mat = bpy.data.materials.get(MATERIAL_NAME)
    if mat is not None and mat.get(OWNED_KEY) and mat.users == 0:
        bpy.data.materials.remove(mat)
    state = scene.get(STATE_KEY)
    if state is not None:
        _restore_render_flags(scene, state)
        del scene[STATE_KEY]


# --- Handlers --------------------------------------------------------------------------------

@bpy.app.handlers.persistent
def _on_frame_change(scene, depsgraph=None) -> None:
    # Motion-blur steps visit subframes (f - 0.25, f + 0.25: frame_current is then f - 1 or
    # f): the streaks stay those of the integer frame (they already are its shutter's motion).
    if cam_mod.SAMPLING_FRAMES or scene.frame_subframe != 0.0:
        return
    try:
        update(scene, depsgraph, force=False)
    except RainError as e:
        print(f"Ambient Rain: streaks not updated: {e}")


@bpy.app.handlers.persistent
def _on_depsgraph_update(scene, depsgraph=None) -> None:
    """The camera moved or changed between frames (in the viewport): redraw for it."""
    if cam_mod.SAMPLING_FRAMES or depsgraph is None or scene.camera is None:
        return
    cam = scene.camera
    ids = {cam.name, cam.data.name if cam.data is not None else ""}
    if not any(u.id.original.name in ids for u in depsgraph.updates
               if isinstance(u.id, (bpy.types.Object, bpy.types.Camera))):
        return
    if _object(scene) is None:
        return
    try:
        update(scene, depsgraph, force=False)
    except RainError as e:
        print(f"Ambient Rain: streaks not updated: {e}")


@bpy.app.handlers.persistent
def _on_load_or_render(*_args) -> None:
    """A loaded file or a starting render: write the next frame whatever was written before."""
    _WRITTEN.clear()
    _BUFFERS.clear()
    _SHADOW_CACHE.clear()


@bpy.app.handlers.persistent
def _on_render_init(scene, depsgraph=None) -> None:
    """Before a render: objects and collections added since build_streaks become holdouts of
    the streak layer too (and stay out of the user's layers)."""
    _on_load_or_render()
    if _object(scene) is not None and scene.view_layers.get(VIEW_LAYER) is not None:
        _setup_view_layers(scene)


def _hook(scene) -> None:
    """Settings or map changed: redraw the current frame's streaks."""
    if cam_mod.SAMPLING_FRAMES:
        return
    try:
        update(scene)
    except RainError as e:
        print(f"Ambient Rain: streaks not updated: {e}")


def _map_hook(scene) -> None:
    """A new ambient map was baked (often because the geometry changed): re-bake a stale
    rain-shadow map over its old region, then redraw."""
    if cam_mod.SAMPLING_FRAMES or _object(scene) is None:
        return
    try:
        sh = load_shadow(scene)
        if sh is not None and shadow_status(scene) == "stale":
            from . import settings
            p = settings.params_from_scene(scene)
            bake_shadow(scene, p, (np.asarray(sh.info["bounds_min"]),
                                   np.asarray(sh.info["bounds_max"])), parallel=True)
        update(scene)
    except RainError as e:
        print(f"Ambient Rain: streaks not updated: {e}")


def _drop_hook(lst, hook) -> None:
    """Remove hook, and a stale copy from an earlier load of the add-on, from a hook list."""
    key = (__name__.rsplit(".", 1)[-1], hook.__qualname__)
    lst[:] = [h for h in lst if (getattr(h, "__module__", "").rsplit(".", 1)[-1],
                                 getattr(h, "__qualname__", "")) != key]


def register() -> None:
    from . import handlers, settings
    for lst, hook in ((settings.HOOKS["streaks"], _hook), (handlers.MAP_HOOKS, _map_hook)):
        _drop_hook(lst, hook)
        lst.append(hook)
    handlers.add_handler(bpy.app.handlers.frame_change_post, _on_frame_change)
    handlers.add_handler(bpy.app.handlers.load_post, _on_load_or_render)
    handlers.add_handler(bpy.app.handlers.render_init, _on_render_init)
    handlers.add_handler(bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update)


def unregister() -> None:
    from . import handlers, settings
    for lst, hook in ((settings.HOOKS["streaks"], _hook), (handlers.MAP_HOOKS, _map_hook)):
        _drop_hook(lst, hook)
    handlers.remove_handler(bpy.app.handlers.frame_change_post, _on_frame_change)
    handlers.remove_handler(bpy.app.handlers.load_post, _on_load_or_render)
    handlers.remove_handler(bpy.app.handlers.render_init, _on_render_init)
    handlers.remove_handler(bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update)
    _WRITTEN.clear()
    _BUFFERS.clear()
    _SHADOW_CACHE.clear()

"""The per-frame raindrop streak layer: its collection, view layer, mesh, material and handler.

The physics is in physics/drops.py (the rain field and the streaks) and physics/rainshadow.py
(no rain under roofs); this module only reads the scene and writes Blender data:

- One mesh object in the scene's own add-on collection (named geometry.RAIN_COLLECTION, with
  a number in a second scene; flagged keys.OWNED and found by its role property), rendered in
  the picture layer as passes the compositor puts over the hazed picture, with a viewport
  twin (blender/streak_layer.py says how).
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

import time

import bpy
import numpy as np

from ..log import LOG
from ..physics import drops as drops_mod
from ..physics.drop_lighting import strength_and_colour
from ..physics.errors import RainError
from ..physics.photometry import LUMINOUS_EFFICACY
from ..physics.sky import open_sky_sampler
from . import camera as cam_mod
from .camera import exposure, frame_time
from . import handlers, keys, light_visibility, map_store, settings, units
from .bake_common import near_box, near_region_bounds
from . import rain_shadow_bake
from .rain_shadow_bake import bake_shadow, load_shadow, shadow_for, shadow_status  # noqa: F401
from .settings import params_from_scene
from . import compositor, streak_layer, streak_slot
from .sky_light import map_light
from .streak_material import (ALPHA_ATTR, COLOR_ATTR, EMISSION_ATTR,  # noqa: F401
                              MATERIAL_NAME, colour_node, streak_material)
from .streak_layer import (TRANSPARENT_BOUNCES, collection,  # noqa: F401
                           restore_render_flags, set_render_flags)


OBJECT_NAME = "Ambient Rain Streaks"
MIN_CAPACITY = 1024

#: Timings (s) of the last update, for the benchmark.
LAST_TIMINGS: dict = {}
#: What the mesh of each scene was last written for: frame_set() and renders run the frame
#: handlers once per depsgraph (one per view layer), and one write per frame is enough.
_WRITTEN: dict = {}
#: Per streak mesh: reusable upload buffers (positions, alpha, emission, quads in use).
_BUFFERS: dict = {}


# --- The drops of a frame --------------------------------------------------------------------

def _layer(scene, frame, depsgraph=None, cam=None) -> drops_mod.StreakLayer:
    t0 = time.perf_counter()
    p = params_from_scene(scene)
    cam = cam or cam_mod.camera_model(scene, depsgraph=depsgraph)
    sh = shadow_for(scene, p, cam, depsgraph)
    amap = map_store.load_map(scene) if p.method == "PHYSICAL" else None
    lights, vis = (light_visibility.for_frame(scene, p, depsgraph) if p.method == "PHYSICAL"
                   else ([], None))
    t1 = time.perf_counter()
    L = drops_mod.streak_layer(p, cam, frame_time(scene, frame), exposure(scene), shadow=sh,
                               sample_E=map_light(scene, amap, p) if amap is not None else None,
                               sky_E=open_sky_sampler(p), timings=LAST_TIMINGS, lights=lights,
                               light_visibility=vis)
    LAST_TIMINGS.update(inputs=t1 - t0, layer=time.perf_counter() - t1)
    return L


def streaks_for_frame(scene, frame) -> dict:
    """The drops of ``frame`` as numpy arrays: positions (N, 3) m at the frame's time (the middle
    of the shutter), velocities (N, 3) m/s, diameters (N,) m, E_R (N,) lux (E_R_sky plus
    the luminance of E_R_lights), E_R_sky (N,) lux (the map's part), E_R_lights (N, 3) lux
    (the scene lights' part, RGB), I_lights (N, 3) cd/m^2 (the drops' radiance from the
    lights), light_pairs (drop-light pairs lit), opacity (N,), emission (N, 3) cd/m^2 RGB
    (k E_R_sky + I_lights / r), widths (N,) m, ids (N,) uint64, bins (N,) size bins,
    depth (N,) m, and time (s), exposure (s), count_total (resolvable drops before the drop
    budget; an unbiased float estimate when the budget thinned the field), budget_scale
    (count_total / N, the opacity factor) and light_source ('map', 'open sky' or 'constant').

    The scene's current frame is left as it is (it is stepped to ``frame`` and back with the
    add-on's handlers quiet when the camera is animated)."""
    frame = int(frame)
    if frame == scene.frame_current or not cam_mod.is_animated(scene.camera):
        return _strip(_layer(scene, frame))
    with cam_mod.frames_sampled(scene):
        scene.frame_set(frame)
        cam = cam_mod.camera_model(scene)
    return _strip(_layer(scene, frame, cam=cam))


def _strip(L: drops_mod.StreakLayer) -> dict:
    d = L.as_dict()
    d.pop("u_keep", None)
    return d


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
    if me.attributes.get(COLOR_ATTR) is None:
        me.attributes.new(COLOR_ATTR, "FLOAT_COLOR", "FACE")
    me.attributes[COLOR_ATTR].data.foreach_set("color", np.ones(4 * n_quads, np.float32))
    me[keys.OWNED] = True


def _object(scene, create: bool = False):
    ob = scene.get(keys.STREAKS_OBJECT)
    if ob is not None and isinstance(ob, bpy.types.Object) and ob.name in bpy.data.objects:
        return ob
    if not create:
        return None
    me = bpy.data.meshes.new(OBJECT_NAME)
    _set_capacity(me, MIN_CAPACITY)
    me.materials.append(streak_material())
    ob = bpy.data.objects.new(OBJECT_NAME, me)
    ob[keys.OWNED] = True
    # Streaks are seen by the camera only: no shadows, no light on anything else.
    for flag in ("visible_shadow", "visible_diffuse", "visible_glossy", "visible_transmission",
                 "visible_volume_scatter"):
        if hasattr(ob, flag):
            setattr(ob, flag, False)
    ob.hide_probe_volume = ob.hide_probe_sphere = ob.hide_probe_plane = True  # EEVEE's probes
    collection(scene, "rain").objects.link(ob)
    scene[keys.STREAKS_OBJECT] = ob
    return ob


def write_mesh(ob, L: drops_mod.StreakLayer, cam, scale: float = 1.0) -> None:
    """Upload one frame's streaks: positions and the two face attributes (the mesh grows by
    doubling when needed, shrinking below a quarter; unused quads collapse onto the object's
    origin). The streaks are in metres, the mesh in scene units: ``scale`` metres each
    (units.scale)."""
    t0 = time.perf_counter()
    me = ob.data
    origin = np.round(cam.position / 64.0) * 64.0  # float32 precision far from the origin
    n = len(L.positions)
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
               np.zeros(cap, np.float32), cap, np.ones((cap, 4), np.float32)]
        _BUFFERS.clear()          # one streak mesh per scene; stale buffers are dropped
        _BUFFERS[me.as_pointer()] = buf
    pos, alpha, emis, used, color = buf
    drops_mod.streak_quads(cam, L.positions, L.velocities, L.diameters, L.widths,
                           L.exposure, origin, out=pos)
    if scale != 1.0:
        pos[:n] /= np.float32(scale)
    t1 = time.perf_counter()
    if used > n:                  # collapse the quads the last frame used and this one does not
        pos[n:used] = 0.0
        alpha[n:used] = 0.0
        emis[n:used] = 0.0
    buf[3] = n
    alpha[:n] = L.opacity
    strength, color[:n, :3] = strength_and_colour(L.emission)
    np.multiply(strength, 1.0 / LUMINOUS_EFFICACY, out=emis[:n], casting="unsafe")
    me.attributes["position"].data.foreach_set("vector", pos.ravel())
    me.attributes[ALPHA_ATTR].data.foreach_set("value", alpha)
    me.attributes[EMISSION_ATTR].data.foreach_set("value", emis)
    if me.attributes.get(COLOR_ATTR) is None:       # a new mesh, or one saved before colour
        me.attributes.new(COLOR_ATTR, "FLOAT_COLOR", "FACE")
        for mat in me.materials:
            if mat is not None and mat.get(keys.OWNED):
                colour_node(mat.node_tree)
    me.attributes[COLOR_ATTR].data.foreach_set("color", color.ravel())
    # The attribute write leaves the mesh's cached bounds (and normals) as they were; setting a
    # vertex's co through RNA tags the positions changed (Mesh::tag_positions_changed), so the
    # bounds EEVEE culls the object by follow the streaks.
    me.vertices[0].co = me.vertices[0].co
    me.update_tag()
    location = tuple(float(v) for v in origin / scale)
    if tuple(ob.location) != location:
        ob.location = location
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
    if ob is None or not streak_layer.owns(scene, ob):  # a Linked Copy's: the other scene's
        return False
    cam = cam_mod.camera_model(scene, depsgraph=depsgraph)
    key = _key(scene, ob, cam)
    if not force and _WRITTEN.get(scene.as_pointer()) == key:
        return False
    _WRITTEN.pop(scene.as_pointer(), None)
    if not scene.rain.use_streaks:
        L = drops_mod.StreakLayer.empty(lit=True)
    else:
        L = _layer(scene, scene.frame_current, depsgraph, cam=cam)
    write_mesh(ob, L, cam, units.scale(scene))
    _WRITTEN[scene.as_pointer()] = key
    return True


# --- Build and remove ------------------------------------------------------------------------

def build_streaks(scene):
    """Create (or refresh) the streak layer: collection, objects, material, the picture
    layer's passes, compositor slot, rain-shadow map, the lights' visibility; then draw the
    current frame. Returns the streak object. Raises RainError (before changing anything) on
    bad settings, a bad light, a missing or non-perspective camera, or a compositor tree the
    haze cannot go into."""
    p = params_from_scene(scene)
    cam = cam_mod.camera_model(scene)
    light_visibility.scene_lights(scene)   # a light with a NaN power is refused here
    node = compositor.build_haze(scene)
    lo, hi = near_region_bounds(scene, p)
    lo = np.minimum(lo, near_box(cam, p)[0])
    hi = np.maximum(hi, near_box(cam, p)[1])
    bake_shadow(scene, p, (lo, hi), parallel=True)
    amap = map_store.load_map(scene) if p.method == "PHYSICAL" else None
    light_visibility.prebake(scene, p, near_box(cam, p),
                             map_light(scene, amap, p) if amap else None)
    streak_layer.forget_shared(scene, _object(scene))
    state = dict(scene.get(keys.STREAKS_STATE, {}))
    ob = _object(scene, create=True)
    set_render_flags(scene, state)
    scene[keys.STREAKS_STATE] = state
    streak_layer.attach(scene, ob, node, (ALPHA_ATTR, EMISSION_ATTR, COLOR_ATTR))
    with light_visibility.parallel_nodes():
        update(scene)
    return ob


def remove_streaks(scene) -> None:
    """Remove everything build_streaks made and restore what it changed, found through the
    add-on's own records (never by name). A Linked Copy's removal leaves the other scene's
    objects alone. Raises RainError naming what it had to leave, after doing the rest."""
    left = streak_layer.detach(scene, _object(scene))
    for key in (keys.STREAKS_OBJECT, keys.RAINSHADOW):
        if key in scene:
            del scene[key]
    state = scene.get(keys.STREAKS_STATE)
    if state is not None:
        restore_render_flags(scene, state)
        del scene[keys.STREAKS_STATE]
    if left:
        raise RainError("streaks removed, but " + "; ".join(left))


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
        LOG.warning(f"streaks not updated: {e}")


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
        LOG.warning(f"streaks not updated: {e}")


@bpy.app.handlers.persistent
def _on_load_or_render(*_args) -> None:
    """A loaded file or a starting render: write the next frame whatever was written before."""
    _WRITTEN.clear()
    _BUFFERS.clear()
    rain_shadow_bake.clear_cache()


@bpy.app.handlers.persistent
def _on_render_init(scene, depsgraph=None) -> None:
    """Before a render: the compositor reads EEVEE's Transparent pass when the engine is EEVEE
    (an engine set since, e.g. on a farm worker's command line)."""
    _on_load_or_render()
    streak_slot.ensure_transparent_link(scene)


#: Owner of the add-on's message-bus subscription (the render engine setting).
_MSGBUS_OWNER = object()


def _on_engine_change(*_args) -> None:
    for scene in bpy.data.scenes:
        streak_slot.ensure_transparent_link(scene)


@bpy.app.handlers.persistent
def _subscribe(*_args) -> None:
    """Follow engine changes in the UI (a loaded file drops subscriptions: load_post renews)."""
    bpy.msgbus.clear_by_owner(_MSGBUS_OWNER)
    bpy.msgbus.subscribe_rna(key=(bpy.types.RenderSettings, "engine"), owner=_MSGBUS_OWNER,
                             args=(), notify=_on_engine_change)


def _hook(scene) -> None:
    """Settings or map changed: redraw the current frame's streaks."""
    if cam_mod.SAMPLING_FRAMES:
        return
    try:
        update(scene)
    except RainError as e:
        LOG.warning(f"streaks not updated: {e}")


def _map_hook(scene) -> None:
    """A new ambient map was baked (often because the geometry changed): re-bake a stale
    rain-shadow map over its old region, then redraw."""
    if cam_mod.SAMPLING_FRAMES or _object(scene) is None:
        return
    try:
        sh = load_shadow(scene)
        if sh is not None and shadow_status(scene) == "stale":
            p = params_from_scene(scene)
            bake_shadow(scene, p, (np.asarray(sh.info["bounds_min"]),
                                   np.asarray(sh.info["bounds_max"])), parallel=True)
        update(scene)
    except RainError as e:
        LOG.warning(f"streaks not updated: {e}")


def _hooks():
    return ((settings.HOOKS["streaks"], _hook), (handlers.MAP_HOOKS, _map_hook),
            (bpy.app.handlers.frame_change_post, _on_frame_change),
            (bpy.app.handlers.load_post, _on_load_or_render),
            (bpy.app.handlers.render_init, _on_render_init),
            (bpy.app.handlers.load_post, _subscribe),
            (bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update))


def register() -> None:
    handlers.connect(_hooks())
    _subscribe()


def unregister() -> None:
    handlers.disconnect(_hooks())
    bpy.msgbus.clear_by_owner(_MSGBUS_OWNER)
    _WRITTEN.clear()
    _BUFFERS.clear()
    rain_shadow_bake.clear_cache()

"""The map in the viewport (markers coloured by E) and a watcher that flags geometry edits.

The preview is a mesh of small octahedra, one per lattice point, marked as the add-on's own
(OWNED_KEY), so it never occludes the sky, and hidden from renders. It has a collection of its
own: the streak layer excludes RAIN_COLLECTION from the main view layer, which would hide it.
Colour: E over the open sky's E at that height, through a dark-blue (sky blocked) to yellow
(open sky) ramp, as a FLOAT_COLOR point attribute shown by its material and by Solid shading
with Color: Attribute.
"""

from __future__ import annotations

import bpy
import numpy as np
from bpy.app.handlers import persistent

from .. import api
from ..physics.errors import RainError
from ..physics.sky import open_sky_illuminance
from . import camera as cam_mod
from . import settings
from .geometry import OWNED_KEY, _is_own

PREVIEW_NAME = "Rain Map Preview"
PREVIEW_COLLECTION = "Rain Map Preview (Ambient Rain)"
ATTRIBUTE = "rain_E"
#: Most markers drawn; a larger lattice is shown at every k-th point along each axis.
MAX_MARKERS = 20_000
_GEOMETRY_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META"}
# (E / E_soc, linear RGB): blocked sky dark blue, half sky magenta-red, open sky yellow
_RAMP_T = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
_RAMP_C = np.array([[0.01, 0.01, 0.15], [0.10, 0.02, 0.45], [0.60, 0.05, 0.30],
                    [0.95, 0.35, 0.05], [1.00, 0.95, 0.20]])


def colormap(t) -> np.ndarray:
    """(N, 4) linear RGBA for E / E_soc values t (clamped to 0..1)."""
    t = np.clip(np.asarray(t, np.float64).ravel(), 0.0, 1.0)
    rgb = np.stack([np.interp(t, _RAMP_T, _RAMP_C[:, i]) for i in range(3)], axis=1)
    return np.concatenate([rgb, np.ones((len(t), 1))], axis=1)


def preview_object(scene=None):
    ob = bpy.data.objects.get(PREVIEW_NAME)
    return ob if ob is not None and ob.get(OWNED_KEY) else None


def open_fraction(scene, P: np.ndarray, E: np.ndarray) -> np.ndarray:
    """E as a fraction of the unobstructed sky's E at the same height (1: open sky, 0: sky
    fully blocked): rain dims even the open sky, so E / E_soc alone would look uniformly dark."""
    try:
        open_E = open_sky_illuminance(P[:, 2], settings.params_from_scene(scene))
    except RainError:
        open_E = np.full(len(E), max(float(np.max(E, initial=0.0)), 1e-9))
    return E / np.maximum(open_E, 1e-9)


def preview_points(amap, max_markers: int = MAX_MARKERS):
    """Lattice points (valid ones only) and their E, thinned to at most max_markers.

    Returns (points, E, step): every step-th point along each axis of a uniform lattice; for an
    adaptive map (vertices vE/vvalid of an octree) every step-th vertex."""
    if hasattr(amap, "vE"):
        step = max(1, -(-len(amap.vE) // max_markers))
        ok = np.asarray(amap.vvalid, bool)[::step]
        return amap.points()[::step][ok], np.asarray(amap.vE)[::step][ok], step
    shape = np.array(amap.shape)
    step = 1
    while np.prod(-(-shape // step)) > max_markers:
        step += 1
    sl = tuple(slice(None, None, step) for _ in range(3))
    P = amap.points().reshape(*amap.shape, 3)[sl].reshape(-1, 3)
    E = amap.E[sl].ravel()
    ok = amap.valid[sl].ravel()
    return P[ok], E[ok], step


def _octahedra(P: np.ndarray, r: float):
    off = np.array([[r, 0, 0], [-r, 0, 0], [0, r, 0], [0, -r, 0], [0, 0, r], [0, 0, -r]])
    V = (P[:, None, :] + off[None]).reshape(-1, 3)
    faces = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                      [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    F = (faces[None] + 6 * np.arange(len(P))[:, None, None]).reshape(-1, 3)
    return V, F


def _collection(scene):
    coll = bpy.data.collections.get(PREVIEW_COLLECTION)
    if coll is None:
        coll = bpy.data.collections.new(PREVIEW_COLLECTION)
        coll[OWNED_KEY] = True
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def _material():
    mat = bpy.data.materials.get(PREVIEW_NAME)
    if mat is not None and mat.get(OWNED_KEY):
        return mat
    mat = bpy.data.materials.new(PREVIEW_NAME)
    mat[OWNED_KEY] = True
    nt = mat.node_tree
    nt.nodes.clear()
    attr = nt.nodes.new("ShaderNodeAttribute")
    attr.attribute_type = "GEOMETRY"
    attr.attribute_name = ATTRIBUTE
    em = nt.nodes.new("ShaderNodeEmission")
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(attr.outputs["Color"], em.inputs["Color"])
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    return mat


def build_preview(scene=None, max_markers: int = MAX_MARKERS):
    """Create (or refresh) the preview of the scene's map; RainError when no map is baked."""
    scene = scene or bpy.context.scene
    amap = api.ambient_map(scene)
    if amap is None:
        raise RainError("no ambient-light map is baked: bake one first")
    P, E, step = preview_points(amap, max_markers)
    if hasattr(amap, "spacing"):
        r = 0.12 * float(np.min(amap.spacing)) * step
    else:   # adaptive: a fraction of the median leaf size
        r = 0.12 * float(np.median(np.min(amap.leaf_sizes(), axis=1)))
    V, F = _octahedra(P, r)
    col = np.repeat(colormap(open_fraction(scene, P, E)), 6, axis=0)
    remove_preview(scene, keep_material=True)
    me = bpy.data.meshes.new(PREVIEW_NAME)
    me.vertices.add(len(V))
    me.vertices.foreach_set("co", V.astype(np.float32).ravel())
    me.loops.add(F.size)
    me.loops.foreach_set("vertex_index", F.astype(np.int32).ravel())
    me.polygons.add(len(F))
    me.polygons.foreach_set("loop_start", np.arange(0, F.size, 3, dtype=np.int32))
    me.update(calc_edges=True)
    a = me.color_attributes.new(ATTRIBUTE, "FLOAT_COLOR", "POINT")
    a.data.foreach_set("color", col.astype(np.float32).ravel())
    me.color_attributes.active_color = a
    me.color_attributes.render_color_index = me.color_attributes.active_color_index
    me.materials.append(_material())
    me[OWNED_KEY] = True
    ob = bpy.data.objects.new(PREVIEW_NAME, me)
    ob[OWNED_KEY] = True
    ob.hide_render = True
    ob.hide_select = True
    _collection(scene).objects.link(ob)
    return ob


def remove_preview(scene=None, keep_material: bool = False) -> bool:
    """Delete the preview object, its mesh, material and collection. True when something was
    removed."""
    ob = preview_object(scene)
    removed = ob is not None
    if ob is not None:
        me = ob.data
        bpy.data.objects.remove(ob)
        if me is not None and me.users == 0:
            bpy.data.meshes.remove(me)
    mat = bpy.data.materials.get(PREVIEW_NAME)
    if not keep_material and mat is not None and mat.get(OWNED_KEY) and mat.users == 0:
        bpy.data.materials.remove(mat)
    coll = bpy.data.collections.get(PREVIEW_COLLECTION)
    if (coll is not None and not keep_material and coll.get(OWNED_KEY)
            and not coll.objects and not coll.children):
        bpy.data.collections.remove(coll)
    return removed


def _refresh(scene) -> None:
    """After a bake or clear: redraw the preview from the new map, or drop it with the map."""
    if preview_object(scene) is None:
        return
    if api.ambient_map(scene) is None:
        remove_preview(scene)
    else:
        build_preview(scene)


# --- Geometry watcher ----------------------------------------------------------------------

#: scene name -> why the map's geometry looks changed, since the last bake or check (runtime).
_GEOMETRY_CHANGED: dict[str, str] = {}


def geometry_change(scene) -> str | None:
    return _GEOMETRY_CHANGED.get(scene.name_full)


def clear_geometry_change(scene) -> None:
    _GEOMETRY_CHANGED.pop(scene.name_full, None)
    _OBJECT_COUNTS[scene.name_full] = _geometry_object_count(scene)


def check_geometry(scene) -> dict:
    """The full map status (geometry hashed); the watcher's flag follows its verdict."""
    st = api.map_status(scene, check_geometry=True)
    if "geometry changed" in st.get("reasons", []):
        _GEOMETRY_CHANGED.setdefault(scene.name_full, "geometry changed")
    else:
        clear_geometry_change(scene)
    return st


#: scene name -> number of the user's geometry objects when the watcher last looked (runtime),
#: so that a deleted object, which sends no update of its own, is noticed too.
_OBJECT_COUNTS: dict[str, int] = {}


def _geometry_object_count(scene) -> int:
    return sum(1 for ob in scene.objects if ob.type in _GEOMETRY_TYPES and not _is_own(ob))


@persistent
def _on_depsgraph_update(scene, depsgraph) -> None:
    if cam_mod.SAMPLING_FRAMES or scene.name_full in _GEOMETRY_CHANGED:
        return
    from .bake import MAP_KEY
    if MAP_KEY not in scene:
        return
    n = _geometry_object_count(scene)
    before = _OBJECT_COUNTS.setdefault(scene.name_full, n)
    if n != before:
        _OBJECT_COUNTS[scene.name_full] = n
        _GEOMETRY_CHANGED[scene.name_full] = (f"{abs(n - before)} object(s) "
                                              f"{'added' if n > before else 'removed'} since "
                                              "the bake")
        return
    for u in depsgraph.updates:
        ob = u.id
        if not isinstance(ob, bpy.types.Object) or ob.type not in _GEOMETRY_TYPES:
            continue
        if not (u.is_updated_geometry or u.is_updated_transform) or _is_own(ob):
            continue
        _GEOMETRY_CHANGED[scene.name_full] = f"'{ob.original.name}' changed since the bake"
        return


@persistent
def _on_load(*_args) -> None:
    _GEOMETRY_CHANGED.clear()
    _OBJECT_COUNTS.clear()


def _on_map(scene) -> None:
    clear_geometry_change(scene)
    _refresh(scene)


# --- Operators -----------------------------------------------------------------------------

class RAIN_OT_map_preview(bpy.types.Operator):
    """Show or hide the ambient-light map in the viewport: a marker per lattice point, dark
    blue where the sky is blocked, yellow under open sky (Solid shading: Color > Attribute)"""

    bl_idname = "rain.map_preview"
    bl_label = "Toggle Map Preview"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context) -> bool:
        scene = context.scene
        if scene is None:
            return False
        if preview_object(scene) is None and api.ambient_map(scene) is None:
            cls.poll_message_set("Bake the ambient map first")
            return False
        return True

    def execute(self, context) -> set[str]:
        scene = context.scene
        if preview_object(scene) is not None:
            remove_preview(scene)
            return {"FINISHED"}
        try:
            ob = build_preview(scene)
        except RainError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Map preview: {len(ob.data.vertices) // 6:,} markers")
        return {"FINISHED"}


class RAIN_OT_check_map(bpy.types.Operator):
    """Compare the scene's geometry and settings with those the map was baked from"""

    bl_idname = "rain.check_map"
    bl_label = "Check Map"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context) -> bool:
        from .bake import MAP_KEY
        if context.scene is None or MAP_KEY not in context.scene:
            cls.poll_message_set("No map is baked")
            return False
        return True

    def execute(self, context) -> set[str]:
        try:
            st = check_geometry(context.scene)
        except RainError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        if st["state"] == "fresh":
            self.report({"INFO"}, "The map is up to date")
        else:
            self.report({"WARNING"}, "The map is stale: " + "; ".join(st["reasons"]))
        return {"FINISHED"}


CLASSES = (RAIN_OT_map_preview, RAIN_OT_check_map)
_register, _unregister = bpy.utils.register_classes_factory(CLASSES)


def register() -> None:
    from . import handlers
    _register()
    handlers.add_handler(bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update)
    handlers.add_handler(bpy.app.handlers.load_post, _on_load)
    if _on_map not in handlers.MAP_HOOKS:
        handlers.MAP_HOOKS.append(_on_map)


def unregister() -> None:
    from . import handlers
    handlers.remove_handler(bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update)
    handlers.remove_handler(bpy.app.handlers.load_post, _on_load)
    handlers.MAP_HOOKS[:] = [h for h in handlers.MAP_HOOKS
                             if getattr(h, "__qualname__", "") != _on_map.__qualname__
                             or not h.__module__.endswith("map_preview")]
    _unregister()

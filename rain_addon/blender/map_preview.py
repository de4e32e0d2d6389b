"""The map in the viewport (markers coloured by E) and a watcher that flags geometry edits.

The preview is a mesh of small octahedra, one per lattice point, marked as the add-on's own
(keys.OWNED), so it never occludes the sky, and hidden from renders. It has a collection of its
own: the rain collection is enabled in the picture layer only, which would hide it elsewhere.
Colour: E over the open sky's E at that height, through a dark-blue (sky blocked) to yellow
(open sky) ramp, as a FLOAT_COLOR point attribute shown by its material and by Solid shading
with Color: Attribute.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..physics.errors import RainError
from ..physics.sky import open_sky_illuminance
from . import handlers, keys, map_store, units
from .settings import params_from_scene

PREVIEW_NAME = "Rain Map Preview"
PREVIEW_COLLECTION = "Rain Map Preview (Ambient Rain)"
ATTRIBUTE = "rain_E"
#: Most markers drawn; a larger lattice is shown at every k-th point along each axis.
MAX_MARKERS = 20_000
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
    return ob if ob is not None and ob.get(keys.OWNED) else None


def open_fraction(scene, P: np.ndarray, E: np.ndarray) -> np.ndarray:
    """E as a fraction of the unobstructed sky's E at the same height (1: open sky, 0: sky
    fully blocked): rain dims even the open sky, so E / E_soc alone would look uniformly dark."""
    try:
        open_E = open_sky_illuminance(P[:, 2], params_from_scene(scene))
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
        coll[keys.OWNED] = True
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def _material():
    mat = bpy.data.materials.get(PREVIEW_NAME)
    if mat is not None and mat.get(keys.OWNED):
        return mat
    mat = bpy.data.materials.new(PREVIEW_NAME)
    mat[keys.OWNED] = True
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
    amap = map_store.load_map(scene)
    if amap is None:
        raise RainError("no ambient-light map is baked: bake one first")
    P, E, step = preview_points(amap, max_markers)
    if hasattr(amap, "spacing"):
        r = 0.12 * float(np.min(amap.spacing)) * step
    else:   # adaptive: a fraction of the median leaf size
        r = 0.12 * float(np.median(np.min(amap.leaf_sizes(), axis=1)))
    col = np.repeat(colormap(open_fraction(scene, P, E)), 6, axis=0)
    V, F = _octahedra(units.from_m(scene, P), units.from_m(scene, r))  # map (m) -> scene units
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
    me[keys.OWNED] = True
    ob = bpy.data.objects.new(PREVIEW_NAME, me)
    ob[keys.OWNED] = True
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
    if not keep_material and mat is not None and mat.get(keys.OWNED) and mat.users == 0:
        bpy.data.materials.remove(mat)
    coll = bpy.data.collections.get(PREVIEW_COLLECTION)
    if (coll is not None and not keep_material and coll.get(keys.OWNED)
            and not coll.objects and not coll.children):
        bpy.data.collections.remove(coll)
    return removed


def _refresh(scene) -> None:
    """After a bake or clear: redraw the preview from the new map, or drop it with the map."""
    if preview_object(scene) is None:
        return
    if map_store.load_map(scene) is None:
        remove_preview(scene)
    else:
        build_preview(scene)




def register() -> None:
    handlers.add_handler(handlers.MAP_HOOKS, _refresh)


def unregister() -> None:
    handlers.remove_handler(handlers.MAP_HOOKS, _refresh)

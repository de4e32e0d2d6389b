"""Where the streaks render: their objects, collection and material, the passes of the picture
layer, the render flags, and their place in the compositor.

No view layer of their own (a second layer cost a whole second render: Cycles traced every
sample of every pixel again, EEVEE re-rendered the frame; bench/report.md). The streaks render
in the picture layer (the view layer the haze reads) as passes the compositor puts over the
hazed picture (streak_slot.py):

- Cycles: the render object's material is fully transparent to Cycles, so the Combined pass,
  depth, alpha and the denoiser see no streak, and it writes two shader AOVs on every camera
  path that reaches a streak before any opaque surface: AOV_LIGHT = alpha x emission and
  AOV_ALPHA = alpha. Occlusion is per sample, as exact as a holdout; streaks behind one another
  add (the rear one is not dimmed by 1 - alpha of the front one; the bench measures it).
- EEVEE (which writes no AOV from a blended surface): the render object draws the streak
  material's blended emission into Combined, and the layer's Transparent pass carries it.

The render object (streaks._object: written per frame) is hidden from viewports; a viewport
twin shares its mesh, has the streak material and is hidden from renders, so every viewport
shading shows the streaks and no render draws them twice. Both are in the scene's own rain
collection, enabled only in the picture layer; the user's objects and collections are not
touched. What belongs to which scene is recorded on the data (keys.OWNER): a Linked Copy of
the scene shares the objects and never deletes them.
"""

from __future__ import annotations

import bpy

from ..physics.errors import RainError
from . import compositor, keys, streak_slot
from .geometry import RAIN_COLLECTION

VIEWPORT_NAME = "Ambient Rain Streaks (viewport)"
RENDER_MATERIAL = "Ambient Rain Streaks (render)"
AOV_LIGHT, AOV_ALPHA = streak_slot.AOV_LIGHT, streak_slot.AOV_ALPHA
#: Cycles transparent bounces needed where streaks overlap (raised, never lowered): each streak
#: a camera path crosses is one, and a path past the limit loses what lies behind.
TRANSPARENT_BOUNCES = 64
#: The view layer of the add-on's earlier design (a file made by it is converted on set-up).
LEGACY_VIEW_LAYER = "Ambient Rain Streaks"
#: Ray visibility of the streaks: seen by the camera only (no shadow, no light on anything).
_VISIBILITY = ("visible_shadow", "visible_diffuse", "visible_glossy", "visible_transmission",
               "visible_volume_scatter")


# --- Ownership and the collection -------------------------------------------------------------

def owns(scene, idb) -> bool:
    """Whether ``idb`` (made by the add-on) belongs to this scene, not to the scene it was
    Linked-Copied from. Data from before the owner was recorded counts as this scene's."""
    owner = idb.get(keys.OWNER) if idb is not None else None
    return owner is None or owner == scene


def _mark(scene, idb, role: str | None = None):
    idb[keys.OWNED] = True
    idb[keys.OWNER] = scene
    if role is not None:
        idb[keys.ROLE] = role
    return idb


def find_collection(scene, role: str):
    """This scene's own collection of a role ('rain'; 'holdout' in files of the earlier
    design), or None."""
    for coll in scene.collection.children:
        if coll.get(keys.ROLE) == role and coll.get(keys.OWNED) and owns(scene, coll):
            return coll
    return None


def collection(scene, role: str = "rain"):
    coll = find_collection(scene, role)
    if coll is None:
        # The first gets RAIN_COLLECTION's exact name; Blender numbers the ones of other scenes.
        coll = _mark(scene, bpy.data.collections.new(RAIN_COLLECTION), role)
        scene.collection.children.link(coll)
    return coll


def _layer_collection(root, name: str):
    for lc in root.children:
        if lc.name == name:
            return lc
        found = _layer_collection(lc, name)
        if found is not None:
            return found
    return None


# --- Objects and materials --------------------------------------------------------------------

def _render_material(scene, src, attrs: tuple[str, str, str]):
    """A copy of the streak material ``src`` for the render object: ``src``'s own output for
    EEVEE, and for Cycles a fully transparent surface with the two AOV outputs (alpha x emission,
    alpha) read from the mesh's face attributes ``attrs`` = (alpha, emission, colour). Made
    anew on each set-up, so it follows the streak material."""
    mat = _mark(scene, src.copy(), "streaks_render")
    mat.name = RENDER_MATERIAL
    nt = mat.node_tree
    for n in [n for n in nt.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]:
        if n.target == "CYCLES":
            nt.nodes.remove(n)
        elif n.target == "ALL":
            n.target = "EEVEE"
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    out.target = "CYCLES"
    tr = nt.nodes.new("ShaderNodeBsdfTransparent")
    tr.inputs["Color"].default_value = (1, 1, 1, 1)
    nt.links.new(tr.outputs["BSDF"], out.inputs["Surface"])
    a, e, c = (nt.nodes.new("ShaderNodeAttribute") for _ in range(3))
    a.attribute_type = e.attribute_type = c.attribute_type = "GEOMETRY"
    a.attribute_name, e.attribute_name, c.attribute_name = attrs
    ae = nt.nodes.new("ShaderNodeMath")
    ae.operation = "MULTIPLY"
    nt.links.new(a.outputs["Fac"], ae.inputs[0])
    nt.links.new(e.outputs["Fac"], ae.inputs[1])
    aec = nt.nodes.new("ShaderNodeVectorMath")     # alpha x emission x the streak's colour
    aec.operation = "SCALE"
    nt.links.new(c.outputs["Color"], aec.inputs[0])
    nt.links.new(ae.outputs[0], aec.inputs["Scale"])
    for name, src_socket, dst in ((AOV_LIGHT, aec.outputs["Vector"], "Color"),
                                  (AOV_ALPHA, a.outputs["Fac"], "Value")):
        aov = nt.nodes.new("ShaderNodeOutputAOV")
        aov.aov_name = name
        nt.links.new(src_socket, aov.inputs[dst])
    for i, n in enumerate((a, e, c, ae, aec, tr, out)):
        n.location = (-600 + 200 * i, -500)
    return mat


def _viewport_twin(scene, ob, coll):
    """The viewport's streaks: ``ob``'s mesh, parented to it (the frame handler moves ``ob``),
    the mesh's own material, hidden from renders."""
    tw = next((o for o in coll.objects if o.get(keys.ROLE) == "streaks_viewport"), None)
    if tw is None:
        tw = _mark(scene, bpy.data.objects.new(VIEWPORT_NAME, ob.data), "streaks_viewport")
        coll.objects.link(tw)
    tw.data = ob.data
    tw.parent = ob
    tw.matrix_parent_inverse.identity()
    tw.location = (0.0, 0.0, 0.0)
    tw.hide_render = True
    for flag in _VISIBILITY:
        if hasattr(tw, flag):
            setattr(tw, flag, False)
    return tw


def _setup_objects(scene, ob, attrs) -> None:
    coll = collection(scene, "rain")
    _mark(scene, ob, "streaks_render")
    _mark(scene, ob.data)
    if ob.name not in coll.objects:
        coll.objects.link(ob)
    src = ob.data.materials[0] if len(ob.data.materials) else None
    _viewport_twin(scene, ob, coll)
    if src is not None:
        slot = ob.material_slots[0]
        slot.link = "OBJECT"
        old = slot.material
        slot.material = mat = _render_material(scene, src, attrs)
        if old is not None and old != src and old.get(keys.OWNED) and old.users == 0:
            bpy.data.materials.remove(old)
        mat.name = RENDER_MATERIAL          # the old one's name is free again
    ob.hide_viewport = True
    ob.hide_render = False


# --- The picture layer ----------------------------------------------------------------------------

def picture_layer(scene, node):
    """The view layer the haze node's Render Layers node renders: the picture."""
    tree = scene.compositing_node_group
    rl = streak_slot.render_layers(scene, tree, node)
    vl = scene.view_layers.get(rl.layer) if rl is not None else None
    if vl is None:
        raise RainError("the haze's Render Layers node shows no view layer of this scene")
    return vl


def _add_passes(vl) -> None:
    """The AOVs and the EEVEE Transparent pass the compositor reads; what they were is kept on
    the layer itself (keys.LAYER_STATE: found again after a rename)."""
    st = dict(vl.get(keys.LAYER_STATE, {}))
    st.setdefault("use_pass_transparent", bool(vl.eevee.use_pass_transparent))
    added = list(st.get("aovs", []))
    for name, kind in ((AOV_LIGHT, "COLOR"), (AOV_ALPHA, "VALUE")):
        if name not in {a.name for a in vl.aovs}:
            aov = vl.aovs.add()
            aov.name, aov.type = name, kind
            added.append(name)
    vl.eevee.use_pass_transparent = True
    st["aovs"] = added
    vl[keys.LAYER_STATE] = st


def _restore_passes(vl) -> None:
    st = vl.get(keys.LAYER_STATE)
    if st is None:
        return
    names = set(st.get("aovs", []))
    for aov in [a for a in vl.aovs if a.name in names]:
        vl.aovs.remove(aov)
    vl.eevee.use_pass_transparent = bool(st.get("use_pass_transparent", False))
    del vl[keys.LAYER_STATE]


def _enable_in(scene, vl) -> None:
    """The rain collection renders in the picture layer only, and the passes are there."""
    coll = collection(scene, "rain")
    for other in scene.view_layers:
        lc = _layer_collection(other.layer_collection, coll.name)
        if lc is not None:
            _set(lc, "exclude", other != vl)
        if other != vl:
            _restore_passes(other)
    _add_passes(vl)


def _set(owner, attr: str, value) -> None:
    """Assign only a changed value (no needless depsgraph rebuild)."""
    if getattr(owner, attr) != value:
        setattr(owner, attr, value)


# --- Files of the earlier design ------------------------------------------------------------------

def _remove_legacy(scene) -> None:
    """Take out the earlier design's streak view layer (found as the layer in which the
    add-on's holdout collection is a holdout, whatever its name) and that collection (the
    user's objects it held are unlinked from it, nowhere else)."""
    hold = find_collection(scene, "holdout")
    if hold is None:
        return
    for vl in list(scene.view_layers):
        lc = _layer_collection(vl.layer_collection, hold.name)
        if lc is not None and lc.holdout and len(scene.view_layers) > 1:
            scene.view_layers.remove(vl)
    for o in list(hold.objects):
        hold.objects.unlink(o)
    if len(hold.children) == 0:
        bpy.data.collections.remove(hold)
    else:
        scene.collection.children.unlink(hold)


# --- Render flags -------------------------------------------------------------------------------

def set_render_flags(scene, state: dict) -> None:
    """Cycles transparent bounces for overlapping streaks, and a locked interface while
    rendering (the frame handler writes a mesh; Blender's advice for handlers that change
    data during renders from the UI). The old values go into ``state`` for removal. A record
    of the earlier design's raised minimum transparent bounces is put back now (the streaks no
    longer dim a path, so Russian roulette cannot end one at a streak)."""
    cy = getattr(scene, "cycles", None)
    if cy is not None and hasattr(cy, "transparent_max_bounces"):
        state.setdefault("transparent_max_bounces", int(cy.transparent_max_bounces))
        if cy.transparent_max_bounces < TRANSPARENT_BOUNCES:
            cy.transparent_max_bounces = TRANSPARENT_BOUNCES
    if cy is not None and "min_transparent_bounces" in state:
        cy.min_transparent_bounces = int(state.pop("min_transparent_bounces"))
    state.setdefault("use_lock_interface", bool(scene.render.use_lock_interface))
    scene.render.use_lock_interface = True


def restore_render_flags(scene, state) -> None:
    cy = getattr(scene, "cycles", None)
    for key in ("transparent_max_bounces", "min_transparent_bounces"):
        if cy is not None and key in state:
            setattr(cy, key, int(state[key]))
    if "use_lock_interface" in state:
        scene.render.use_lock_interface = bool(state["use_lock_interface"])


# --- Set-up and removal -------------------------------------------------------------------------

def forget_shared(scene, ob) -> None:
    """A Linked Copy of a scene with rain holds the other scene's streak object and rain
    collection: take them out of this scene (they stay the other's) so it gets its own."""
    if ob is not None and not owns(scene, ob) and keys.STREAKS_OBJECT in scene:
        del scene[keys.STREAKS_OBJECT]
    for coll in list(scene.collection.children):
        if coll.get(keys.OWNED) and coll.get(keys.ROLE) and not owns(scene, coll):
            scene.collection.children.unlink(coll)


def attach(scene, ob, node, attrs: tuple[str, str, str]) -> None:
    """Make the streak object ``ob`` render in the picture layer of the haze node ``node`` and
    composite its passes over the haze; ``attrs`` are the mesh's (alpha, emission, colour) face
    attributes. Idempotent; converts a file of the earlier design."""
    vl = picture_layer(scene, node)
    _remove_legacy(scene)
    _setup_objects(scene, ob, attrs)
    _enable_in(scene, vl)
    streak_slot.add_slot(scene, scene.compositing_node_group, node)


def _made_for(scene, datablocks) -> list:
    """The streak objects and render material made for this very scene (their role and owner
    are recorded together: no guess for data of the earlier design)."""
    return [d for d in datablocks if d.get(keys.OWNED) and d.get(keys.OWNER) == scene
            and d.get(keys.ROLE) in ("streaks_render", "streaks_viewport")]


def detach(scene, ob) -> list[str]:
    """Undo attach (the streak object ``ob`` included, if this scene owns it); returns what
    was left, in words (an empty list when everything was put back)."""
    streak_slot.remove_slot(scene, scene.compositing_node_group)
    for vl in scene.view_layers:
        _restore_passes(vl)
    _remove_legacy(scene)
    left = []
    colls = [c for c in scene.collection.children
             if c.get(keys.OWNED) and c.get(keys.ROLE) == "rain"]
    obs = {o for c in colls if owns(scene, c) for o in c.objects
           if o.get(keys.OWNED) and owns(scene, o)}
    obs.update(_made_for(scene, bpy.data.objects))   # also out of the collection, or orphaned
    if ob is not None and owns(scene, ob):
        obs.add(ob)
    data = {o.data for o in obs if o.data is not None}
    mats = {s.material for o in obs for s in o.material_slots if s.material is not None}
    mats.update(_made_for(scene, bpy.data.materials))  # a deleted object's render material
    for o in obs:
        bpy.data.objects.remove(o)
    for me in data:
        if me.users == 0 and me.get(keys.OWNED):
            mats.update(m for m in me.materials if m is not None)
            bpy.data.meshes.remove(me)
    for m in mats:
        if m.users == 0 and m.get(keys.OWNED) and owns(scene, m):
            bpy.data.materials.remove(m)
    for c in colls:
        if not owns(scene, c):
            scene.collection.children.unlink(c)
        elif len(c.objects) or len(c.children):
            names = ", ".join(sorted(o.name for o in c.objects)
                              + sorted(k.name for k in c.children))
            left.append(f"collection '{c.name}' kept, unlinked from the scene: it holds {names}")
            scene.collection.children.unlink(c)
        else:
            bpy.data.collections.remove(c)
    return left


def set_streak_layer(scene, enable: bool = True):
    """Composite the picture layer's streak passes over the hazed image, building the haze
    first if needed, or take them and the passes out (False: the haze stays;
    compositor.remove_haze removes the slot with the haze). Returns the slot's output node (or
    None)."""
    tree = scene.compositing_node_group
    if not enable:
        streak_slot.remove_slot(scene, tree)
        for vl in scene.view_layers:
            _restore_passes(vl)
        return None
    node = compositor.build_haze(scene)
    _add_passes(picture_layer(scene, node))
    return streak_slot.add_slot(scene, scene.compositing_node_group, node)

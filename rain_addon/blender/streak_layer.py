"""The streak layer's view layers, collections, render flags and place in the compositor.

The streak object is rendered only in the view layer "Ambient Rain Streaks". In that layer
every other top-level collection is a holdout, and the objects linked directly to the scene
collection (whose layer collection cannot be a holdout) are also linked into an add-on
collection that is, so the scene occludes the streaks exactly. The user's view layers exclude
both collections. The compositor alpha-overs the layer onto the hazed picture.
"""

from __future__ import annotations

import bpy

from ..physics.errors import RainError
from . import compositor, keys, streak_slot
from .geometry import RAIN_COLLECTION

VIEW_LAYER = "Ambient Rain Streaks"
HOLDOUT_COLLECTION = "Ambient Rain Holdout"
#: Cycles transparent bounces needed where streaks overlap (raised, never lowered). Also the
#: minimum transparent bounces: Cycles' Russian roulette on transparent bounces (its default
#: min_transparent_bounces = 0) ends some paths behind a half-opaque streak, which with a
#: transparent film overstates the layer's alpha against its emission (the conventional test
#: of tests/blender/test_streaks.py measures it).
TRANSPARENT_BOUNCES = 64


_COLLECTION_NAMES = {"rain": RAIN_COLLECTION, "holdout": HOLDOUT_COLLECTION}


def find_collection(scene, role: str):
    """This scene's own collection of a role ('rain' or 'holdout'), or None. Each scene has
    its own (a shared one would put one scene's streaks and objects into another scene)."""
    for coll in scene.collection.children:
        if coll.get(keys.ROLE) == role and coll.get(keys.OWNED):
            return coll
    return None


def collection(scene, role: str):
    coll = find_collection(scene, role)
    if coll is None:
        # The first gets RAIN_COLLECTION's exact name; Blender numbers the ones of other scenes.
        coll = bpy.data.collections.new(_COLLECTION_NAMES[role])
        coll[keys.OWNED] = True
        coll[keys.ROLE] = role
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


def setup_view_layers(scene) -> None:
    """Streak layer: everything the user's layer renders is a holdout, the rain is not. Other
    layers: no rain collections."""
    hold = collection(scene, "holdout")
    rain = collection(scene, "rain")
    own = {rain.name, hold.name}
    top = {o.name for o in scene.collection.objects if not o.get(keys.OWNED)}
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


def set_render_flags(scene, state: dict) -> None:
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


def restore_render_flags(scene, state) -> None:
    cy = getattr(scene, "cycles", None)
    if cy is not None and "transparent_max_bounces" in state:
        cy.transparent_max_bounces = int(state["transparent_max_bounces"])
    if cy is not None and "min_transparent_bounces" in state:
        cy.min_transparent_bounces = int(state["min_transparent_bounces"])
    if "use_lock_interface" in state:
        scene.render.use_lock_interface = bool(state["use_lock_interface"])


# --- Its place in the compositor -----------------------------------------------------------

def set_streak_layer(scene, view_layer_name: str | None):
    """Composite the streak view layer over the hazed image, building the haze first if needed
    (streak_slot.add_slot says how), or remove it with None; removing the layer keeps the haze
    (compositor.remove_haze removes both). Returns the alpha-over node (or None)."""
    if view_layer_name is None:
        streak_slot.remove_slot(scene, scene.compositing_node_group)
        return None
    if scene.view_layers.get(view_layer_name) is None:
        raise RainError(f"there is no view layer '{view_layer_name}' for the streaks")
    node = compositor.build_haze(scene)
    return streak_slot.add_slot(scene, scene.compositing_node_group, node, view_layer_name)

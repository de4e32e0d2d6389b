"""The rain haze as the add-on's own compositor node group, and the slot for the streak layer.

The haze group "Ambient Rain Haze" (a CompositorNodeTree used through a CompositorNodeGroup node)
evaluates physics/haze.py's formula in float32:

    x   = sigma * (d + 1e10 * [d > d_bg])          background counts as infinitely far
    f   = 1 - e^(-x) = 2 t / (1 + t),  t = tanh(x / 2)   (accurate for tiny x, no 1 - exp)
    rgb = rgb0 (1 - f) + A * alpha * f,   alpha kept   (premultiplied consistent)

Inputs Image, Alpha, Depth come from Render Layers; Sigma (1/scene unit), Airlight (Blender
radiance) and Background Depth are values on the group node, updated without a rebuild: by
settings.HOOKS['haze'] when a setting changes and by handlers.MAP_HOOKS when a map is baked. For
an animated camera the Airlight and Background Depth follow it frame by frame as LINEAR
keyframes on the node's inputs, one per frame of the scene's range, written on each update
(the camera is stepped through the frames under camera.frames_sampled). Not a frame handler:
in an animation render (bpy 5.0.1) the compositor of frame N used the node values from before
render_pre of frame N, so values set in render_pre, frame_change_pre or frame_change_post came
one frame late, while F-curves are evaluated with the frame (tests/blender/test_compositor.py
renders such an animation). When the camera is moved or its animation edited, a
depsgraph_update_post handler schedules one debounced update (a timer, so dragging the camera
casts rays once it stops); in background renders a render_pre handler refreshes a still camera.

d_bg = 0.999 clip_end: Cycles writes 1e10 for the world, EEVEE about clip_end, so both come out
as pure airlight with no inf or NaN. sigma = 0 gives x = 0, f = 0 exactly and the image
unchanged; the 'CONVENTIONAL' method and use_haze = False set sigma = 0. Depth is in scene units,
so Sigma is sigma (1/m) times unit_settings.scale_length.

E_hv (the horizontal sky illuminance at the camera) is read from the stored ambient-light map
when the camera is inside the map's box, else cast directly (blender/haze_values.py computes
the values and writes the keyframes).

Tree handling: with no compositor tree, the add-on makes its own ("Ambient Rain Compositor":
Render Layers -> haze -> Group Output) and removal unsets and deletes it. With a user tree, the
haze node goes right after the Render Layers Image output: every link from RL.Image is rewired to
come from the haze node; removal links RL.Image back to the same sockets and deletes only the
add-on's nodes (marked with keys.ROLE). What build_haze changed (the tree, the links it moved,
the Z pass and use_compositing) is recorded in the scene and removal works from that record and
the links of the add-on's own node, not from names (blender/haze_record.py); the streak slot
keeps what it changes on its own nodes (blender/streak_slot.py).
"""

from __future__ import annotations

import bpy

from ..physics import haze as hz
from ..log import LOG
from ..physics.errors import RainError
from . import camera, handlers, haze_record, keys, settings, streak_slot, world
from .haze_values import camera_illuminance, haze_values  # noqa: F401
from .haze_values import clear_track as _clear_track
from .haze_values import set_values as _set_values
from .nodes import math_node, role_node

GROUP_NAME = "Ambient Rain Haze"
TREE_NAME = "Ambient Rain Compositor"
#: Custom property naming the role of each node the add-on adds to a compositor tree.
#: Bumped when the group's inside changes, so an old file's group is rebuilt.
GROUP_VERSION = 1

_FLOAT_INPUTS = (
    # name, default, description
    ("Alpha", 1.0, "Render Layers alpha (1 for an opaque film)"),
    ("Depth", 0.0, "Render Layers depth, scene units"),
    ("Sigma", 0.0, "Extinction sigma per scene unit (0: image unchanged)"),
    ("Airlight", 0.0, "Airlight A = k_s E_hv / 110, Blender radiance"),
    ("Background Depth", 1.0e9, "Depths above this count as the world background (infinite)"),
)


# --- The node group -----------------------------------------------------------------------------

def haze_group() -> bpy.types.NodeTree:
    """The add-on's haze node group, created (or rebuilt if from an older version) on demand."""
    ng = bpy.data.node_groups.get(GROUP_NAME)
    if ng is not None and ng.bl_idname == "CompositorNodeTree" \
            and ng.get(keys.HAZE_VERSION) == GROUP_VERSION:
        return ng
    if ng is None or ng.bl_idname != "CompositorNodeTree":
        ng = bpy.data.node_groups.new(GROUP_NAME, "CompositorNodeTree")
    _build_group(ng)
    return ng


def _build_group(ng) -> None:
    ng.nodes.clear()
    ng.interface.clear()
    ng.interface.new_socket(name="Image", in_out="INPUT", socket_type="NodeSocketColor")
    for name, default, desc in _FLOAT_INPUTS:
        s = ng.interface.new_socket(name=name, in_out="INPUT", socket_type="NodeSocketFloat")
        s.default_value = default
        s.description = desc
    ng.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    N, L = ng.nodes, ng.links
    gi = N.new("NodeGroupInput")
    go = N.new("NodeGroupOutput")
    gi.location, go.location = (-900, 0), (700, 0)

    def math(op, a, b=None, loc=(0, 0), c=None):
        return math_node(ng, op, a, b, c, loc)

    gt = math("GREATER_THAN", gi.outputs["Depth"], gi.outputs["Background Depth"], (-700, 100))
    d = math("MULTIPLY_ADD", gt, hz.BACKGROUND_DEPTH, (-550, 100), c=gi.outputs["Depth"])
    x = math("MULTIPLY", d, gi.outputs["Sigma"], (-400, 100))
    t = math("TANH", math("MULTIPLY", x, 0.5, (-250, 100)), None, (-100, 100))
    f = math("DIVIDE", math("MULTIPLY", t, 2.0, (50, 150)), math("ADD", t, 1.0, (50, 50)),
             (200, 100))
    aa = math("MULTIPLY", gi.outputs["Airlight"], gi.outputs["Alpha"], (200, -100))
    mix = N.new("ShaderNodeMix")
    mix.data_type, mix.blend_type, mix.clamp_factor = "RGBA", "MIX", False
    mix.location = (350, 0)
    sock = {s.identifier: s for s in mix.inputs}
    L.new(f, sock["Factor_Float"])
    L.new(gi.outputs["Image"], sock["A_Color"])
    L.new(aa, sock["B_Color"])
    sa = N.new("CompositorNodeSetAlpha")
    sa.location = (520, 0)
    sa.inputs["Type"].default_value = "Replace Alpha"
    L.new(next(s for s in mix.outputs if s.identifier == "Result_Color"), sa.inputs["Image"])
    L.new(gi.outputs["Alpha"], sa.inputs["Alpha"])
    L.new(sa.outputs["Image"], go.inputs["Image"])
    ng[keys.HAZE_VERSION] = GROUP_VERSION


# --- Finding the add-on's nodes -------------------------------------------------------------------

def haze_node(scene):
    """The haze group node in the scene's compositor tree, or None."""
    return role_node(scene.compositing_node_group, "haze")


def _view_layer(scene, rl):
    return scene.view_layers.get(rl.layer) or scene.view_layers[0]


def update_haze(scene, track: bool = True) -> bool:
    """Set the haze node's values (and per-frame keyframes for an animated camera); False when
    there is no haze node."""
    node = haze_node(scene)
    if node is None:
        return False
    v = haze_values(scene, track)
    if not track:
        v["track"] = False  # keep the keyframes
    _set_values(node, v)
    return True


# --- Build and remove ---------------------------------------------------------------------------

def build_haze(scene):
    """Add the haze group to the scene's compositor (own tree if it has none); idempotent.

    Returns the haze group node. Raises RainError, changing nothing, for bad settings, no camera,
    or a user tree without a Render Layers node."""
    values = haze_values(scene)
    node = haze_node(scene)
    if node is not None and node.node_tree is not None \
            and node.node_tree.get(keys.HAZE_VERSION) != GROUP_VERSION:
        remove_haze(scene)  # a group from an older version: put the tree back, then rebuild
        node = None
    if node is not None:
        _set_values(node, values)
        world.link_camera_sky(scene, node)
        return node
    if keys.HAZE_STATE in scene:
        remove_haze(scene)  # a haze deleted by hand or in another tree: put that back first
    tree = scene.compositing_node_group
    if tree is not None and haze_record.main_rlayers(tree, scene) is None:
        raise RainError(f"the compositor tree '{tree.name}' has no Render Layers node to add "
                        "the haze after")
    group = haze_group()
    own = tree is None
    if own:
        tree = bpy.data.node_groups.new(TREE_NAME, "CompositorNodeTree")
        tree.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
        rl = tree.nodes.new("CompositorNodeRLayers")
        rl.scene = scene  # a new node shows the context scene, which may be another one
        rl.location = (-400, 0)
        go = tree.nodes.new("NodeGroupOutput")
        go.location = (400, 0)
        tree.links.new(rl.outputs["Image"], go.inputs[0])
        tree[keys.OWNED] = True
    else:
        rl = haze_record.main_rlayers(tree, scene)
    vl = _view_layer(scene, rl)
    targets = [lk.to_socket for lk in rl.outputs["Image"].links]
    haze_record.write(scene, tree, own, rl, vl, targets)
    node = tree.nodes.new("CompositorNodeGroup")
    node.node_tree = group
    node.name = node.label = GROUP_NAME
    node.location = (rl.location.x + 300, rl.location.y)
    node[keys.ROLE] = "haze"
    node["rlayers"] = rl.name           # for streak_slot
    node["view_layer"] = vl.name
    vl.use_pass_z = True
    scene.render.use_compositing = True
    for lk in list(rl.outputs["Image"].links):
        tree.links.remove(lk)
    tree.links.new(rl.outputs["Image"], node.inputs["Image"])
    tree.links.new(rl.outputs["Alpha"], node.inputs["Alpha"])
    tree.links.new(rl.outputs["Depth"], node.inputs["Depth"])
    for s in targets:
        tree.links.new(node.outputs["Image"], s)
    _set_values(node, values)
    if own:
        scene.compositing_node_group = tree
    world.link_camera_sky(scene, node)
    return node


def haze_set_up(scene) -> bool:
    """Whether the scene holds a haze node, what one changed (its record), or any other node of
    the add-on in its compositor tree."""
    return keys.HAZE_STATE in scene or bool(haze_record.left_nodes(scene.compositing_node_group))


def remove_haze(scene) -> None:
    """Remove the haze (and streak) nodes and restore the compositor and flags as they were,
    found from the record build_haze left (haze_record.py), whatever the user renamed, moved,
    deleted or switched since. Raises RainError naming what could not be put back, after
    putting back all the rest."""
    rec = haze_record.read(scene, haze_node(scene))
    if rec is None:
        haze_record.raise_left(scene.compositing_node_group, [])
        return
    tree = rec["tree"]                  # None: the user deleted the tree
    node = role_node(tree, "haze")
    world.unlink_camera_sky(scene)      # while the drivers' tree is still the scene's
    problems, drop, layer = [], False, None
    if tree is not None:
        streak_slot.remove_slot(scene, tree)
        if node is not None:
            _clear_track(tree, node)
        for other in haze_record.haze_nodes(tree):     # copies, and nodes grouped by the user
            if other != node:
                problems += haze_record.dissolve(other)
        lost, drop, layer = haze_record.put_back_tree(scene, rec, tree, node)
        problems += lost
    problems += haze_record.put_back_flags(scene, rec, layer)
    if keys.HAZE_STATE in scene:
        del scene[keys.HAZE_STATE]
    if drop and tree.users == 0 and tree.get(keys.OWNED):
        bpy.data.node_groups.remove(tree)
    group = bpy.data.node_groups.get(GROUP_NAME)
    if group is not None and group.users == 0:
        bpy.data.node_groups.remove(group)
    haze_record.raise_left(scene.compositing_node_group, problems)


# --- Hooks and handlers -------------------------------------------------------------------------

def _hook(scene) -> None:
    if camera.SAMPLING_FRAMES or haze_node(scene) is None:
        return
    try:
        update_haze(scene)
    except RainError as e:  # invalid settings while typing: keep the last good values
        LOG.warning(f"haze not updated: {e}")


@bpy.app.handlers.persistent
def _on_render_pre(scene, depsgraph=None) -> None:
    """Background renders (`blender -b`, where handlers run on the main thread): refresh the
    values of a still camera moved since the last update. Never the keyframes: stepping frames
    during a render is not allowed. In the UI, render_pre runs on the render thread, where
    evaluating meshes for a ray cast is unsafe; there _on_depsgraph keeps the values current."""
    node = haze_node(scene)
    if not bpy.app.background or camera.SAMPLING_FRAMES or node is None \
            or "track_frames" in node:
        return
    try:
        update_haze(scene, track=False)
    except RainError as e:
        LOG.warning(f"haze not updated: {e}")


#: Scenes whose camera changed, waiting for the debounced update.
_PENDING: set = set()
#: Seconds after the last camera edit before the airlight (and camera track) is recomputed.
DEBOUNCE_S = 0.4


def _run_pending() -> None:
    """Timer: update the haze of every scene whose camera changed (then stop)."""
    for name in list(_PENDING):
        _PENDING.discard(name)
        scene = bpy.data.scenes.get(name)
        if scene is not None:
            _hook(scene)
    return None


@bpy.app.handlers.persistent
def _on_depsgraph(scene, depsgraph=None) -> None:
    """The camera (object or data) moved or changed: schedule one update once edits settle."""
    cam = scene.camera
    if depsgraph is None or cam is None or camera.SAMPLING_FRAMES or haze_node(scene) is None:
        return
    targets = {cam, cam.data}
    if not any(u.id.original in targets for u in depsgraph.updates):
        return
    _PENDING.add(scene.name)
    if bpy.app.timers.is_registered(_run_pending):
        bpy.app.timers.unregister(_run_pending)
    bpy.app.timers.register(_run_pending, first_interval=DEBOUNCE_S)


def _hooks():
    return ((settings.HOOKS["haze"], _hook), (handlers.MAP_HOOKS, _hook),
            (bpy.app.handlers.render_pre, _on_render_pre),
            (bpy.app.handlers.depsgraph_update_post, _on_depsgraph))


def register() -> None:
    handlers.connect(_hooks())


def unregister() -> None:
    handlers.disconnect(_hooks())
    if bpy.app.timers.is_registered(_run_pending):
        bpy.app.timers.unregister(_run_pending)
    _PENDING.clear()

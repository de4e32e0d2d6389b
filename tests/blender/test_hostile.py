"""Remove Rain after the user edited the scene, and set-up interrupted (issue 12, items 1-2).

Each test sets up rain on a tiny scene that has the user's own world, exposure and compositor
tree (Render Layers -> their Mix -> Group Output, and a Blur fed from Render Layers too), makes
one edit an artist could make while rain is set up, removes rain, and compares the scene with a
snapshot taken before the set-up (with the user's own edit, which Remove must keep, put into the
expected snapshot), or checks the exact one-line message naming what could not be restored.
The streak layer is off here (its own removal cases are tested with the streak layer).
"""

import bpy
import pytest
from bpy_extras import anim_utils

from rain_addon import api
from rain_addon.blender import bake as bake_mod
from rain_addon.blender import compositor as comp
from rain_addon.blender import keys
from rain_addon.blender import streaks as streaks_mod
from rain_addon.blender import world as wo
from rain_addon.physics import photometry
from rain_addon.physics.errors import RainError

from .scenes import box, camera, plane, scene_snapshot

EXPOSURE = 0.75


def _rain_scene(sc, user_tree=True):
    """A plane, a box, a camera, the user's world and exposure, and (optionally) the user's
    compositor tree; a coarse uniform map (18 points x 16 directions) so a bake is instant."""
    plane(sc, "Ground", (-6, -6), (6, 6), 0.0)
    box(sc, "Box", (-1, 2, 0), (1, 4, 2))
    camera(sc, location=(0, -6, 1.6))
    s = sc.rain
    s.map_bounds_mode = "CUSTOM"
    s.map_bounds_min, s.map_bounds_max = (-2, -2, 0.5), (2, 2, 2.5)
    s.map_mode, s.lattice_spacing, s.direction_count = "UNIFORM", 2.0, 16
    s.use_streaks = False
    world = bpy.data.worlds.new("User World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 2.5
    sc.world = world
    sc.view_settings.exposure = EXPOSURE
    if not user_tree:
        sc.render.use_compositing = False     # the haze turns it on; removal turns it off
        return None
    tree = bpy.data.node_groups.new("User Compositor", "CompositorNodeTree")
    tree.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    rl = tree.nodes.new("CompositorNodeRLayers")
    mix = tree.nodes.new("ShaderNodeMix")
    mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
    sock = {s.identifier: s for s in mix.inputs}
    sock["B_Color"].default_value = (0.5, 0.25, 1.0, 1.0)
    blur = tree.nodes.new("CompositorNodeBlur")
    go = tree.nodes.new("NodeGroupOutput")
    tree.links.new(rl.outputs["Image"], sock["A_Color"])
    tree.links.new(rl.outputs["Image"], blur.inputs["Image"])
    tree.links.new(rl.outputs["Alpha"], sock["Factor_Float"])
    tree.links.new(next(o for o in mix.outputs if o.identifier == "Result_Color"), go.inputs[0])
    sc.compositing_node_group = tree
    return tree


def snap(sc) -> dict:
    """scene_snapshot plus the data-blocks a removal must not leave behind (orphans)."""
    return scene_snapshot(sc) | {
        "worlds": sorted(w.name for w in bpy.data.worlds),
        "node_groups": sorted(g.name for g in bpy.data.node_groups),
        "actions": sorted(a.name for a in bpy.data.actions)}


def _set_up(sc):
    api.setup_rain(sc)
    assert set(api.rain_parts(sc)) == {"sky world", "map", "haze"}
    assert sc.view_settings.exposure == photometry.EXPOSURE_EV


def _removed(sc):
    assert api.rain_parts(sc) == []
    assert not any(k.startswith("ambient_rain") for k in sc.keys())


def _haze(sc):
    return comp.haze_node(sc)


# --- The compositor -----------------------------------------------------------------------

def test_render_layers_renamed(scene):
    tree = _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)
    tree.nodes["Render Layers"].name = "RL"
    api.remove_rain(scene)
    _removed(scene)
    tree.nodes["RL"].name = "Render Layers"      # undo the user's own edit to compare
    assert snap(scene) == before


def test_user_node_renamed(scene):
    tree = _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)
    tree.nodes["Mix"].name = "Grade"
    api.remove_rain(scene)
    _removed(scene)
    tree.nodes["Grade"].name = "Mix"
    assert snap(scene) == before


def test_haze_node_renamed(scene):
    _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)
    _haze(scene).name = "My Haze"
    api.remove_rain(scene)
    _removed(scene)
    assert snap(scene) == before


def test_haze_node_deleted_by_hand(scene):
    tree = _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)
    tree.nodes.remove(_haze(scene))
    assert "haze" in api.rain_parts(scene)       # what it changed is still there to remove
    api.remove_rain(scene)
    _removed(scene)
    assert snap(scene) == before


def test_haze_node_deleted_and_render_layers_renamed(scene):
    """The haze's links are gone with it and the recorded name is stale: the scene's one
    Render Layers node of the recorded view layer is the one."""
    tree = _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)
    tree.nodes.remove(_haze(scene))
    tree.nodes["Render Layers"].name = "RL"
    api.remove_rain(scene)
    _removed(scene)
    tree.nodes["RL"].name = "Render Layers"
    assert snap(scene) == before


def test_render_layers_deleted_says_what_it_could_not_reconnect(scene):
    tree = _rain_scene(scene)
    _set_up(scene)
    tree.nodes.remove(tree.nodes["Render Layers"])
    with pytest.raises(RainError) as e:
        api.remove_rain(scene)
    assert str(e.value) == (
        "removing rain did not finish: haze: could not reconnect Render Layers to 'Blur' "
        "(Image) and 'Mix' (A) in 'User Compositor': the Render Layers node is gone")
    assert "\n" not in str(e.value)
    # everything else is restored, and nothing of the add-on is left to remove
    assert not scene.view_layers[0].use_pass_z and scene.world.name == "User World"
    assert scene.view_settings.exposure == EXPOSURE
    assert comp.GROUP_NAME not in bpy.data.node_groups
    _removed(scene)


def test_haze_node_duplicated_by_hand(scene):
    """A copy of the haze node (Shift+D keeps its custom properties) goes too."""
    tree = _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)
    haze = _haze(scene)
    copy = tree.nodes.new("CompositorNodeGroup")
    copy.node_tree = haze.node_tree
    for k in haze.keys():
        copy[k] = haze[k]
    viewer = tree.nodes.new("CompositorNodeViewer")
    tree.links.new(haze.outputs["Image"], copy.inputs["Image"])
    tree.links.new(copy.outputs["Image"], viewer.inputs["Image"])
    api.remove_rain(scene)
    _removed(scene)
    # the user's viewer now gets what the copy got: Render Layers' image
    assert [lk.from_node.name for lk in viewer.inputs["Image"].links] == ["Render Layers"]
    tree.nodes.remove(viewer)
    assert snap(scene) == before


def _group_haze(tree, haze):
    """What Ctrl+G on the haze node makes: a node group holding it (its custom properties
    kept), fed from outside through the group's inputs."""
    ng = bpy.data.node_groups.new("NodeGroup", "CompositorNodeTree")
    for name, kind in (("Image", "NodeSocketColor"), ("Alpha", "NodeSocketFloat"),
                       ("Depth", "NodeSocketFloat")):
        ng.interface.new_socket(name=name, in_out="INPUT", socket_type=kind)
    ng.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    gi, go = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    inner = ng.nodes.new("CompositorNodeGroup")
    inner.node_tree = haze.node_tree
    for k in haze.keys():
        inner[k] = haze[k]
    for name in ("Image", "Alpha", "Depth"):
        ng.links.new(gi.outputs[name], inner.inputs[name])
    ng.links.new(inner.outputs["Image"], go.inputs["Image"])
    gn = tree.nodes.new("CompositorNodeGroup")
    gn.node_tree = ng
    for name in ("Image", "Alpha", "Depth"):
        tree.links.new(haze.inputs[name].links[0].from_socket, gn.inputs[name])
    for lk in list(haze.outputs["Image"].links):
        tree.links.new(gn.outputs["Image"], lk.to_socket)
    tree.nodes.remove(haze)
    return ng, gn


def test_haze_node_grouped_by_the_user(scene):
    tree = _rain_scene(scene)
    _set_up(scene)
    ng, gn = _group_haze(tree, _haze(scene))
    api.remove_rain(scene)
    _removed(scene)
    # the user's group stays, passing the image through; the haze in it is gone
    assert [(lk.from_node.bl_idname, lk.to_node.bl_idname) for lk in ng.links] == \
        [("NodeGroupInput", "NodeGroupOutput")]
    assert [lk.to_node.name for lk in gn.outputs["Image"].links] and \
        sorted(lk.to_node.name for lk in gn.outputs["Image"].links) == ["Blur", "Mix"]
    assert comp.GROUP_NAME not in bpy.data.node_groups
    assert not scene.view_layers[0].use_pass_z


def test_view_layer_renamed(scene):
    _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)
    scene.view_layers[0].name = "Beauty"
    api.remove_rain(scene)
    _removed(scene)
    assert not scene.view_layers["Beauty"].use_pass_z
    scene.view_layers[0].name = "ViewLayer"
    assert snap(scene) == before


def _fcurves(tree):
    ad = tree.animation_data
    cb = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
    return sorted((fc.data_path, fc.array_index) for fc in cb.fcurves)


def test_animated_camera_switched_keeps_the_users_animation(scene):
    """The haze keys its values on the user's tree for an animated camera; the user's own
    keys on the same tree stay, the haze's go, whatever camera the scene has by then."""
    tree = _rain_scene(scene)
    b = next(i for i in tree.nodes["Mix"].inputs if i.identifier == "B_Color")
    for frame, value in ((1, (0.5, 0.25, 1.0, 1.0)), (10, (1.0, 1.0, 1.0, 1.0))):
        b.default_value = value
        b.keyframe_insert("default_value", frame=frame)
    cam = scene.camera
    for frame, y in ((1, -6.0), (3, -4.0)):
        cam.location.y = y
        cam.keyframe_insert("location", frame=frame)
    scene.frame_start, scene.frame_end = 1, 3
    scene.frame_set(1)
    before = snap(scene)
    users = _fcurves(tree)
    _set_up(scene)
    assert len(_fcurves(tree)) > len(users)     # the haze's keys are there
    cam2 = bpy.data.objects.new("Camera 2", bpy.data.cameras.new("Camera 2"))
    scene.collection.objects.link(cam2)
    scene.camera = cam2
    api.remove_rain(scene)
    _removed(scene)
    assert _fcurves(tree) == users
    scene.camera = cam
    bpy.data.objects.remove(cam2)
    scene.frame_set(1)
    assert snap(scene) == before


def test_nodes_moved_into_a_frame(scene):
    tree = _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)
    frame = tree.nodes.new("NodeFrame")
    for name in ("Render Layers", "Mix", _haze(scene).name):
        tree.nodes[name].parent = frame
    api.remove_rain(scene)
    _removed(scene)
    assert tree.nodes["Mix"].parent == frame      # the user's frame stays
    tree.nodes.remove(frame)
    assert snap(scene) == before


def test_own_tree_replaced_by_the_user(scene):
    _rain_scene(scene, user_tree=False)
    before = snap(scene)
    _set_up(scene)
    own = scene.compositing_node_group
    assert own.name == comp.TREE_NAME
    mine = bpy.data.node_groups.new("Mine", "CompositorNodeTree")
    scene.compositing_node_group = mine
    api.remove_rain(scene)
    _removed(scene)
    assert scene.compositing_node_group == mine   # the user's choice stays
    scene.compositing_node_group = None
    bpy.data.node_groups.remove(mine)
    assert snap(scene) == before


def test_user_tree_switched_to_another(scene):
    tree = _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)
    other = bpy.data.node_groups.new("Other", "CompositorNodeTree")
    scene.compositing_node_group = other
    api.remove_rain(scene)
    _removed(scene)
    assert scene.compositing_node_group == other
    scene.compositing_node_group = tree            # the haze is out of the first tree too
    bpy.data.node_groups.remove(other)
    assert snap(scene) == before


def test_user_tree_deleted(scene):
    tree = _rain_scene(scene)
    _set_up(scene)
    bpy.data.node_groups.remove(tree)
    api.remove_rain(scene)
    _removed(scene)
    assert scene.compositing_node_group is None
    assert not scene.view_layers[0].use_pass_z and scene.render.use_compositing
    assert comp.GROUP_NAME not in bpy.data.node_groups


def test_user_node_added_to_the_own_tree_is_kept(scene):
    _rain_scene(scene, user_tree=False)
    _set_up(scene)
    own = scene.compositing_node_group
    glare = own.nodes.new("CompositorNodeGlare")
    glare.name = "My Glare"
    api.remove_rain(scene)
    _removed(scene)
    assert scene.compositing_node_group == own and "My Glare" in own.nodes
    assert not any(n.get(keys.ROLE) for n in own.nodes)
    rl = next(n for n in own.nodes if n.bl_idname == "CompositorNodeRLayers")
    assert [lk.to_node.bl_idname for lk in rl.outputs["Image"].links] == ["NodeGroupOutput"]
    assert not scene.view_layers[0].use_pass_z


def test_haze_deleted_then_set_up_again(scene):
    """A second set-up over a haze deleted by hand: the Z pass the first one turned on is not
    taken for the user's."""
    tree = _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)
    tree.nodes.remove(_haze(scene))
    api.setup_rain(scene, bake=False)
    api.remove_rain(scene)
    _removed(scene)
    assert snap(scene) == before


def _switch_camera(scene):
    """A second camera of the user's, made the scene camera (after set-up)."""
    cam2 = bpy.data.objects.new("Camera 2", bpy.data.cameras.new("Camera 2"))
    scene.collection.objects.link(cam2)
    cam2.location = (0, -4, 3)
    scene.camera = cam2
    return cam2


def test_scene_camera_changed(scene):
    _rain_scene(scene)
    before = snap(scene)
    cam = scene.camera
    _set_up(scene)
    cam2 = _switch_camera(scene)
    api.remove_rain(scene)
    _removed(scene)
    assert scene.camera == cam2                   # the user's choice stays
    scene.camera = cam
    bpy.data.objects.remove(cam2)
    assert snap(scene) == before


# --- The world ----------------------------------------------------------------------------

def test_world_switched_by_the_user(scene):
    _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)
    other = bpy.data.worlds.new("Other World")
    scene.world = other
    api.remove_rain(scene)
    _removed(scene)
    assert scene.world == other                   # the user's choice stays
    assert scene.view_settings.exposure == EXPOSURE
    scene.world = bpy.data.worlds["User World"]
    bpy.data.worlds.remove(other)
    assert snap(scene) == before


def test_world_switched_then_set_up_again(scene):
    _rain_scene(scene)
    _set_up(scene)
    other = bpy.data.worlds.new("Other World")
    scene.world = other
    api.setup_rain(scene, bake=False)
    api.remove_rain(scene)
    _removed(scene)
    assert scene.world == other
    assert scene.view_settings.exposure == EXPOSURE   # not the add-on's -5 EV
    assert wo.WORLD_NAME not in bpy.data.worlds


def test_sky_world_deleted(scene):
    _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)
    bpy.data.worlds.remove(scene.world)
    assert "sky world" in api.rain_parts(scene)
    api.remove_rain(scene)
    _removed(scene)
    assert snap(scene) == before


def test_user_world_deleted_says_so(scene):
    _rain_scene(scene)
    _set_up(scene)
    bpy.data.worlds.remove(bpy.data.worlds["User World"])
    with pytest.raises(RainError) as e:
        api.remove_rain(scene)
    assert str(e.value) == ("removing rain did not finish: sky world: the world 'User World' the "
                            "scene had before set-up was deleted: the scene has no world now")
    assert scene.world is None and scene.view_settings.exposure == EXPOSURE
    assert wo.WORLD_NAME not in bpy.data.worlds
    _removed(scene)


def test_exposure_changed_by_the_user_is_kept(scene):
    _rain_scene(scene)
    _set_up(scene)
    scene.view_settings.exposure = -3.5
    api.remove_rain(scene)
    _removed(scene)
    assert scene.world.name == "User World" and scene.view_settings.exposure == -3.5


# --- Set-up interrupted -------------------------------------------------------------------

def _bake_stops_with(exc):
    def bake_iter(scene, p, bounds):
        yield 0.0, "starting"
        raise exc
    return bake_iter


@pytest.mark.parametrize("exc", [KeyboardInterrupt(), RuntimeError("disk full")],
                         ids=["KeyboardInterrupt", "RuntimeError"])
def test_setup_interrupted_in_the_bake_undoes_everything(scene, monkeypatch, exc):
    _rain_scene(scene)
    before = snap(scene)
    monkeypatch.setattr(bake_mod, "bake_iter", _bake_stops_with(exc))
    if isinstance(exc, KeyboardInterrupt):
        with pytest.raises(KeyboardInterrupt):
            api.setup_rain(scene)
    else:
        with pytest.raises(RainError, match="^setting up rain failed: RuntimeError: disk full$"):
            api.setup_rain(scene)
    assert snap(scene) == before
    assert api.rain_parts(scene) == []


def test_setup_interrupted_in_the_haze_undoes_everything(scene, monkeypatch):
    tree = _rain_scene(scene)
    before = snap(scene)

    def stop(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(comp, "_set_values", stop)   # after the haze node is linked in
    with pytest.raises(KeyboardInterrupt):
        api.setup_rain(scene)
    assert snap(scene) == before and scene.compositing_node_group == tree


def test_setup_interrupted_in_the_streaks_undoes_everything(scene, monkeypatch):
    tree = _rain_scene(scene)
    scene.rain.use_streaks = True
    before = snap(scene)

    def stop(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(api, "build_streaks", stop)
    with pytest.raises(KeyboardInterrupt):
        api.setup_rain(scene)
    assert snap(scene) == before and scene.compositing_node_group == tree


# --- Remove itself failing ----------------------------------------------------------------

def test_second_remove_after_a_failed_one_does_not_pretend(scene, monkeypatch):
    _rain_scene(scene)
    before = snap(scene)
    _set_up(scene)

    def fail(*a, **k):
        raise RuntimeError("no memory")
    monkeypatch.setattr(comp, "_clear_track", fail)
    with pytest.raises(RainError, match="^removing rain did not finish: haze: RuntimeError: "
                                        "no memory"):
        api.remove_rain(scene)
    assert "haze" in api.rain_parts(scene)
    with pytest.raises(RainError, match="haze: RuntimeError: no memory"):
        api.remove_rain(scene)                    # still not done: says so again
    monkeypatch.undo()
    api.remove_rain(scene)
    _removed(scene)
    assert snap(scene) == before


def test_a_node_of_the_addon_left_without_its_record_is_named_each_time(scene):
    """A node of the add-on that no removal step knows (its record gone, or a role of another
    version of the add-on; the streak slot's nodes, the old design's "env_over" included, are
    removed with the slot) is neither deleted blindly nor forgotten."""
    tree = _rain_scene(scene)
    _set_up(scene)
    stray = tree.nodes.new("ShaderNodeMix")
    stray.name = "Ambient Rain Background"
    stray[keys.ROLE] = "sky_probe"
    msg = ("removing rain did not finish: haze: the add-on's node 'Ambient Rain Background' is "
           "left in 'User Compositor' without a record of what it changed: delete by hand")
    for _ in range(2):                            # the second Remove does not pretend either
        with pytest.raises(RainError) as e:
            api.remove_rain(scene)
        assert str(e.value) == msg
        assert api.rain_parts(scene) == ["haze"]
    tree.nodes.remove(stray)
    _removed(scene)


def test_remove_never_says_done_while_a_part_is_left(scene, monkeypatch):
    """A removal step that returns without removing its part (a bug, or a case it does not
    know) does not make Remove report success."""
    _rain_scene(scene)
    _set_up(scene)
    monkeypatch.setattr(comp, "remove_haze", lambda sc: None)
    with pytest.raises(RainError) as e:
        api.remove_rain(scene)
    assert str(e.value) == "removing rain did not finish: still set up: haze"


# --- With the streak layer set up (its own removal cases; test_streak_layer.py has more) -------

def _owned() -> list[str]:
    """Every data-block the add-on marked as its own, wherever it is (orphans included)."""
    return sorted(f"{type(d).__name__}:{d.name}" for coll in (
        bpy.data.objects, bpy.data.meshes, bpy.data.materials, bpy.data.collections,
        bpy.data.node_groups, bpy.data.worlds) for d in coll if d.get(keys.OWNED))


def _set_up_streaks(sc):
    sc.rain.use_streaks = True
    api.setup_rain(sc)
    assert set(api.rain_parts(sc)) == {"sky world", "map", "haze", "streaks"}
    return streaks_mod._object(sc)


def _removed_all(sc, before):
    api.remove_rain(sc)
    _removed(sc)
    assert snap(sc) == before and _owned() == []


def test_streaks_render_layers_renamed(scene):
    """The slot reads the picture layer's passes from the user's Render Layers node: renamed,
    it is found through the haze's record and the user's links come back to it."""
    tree = _rain_scene(scene)
    before = snap(scene)
    _set_up_streaks(scene)
    tree.nodes["Render Layers"].name = "RL"
    api.remove_rain(scene)
    _removed(scene)
    assert sorted(lk.to_node.name for lk in tree.nodes["RL"].outputs["Image"].links) == \
        ["Blur", "Mix"]
    tree.nodes["RL"].name = "Render Layers"
    assert snap(scene) == before and _owned() == []


def test_streaks_render_layers_renamed_then_set_up_again_and_eevee(scene):
    """After the rename, Set Up Rain again and an engine switch to EEVEE find the node through
    the haze's links (not the name it had): the slot is rebuilt on it and its Transparent pass
    is linked, so EEVEE's streaks are taken out of the picture before the haze."""
    tree = _rain_scene(scene)
    before = snap(scene)
    _set_up_streaks(scene)
    rl = tree.nodes["Render Layers"]
    rl.name = "RL"
    api.setup_rain(scene)
    assert set(api.rain_parts(scene)) == {"sky world", "map", "haze", "streaks"}
    scene.render.engine = "BLENDER_EEVEE"
    streaks_mod._on_engine_change()
    sep = next(n for n in tree.nodes if n.get(keys.ROLE) == "streak_coverage")
    assert sep.inputs[0].is_linked and sep.inputs[0].links[0].from_node == rl
    scene.render.engine = "CYCLES"
    api.remove_rain(scene)
    _removed(scene)
    rl.name = "Render Layers"
    assert snap(scene) == before and _owned() == []


@pytest.mark.parametrize("which", ["streak", "render"])
def test_streak_material_deleted(scene, which):
    """The streak material (the mesh's, which the viewport twin shows) or the render object's
    copy of it deleted by hand: removal takes the rest and leaves no orphan."""
    _rain_scene(scene)
    before = snap(scene)
    ob = _set_up_streaks(scene)
    mat = ob.data.materials[0] if which == "streak" else ob.material_slots[0].material
    assert mat is not None and mat.get(keys.OWNED)
    bpy.data.materials.remove(mat)
    _removed_all(scene, before)


def test_streak_nodes_moved_into_a_frame(scene):
    """Every node of the tree, the add-on's and the user's, put into a frame of the user's."""
    tree = _rain_scene(scene)
    before = snap(scene)
    _set_up_streaks(scene)
    frame = tree.nodes.new("NodeFrame")
    for n in list(tree.nodes):
        if n != frame:
            n.parent = frame
    api.remove_rain(scene)
    _removed(scene)
    assert tree.nodes["Mix"].parent == frame and tree.nodes["Render Layers"].parent == frame
    for n in tree.nodes:
        n.parent = None
    tree.nodes.remove(frame)
    assert snap(scene) == before and _owned() == []


def test_streaks_scene_camera_changed(scene):
    _rain_scene(scene)
    before = snap(scene)
    cam = scene.camera
    _set_up_streaks(scene)
    cam2 = _switch_camera(scene)
    scene.frame_set(2)                            # the handler draws for the new camera
    api.remove_rain(scene)
    _removed(scene)
    assert scene.camera == cam2
    scene.camera = cam
    bpy.data.objects.remove(cam2)
    assert snap(scene) == before and _owned() == []


@pytest.mark.parametrize("which", ["render", "viewport"])
def test_streak_object_deleted(scene, which):
    """The render object (the one the scene records) or its viewport twin deleted by hand."""
    _rain_scene(scene)
    before = snap(scene)
    ob = _set_up_streaks(scene)
    if which == "viewport":
        ob = next(o for o in ob.users_collection[0].objects if o != ob)
    bpy.data.objects.remove(ob)
    _removed_all(scene, before)


def test_streaks_user_view_layer_renamed(scene):
    """The picture layer renamed: its AOVs and Transparent pass go (the record is on the
    layer), and the haze's Z pass too."""
    _rain_scene(scene)
    before = snap(scene)
    _set_up_streaks(scene)
    vl = scene.view_layers[0]
    assert len(vl.aovs) == 2 and vl.eevee.use_pass_transparent
    vl.name = "Beauty"
    api.remove_rain(scene)
    _removed(scene)
    assert not vl.aovs and not vl.eevee.use_pass_transparent and not vl.use_pass_z
    vl.name = "ViewLayer"
    assert snap(scene) == before and _owned() == []


def test_rain_collection_renamed(scene):
    _rain_scene(scene)
    before = snap(scene)
    ob = _set_up_streaks(scene)
    ob.users_collection[0].name = "Weather"
    _removed_all(scene, before)


def test_streak_slot_node_deleted_by_hand(scene):
    """The slot's last node (whose output fed the user's nodes) deleted: its links went with
    it, and the user's sockets the haze's record names get Render Layers' Image back."""
    tree = _rain_scene(scene)
    before = snap(scene)
    _set_up_streaks(scene)
    over = next(n for n in tree.nodes if n.get(keys.ROLE) == "streak_over")
    tree.nodes.remove(over)
    _removed_all(scene, before)


def test_streak_pass_deleted_and_rain_excluded_by_hand(scene):
    """The user takes an AOV out of the picture layer and excludes the rain collection there:
    removal takes the rest, and the user's exclusion goes with the collection."""
    _rain_scene(scene)
    before = snap(scene)
    ob = _set_up_streaks(scene)
    vl = scene.view_layers[0]
    vl.aovs.remove(vl.aovs[0])
    vl.layer_collection.children[ob.users_collection[0].name].exclude = True
    _removed_all(scene, before)


def test_view_layer_added_after_set_up(scene):
    """A view layer the user adds after set-up (the rain collection enabled in it by Blender's
    default) keeps no part of the rain after removal."""
    _rain_scene(scene)
    ob = _set_up_streaks(scene)
    extra = scene.view_layers.new("Mattes")
    assert not extra.layer_collection.children[ob.users_collection[0].name].exclude
    before_remove = len(extra.aovs)
    api.remove_rain(scene)
    _removed(scene)
    assert len(extra.aovs) == before_remove == 0 and _owned() == []


def test_full_copy_scene_then_remove_from_both(scene):
    """A Full Copy duplicates the streak objects, their records pointing at the original
    scene: removal from either scene leaves the other's rain, and from both leaves nothing."""
    _rain_scene(scene)
    before = snap(scene)
    _set_up_streaks(scene)
    names = set(bpy.data.scenes.keys())
    bpy.ops.scene.new(type="FULL_COPY")
    copy = next(s for s in bpy.data.scenes if s.name not in names)
    api.remove_rain(copy)
    _removed(copy)
    assert not any(c.get(keys.OWNED) for c in copy.collection.children_recursive)
    assert set(api.rain_parts(scene)) == {"sky world", "map", "haze", "streaks"}
    assert streaks_mod._object(scene).name in scene.objects
    user_copy = copy.compositing_node_group       # the user's tree, duplicated by Blender
    assert user_copy != scene.compositing_node_group and not user_copy.get(keys.OWNED)
    bpy.data.scenes.remove(copy)
    bpy.data.node_groups.remove(user_copy)
    _removed_all(scene, before)


def test_remove_rain_from_a_linked_copy_leaves_the_original(scene):
    """Remove Rain (every part) in a Linked Copy of a scene with rain: the copy is left
    without rain; the original keeps its streak object, material, collection, sky world,
    haze and map, as they were."""
    _rain_scene(scene)
    ob = _set_up_streaks(scene)
    orig, owned = snap(scene), _owned()
    mats = [s.material.name for s in ob.material_slots] + [ob.data.materials[0].name]
    names = set(bpy.data.scenes.keys())
    bpy.ops.scene.new(type="LINK_COPY")
    copy = next(s for s in bpy.data.scenes if s.name not in names)
    assert streaks_mod._object(copy) == ob
    api.remove_rain(copy)
    _removed(copy)
    assert copy.world.name == "User World" and ob.name not in copy.objects
    mine = copy.compositing_node_group               # Blender copied the user's tree
    assert mine != scene.compositing_node_group and not mine.get(keys.OWNED)
    assert not any(n.get(keys.ROLE) for n in mine.nodes)
    orig["node_groups"] = sorted(orig["node_groups"] + [mine.name])
    bpy.context.window.scene = scene
    assert snap(scene) == orig and _owned() == owned
    assert set(api.rain_parts(scene)) == {"sky world", "map", "haze", "streaks"}
    assert streaks_mod._object(scene) == ob and ob.name in scene.objects
    assert [s.material.name for s in ob.material_slots] + [ob.data.materials[0].name] == mats

"""The haze node group in the compositor: links, values, updates, restoring, and Cycles renders
compared pixel by pixel with the numpy reference (physics/haze.py)."""

import time

import bpy
import numpy as np
import pytest

from rain_addon import api
from rain_addon.blender import compositor as comp
from rain_addon.blender import keys, streak_layer, streak_slot
from rain_addon.physics import haze as hz
from rain_addon.physics.errors import RainError
from rain_addon.physics.sky import extinction_per_m, open_sky_illuminance

from .scenes import load_exr, render_exr, scene_snapshot

W, H = 32, 24


# --- helpers -------------------------------------------------------------------------------------

def _box(name, loc, size):
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=loc)
    ob = bpy.context.object
    ob.name = name
    ob.scale = size
    return ob


def _street(scene, samples=4):
    """A camera looking along +y over a ground plane, a near cube and a far box, sky above."""
    r = scene.render
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    scene.cycles.seed = 0
    r.resolution_x, r.resolution_y, r.resolution_percentage = W, H, 100
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.location = (0.0, -10.0, 2.0)
    cam.rotation_euler = (np.radians(85.0), 0.0, 0.0)
    bpy.ops.mesh.primitive_plane_add(size=60.0, location=(0.0, 10.0, 0.0))
    _box("Near", (1.0, 0.0, 1.0), (2, 2, 2))
    _box("Far", (-3.0, 20.0, 1.5), (3, 3, 3))
    api.setup_sky_world(scene)
    # a low cloud base and thick aerosol so the haze is strong within 30 m (x ~ 0.3..1.5)
    scene.rain.cloud_base_model = "FIXED"
    scene.rain.cloud_base_height = 30.0
    scene.rain.aerosol_extinction = 50.0
    return cam


def _raw_outputs(tree, rl, directory, passes=(("image", "RGBA", "Image"),
                                              ("depth", "FLOAT", "Depth"),
                                              ("alpha", "FLOAT", "Alpha"))):
    fo = tree.nodes.new("CompositorNodeOutputFile")
    fo.name = "Test Raw"
    for item, kind, _ in passes:
        fo.file_output_items.new(kind, item)
    fo.directory = str(directory) + "/"
    fo.file_name = "raw_"
    fo.format.media_type = "IMAGE"
    fo.format.file_format = "OPEN_EXR"
    fo.format.color_depth = "32"
    for item, _, out in passes:
        tree.links.new(rl.outputs[out], fo.inputs[item])
    return fo


_load, _render = load_exr, render_exr


def _links(tree):
    return sorted((lk.from_node.name, lk.from_socket.identifier, lk.to_node.name,
                   lk.to_socket.identifier) for lk in tree.links)


def _rl(tree):
    return next(n for n in tree.nodes if n.bl_idname == "CompositorNodeRLayers"
                and n.get(keys.ROLE) is None)


def _values(node):
    return (node.inputs["Sigma"].default_value, node.inputs["Airlight"].default_value,
            node.inputs["Background Depth"].default_value)


# --- nodes and values ----------------------------------------------------------------------------

def test_own_tree_links_and_values(scene):
    cam = _street(scene)
    scene.view_layers[0].use_pass_z = False
    node = api.build_haze(scene)
    tree = scene.compositing_node_group
    assert tree is not None and tree.name == comp.TREE_NAME
    assert node.node_tree.name == comp.GROUP_NAME
    rl = _rl(tree)
    go = next(n for n in tree.nodes if n.bl_idname == "NodeGroupOutput")
    assert _links(tree) == sorted([
        ("Render Layers", "Image", node.name, node.inputs["Image"].identifier),
        ("Render Layers", "Alpha", node.name, node.inputs["Alpha"].identifier),
        ("Render Layers", "Depth", node.name, node.inputs["Depth"].identifier),
        (node.name, node.outputs["Image"].identifier, go.name, go.inputs[0].identifier),
    ])
    assert rl.outputs["Image"].links[0].to_node == node
    assert scene.view_layers[0].use_pass_z
    p = api.params_from_scene(scene)
    sigma, A, thr = _values(node)
    assert sigma == pytest.approx(extinction_per_m(p), rel=1e-6)
    assert sigma == pytest.approx(0.05 + 0.312 * 4 ** 0.67 / 1000, rel=1e-6)
    # open ground: the camera sees the whole sky, so the cast E equals the closed form
    E_open = open_sky_illuminance(cam.location.z, p)[0]
    assert node["E_hv"] == pytest.approx(E_open, rel=1e-6)
    assert A == pytest.approx(3 * E_open / (7 * np.pi) / 110, rel=1e-6)
    assert thr == pytest.approx(0.999 * cam.data.clip_end)
    ops = sorted(n.operation for n in node.node_tree.nodes if n.bl_idname == "ShaderNodeMath")
    assert ops == sorted(["GREATER_THAN", "MULTIPLY_ADD", "MULTIPLY", "MULTIPLY", "TANH",
                          "MULTIPLY", "ADD", "DIVIDE", "MULTIPLY"])


def test_build_twice_gives_one_group(scene):
    _street(scene)
    n1 = api.build_haze(scene)
    links = _links(scene.compositing_node_group)
    n2 = api.build_haze(scene)
    tree = scene.compositing_node_group
    assert n1 == n2
    assert sum(n.get(keys.ROLE) == "haze" for n in tree.nodes) == 1
    assert [g.name for g in bpy.data.node_groups if g.name.startswith(comp.GROUP_NAME)] == \
        [comp.GROUP_NAME]
    assert _links(tree) == links


@pytest.mark.parametrize("pass_z", [False, True])
def test_remove_own_tree_restores(scene, pass_z):
    _street(scene)
    scene.view_layers[0].use_pass_z = pass_z
    api.build_haze(scene)
    api.remove_haze(scene)
    assert scene.compositing_node_group is None
    assert comp.TREE_NAME not in bpy.data.node_groups
    assert comp.GROUP_NAME not in bpy.data.node_groups
    assert scene.view_layers[0].use_pass_z == pass_z
    api.remove_haze(scene)  # nothing to remove: no error


def _user_tree(scene):
    ng = bpy.data.node_groups.new("User Comp", "CompositorNodeTree")
    ng.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    rl = ng.nodes.new("CompositorNodeRLayers")
    mix = ng.nodes.new("ShaderNodeMix")
    mix.name = "User Grade"
    mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
    sock = {s.identifier: s for s in mix.inputs}
    sock["Factor_Float"].default_value = 1.0
    sock["B_Color"].default_value = (0.5, 0.25, 1.0, 1.0)
    blur = ng.nodes.new("CompositorNodeBlur")
    blur.name = "User Blur"
    go = ng.nodes.new("NodeGroupOutput")
    ng.links.new(rl.outputs["Image"], sock["A_Color"])
    ng.links.new(rl.outputs["Image"], blur.inputs["Image"])
    ng.links.new(rl.outputs["Alpha"], sock["Factor_Float"])
    ng.links.new(next(o for o in mix.outputs if o.identifier == "Result_Color"), go.inputs[0])
    scene.compositing_node_group = ng
    return ng, mix


def test_user_nodes_preserved_and_restored_exactly(scene):
    _street(scene)
    ng, mix = _user_tree(scene)
    before = scene_snapshot(scene)
    names = sorted(n.name for n in ng.nodes)
    node = api.build_haze(scene)
    assert scene.compositing_node_group == ng
    assert set(names) <= {n.name for n in ng.nodes}
    rl = _rl(ng)
    # RL.Image now feeds only the haze; the haze feeds what RL.Image fed
    assert [lk.to_node for lk in rl.outputs["Image"].links] == [node]
    assert sorted((lk.to_node.name, lk.to_socket.identifier) for lk in node.outputs[0].links) == \
        sorted([("User Grade", "A_Color"), ("User Blur", "Image")])
    assert ("Render Layers", "Alpha", "User Grade", "Factor_Float") in _links(ng)
    api.build_haze(scene)
    assert sum(n.get(keys.ROLE) == "haze" for n in ng.nodes) == 1
    api.remove_haze(scene)
    assert scene.compositing_node_group == ng
    assert scene_snapshot(scene) == before   # nodes, their values, links, passes, film
    assert comp.GROUP_NAME not in bpy.data.node_groups


def test_user_tree_without_render_layers_is_refused_unchanged(scene):
    _street(scene)
    ng = bpy.data.node_groups.new("No RL", "CompositorNodeTree")
    ng.nodes.new("NodeGroupOutput")
    scene.compositing_node_group = ng
    with pytest.raises(RainError, match="no Render Layers"):
        api.build_haze(scene)
    assert len(ng.nodes) == 1 and scene.compositing_node_group == ng
    assert comp.GROUP_NAME not in bpy.data.node_groups


def test_no_camera_is_refused_unchanged(scene):
    with pytest.raises(RainError, match="camera"):
        api.build_haze(scene)
    assert scene.compositing_node_group is None


def test_settings_update_values_without_rebuild(scene):
    _street(scene)
    node = api.build_haze(scene)
    ptr = node.as_pointer()
    inner = len(node.node_tree.nodes)
    s0, a0, _ = _values(node)
    scene.rain.rain_rate = 50.0
    node = comp.haze_node(scene)
    s1, a1, _ = _values(node)
    assert node.as_pointer() == ptr and len(node.node_tree.nodes) == inner
    assert s1 == pytest.approx(extinction_per_m(api.params_from_scene(scene)), rel=1e-6)
    assert s1 > s0
    assert a1 < a0  # heavier rain attenuates the sky light: darker airlight
    scene.rain.method = "CONVENTIONAL"
    assert _values(comp.haze_node(scene))[0] == 0.0
    scene.rain.method = "PHYSICAL"
    scene.rain.use_haze = False
    assert _values(comp.haze_node(scene))[0] == 0.0
    scene.rain.use_haze = True
    scene.rain.sky_illuminance = 5000.0
    assert _values(comp.haze_node(scene))[1] == pytest.approx(a1 / 2, rel=1e-6)
    # a still camera changed after the build: render_pre refreshes the values
    scene.camera.data.clip_end = 300.0
    scene.camera.location.z = 20.0
    assert _values(comp.haze_node(scene))[2] == pytest.approx(999.0)
    scene.render.resolution_x = scene.render.resolution_y = 4
    scene.cycles.samples = 1
    bpy.ops.render.render()
    node = comp.haze_node(scene)
    assert _values(node)[2] == pytest.approx(299.7)
    p = api.params_from_scene(scene)
    assert node["E_hv"] == pytest.approx(open_sky_illuminance(20.0, p)[0], rel=1e-6)


# --- renders -------------------------------------------------------------------------------------

def _haze_render(scene, tmp_path):
    tree = scene.compositing_node_group
    _raw_outputs(tree, _rl(tree), tmp_path)
    out = _render(scene, tmp_path / "out.exr")
    raw = {k: _load(tmp_path / f"raw_{k}.exr") for k in ("image", "depth", "alpha")}
    return out, raw


def test_render_matches_numpy_reference(scene, tmp_path):
    _street(scene)
    node = api.build_haze(scene)
    out, raw = _haze_render(scene, tmp_path)
    sigma, A, thr = _values(node)
    d = raw["depth"][..., 0]
    assert d.min() > 5.0 and np.isclose(d.max(), 1e10)       # objects and background
    x = sigma * d[d < 1e9]
    assert x.min() < 0.5 and x.max() > 1.2                   # the haze is strong here
    ref = hz.apply_haze(raw["image"], d, sigma, A, alpha=raw["alpha"][..., 0], threshold=thr)
    np.testing.assert_allclose(out, ref, rtol=1e-3, atol=0)
    # the haze changed the picture, and the background is pure airlight, finite
    assert np.abs(out - raw["image"])[..., :3].max() > 1.0
    bg = d >= thr
    assert bg.sum() > 50 and np.all(np.isfinite(out))
    np.testing.assert_allclose(out[bg][:, :3], A, rtol=1e-6)
    np.testing.assert_array_equal(out[..., 3], raw["alpha"][..., 0])


def test_sigma_zero_leaves_render_unchanged(scene, tmp_path):
    _street(scene)
    scene.rain.method = "CONVENTIONAL"
    node = api.build_haze(scene)
    assert _values(node)[0] == 0.0
    out, raw = _haze_render(scene, tmp_path)
    np.testing.assert_array_equal(out, raw["image"])


def test_transparent_film_keeps_alpha(scene, tmp_path):
    _street(scene)
    scene.render.film_transparent = True
    node = api.build_haze(scene)
    out, raw = _haze_render(scene, tmp_path)
    sigma, A, thr = _values(node)
    a = raw["alpha"][..., 0]
    assert a.min() == 0.0 and a.max() == 1.0
    np.testing.assert_array_equal(out[..., 3], a)
    ref = hz.apply_haze(raw["image"], raw["depth"][..., 0], sigma, A, alpha=a, threshold=thr)
    np.testing.assert_allclose(out, ref, rtol=1e-3, atol=1e-6)
    np.testing.assert_array_equal(out[a == 0.0], 0.0)  # empty background stays empty


def test_eevee_background_is_pure_airlight(scene, tmp_path):
    """EEVEE writes ~clip_end as the world's depth; it must still come out as airlight."""
    _street(scene)
    scene.render.engine = "BLENDER_EEVEE"
    scene.eevee.taa_render_samples = 1
    scene.render.resolution_x, scene.render.resolution_y = 16, 12
    scene.camera.data.clip_end = 200.0
    node = api.build_haze(scene)
    t0 = time.perf_counter()
    out, raw = _haze_render(scene, tmp_path)
    print(f"EEVEE 16x12 haze render: {time.perf_counter() - t0:.1f} s")
    sigma, A, thr = _values(node)
    d = raw["depth"][..., 0]
    bg = d >= thr
    assert bg.sum() > 10 and d.max() < 1e9                   # EEVEE's ~clip_end background
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[bg][:, :3], A, rtol=1e-5)
    ref = hz.apply_haze(raw["image"], d, sigma, A, alpha=raw["alpha"][..., 0], threshold=thr)
    np.testing.assert_allclose(out, ref, rtol=1e-3, atol=1e-6)


def _courtyard():
    """Four 10 m walls around a 6 m x 6 m yard at the origin (open at the top)."""
    for i, (loc, size) in enumerate([((0, 3.5, 5), (8, 1, 10)), ((0, -3.5, 5), (8, 1, 10)),
                                     ((3.5, 0, 5), (1, 6, 10)), ((-3.5, 0, 5), (1, 6, 10))]):
        _box(f"Wall{i}", loc, size)


def test_animated_camera_from_open_into_courtyard(scene, tmp_path):
    _street(scene)
    for name in ("Near", "Far"):
        bpy.data.objects.remove(bpy.data.objects[name])
    _courtyard()
    scene.rain.cloud_base_model = "POWER"
    scene.rain.aerosol_extinction = 0.26
    cam = scene.camera
    cam.rotation_euler = (np.pi, 0.0, 0.0)  # looking up: sky in every frame
    cam.location = (40.0, 0.0, 1.5)
    cam.keyframe_insert("location", frame=1)
    cam.location = (0.0, 0.0, 1.5)
    cam.keyframe_insert("location", frame=2)
    scene.frame_start, scene.frame_end = 1, 2
    scene.frame_set(1)
    node = api.build_haze(scene)
    assert list(node["track_frames"]) == [1, 2]
    E, A = {}, {}
    for f in (1, 2):
        scene.frame_set(f)
        node = comp.haze_node(scene)
        E[f], A[f] = node["E_hv_track"][f - 1], _values(node)[1]
        P = np.array(cam.matrix_world.translation)
        assert E[f] == pytest.approx(api.sky_illuminance(P, scene)[0], rel=1e-6)
        assert A[f] == pytest.approx(hz.airlight(E[f]), rel=1e-6)
    assert E[2] < 0.6 * E[1]
    assert A[2] < 0.6 * A[1]
    # and in an animation render each frame's background gets that frame's airlight
    scene.render.resolution_x, scene.render.resolution_y = 8, 8
    scene.render.filepath = str(tmp_path / "f_")
    scene.frame_set(1)
    bpy.ops.render.render(animation=True)
    for f in (1, 2):
        px = _load(tmp_path / f"f_{f:04d}.exr")
        # the centre looks straight up through the yard's opening
        np.testing.assert_allclose(px[3:5, 3:5, :3], A[f], rtol=1e-5)


def test_baked_map_sets_the_airlight(scene):
    _street(scene)
    cam = scene.camera
    for name in ("Near", "Far"):
        bpy.data.objects.remove(bpy.data.objects[name])
    _courtyard()
    cam.location = (0.0, 0.0, 1.5)
    node = api.build_haze(scene)
    E_cast = node["E_hv"]
    amap = api.bake_ambient_map(scene, bounds=((-2, -2, 0.5), (2, 2, 2.5)), spacing=1.0,
                                directions=64)
    node = comp.haze_node(scene)  # updated by the map hook
    E_map = float(api.ambient_map(scene).sample(np.array(cam.location))[0])
    assert E_map == pytest.approx(float(amap.sample(np.array(cam.location))[0]), rel=1e-6)
    assert node["E_hv"] == pytest.approx(E_map, rel=1e-9)
    # the camera sits on a lattice vertex (the box's centre, spacing 1 m), whose value is the
    # cast with the bake's own 64 directions, stored as float32 (rel 6e-8): rel 1e-6. The
    # scene's 384-direction cast (E_cast) is another estimate, 8% away here, not a bound.
    P = np.array([cam.location])
    assert node["E_hv"] == pytest.approx(api.sky_illuminance(P, scene, directions=64)[0],
                                         rel=1e-6)
    assert node["E_hv"] != pytest.approx(E_cast, rel=1e-3)  # the map, not a new cast
    cam.location = (30.0, 0.0, 1.5)  # outside the map: cast again
    comp.update_haze(scene)
    assert comp.haze_node(scene)["E_hv"] == pytest.approx(
        api.sky_illuminance(np.array(cam.location), scene)[0], rel=1e-9)


# --- the streak slot -----------------------------------------------------------------------------

ALPHA, EMISSION = 0.4, 3.0   # the test quad's streak passes: alpha, Blender radiance


def _streak_quad(scene):
    """A quad in front of the camera writing the streak AOVs (alpha ALPHA, light ALPHA x
    EMISSION) and transparent to Cycles, as the streak render object's material does."""
    bpy.ops.mesh.primitive_plane_add(size=0.3, location=(0.0, -8.0, 2.0),
                                     rotation=(np.radians(90), 0, 0))
    q = bpy.context.object
    m = bpy.data.materials.new("Streak Passes")
    nt = m.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    tr = nt.nodes.new("ShaderNodeBsdfTransparent")
    nt.links.new(tr.outputs[0], out.inputs[0])
    for name, sock, v in ((streak_slot.AOV_LIGHT, "Color", (ALPHA * EMISSION,) * 3 + (1,)),
                          (streak_slot.AOV_ALPHA, "Value", ALPHA)):
        aov = nt.nodes.new("ShaderNodeOutputAOV")
        aov.aov_name = name
        aov.inputs[sock].default_value = v
    q.data.materials.append(m)
    return q


def test_streak_slot_over_haze_matches_the_numpy_reference(scene, tmp_path):
    """out = haze((1 - a) C, (1 - a) alpha) + S with S, a the picture layer's streak AOVs: the
    streaks over the hazed picture, themselves unhazed; the film and passes are the user's."""
    _street(scene)
    _streak_quad(scene)
    vl0 = scene.view_layers[0]
    api.build_haze(scene)
    tree = scene.compositing_node_group
    before = _links(tree)
    over = streak_layer.set_streak_layer(scene, True)
    node = comp.haze_node(scene)
    assert not scene.render.film_transparent and not vl0.use_pass_environment
    assert {a.name for a in vl0.aovs} == {streak_slot.AOV_LIGHT, streak_slot.AOV_ALPHA}
    assert node.inputs["Image"].links[0].from_node.get(keys.ROLE) == "streak_slot"
    go = next(n for n in tree.nodes if n.bl_idname == "NodeGroupOutput")
    assert go.inputs[0].links[0].from_node == over
    assert streak_layer.set_streak_layer(scene, True) == over  # idempotent
    assert sum(n.get(keys.ROLE) == "streak_over" for n in tree.nodes) == 1
    rl = _rl(tree)
    _raw_outputs(tree, rl, tmp_path, (("image", "RGBA", "Image"), ("depth", "FLOAT", "Depth"),
                                      ("light", "RGBA", streak_slot.AOV_LIGHT),
                                      ("alpha", "FLOAT", streak_slot.AOV_ALPHA)))
    out = _render(scene, tmp_path / "out.exr")
    raw = {k: _load(tmp_path / f"raw_{k}.exr") for k in ("image", "depth", "light", "alpha")}
    a = raw["alpha"][..., :1]
    assert a.max() == pytest.approx(ALPHA, rel=1e-6) and (a == 0).mean() > 0.5
    np.testing.assert_allclose(raw["light"][..., :3], EMISSION * a * np.ones(3), rtol=1e-6)
    sigma, A, thr = _values(node)
    keep = 1 - a
    hazed = hz.apply_haze(keep * raw["image"], raw["depth"][..., 0], sigma, A,
                          alpha=keep[..., 0], threshold=thr)
    ref = hazed[..., :3] + raw["light"][..., :3]
    np.testing.assert_allclose(out[..., :3], ref, rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose(out[..., 3], 1.0, atol=1e-6)
    # Taking the slot out gives the haze its Render Layers again, and the passes go
    streak_layer.set_streak_layer(scene, False)
    assert _links(tree) == sorted(before + _links_of_raw(tree))
    assert not vl0.aovs
    free = a[..., 0] == 0
    plain = _render(scene, tmp_path / "plain.exr")
    np.testing.assert_allclose(out[free], plain[free], rtol=1e-6, atol=1e-7)


def _links_of_raw(tree):
    return [lk for lk in _links(tree) if lk[2] == "Test Raw"]


def test_streak_slot_with_user_transparent_film_and_remove_all(scene):
    _street(scene)
    scene.render.film_transparent = True
    ng, _ = _user_tree(scene)
    before = scene_snapshot(scene)
    streak_layer.set_streak_layer(scene, True)
    assert scene.render.film_transparent
    node = comp.haze_node(scene)
    assert node.inputs["Alpha"].is_linked
    api.remove_haze(scene)  # removes the slot too
    assert not any(n.get(keys.ROLE) for n in ng.nodes)
    streak_layer.set_streak_layer(scene, False)   # and this the passes
    assert scene_snapshot(scene) == before
    assert scene.render.film_transparent


def test_operators(scene):
    _street(scene)
    assert bpy.ops.rain.build_haze() == {"FINISHED"}
    assert comp.haze_node(scene) is not None
    assert bpy.ops.rain.remove_haze() == {"FINISHED"}
    assert scene.compositing_node_group is None


def test_moving_the_camera_schedules_one_update(scene):
    _street(scene)
    node = api.build_haze(scene)
    e0 = node["E_hv"]
    scene.camera.location.z = 25.0
    bpy.context.view_layer.update()  # the depsgraph sees the move
    assert scene.name in comp._PENDING
    assert bpy.app.timers.is_registered(comp._run_pending)
    bpy.app.timers.unregister(comp._run_pending)
    comp._run_pending()  # what the timer runs once edits settle
    node = comp.haze_node(scene)
    p = api.params_from_scene(scene)
    assert node["E_hv"] == pytest.approx(open_sky_illuminance(25.0, p)[0], rel=1e-6)
    assert node["E_hv"] != pytest.approx(e0, rel=1e-3)
    assert not comp._PENDING



def test_streak_slot_alone_builds_the_haze_and_removing_it_keeps_the_haze(scene):
    _street(scene)
    streak_layer.set_streak_layer(scene, True)
    assert comp.haze_node(scene) is not None and not scene.render.film_transparent
    streak_layer.set_streak_layer(scene, False)
    assert comp.haze_node(scene) is not None
    assert not any(n.get(keys.ROLE, "").startswith("streak") for n in
                   scene.compositing_node_group.nodes)
    api.remove_haze(scene)
    assert scene.compositing_node_group is None and not scene.view_layers[0].use_pass_z
    assert comp.GROUP_NAME not in bpy.data.node_groups
    assert comp.TREE_NAME not in bpy.data.node_groups


def test_two_scenes_get_their_own_haze(scene):
    _street(scene)
    n1 = api.build_haze(scene)
    other = bpy.data.scenes.new("Other")
    cam = bpy.data.objects.new("Cam2", bpy.data.cameras.new("Cam2"))
    other.collection.objects.link(cam)
    other.camera = cam
    cam.location = (0.0, 0.0, 50.0)
    other.rain.rain_rate = 50.0
    n2 = api.build_haze(other)
    assert other.compositing_node_group != scene.compositing_node_group
    assert _rl(other.compositing_node_group).scene == other
    assert n1.node_tree == n2.node_tree  # one shared group, per-scene values
    assert _values(n2)[0] == pytest.approx(extinction_per_m(api.params_from_scene(other)), rel=1e-6)
    assert _values(n1)[0] == pytest.approx(extinction_per_m(api.params_from_scene(scene)), rel=1e-6)
    api.remove_haze(other)
    assert other.compositing_node_group is None
    assert comp.haze_node(scene) == n1 and comp.GROUP_NAME in bpy.data.node_groups

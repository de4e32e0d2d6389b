"""Where the streaks render (issues 12-14): no view layer of their own, the picture layer's
passes put over the hazed picture, checked pixel by pixel against closed forms in Cycles and
EEVEE; the user's outliner left as it was; what the viewport shows; and removal found through
the add-on's records (Linked Copy, renamed layers, a file of the earlier design, a deleted
streak object, another camera)."""

import bpy
import numpy as np
import pytest

from rain_addon import api
from rain_addon.blender import compositor, keys, streak_layer, streak_slot, streaks
from rain_addon.physics import haze as hz
from rain_addon.physics.errors import RainError

from .scenes import box, camera, load_exr, mesh_object, plane, render_exr, scene_snapshot

W, H = 32, 24
#: Distance of the wall (m) and its emission: an emissive wall has no sampling noise.
WALL_D, WALL_E = 10.0, 0.8


# --- helpers -----------------------------------------------------------------------------------

def cycles(scene, samples=4):
    r = scene.render
    r.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.seed = 0
    r.resolution_x, r.resolution_y, r.resolution_percentage = W, H, 100
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"


def pass_outputs(scene, directory, names):
    """A File Output node writing the picture layer's passes ``names`` (Render Layers output
    names) as float EXRs pass_<i>.exr; returns a function reading them back after a render."""
    tree = scene.compositing_node_group
    rl = tree.nodes[compositor.haze_node(scene)["rlayers"]]
    fo = tree.nodes.new("CompositorNodeOutputFile")
    fo.name = "Test Passes"
    fo.directory, fo.file_name = str(directory) + "/", "pass_"
    fo.format.media_type, fo.format.file_format, fo.format.color_depth = "IMAGE", "OPEN_EXR", "32"
    for i, name in enumerate(names):
        fo.file_output_items.new("RGBA", f"p{i}")
        tree.links.new(rl.outputs[name], fo.inputs[f"p{i}"])
    return lambda: {n: load_exr(directory / f"pass_p{i}.exr") for i, n in enumerate(names)}


def emissive(ob, strength):
    m = bpy.data.materials.new(ob.name)
    nt = m.node_tree
    nt.nodes.clear()
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Strength"].default_value = strength
    o = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(e.outputs[0], o.inputs[0])
    ob.data.materials.append(m)


def wall_scene(scene):
    """A 50 mm camera at (0, -8, 1.6) looking along +y; an emissive wall WALL_D in front over
    the left half of the view; the sky world (haze: strong aerosol) everywhere else."""
    cycles(scene)
    camera(scene, location=(0, -8, 1.6), lens=50.0)
    y = -8 + WALL_D
    wall = mesh_object(scene, "wall", [(-20, y, -20), (0, y, -20), (0, y, 20), (-20, y, 20)],
                       [(0, 1, 2, 3)])
    emissive(wall, WALL_E)
    # a low cloud base and thick aerosol: f = 0.39 at the wall, the haze is plain to see
    scene.rain.cloud_base_model = "FIXED"
    scene.rain.cloud_base_height = 30.0
    scene.rain.aerosol_extinction = 50.0
    scene.cycles.filter_width = 0.01       # a pixel is its centre: interiors are exact
    scene.render.filter_size = 0.01        # the same for EEVEE
    api.setup_sky_world(scene)


#: Streak quads of known alpha and emission (Blender radiance): (x0, x1, y, z0, z1, alpha, e).
#: 0: 5 m away, in front of the wall; 1: 14 m away, behind the wall on the left, over the sky
#: on the right; 2: 8 m away, in front of 1 over the sky (they overlap).
QUADS = ((-1.0, -0.25, -3.0, 1.35, 1.85, 0.3, 2.0),
         (-2.5, 2.5, 6.0, 0.4, 1.6, 0.4, 1.5),
         (0.4, 1.2, 0.0, 0.9, 1.7, 0.25, 3.0))


def write_quads(scene, monkeypatch):
    """Replace the rain field in the streak mesh by QUADS (the frame handler is stopped)."""
    monkeypatch.setattr(streaks, "update", lambda *a, **k: False)
    ob = streaks._object(scene)
    ob.location = (0.0, 0.0, 0.0)
    me = ob.data
    n = len(me.polygons)
    pos = np.zeros((n, 4, 3), np.float32)
    alpha, emis = np.zeros(n, np.float32), np.zeros(n, np.float32)
    for i, (x0, x1, y, z0, z1, a, e) in enumerate(QUADS):
        pos[i] = [(x0, y, z0), (x1, y, z0), (x1, y, z1), (x0, y, z1)]
        alpha[i], emis[i] = a, e
    me.attributes["position"].data.foreach_set("vector", pos.ravel())
    me.attributes[streaks.ALPHA_ATTR].data.foreach_set("value", alpha)
    me.attributes[streaks.EMISSION_ATTR].data.foreach_set("value", emis)
    me.update()                    # bounds too: EEVEE culls an object by them


def covered(scene, quad) -> np.ndarray:
    """(H, W) pixels whose centre lies inside a quad at least 0.3 px from its edges."""
    x0, x1, y, z0, z1 = quad[:5]
    cam = scene.camera
    d = y - cam.location.y
    half = 18.0 / cam.data.lens * d                       # half width of the view at d (m)
    px = (np.arange(W) + 0.5) / W * 2 * half - half
    pz = cam.location.z + ((np.arange(H) + 0.5) / H * 2 - 1) * half * H / W
    m = 0.3 * 2 * half / W
    return ((pz[:, None] > z0 + m) & (pz[:, None] < z1 - m)) & \
        ((px[None, :] > x0 + m) & (px[None, :] < x1 - m))


def expected(scene, exact_overlap: bool, image=None):
    """The paper's composite of QUADS over the hazed background, (H, W), and the masks of the
    pixels where it is defined (quad interiors and background away from every edge) and of the
    overlap. ``image``: the picture layer's own image (H, W) (the denoiser's) instead of the
    wall's WALL_E."""
    node = compositor.haze_node(scene)
    sigma = node.inputs["Sigma"].default_value
    A = node.inputs["Airlight"].default_value
    wall = (np.arange(W) + 0.5 < W / 2)[None, :] * np.ones((H, 1), bool)
    f_wall = float(hz.haze_fraction(sigma, WALL_D))
    bg = np.where(wall, (WALL_E if image is None else image) * (1 - f_wall) + A * f_wall, A)
    m = [covered(scene, q) for q in QUADS]
    (a0, e0), (a1, e1), (a2, e2) = ((q[5], q[6]) for q in QUADS)
    out = bg.copy()
    vis1 = m[1] & ~wall                       # quad 1 is hidden behind the wall
    out[vis1] = a1 * e1 + (1 - a1) * bg[vis1]
    both = m[2] & vis1
    only2 = m[2] & ~vis1
    out[only2] = a2 * e2 + (1 - a2) * bg[only2]
    if exact_overlap:   # the front streak dims the rear one
        out[both] = a2 * e2 + (1 - a2) * (a1 * e1 + (1 - a1) * bg[both])
    else:               # Cycles' AOVs add: S = a1 e1 + a2 e2, a = a1 + a2
        out[both] = a2 * e2 + a1 * e1 + (1 - a1 - a2) * bg[both]
    out[m[0]] = a0 * e0 + (1 - a0) * bg[m[0]]
    edges = np.zeros((H, W), bool)
    for q, mq in zip(QUADS, m):
        inner = covered(scene, (q[0] - 1e3, q[1] + 1e3, q[2], q[3] - 1e3, q[4] + 1e3))
        ring = covered(scene, (q[0] - 0.4, q[1] + 0.4, q[2], q[3] - 0.4, q[4] + 0.4)) & ~mq
        edges |= ring & inner
    edges[:, W // 2 - 1:W // 2 + 1] = True     # the wall's edge
    assert both.sum() >= 4 and vis1.sum() >= 8 and m[0].sum() >= 8 and (m[1] & wall).sum() >= 8
    return out, ~edges, both


# --- Pictures ------------------------------------------------------------------------------------

def test_cycles_composite_is_the_closed_form_with_the_denoiser_on(scene, tmp_path, monkeypatch):
    """Streaks in front of and behind a wall and over the sky: the final picture is each
    streak's alpha x emission over the hazed background, the hidden one absent, exactly (an
    emissive wall and the sky have no sampling noise). The denoiser is on: it sees the
    streak-free picture only, and the streaks come out exact."""
    wall_scene(scene)
    scene.cycles.use_denoising = True
    api.build_streaks(scene)
    assert [v.name for v in scene.view_layers] == ["ViewLayer"]   # no second render
    write_quads(scene, monkeypatch)
    read = pass_outputs(scene, tmp_path, ["Image"])
    out = render_exr(scene, tmp_path / "out.exr")
    rgb = read()["Image"]
    for c in range(3):          # the denoiser's image is not quite grey
        ref, ok, both = expected(scene, exact_overlap=False, image=rgb[..., c])
        # 2e-5: float32 through a dozen compositor nodes
        np.testing.assert_allclose(out[..., c][ok], ref[ok], rtol=2e-5, atol=2e-5)
    np.testing.assert_allclose(out[..., 3], 1.0, atol=1e-6)
    image = rgb[..., 0]
    # The picture layer's own (denoised) image is the picture without streaks, bit for bit
    # (the render object hidden: the denoiser was given the same image)
    streaks._object(scene).hide_render = True
    render_exr(scene, tmp_path / "without.exr")
    np.testing.assert_array_equal(read()["Image"], rgb)
    A = compositor.haze_node(scene).inputs["Airlight"].default_value
    # The overlap adds (the front streak does not dim the rear one): off the paper's
    # composite by a1 a2 (e1 - A) there (over the sky A), which this documents
    exact, _, _ = expected(scene, exact_overlap=True, image=image)
    a1, e1, a2 = QUADS[1][5], QUADS[1][6], QUADS[2][5]
    np.testing.assert_allclose(out[..., 0][both] - exact[both], a1 * a2 * (e1 - A), rtol=1e-4)


def test_eevee_composite_is_the_closed_form_after_an_engine_switch(scene, tmp_path,
                                                                   monkeypatch):
    """Set up under Cycles, rendered with EEVEE: the render itself links the Transparent pass
    (render_init), and the picture is the closed form, overlap exact (blended in order)."""
    wall_scene(scene)
    api.build_streaks(scene)
    write_quads(scene, monkeypatch)
    tree = scene.compositing_node_group
    sep = next(n for n in tree.nodes if n.get(keys.ROLE) == "streak_coverage")
    assert not sep.inputs[0].is_linked            # Cycles has no Transparent pass
    scene.render.engine = "BLENDER_EEVEE"
    scene.eevee.taa_render_samples = 2
    out = render_exr(scene, tmp_path / "eevee.exr")
    assert sep.inputs[0].is_linked
    ref, ok, _ = expected(scene, exact_overlap=True)
    # 2e-3: EEVEE's float16 colour buffers (11-bit mantissa)
    np.testing.assert_allclose(out[..., 0][ok], ref[ok], rtol=2e-3, atol=2e-3)
    # And back to Cycles: the Transparent pass it does not render reads zero
    scene.render.engine = "CYCLES"
    out = render_exr(scene, tmp_path / "cycles.exr")
    ref, ok, _ = expected(scene, exact_overlap=False)
    np.testing.assert_allclose(out[..., 0][ok], ref[ok], rtol=2e-5, atol=2e-5)


def test_an_engine_change_in_the_ui_links_the_transparent_pass(scene):
    """The message-bus callback on the render engine (the UI's way; a render does it too)."""
    wall_scene(scene)
    api.build_streaks(scene)
    sep = next(n for n in scene.compositing_node_group.nodes
               if n.get(keys.ROLE) == "streak_coverage")
    streaks._on_engine_change()
    assert not sep.inputs[0].is_linked
    scene.render.engine = "BLENDER_EEVEE"
    streaks._on_engine_change()
    assert sep.inputs[0].is_linked and sep.inputs[0].links[0].from_socket.name == "Transparent"
    assert not streak_slot.ensure_transparent_link(scene)      # already linked: nothing to do


def test_only_the_picture_layer_renders_the_streaks(scene):
    """A second user layer gets no streaks and no passes; the picture layer (the haze's) gets
    both, and an earlier pass of the user's is kept."""
    wall_scene(scene)
    extra = scene.view_layers.new("Mattes")
    main = scene.view_layers["ViewLayer"]
    main.eevee.use_pass_transparent = False
    user_aov = main.aovs.add()
    user_aov.name = "mine"
    api.build_streaks(scene)
    coll = streak_layer.find_collection(scene, "rain")
    assert not main.layer_collection.children[coll.name].exclude
    assert extra.layer_collection.children[coll.name].exclude
    assert {a.name for a in main.aovs} == {"mine", streak_slot.AOV_LIGHT, streak_slot.AOV_ALPHA}
    assert len(extra.aovs) == 0 and keys.LAYER_STATE not in extra
    assert main.eevee.use_pass_transparent
    api.remove_streaks(scene)
    assert [a.name for a in main.aovs] == ["mine"] and not main.eevee.use_pass_transparent


# --- The outliner and the viewport -------------------------------------------------------------

def _user_layout(scene):
    return {o.name: sorted(c.name for c in o.users_collection) for o in bpy.data.objects
            if not o.get(keys.OWNED)}


def test_the_users_outliner_is_left_as_it_was(scene):
    """No user object is linked into an add-on collection, no collection of theirs changes."""
    wall_scene(scene)
    props = bpy.data.collections.new("Props")
    scene.collection.children.link(props)
    crate = box(scene, "crate", (1, -2, 0), (2, -1, 1))
    scene.collection.objects.unlink(crate)
    props.objects.link(crate)
    before = _user_layout(scene)
    colls = [c.name for c in scene.collection.children]
    api.build_streaks(scene)
    scene.frame_set(2)
    assert _user_layout(scene) == before
    assert [c.name for c in scene.collection.children] == colls + [
        streak_layer.find_collection(scene, "rain").name]
    own = streak_layer.find_collection(scene, "rain")
    assert all(o.get(keys.OWNED) for o in own.objects) and len(own.objects) == 2
    assert all(not lc.holdout for lc in scene.view_layers[0].layer_collection.children)


def _layer_flags(scene):
    """Every view layer's flags on every collection of the user's, nested ones included."""
    def walk(lc, out):
        for c in lc.children:
            if not c.collection.get(keys.OWNED):
                out[c.name] = (c.exclude, c.holdout, c.indirect_only, c.hide_viewport)
                walk(c, out)
        return out
    return {vl.name: walk(vl.layer_collection, {}) for vl in scene.view_layers}


def _collections(scene):
    return {c.name: (sorted(o.name for o in c.objects), sorted(k.name for k in c.children),
                     c.hide_render, c.hide_viewport, c.hide_select)
            for c in bpy.data.collections if not c.get(keys.OWNED)}


def test_set_up_rain_leaves_the_outliner_and_shows_the_twin(scene):
    """After Set Up Rain (bake included): no collection of the user's changes (objects,
    children, flags; every view layer's exclude / holdout / indirect-only / hide flags on
    them, nested ones and a second layer included); in the picture layer the viewport twin
    is visible and not rendered, the render object hidden in the viewport and rendered."""
    wall_scene(scene)
    s = scene.rain
    s.map_bounds_mode = "CUSTOM"
    s.map_bounds_min, s.map_bounds_max = (-2, -2, 0.5), (2, 2, 2.5)
    s.map_mode, s.lattice_spacing, s.direction_count = "UNIFORM", 2.0, 16
    props = bpy.data.collections.new("Props")
    scene.collection.children.link(props)
    inner = bpy.data.collections.new("Props Inner")
    props.children.link(inner)
    crate = box(scene, "crate", (1, -2, 0), (2, -1, 1))
    scene.collection.objects.unlink(crate)
    inner.objects.link(crate)
    mattes = scene.view_layers.new("Mattes")
    vl = scene.view_layers["ViewLayer"]
    vl.layer_collection.children["Props"].children["Props Inner"].indirect_only = True
    mattes.layer_collection.children["Props"].holdout = True
    mattes.layer_collection.children["Props"].children["Props Inner"].exclude = True
    flags, colls, layout = _layer_flags(scene), _collections(scene), _user_layout(scene)
    api.setup_rain(scene)
    assert "streaks" in api.rain_parts(scene)
    scene.frame_set(2)
    assert _layer_flags(scene) == flags and _collections(scene) == colls
    assert _user_layout(scene) == layout
    ob = streaks._object(scene)
    twin = next(o for o in ob.users_collection[0].objects if o != ob)
    assert twin.visible_get(view_layer=vl) and twin.hide_render
    assert not ob.visible_get(view_layer=vl) and not ob.hide_render
    assert not twin.visible_get(view_layer=mattes) and not ob.visible_get(view_layer=mattes)
    api.remove_rain(scene)
    assert _layer_flags(scene) == flags and _collections(scene) == colls


def test_the_viewport_shows_the_streaks_once(scene):
    """The viewport's depsgraph holds the twin (the streak material, never rendered) and not
    the render object; both show the same mesh at the same place."""
    wall_scene(scene)
    scene.camera.location = (200.0, 300.0, 1.6)   # the mesh's origin follows it in 64 m steps
    ob = api.build_streaks(scene)
    twin = next(o for o in streak_layer.find_collection(scene, "rain").objects if o != ob)
    dg = bpy.context.evaluated_depsgraph_get()
    shown = {o.original for o in dg.objects}
    assert twin in shown and ob not in shown
    assert twin.hide_render and not ob.hide_render
    assert twin.data == ob.data and twin.active_material.name == streaks.MATERIAL_NAME
    assert ob.active_material.name == streak_layer.RENDER_MATERIAL
    scene.frame_set(3)
    dg.update()
    np.testing.assert_allclose(np.array(twin.evaluated_get(dg).matrix_world),
                               np.array(ob.matrix_world), atol=1e-6)
    assert tuple(ob.location) == (192.0, 320.0, 0.0)   # moved by the frame: the twin follows
    for flag in streak_layer._VISIBILITY:
        assert not getattr(twin, flag)


def test_camera_rays_see_the_sky_as_the_hazed_render_shows_it(scene, tmp_path):
    """Toward the horizon the world alone is near black (the rain layer hides the sky there);
    the composite makes every background pixel the airlight A. With the haze on, camera rays
    get A from the world itself, so the viewport (no compositor) shows that sky; the light on
    the scene stays the attenuated sky's (a white plane seen from above keeps its radiance)."""
    cycles(scene, samples=64)
    scene.rain.rain_rate = 25.0
    # 0.2 to 1.8 degrees above the horizon
    cam = camera(scene, location=(0, 0, 3.0), rotation=(np.radians(91.0), 0, 0), lens=1000.0)
    api.setup_sky_world(scene)
    scene.render.use_compositing = False             # the raw world, as the viewport has it
    raw = render_exr(scene, tmp_path / "raw.exr")[..., :3]
    node = api.build_haze(scene)
    A = node.inputs["Airlight"].default_value
    assert raw.max() < 0.01 * A                      # near black by the horizon
    seen = render_exr(scene, tmp_path / "seen.exr")[..., :3]
    np.testing.assert_allclose(seen, A, rtol=1e-6)   # a constant: no noise
    scene.render.use_compositing = True
    composite = render_exr(scene, tmp_path / "comp.exr")[..., :3]
    np.testing.assert_allclose(composite, A, rtol=1e-5)
    # Drivers, not copies: a new airlight on the node (heavier rain here; a frame of a camera
    # track alike) is the world's too
    scene.render.use_compositing = False
    scene.rain.rain_rate = 50.0
    heavier = render_exr(scene, tmp_path / "heavier.exr")[..., :3]
    A2 = node.inputs["Airlight"].default_value
    assert A2 < 0.8 * A
    np.testing.assert_allclose(heavier, A2, rtol=1e-6)
    drivers = scene.world.node_tree.animation_data.drivers
    assert len(drivers) == 2 and all(d.driver.is_simple_expression for d in drivers)
    # The light on the scene: a white plane below, lit by the world (seen from above)
    white = plane(scene, "white", (-50, -50), (50, 50), 0.0)
    m = bpy.data.materials.new("w")
    m.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 1.0
    white.data.materials.append(m)
    cam.rotation_euler = (0, 0, 0)
    lit = render_exr(scene, tmp_path / "lit.exr")[..., :3].mean()
    api.remove_haze(scene)
    assert not scene.world.node_tree.animation_data.drivers
    unlit = render_exr(scene, tmp_path / "lit0.exr")[..., :3].mean()
    assert lit == pytest.approx(unlit, rel=1e-6)     # same samples, same light


def test_eevee_camera_rays_see_the_airlight_and_the_light_is_unchanged(scene, tmp_path):
    """EEVEE too: with the haze on the world gives the camera the airlight, while the light on
    a white plane (the world's probe) stays the attenuated sky's."""
    scene.render.engine = "BLENDER_EEVEE"
    scene.eevee.taa_render_samples = 4
    cycles(scene)
    scene.render.engine = "BLENDER_EEVEE"
    scene.rain.rain_rate = 25.0
    cam = camera(scene, location=(0, 0, 3.0), rotation=(np.radians(91.0), 0, 0), lens=1000.0)
    api.setup_sky_world(scene)
    white = plane(scene, "white", (-50, -50), (50, 50), 0.0)
    white.data.materials.append(bpy.data.materials.new("w"))
    scene.render.use_compositing = False
    cam.rotation_euler = (0, 0, 0)
    unlit = render_exr(scene, tmp_path / "lit0.exr")[..., :3].mean()
    node = api.build_haze(scene)
    scene.render.use_compositing = False             # the raw picture, as the viewport has it
    lit = render_exr(scene, tmp_path / "lit.exr")[..., :3].mean()
    # 1e-4: EEVEE renders the same probe from the same world values (float16 buffers)
    assert lit == pytest.approx(unlit, rel=1e-4)
    cam.rotation_euler = (np.radians(91.0), 0, 0)
    sky = render_exr(scene, tmp_path / "sky.exr")[..., :3]
    # 2e-3: EEVEE's float16 colour buffers
    np.testing.assert_allclose(sky, node.inputs["Airlight"].default_value, rtol=2e-3)


# --- Removal through the records ---------------------------------------------------------------

def _rain_setup(scene):
    wall_scene(scene)
    box(scene, "crate", (1, -2, 0), (2, -1, 1))
    return scene


def _owned():
    return sorted(f"{type(d).__name__}:{d.name}" for coll in (
        bpy.data.objects, bpy.data.meshes, bpy.data.materials, bpy.data.collections)
        for d in coll if d.get(keys.OWNED))


def test_remove_restores_through_renamed_layers(scene):
    """The picture layer renamed after set-up gets its passes back (found by the record on the
    layer itself). The haze's own pass (Depth) is compositor.remove_haze's: not checked here."""
    _rain_setup(scene)
    api.build_haze(scene)
    before = scene_snapshot(scene)
    api.build_streaks(scene)
    scene.view_layers[0].name = "Picture"
    api.remove_streaks(scene)
    after = scene_snapshot(scene)
    before["passes"] = {"Picture": before["passes"]["ViewLayer"]}
    assert after == before
    assert not scene.view_layers[0].aovs and keys.LAYER_STATE not in scene.view_layers[0]
    assert _owned() == []


def test_remove_after_the_streak_object_was_deleted(scene):
    _rain_setup(scene)
    before = scene_snapshot(scene)
    ob = api.build_streaks(scene)
    bpy.data.objects.remove(ob)
    api.remove_streaks(scene)
    api.remove_haze(scene)
    assert scene_snapshot(scene) == before
    assert _owned() == []


def test_another_camera_then_remove(scene):
    _rain_setup(scene)
    other = bpy.data.objects.new("Other", bpy.data.cameras.new("Other"))
    scene.collection.objects.link(other)
    other.location = (3, -6, 2)
    other.rotation_euler = (np.pi / 2, 0, 0.3)
    before = scene_snapshot(scene)
    api.build_streaks(scene)
    scene.camera = other
    scene.frame_set(4)                               # the handler draws for the new camera
    ob = streaks._object(scene)
    assert np.linalg.norm(np.array(ob.location) - np.array(other.location)) < 64.0
    api.remove_streaks(scene)
    api.remove_haze(scene)
    assert scene_snapshot(scene) == before and _owned() == []


def test_linked_copy_removal_leaves_the_original(scene, tmp_path, monkeypatch):
    """A Linked Copy shares the streak object, mesh, materials and collection: removing rain
    from the copy takes them out of the copy only; the original keeps rendering its rain."""
    _rain_setup(scene)
    api.build_streaks(scene)
    write_quads(scene, monkeypatch)
    read = pass_outputs(scene, tmp_path, [streak_slot.AOV_ALPHA])
    rendered = render_exr(scene, tmp_path / "before.exr")
    owned = _owned()
    orig = scene_snapshot(scene)
    names = set(bpy.data.scenes.keys())
    bpy.ops.scene.new(type="LINK_COPY")
    copy = next(s for s in bpy.data.scenes if s.name not in names)
    assert copy != scene and streaks._object(copy) == streaks._object(scene)
    api.remove_streaks(copy)
    api.remove_haze(copy)
    assert _owned() == owned and scene_snapshot(scene) == orig
    assert streak_layer.find_collection(scene, "rain") is not None
    assert not any(c.get(keys.OWNED) for c in copy.collection.children)
    assert not copy.view_layers[0].aovs and keys.LAYER_STATE not in copy.view_layers[0]
    assert keys.STREAKS_OBJECT not in copy and keys.STREAKS_STATE not in copy
    # The original renders its streaks as before, bit for bit (same file, seed and samples),
    # quad 0 (in front of the wall, clear of the crate) at its own alpha
    bpy.context.window.scene = scene
    np.testing.assert_array_equal(render_exr(scene, tmp_path / "after.exr"), rendered)
    alpha = read()[streak_slot.AOV_ALPHA][..., 0]
    np.testing.assert_allclose(alpha[covered(scene, QUADS[0])], QUADS[0][5], rtol=1e-6)
    # Rain set up in the copy again is the copy's own
    ob2 = api.build_streaks(copy)
    assert ob2 != streaks._object(scene) and streak_layer.owns(copy, ob2)
    api.remove_streaks(copy)
    assert _owned() == owned and scene_snapshot(scene) == orig


def _legacy_slot(scene, vl):
    """The earlier design's compositor slot: the streak layer's Render Layers alpha-over the
    haze, the film made transparent and the Environment pass added back before the haze."""
    streak_layer.set_streak_layer(scene, False)
    tree = scene.compositing_node_group
    node = compositor.haze_node(scene)
    srl = tree.nodes.new("CompositorNodeRLayers")
    srl.scene, srl.layer, srl[keys.ROLE] = scene, vl.name, "streak_rlayers"
    over = tree.nodes.new("CompositorNodeAlphaOver")
    over[keys.ROLE] = "streak_over"
    over["prev_film_transparent"], over["prev_use_pass_environment"] = False, False
    env = tree.nodes.new("ShaderNodeMix")
    env[keys.ROLE] = "env_over"
    targets = [lk.to_socket for lk in node.outputs["Image"].links]
    tree.links.new(node.outputs["Image"], over.inputs["Background"])
    tree.links.new(srl.outputs["Image"], over.inputs["Foreground"])
    for s in targets:
        tree.links.new(over.outputs["Image"], s)
    scene.render.film_transparent = True
    scene.view_layers[0].use_pass_environment = True


@pytest.mark.parametrize("convert", [True, False], ids=["set-up-then-remove", "remove"])
def test_a_file_of_the_earlier_design_is_converted_and_removed(scene, convert):
    """The earlier design's streak view layer (renamed by the user), its holdout collection
    holding the user's top-level objects, its compositor slot with a transparent film and the
    Environment pass: set-up converts them, removal leaves nothing (also straight away)."""
    _rain_setup(scene)
    before = scene_snapshot(scene)
    api.build_streaks(scene)
    # what the earlier design left in a file
    hold = bpy.data.collections.new("Ambient Rain Holdout")
    hold[keys.OWNED], hold[keys.ROLE] = True, "holdout"
    scene.collection.children.link(hold)
    for o in list(scene.collection.objects):
        hold.objects.link(o)
    old = scene.view_layers.new("My Rain Layer")
    for lc in old.layer_collection.children:
        lc.holdout = lc.name != streak_layer.find_collection(scene, "rain").name
    scene[keys.STREAKS_STATE] = dict(scene[keys.STREAKS_STATE].to_dict(),
                                     min_transparent_bounces=0)
    scene.cycles.min_transparent_bounces = 64
    _legacy_slot(scene, old)
    if not convert:
        api.remove_streaks(scene)
        api.remove_haze(scene)
        assert scene.cycles.min_transparent_bounces == 0
        assert scene_snapshot(scene) == before and _owned() == []
        return
    api.build_streaks(scene)
    assert not scene.render.film_transparent and not scene.view_layers[0].use_pass_environment
    assert not any(n.get(keys.ROLE) in ("streak_rlayers", "env_over")
                   for n in scene.compositing_node_group.nodes)
    assert [v.name for v in scene.view_layers] == ["ViewLayer"]
    assert streak_layer.find_collection(scene, "holdout") is None
    assert scene.cycles.min_transparent_bounces == 0
    assert all(len(o.users_collection) == 1 for o in scene.collection.objects)
    api.remove_streaks(scene)
    api.remove_haze(scene)
    assert scene_snapshot(scene) == before and _owned() == []


def test_user_objects_in_the_rain_collection_are_kept_and_named(scene):
    _rain_setup(scene)
    api.build_streaks(scene)
    crate = bpy.data.objects["crate"]
    streak_layer.find_collection(scene, "rain").objects.link(crate)
    with pytest.raises(RainError, match="crate"):
        api.remove_streaks(scene)
    assert crate.name in bpy.data.objects
    assert not any(o.get(keys.OWNED) for o in bpy.data.objects)
    assert keys.STREAKS_STATE not in scene

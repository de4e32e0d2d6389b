"""The N-panel, presets in Blender, the map preview and the Set up / Remove chain."""

import os
import re
import types

import bpy
import numpy as np
import pytest

from rain_addon import api
from rain_addon.blender import map_preview, settings
from rain_addon.blender import presets as presets_ui
from rain_addon.ui import panels as ui
from rain_addon.blender import keys
from rain_addon.blender.geometry import scene_triangles
from rain_addon.physics.errors import RainError

from .scenes import box, camera, cie_open_fraction, rain_optical_depth, scene_snapshot

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SECTIONS = ["Sky", "Rain", "Haze", "Streaks", "Ambient Map"]
#: Settings without a unit: ratios and counts whose name or description says what they count.
DIMENSIONLESS = {"extinction_b"}


class Recorder:
    """Stands in for UILayout: records what a panel draws and checks that it exists."""

    def __init__(self, log):
        self.__dict__["log"] = log

    def __setattr__(self, name, value):   # use_property_split, active, scale_y, ...
        pass

    def _check(self, kw):
        icons = bpy.types.UILayout.bl_rna.functions["prop"].parameters["icon"].enum_items
        if "icon" in kw:
            assert kw["icon"] in icons, kw["icon"]

    def _sub(self, *a, **k):
        return Recorder(self.log)

    row = column = box = split = _sub

    def prop(self, data, name, **kw):
        self._check(kw)
        assert hasattr(data, name), name
        self.log.setdefault("props", []).append(name)

    def operator(self, idname, **kw):
        self._check(kw)
        mod, op = idname.split(".")
        assert hasattr(getattr(bpy.ops, mod), op), idname
        self.log.setdefault("ops", []).append(idname)
        return types.SimpleNamespace()

    def menu(self, name, **kw):
        self._check(kw)
        assert hasattr(bpy.types, name), name
        self.log.setdefault("menus", []).append(name)

    def label(self, text="", **kw):
        self._check(kw)
        self.log.setdefault("labels", []).append(text)

    def separator(self, **kw):
        pass


def draw_all(context):
    logs = {}
    for cls in ui.CLASSES:
        log = logs[cls.bl_label] = {}
        fake = types.SimpleNamespace(layout=Recorder(log))
        if hasattr(cls, "draw_header"):
            cls.draw_header(fake, context)
        cls.draw(fake, context)
    return logs


def box_scene(sc):
    box(sc, "Ground", (-15, -15, -0.1), (15, 15, 0))
    box(sc, "Block", (-3, 4, 0), (3, 8, 6))
    box(sc, "Roof", (-2, -1, 2.5), (2, 2, 2.7))
    camera(sc, location=(0, -8, 1.6))
    s = sc.rain
    s.map_bounds_mode = "CUSTOM"
    s.map_bounds_min = (-4, -4, 0.5)
    s.map_bounds_max = (4, 3, 4.5)
    s.lattice_spacing = 1.0
    s.direction_count = 64
    s.drop_budget = 500
    return sc


def bake(sc):
    return api.bake_ambient_map(sc, bounds=api.map_bounds(sc), progress=lambda f, m: None)


# --- Panels --------------------------------------------------------------------------------

def test_panels_in_sidebar_with_method_sections(addon):
    main = bpy.types.RAIN_PT_main
    assert (main.bl_space_type, main.bl_region_type, main.bl_category) == \
        ("VIEW_3D", "UI", "Rain")
    subs = [c for c in ui.CLASSES if getattr(c, "bl_parent_id", "") == "RAIN_PT_main"]
    assert [c.bl_label for c in subs] == SECTIONS
    for c in subs:
        assert hasattr(bpy.types, c.bl_idname) and c.bl_category == "Rain"


def test_every_setting_is_drawn_with_a_unit_and_tooltip(scene):
    logs = draw_all(bpy.context)
    drawn = {p for log in logs.values() for p in log.get("props", [])}
    s = scene.rain     # the fields shown only in the other modes
    s.extinction_model, s.map_bounds_mode, s.cloud_base_model = "LINEAR", "CUSTOM", "FIXED"
    s.lights_from = "COLLECTION"
    other = draw_all(bpy.context)
    drawn |= {p for log in other.values() for p in log.get("props", [])}
    assert "extinction_linear" not in logs["Rain"]["props"]
    rna = settings.RainSettings.bl_rna.properties
    fields = {p.identifier for p in rna if p.identifier not in ("rna_type", "name")
              and not p.is_hidden}
    assert fields - drawn == set()
    for name in fields:
        p = rna[name]
        assert len(p.description) >= 20, name
        if p.type == "FLOAT":
            has_unit = (p.unit != "NONE" or p.subtype in ("FACTOR", "PERCENTAGE")
                        or "(" in p.name or name in DIMENSIONLESS)
            assert has_unit, name
    ops = set(logs["Ambient Rain"]["ops"])
    assert {"rain.setup", "rain.remove"} <= ops
    assert {"rain.bake_map", "rain.map_preview", "rain.clear_map"} <= \
        set(logs["Ambient Map"]["ops"])
    assert "RAIN_MT_presets" in logs["Ambient Rain"]["menus"]
    assert "RAIN_MT_sky_presets" in logs["Sky"]["menus"]
    assert "RAIN_MT_rain_presets" in logs["Rain"]["menus"]
    assert any("No map baked" in t for t in logs["Ambient Map"]["labels"])
    # readouts computed from the physics: Weber law at 4 mm/h + 0.26/km aerosol
    sigma = 0.26 + 0.312 * 4.0 ** 0.67
    assert f"Extinction {sigma:.3f} /km, visibility {3.912 / sigma:,.1f} km" in \
        logs["Rain"]["labels"]
    assert f"Cloud base {1500 * 4.0 ** -0.28:,.0f} m above ground" in logs["Sky"]["labels"]
    # the open sky at street level under 4 mm/h: F(x_4) / F(x_dry) = 0.2211 / 0.4602 of the dry
    # day's 10 klx, F the CIE sky's share through optical depth x (exponential integrals,
    # scenes.py; E_soc is measured on dry ground by default). 4,803.25 lux: 0.25 lux from a
    # rounding edge, far beyond the float32 settings' 1e-6
    E = 10000.0 * cie_open_fraction(rain_optical_depth(4.0)) / cie_open_fraction(
        rain_optical_depth(0.0))
    assert f"Open sky at ground (z = 0.00 m): {E:,.0f} lux" in logs["Sky"]["labels"]


def test_menus_draw_every_preset(scene):
    log = {}
    fake = types.SimpleNamespace(layout=Recorder(log), kind="sky")
    bpy.types.RAIN_MT_sky_presets.draw(fake, bpy.context)
    assert "rain.save_preset" in log["ops"]
    n_sky = len([f for f in os.listdir(presets_ui.BUILTIN_DIR) if f.startswith("sky_")])
    assert log["ops"].count("rain.apply_preset") == n_sky == 12    # dusk and night: issue 15


def test_buttons_that_cannot_run_say_why(scene):
    assert not bpy.ops.rain.bake_map.poll()     # no camera, automatic region
    assert not bpy.ops.rain.setup.poll()
    assert not bpy.ops.rain.map_preview.poll()  # no map
    assert not bpy.ops.rain.check_map.poll()
    assert not bpy.ops.rain.remove.poll()       # nothing set up
    box_scene(scene)
    assert bpy.ops.rain.bake_map.poll() and bpy.ops.rain.setup.poll()


# --- Bake state at a glance ----------------------------------------------------------------

def test_bake_state_of_the_default_adaptive_map(scene):
    sc = box_scene(scene)
    assert sc.rain.map_mode == "ADAPTIVE"
    amap = bake(sc)
    st = ui.map_state(sc)
    assert st["state"] == "fresh"
    lines = [t for _, t in ui.status_lines(st)]
    from rain_addon.blender.bake_adaptive import MIN_FACTOR, ROOT_FACTOR
    h = sc.rain.lattice_spacing
    assert (f"{amap.info['points']:,} points (octree, cells {ROOT_FACTOR * h:g} to "
            f"{MIN_FACTOR * h:g} m), 64 rays each" in lines[2]), lines
    assert amap.info["hard_leaves"] > 0 and lines[-1].startswith(
        f"Exact near walls: {amap.info['hard_leaves']:,} cells, ~"), lines
    sc.rain.map_exact = False
    bake(sc)
    assert not any("Exact near walls" in t for _, t in ui.status_lines(ui.map_state(sc)))


def _percents(text):
    return [float(x) for x in re.findall(r"([0-9.]+)%", text)]


def test_error_lines_say_what_each_figure_is(scene):
    """Issue 13 item 6: 'Error ~0.26% (sampling 0.47%)' showed a part larger than its total.
    The adaptive error_rms is measured (the map against direct casts at random points), while
    error_sampling_rms is the ray-subset noise estimate of the map's own points, which
    overstates a low-discrepancy set's error (illuminance.py): so each gets its own line, the
    estimate named a bound and not a part. The uniform total is the quadrature sum
    of its two parts, each shown and neither larger."""
    ad = {"state": "fresh", "kind": "adaptive", "error_rms": 0.0026,
          "error_sampling_rms": 0.0047, "error_interp_rms": 0.0, "check_points": 512}
    lines = [t for _, t in ui.status_lines(ad)]
    assert "Error ~0.26% of E (RMS, measured against direct casts at 512 points)" in lines
    assert "Ray-noise estimate per map point 0.47% (an upper bound)" in lines
    assert [_percents(t) for t in lines if t.startswith("Error")] == [[0.26]]
    sc = box_scene(scene)
    sc.rain.map_mode = "UNIFORM"
    info = bake(sc).info
    line = next(t for _, t in ui.status_lines(ui.map_state(sc)) if t.startswith("Error"))
    total, interp, noise = _percents(line)
    assert total == pytest.approx(np.hypot(interp, noise), abs=0.01) and total >= max(
        interp, noise)
    assert (total, interp, noise) == pytest.approx(
        [100 * info[k] for k in ("error_rms", "error_interp_rms", "error_sampling_rms")],
        abs=0.005)
    assert f"at {info['check_points']:,} points" in line and info["check_points"] > 900


def test_map_preview_of_the_default_adaptive_map(scene):
    """The preview of an octree map: its valid vertices, coloured by E / E_open."""
    sc = box_scene(scene)
    amap = bake(sc)
    assert hasattr(amap, "vE")
    assert bpy.ops.rain.map_preview() == {"FINISHED"}
    ob = map_preview.preview_object(sc)
    P, E, step = map_preview.preview_points(amap)
    assert len(P) > 0 and len(ob.data.vertices) == 6 * len(P)
    co = np.empty(len(ob.data.vertices) * 3, np.float32)
    ob.data.vertices.foreach_get("co", co)
    np.testing.assert_allclose(co.reshape(-1, 6, 3).mean(axis=1), P, atol=1e-5)
    # refined near the roof and the block: more vertices than the 9x8x5 root lattice
    assert len(P) * step >= np.prod([9, 8, 5])


def test_bake_state_fresh_stale_and_why(scene):
    sc = box_scene(scene)
    sc.rain.map_mode = "UNIFORM"
    amap = bake(sc)
    st = ui.map_state(sc)
    assert st["state"] == "fresh" and st["shape"] == (9, 8, 5) == amap.shape
    lines = [t for _, t in ui.status_lines(st)]
    assert lines[0] == "Map fresh"
    assert "360 points (9x8x5), 64 rays each" in lines[2]
    assert f"Error ~{amap.info['error_rms'] * 100:.2f}% of E" in lines[3]
    assert lines[1].startswith("Baked ") and "in " in lines[1]
    sc.rain.rain_rate = 30.0
    assert ui.map_state(sc)["reasons"] == ["settings changed"]
    sc.rain.rain_rate = 4.0
    assert ui.map_state(sc)["state"] == "fresh"
    # a geometry edit is seen by the depsgraph watcher without hashing the scene
    bpy.data.objects["Block"].location.x = 0.5
    bpy.context.view_layer.update()
    st = ui.map_state(sc)
    assert st["state"] == "stale" and st["reasons"] == ["'Block' changed since the bake"]
    assert ui.status_lines(st)[0][1] == "Map stale: 'Block' changed since the bake"
    assert bpy.ops.rain.check_map() == {"FINISHED"}
    assert ui.map_state(sc)["state"] == "stale"
    bpy.data.objects["Block"].location.x = 0.0       # moved back: the check clears the flag
    bpy.context.view_layer.update()
    bpy.ops.rain.check_map()
    assert ui.map_state(sc)["state"] == "fresh"
    bpy.data.objects["Block"].location.x = 1.0
    bpy.context.view_layer.update()
    assert ui.map_state(sc)["state"] == "stale"
    bake(sc)                                         # a new bake clears it
    assert ui.map_state(sc)["state"] == "fresh"
    bpy.data.objects.remove(bpy.data.objects["Roof"])  # a deletion sends no object update
    bpy.context.view_layer.update()
    assert ui.map_state(sc)["reasons"] == ["1 object(s) removed since the bake"]
    bake(sc)
    box(sc, "Kiosk", (5, 0, 0), (6, 1, 2))
    bpy.context.view_layer.update()
    assert ui.map_state(sc)["reasons"] == ["1 object(s) added since the bake"]


# --- Map preview ---------------------------------------------------------------------------

def test_map_preview_colours_lattice_points_and_never_occludes(scene):
    sc = box_scene(scene)
    sc.rain.map_mode = "UNIFORM"  # lattice points here (an adaptive map shows its vertices)
    amap = bake(sc)
    n_tris = len(scene_triangles(sc)[1])
    assert bpy.ops.rain.map_preview() == {"FINISHED"}
    ob = map_preview.preview_object(sc)
    assert ob is not None and ob.hide_render and ob.get("ambient_rain_owned")
    valid = amap.valid.ravel()
    assert len(ob.data.vertices) == 6 * int(valid.sum())
    # marker centres are the valid lattice points; colours follow E / E_soc
    co = np.empty(len(ob.data.vertices) * 3, np.float32)
    ob.data.vertices.foreach_get("co", co)
    centres = co.reshape(-1, 6, 3).mean(axis=1)
    np.testing.assert_allclose(centres, amap.points()[valid], atol=1e-5)
    col = np.empty(len(ob.data.vertices) * 4, np.float32)
    ob.data.color_attributes[map_preview.ATTRIBUTE].data.foreach_get("color", col)
    from rain_addon.physics.sky import open_sky_illuminance
    P = amap.points()[valid]
    frac = amap.E.ravel()[valid] / open_sky_illuminance(P[:, 2], api.params_from_scene(sc))
    want = map_preview.colormap(frac)
    np.testing.assert_allclose(col.reshape(-1, 6, 4)[:, 0], want, atol=1e-6)
    # under the roof is darker than in the open: dark-blue end vs yellow end of the ramp
    assert frac.min() < 0.5 and frac.max() > 0.9
    assert want[:, 0].min() < 0.5 < want[:, 0].max()
    # the preview never occludes: same triangles, map still fresh with the geometry hashed
    assert len(scene_triangles(sc)[1]) == n_tris
    assert api.map_status(sc, check_geometry=True)["state"] == "fresh"
    assert ui.map_state(sc)["state"] == "fresh"
    # a new bake redraws it; toggling removes everything it made
    sc.rain.sky_illuminance = 20000.0
    bake(sc)
    ob = map_preview.preview_object(sc)
    ob.data.color_attributes[map_preview.ATTRIBUTE].data.foreach_get("color", col)
    assert col.max() > 0
    assert bpy.ops.rain.map_preview() == {"FINISHED"}
    assert map_preview.preview_object(sc) is None
    for coll in (bpy.data.objects, bpy.data.meshes, bpy.data.materials):
        assert map_preview.PREVIEW_NAME not in coll
    assert map_preview.PREVIEW_COLLECTION not in bpy.data.collections


def test_large_maps_are_thinned():
    from rain_addon.physics.ambient_map import AmbientMap
    shape = (60, 50, 20)
    amap = AmbientMap(origin=np.zeros(3), spacing=np.ones(3), E=np.ones(shape),
                      valid=np.ones(shape, bool))
    P, E, step = map_preview.preview_points(amap, max_markers=5000)
    assert step == 3 and len(P) == 20 * 17 * 7 <= 5000 < 30 * 25 * 10   # step 2 is too many
    np.testing.assert_array_equal(P[1], [0, 0, 3])


def test_adaptive_map_vertices_are_previewed():
    P = np.arange(30.0).reshape(10, 3)
    amap = types.SimpleNamespace(vE=np.arange(10.0), vvalid=np.arange(10) % 3 != 0,
                                 points=lambda: P)
    pts, E, step = map_preview.preview_points(amap, max_markers=4)
    assert step == 3            # vertices 0, 3, 6, 9; all four invalid (multiples of 3)
    assert len(pts) == 0
    pts, E, step = map_preview.preview_points(amap, max_markers=5)
    assert step == 2 and list(E) == [2.0, 4.0, 8.0]
    np.testing.assert_array_equal(pts, P[[2, 4, 8]])


# --- Presets in Blender --------------------------------------------------------------------

def test_apply_preset_sets_values_in_one_go(scene):
    calls = []
    settings.add_hook("haze", calls.append)
    try:
        assert bpy.ops.rain.apply_preset(preset="rain_jma_heavy") == {"FINISHED"}
        assert scene.rain.rain_rate == 25.0 and calls == [scene]
        p = presets_ui.save_preset(scene, "Many", "full")
        calls.clear()
        scene.rain.rain_rate = 1.0
        calls.clear()
        presets_ui.apply_preset(scene, p)
        assert calls == [scene] and scene.rain.rain_rate == 25.0
    finally:
        settings.remove_hook("haze", calls.append)
        os.remove(p)


def test_bad_preset_changes_nothing(scene, tmp_path):
    bad = tmp_path / "half.toml"
    bad.write_text('[preset]\nname = "h"\nkind = "full"\n[settings]\nrain_rate = 30.0\n'
                   'drop_min_diameter = 8.0\n')   # 8 mm > the 6 mm maximum drop
    before = presets_ui.current_settings(scene)
    with pytest.raises(RuntimeError, match="half.toml: drop_min_diameter must be smaller"):
        bpy.ops.rain.apply_preset(preset=str(bad))
    bad.write_text('[preset]\nname = "h"\nkind = "rain"\n[settings]\nrain_rate = 30.0\n'
                   'fog = 1.0\n')
    with pytest.raises(RainError, match="half.toml: unknown setting 'fog'"):
        presets_ui.apply_preset(scene, str(bad))
    assert presets_ui.current_settings(scene) == before


def test_user_presets_saved_and_deleted_in_the_user_folder(scene):
    folder = presets_ui.user_dir()
    assert folder == bpy.utils.user_resource("CONFIG", path=os.path.join("ambient_rain",
                                                                         "presets"))
    assert not os.path.realpath(folder).startswith(os.path.realpath(ROOT) + os.sep)
    scene.rain.sky_illuminance = 7000.0
    scene.rain.ground_albedo = 0.3
    assert bpy.ops.rain.save_preset(name="Grey Day", kind="sky",
                                    description="my street") == {"FINISHED"}
    path = os.path.join(folder, "user_grey_day.toml")
    p = presets_ui.get_preset("user_grey_day")
    assert p.path == path and p.kind == "sky" and p.description == "my street"
    assert p.settings == {"sky_illuminance": 7000.0, "ground_albedo": pytest.approx(0.3)}
    assert p.id in [q.id for q in presets_ui.list_presets("sky")]
    with pytest.raises(RuntimeError, match="exists already"):
        bpy.ops.rain.save_preset(name="Grey Day", kind="sky")
    scene.rain.sky_illuminance = 1000.0
    bpy.ops.rain.apply_preset(preset="Grey Day")
    assert scene.rain.sky_illuminance == 7000.0
    shipped = os.path.join(presets_ui.BUILTIN_DIR, "sky_overcast_dark.toml")
    with pytest.raises(RuntimeError, match="shipped preset"):
        bpy.ops.rain.delete_preset(preset=shipped)
    assert os.path.isfile(shipped)
    assert bpy.ops.rain.delete_preset(preset=path) == {"FINISHED"}
    assert not os.path.exists(path)


def test_extension_package_name():
    assert presets_ui.extension_package("bl_ext.user_default.ambient_rain.rain_addon.blender") \
        == "bl_ext.user_default.ambient_rain"
    assert presets_ui.extension_package("rain_addon.blender") is None


# --- Set up / Remove -----------------------------------------------------------------------

def _user_scene(sc):
    box_scene(sc)
    world = bpy.data.worlds.new("User World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 2.5
    sc.world = world
    # user choices the set-up overrides (exposure, passes, film, bounces) and must put back
    sc.view_settings.exposure = 0.7
    sc.view_layers[0].use_pass_mist = True
    sc.render.film_transparent = False
    sc.cycles.transparent_max_bounces = 2
    tree = bpy.data.node_groups.new("User Compositor", "CompositorNodeTree")
    tree.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    rl = tree.nodes.new("CompositorNodeRLayers")
    out = tree.nodes.new("NodeGroupOutput")
    tree.links.new(rl.outputs["Image"], out.inputs[0])
    sc.compositing_node_group = tree
    return world, tree


def test_setup_then_remove_leaves_the_scene_as_it_was(scene):
    world, tree = _user_scene(scene)
    before = scene_snapshot(scene)
    assert bpy.ops.rain.setup() == {"FINISHED"}
    assert api.map_status(scene)["state"] == "fresh"
    assert api.rain_parts(scene) == ["sky world", "map", "haze", "streaks"]
    bpy.context.view_layer.update()          # the set-up's own edits are no geometry change
    scene.frame_set(2)
    bpy.context.view_layer.update()
    labels = draw_all(bpy.context)["Ambient Rain"]["labels"]
    assert "Set up: sky world, map, haze, streaks" in labels and "Map fresh" in labels
    assert not any("Cycles or EEVEE only" in t for t in labels)
    engine = scene.render.engine
    scene.render.engine = "BLENDER_WORKBENCH"      # switched after set-up: the panel says so
    labels = draw_all(bpy.context)["Ambient Rain"]["labels"]
    assert any(t.startswith("rain renders with Cycles or EEVEE only: Workbench") for t in labels)
    scene.render.engine = engine
    assert scene.world != world
    after = scene_snapshot(scene)
    # the set-up changes each of these, so the comparison after Remove is not vacuous
    assert {k for k in before if after[k] != before[k]} == {
        "objects", "collections", "passes", "world", "compositor", "exposure",
        "transparent_max_bounces", "keys"}
    bpy.ops.rain.map_preview()
    assert bpy.ops.rain.remove() == {"FINISHED"}
    assert scene_snapshot(scene) == before
    assert scene.world == world and scene.compositing_node_group == tree
    assert api.ambient_map(scene) is None and map_preview.preview_object(scene) is None
    assert api.rain_parts(scene) == [] and not bpy.ops.rain.remove.poll()
    api.remove_rain(scene)            # removing twice is harmless
    assert scene_snapshot(scene) == before


@pytest.mark.parametrize("failing", ["build_haze", "build_streaks", "bake_ambient_map"])
def test_setup_is_all_or_nothing(scene, monkeypatch, failing):
    world, tree = _user_scene(scene)
    scene.rain.sky_illuminance = 6000.0
    bake(scene)
    old = api.ambient_map(scene)
    scene.rain.sky_illuminance = 9000.0
    before = scene_snapshot(scene)

    def boom(*a, **k):
        raise RuntimeError("boom")
    monkeypatch.setattr(api, failing, boom)
    with pytest.raises(RainError, match="setting up rain failed: RuntimeError: boom"):
        api.setup_rain(scene)
    assert scene_snapshot(scene) == before
    assert scene.world == world and scene.compositing_node_group == tree
    kept = api.ambient_map(scene)
    assert kept.info["baked_at"] == old.info["baked_at"]
    np.testing.assert_array_equal(kept.sample(old.points()), old.sample(old.points()))
    assert keys.MAP in scene


def test_failed_setup_keeps_what_was_set_up_before(scene, monkeypatch):
    world, tree = _user_scene(scene)
    api.setup_rain(scene)
    before = scene_snapshot(scene)
    parts = api.rain_parts(scene)
    sky = scene.world

    def boom(*a, **k):
        raise RuntimeError("boom")
    monkeypatch.setattr(api, "build_streaks", boom)
    with pytest.raises(RainError, match="boom"):
        api.setup_rain(scene)
    assert api.rain_parts(scene) == parts and scene.world == sky
    assert scene_snapshot(scene) == before
    monkeypatch.undo()
    api.remove_rain(scene)
    assert scene.world == world and scene.compositing_node_group == tree


def test_setup_without_bake_needs_a_map(scene):
    world, _ = _user_scene(scene)
    with pytest.raises(RainError, match="no baked ambient-light map"):
        api.setup_rain(scene, bake=False)
    assert scene.world == world

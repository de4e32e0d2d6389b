"""The streak layer in Blender (issue 4): rain shadow, E_R from the map, the mesh written per
frame, holdout occlusion in a Cycles render, the conventional mode, determinism across
processes, save/reload and add-on reload."""

import os
import pathlib
import subprocess
import sys
import textwrap

import bpy
import numpy as np
import pytest

from rain_addon import api
from rain_addon.blender import map_store, streak_layer, streaks
from rain_addon.blender.streak_slot import AOV_ALPHA, AOV_LIGHT
from rain_addon.blender.camera import camera_model, exposure, frame_time
from rain_addon.blender import keys
from rain_addon.blender.geometry import RAIN_COLLECTION
from rain_addon.physics import drops as dr
from rain_addon.physics.ambient_map import AmbientMap
from rain_addon.physics.errors import RainError
from rain_addon.physics.photometry import LUMINOUS_EFFICACY
from rain_addon.physics.rainshadow import fall_direction
from rain_addon.physics.sky import open_sky_illuminance

from .scenes import box, camera, mesh_object, plane, render_exr
from .test_streak_layer import pass_outputs

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def street(scene, res=(1280, 720), lens=24.0, rate=50.0):
    """Ground, a camera at (0, -8, 1.6) looking along +y, heavy rain."""
    plane(scene, "ground", (-60, -60), (60, 60), 0.0)
    cam = camera(scene, location=(0, -8, 1.6), lens=lens)
    scene.render.resolution_x, scene.render.resolution_y = res
    scene.render.resolution_percentage = 100
    scene.rain.rain_rate = rate
    return cam


def mesh_quads(ob) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    me = ob.data
    n = len(me.polygons)
    pos = np.empty(n * 12, np.float32)
    me.attributes["position"].data.foreach_get("vector", pos)
    a = np.empty(n, np.float32)
    e = np.empty(n, np.float32)
    me.attributes[streaks.ALPHA_ATTR].data.foreach_get("value", a)
    me.attributes[streaks.EMISSION_ATTR].data.foreach_get("value", e)
    return pos.reshape(n, 4, 3) + np.array(ob.location, np.float32), a, e


def ray_hits(occ, points, directions) -> np.ndarray:
    """Whether the ray from each point against its fall direction (upstream) hits geometry."""
    from mathutils import Vector
    D = np.broadcast_to(np.asarray(directions, np.float64), np.shape(points))
    out = []
    for p, d in zip(np.asarray(points) - occ.origin, D):
        up = -d / np.linalg.norm(d)
        out.append(occ.bvh.ray_cast(Vector(p + 1e-6 * up), Vector(up))[0] is not None)
    return np.array(out, bool)


# --- Build / remove ----------------------------------------------------------------------------

def test_build_and_remove_restore_the_scene(scene):
    street(scene)
    scene.render.engine = "CYCLES"
    user = bpy.data.collections.new("Props")
    scene.collection.children.link(user)
    b = box(scene, "crate", (1, -2, 0), (2, -1, 1))
    scene.collection.objects.unlink(b)
    user.objects.link(b)
    bounces0 = scene.cycles.transparent_max_bounces
    min_bounces0 = scene.cycles.min_transparent_bounces
    scene.render.use_lock_interface = False
    layers0 = [vl.name for vl in scene.view_layers]
    ob = api.build_streaks(scene)
    assert ob.get(keys.OWNED) and RAIN_COLLECTION in [c.name for c in ob.users_collection]
    # The streaks render in the user's layer (no view layer of their own, no holdouts), and
    # the user's objects stay in their own collections only
    assert [vl.name for vl in scene.view_layers] == layers0
    lcs = {lc.name: lc for lc in scene.view_layers[0].layer_collection.children}
    assert not lcs[RAIN_COLLECTION].exclude and not any(lc.holdout for lc in lcs.values())
    assert [c.name for c in b.users_collection] == ["Props"]
    assert [c.name for c in bpy.data.objects["ground"].users_collection] == ["Scene Collection"]
    assert scene.cycles.transparent_max_bounces == max(bounces0, streaks.TRANSPARENT_BOUNCES)
    # the streaks do not dim a path (Cycles sees them fully transparent): no roulette to stop
    assert scene.cycles.min_transparent_bounces == min_bounces0
    assert scene.render.use_lock_interface
    assert keys.RAINSHADOW in scene
    assert len(ob.data.polygons) >= streaks.MIN_CAPACITY
    # Idempotent: a second build keeps the render object and its viewport twin, one layer.
    owned = sorted(o.name for o in bpy.data.objects if o.get(keys.OWNED))
    api.build_streaks(scene)
    assert sorted(o.name for o in bpy.data.objects if o.get(keys.OWNED)) == owned
    assert len(owned) == 2 and ob.name in owned
    assert sorted(m.name for m in bpy.data.materials if m.get(keys.OWNED)) == sorted(
        [streaks.MATERIAL_NAME, streak_layer.RENDER_MATERIAL])   # rebuilt, not piled up
    assert [vl.name for vl in scene.view_layers] == layers0
    api.remove_streaks(scene)
    assert [vl.name for vl in scene.view_layers] == layers0
    assert scene.cycles.transparent_max_bounces == bounces0
    assert scene.cycles.min_transparent_bounces == min_bounces0
    assert not scene.render.use_lock_interface
    assert not any(o.get(keys.OWNED) for o in bpy.data.objects)
    assert not any(m.get(keys.OWNED) for m in bpy.data.materials)
    assert RAIN_COLLECTION not in bpy.data.collections
    assert [c.name for c in bpy.data.objects["ground"].users_collection] == ["Scene Collection"]
    assert keys.RAINSHADOW not in scene and keys.STREAKS_OBJECT not in scene


def test_bad_input_changes_nothing(scene):
    plane(scene, "ground", (-5, -5), (5, 5), 0.0)
    with pytest.raises(RainError, match="camera"):
        api.build_streaks(scene)
    assert len(scene.view_layers) == 1 and scene.compositing_node_group is None
    assert RAIN_COLLECTION not in bpy.data.collections
    street(scene)
    scene.camera.data.type = "ORTHO"
    with pytest.raises(RainError, match="perspective"):
        api.build_streaks(scene)
    scene.camera.data.type = "PERSP"
    scene.rain.drop_min_diameter = 7.0   # above drop_max_diameter (6)
    with pytest.raises(RainError, match="drop_min_diameter"):
        api.build_streaks(scene)
    assert scene.compositing_node_group is None and RAIN_COLLECTION not in bpy.data.collections


# --- Which drops exist -------------------------------------------------------------------------

def test_no_drops_under_a_roof(scene):
    street(scene, rate=100.0)
    scene.rain.drop_min_diameter = 1.0
    free = api.streaks_for_frame(scene, 1)
    box(scene, "roof", (-3, -7, 2.8), (3, -3, 3.0))
    api.build_streaks(scene)                      # bakes the rain-shadow map
    d = api.streaks_for_frame(scene, 1)
    P = d["positions"]
    under = (np.abs(P[:, 0]) < 3) & (P[:, 1] > -7) & (P[:, 1] < -3) & (P[:, 2] < 3.0)
    assert under.sum() == 0
    # Exactly the drops below the roof are gone (a 5 cm column grid: a cell at the edges).
    Pf = free["positions"]
    below = (np.abs(Pf[:, 0]) < 3) & (Pf[:, 1] > -7) & (Pf[:, 1] < -3) & (Pf[:, 2] < 3.0)
    edge = ((np.abs(np.abs(Pf[:, 0]) - 3) < 0.05) | (np.abs(Pf[:, 1] + 7) < 0.05)
            | (np.abs(Pf[:, 1] + 3) < 0.05))
    gone = ~np.isin(free["ids"], d["ids"])
    assert below.sum() > 300
    np.testing.assert_array_equal(gone[~edge], below[~edge])
    assert len(d["ids"]) > 300


def test_no_drops_inside_a_closed_box_or_under_eaves_with_wind(scene):
    street(scene, rate=100.0)
    scene.rain.drop_min_diameter = 1.0
    scene.rain.wind = (4.0, 1.0)
    box(scene, "house", (-2, -6, 0), (2, -3, 2.5))           # closed: walls, floor and roof
    plane(scene, "eave", (-3, -7), (3, -6), 2.5)              # overhang on the camera side
    api.build_streaks(scene)
    d = api.streaks_for_frame(scene, 7)
    P = d["positions"]
    inside = (np.abs(P[:, 0]) < 2) & (P[:, 1] > -6) & (P[:, 1] < -3) & (P[:, 2] < 2.5)
    assert inside.sum() == 0
    from rain_addon.blender.geometry import Occluder, scene_triangles
    occ = Occluder(*scene_triangles(scene))
    p = api.params_from_scene(scene)
    sh = streaks.load_shadow(scene)
    # With wind the small drops fall more slanted: several maps, one per slope class.
    assert len(sh.maps) > 1 and sh.directions[:, 0].max() > 0.5
    bare = dr.field_drops(p, camera_model(scene), frame_time(scene, 7),
                          exposure(scene))
    gone = ~np.isin(bare.ids, d["ids"])
    assert gone.sum() > 200
    bins = bare.bins
    pts = bare.positions
    # 1. Exact along each drop's class direction: a kept drop's upstream ray misses the
    # geometry, a removed drop's hits it, except where the 3x3 columns around it are mixed
    # (the 5 cm grid at an edge).
    class_dir = sh.directions[sh.bin_class[bins]]
    hits = ray_hits(occ, pts, class_dir)
    states = [sh.is_open(pts + np.array([dx, dy, 0.0]) * sh.maps[0].spacing, bins)
              for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
    mixed = np.any(states, axis=0) & ~np.all(states, axis=0)
    bad = (hits != gone) & ~mixed
    assert bad.sum() == 0, (bad.sum(), len(pts), pts[bad][:3])
    # 2. Along each drop's own velocity: a class is max(SLOPE_STEP, range / MAX_CLASSES) wide
    # in slope (here 0.56 / 8 = 0.070: bins of 1 to 6 mm drops in 4.1 m/s wind), so a column is off
    # by at most half that per metre below the roof: only drops near the edges differ.
    from rain_addon.physics.rainshadow import MAX_CLASSES, SLOPE_STEP
    own = ray_hits(occ, pts, bare.velocities)
    slope = lambda v: np.linalg.norm(v[:, :2], axis=1) / -v[:, 2]  # noqa: E731
    s_all = slope(dr.field_bins(p).velocity)
    width = max(SLOPE_STEP, (s_all.max() - s_all.min()) / MAX_CLASSES)
    assert width == pytest.approx(0.070, abs=1e-3)
    assert np.all(np.abs(slope(class_dir) - slope(bare.velocities)) <= width / 2 + 1e-9)
    assert np.mean(own != gone) < 0.02, np.mean(own != gone)
    # One map along the mean direction gets twice as many drops wrong here (1.2% vs 0.6%:
    # the near drops hang at most 2.5 m below the roof).
    mean = np.broadcast_to(fall_direction(dr.mean_fall_velocity(p)), pts.shape)
    assert np.mean(ray_hits(occ, pts, mean) != own) > 1.5 * np.mean(own != gone)


# --- Light -------------------------------------------------------------------------------------

def linear_map(lo, hi, spacing=1.0):
    shape = tuple(int(v) for v in np.ceil((np.array(hi) - lo) / spacing) + 1)
    amap = AmbientMap(origin=np.array(lo, float), spacing=np.full(3, spacing),
                      E=np.zeros(shape), valid=np.ones(shape, bool))
    g = amap.points()
    amap.E[:] = (3000 + 50 * g[:, 0] - 20 * g[:, 1] + 400 * g[:, 2]).reshape(shape)
    return amap


def test_per_drop_E_R_is_the_map_interpolation(scene):
    street(scene)
    api.build_streaks(scene)
    amap = linear_map((-30, -20, -5), (30, 40, 10))
    map_store.store_map(scene, amap)
    d = api.streaks_for_frame(scene, 3)
    P = d["positions"]
    assert d["light_source"] == "map" and len(P) > 500
    np.testing.assert_allclose(d["E_R"], api.ambient_map(scene).sample(P), rtol=1e-12)
    np.testing.assert_allclose(d["E_R"], 3000 + 50 * P[:, 0] - 20 * P[:, 1] + 400 * P[:, 2],
                               rtol=1e-6)       # the map is stored as float32
    # The mesh carries k E_R / 110 per streak.
    scene.frame_set(3)
    _, a, e = mesh_quads(streaks._object(scene))
    n = len(d["ids"])
    np.testing.assert_allclose(e[:n], 0.13 * d["E_R"] / LUMINOUS_EFFICACY, rtol=1e-6)
    np.testing.assert_allclose(a[:n], d["opacity"], rtol=1e-6)
    assert np.all(a[n:] == 0) and np.all(e[n:] == 0)
    # Capacity: the smallest MIN_CAPACITY * 2^k that holds the frame's streaks.
    cap = len(streaks._object(scene).data.polygons)
    assert n > streaks.MIN_CAPACITY and cap >= n and cap // 2 < max(n, streaks.MIN_CAPACITY)
    assert cap % streaks.MIN_CAPACITY == 0 and (cap // streaks.MIN_CAPACITY).bit_count() == 1
    scene.rain.drop_budget = 100        # far below a quarter: the mesh shrinks back
    assert len(streaks._object(scene).data.polygons) == streaks.MIN_CAPACITY
    scene.rain.drop_budget = 100_000
    assert len(streaks._object(scene).data.polygons) == cap
    # The paper's single value at the centre of the near region.
    scene.rain.streak_light = "CENTER"
    c = api.streaks_for_frame(scene, 3)
    o = c["positions"].mean(axis=0)
    np.testing.assert_allclose(c["E_R"], api.ambient_map(scene).sample(o[None])[0], rtol=1e-12)


def test_a_baked_map_and_the_open_sky_fallback(scene):
    street(scene, res=(640, 360))
    box(scene, "roof", (-3, -7, 3.0), (3, -3, 3.2))
    api.build_streaks(scene)
    d = api.streaks_for_frame(scene, 1)
    assert d["light_source"] == "open sky"
    p = api.params_from_scene(scene)
    np.testing.assert_allclose(d["E_R"], open_sky_illuminance(d["positions"][:, 2], p),
                               rtol=1e-4)
    api.bake_ambient_map(scene, bounds=((-4, -8, 0), (4, 4, 4)), spacing=1.0, directions=32)
    m = api.streaks_for_frame(scene, 1)
    assert m["light_source"] == "map"
    np.testing.assert_allclose(m["E_R"], api.ambient_map(scene).sample(m["positions"]))
    # Under the roof's edge drops see less sky than in the open.
    assert m["E_R"].min() < 0.9 * m["E_R"].max()


def test_drops_outside_the_map_are_lit_by_direct_casts(scene):
    """Issue 13 item 6: a custom map box covering only the near half of the near region; the
    drops beyond it take the direct casts' E (sky_illuminance, the same 32 directions), not
    the value at the box's far face, which under the roof's edge is far from it."""
    street(scene, res=(640, 360))
    box(scene, "roof", (-3, -7, 3.0), (3, -3, 3.2))
    scene.rain.direction_count = 32
    api.build_streaks(scene)
    api.bake_ambient_map(scene, bounds=((-4, -8, 0), (4, -7.5, 4)), spacing=0.5)
    m = api.streaks_for_frame(scene, 1)
    P, E = m["positions"], m["E_R"]
    amap = api.ambient_map(scene)
    out = amap.outside(P)
    assert 20 < out.sum() < len(P) - 20
    np.testing.assert_allclose(E[out], api.sky_illuminance(P[out], scene), rtol=1e-9)
    np.testing.assert_allclose(E[~out], amap.sample(P[~out]), rtol=1e-12)
    # the clamped value would have been off by more than the estimator's noise (1% of E)
    assert np.abs(amap.sample(P[out]) - E[out]).max() > 0.05 * E.max()


def test_conventional_mode_is_constant_white_light(scene, tmp_path):
    street(scene, res=(64, 48), lens=300.0, rate=100.0)
    scene.render.engine = "CYCLES"
    scene.rain.method = "CONVENTIONAL"
    scene.rain.drop_reflectance = 0.066
    scene.rain.sky_illuminance = 6000.0
    map_store.store_map(scene, linear_map((-30, -20, -5), (30, 40, 10)))
    api.build_streaks(scene)
    d = api.streaks_for_frame(scene, 1)
    assert len(d["ids"]) > 10
    assert np.all(d["E_R"] == 6000.0) and d["light_source"] == "constant"
    # The paper's earlier method: each streak blended at r = 0.5 (not drop_reflectance) with no
    # Garg & Nayar time coverage, so alpha = 0.5 (D / width) x budget scale (1 here).
    assert d["budget_scale"] == 1.0
    np.testing.assert_allclose(d["opacity"], np.minimum(1, 0.5 * d["diameters"] / d["widths"]),
                               rtol=1e-12)
    speed = np.linalg.norm(d["velocities"], axis=1)
    a = dr.time_coverage(d["diameters"], speed, exposure(scene))
    assert a.max() < 0.05  # what the physical method would have multiplied it by
    # Rendered: every pixel of the streak passes is e * alpha with e = k E / 110
    # (premultiplied; overlapping streaks add, both sides alike)
    A = render_layer(scene, tmp_path / "conv.exr")
    e = 0.13 * 6000.0 / LUMINOUS_EFFICACY
    # the brightest pixel is close to the most opaque streak (not diluted by D / (v T) ~ 1%)
    assert A[..., 3].max() > 0.25 * d["opacity"].max()
    np.testing.assert_allclose(A[..., :3], e * A[..., 3:4] * np.ones(3), atol=2e-5)


# --- Frames, renders ---------------------------------------------------------------------------

def render_layer(scene, path, samples=4):
    """Render the picture layer and return its streak passes as (h, w, 4): RGB the light AOV
    (alpha x emission of each streak a camera path reaches), A the alpha AOV."""
    scene.render.engine = "CYCLES"
    scene.cycles.samples = samples
    scene.cycles.device = "CPU"
    scene.cycles.use_denoising = False
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    path = pathlib.Path(path)
    read = pass_outputs(scene, path.parent, [AOV_LIGHT, AOV_ALPHA])
    render_exr(scene, path)
    p = read()
    scene.compositing_node_group.nodes.remove(scene.compositing_node_group.nodes["Test Passes"])
    out = p[AOV_LIGHT].copy()
    out[..., 3] = p[AOV_ALPHA][..., 0]
    return out


def test_handler_writes_the_frame_with_an_animated_camera(scene):
    cam = street(scene, res=(640, 360))
    scene.render.fps = 25
    cam.location = (0, -8, 1.6)
    cam.keyframe_insert("location", frame=1)
    cam.location = (2, -4, 1.8)
    cam.keyframe_insert("location", frame=21)
    scene.frame_set(1)
    api.build_streaks(scene)
    ob = streaks._object(scene)
    a = api.streaks_for_frame(scene, 11)
    assert scene.frame_current == 1                 # the frame is left as it was
    scene.frame_set(11)
    Q, alpha, _ = mesh_quads(ob)
    cm = camera_model(scene)
    np.testing.assert_allclose(cm.position, (1.0, -6.0, 1.7), atol=1e-6)
    ref = dr.streak_quads(cm, a["positions"], a["velocities"], a["diameters"], a["widths"],
                          a["exposure"])
    n = len(a["ids"])
    assert n > 100
    np.testing.assert_allclose(Q[:n], ref, atol=2e-5)
    assert np.all(Q[n:] == Q[n:, :1])               # unused quads collapsed to a point
    # Moving the camera between frames redraws for it (depsgraph update, not a frame change).
    cam.location = (1.0, -6.0, 2.5)
    bpy.context.view_layer.update()
    a2 = api.streaks_for_frame(scene, 11)
    cm2 = camera_model(scene)
    assert cm2.position[2] == pytest.approx(2.5)
    Q2 = mesh_quads(ob)[0]
    n2 = len(a2["ids"])
    np.testing.assert_allclose(Q2[:n2], dr.streak_quads(
        cm2, a2["positions"], a2["velocities"], a2["diameters"], a2["widths"], a2["exposure"]),
        atol=2e-5)
    # Next frame: the same drops moved by v / fps.
    b = api.streaks_for_frame(scene, 12)
    _, ia, ib = np.intersect1d(a["ids"], b["ids"], return_indices=True)
    assert len(ia) > 20                              # the camera moves 0.2 m per frame
    np.testing.assert_allclose(b["positions"][ib] - a["positions"][ia],
                               a["velocities"][ia] / 25.0, atol=1e-9)


def test_rendered_streaks_hidden_behind_a_wall(scene, tmp_path):
    street(scene, res=(64, 48), lens=300.0, rate=100.0)
    scene.rain.drop_min_diameter = 1.0
    scene.camera.data.clip_start = 0.2
    api.build_streaks(scene)
    open_ = render_layer(scene, tmp_path / "open.exr")
    # A wall in two pieces 0.2375 m in front of the camera over the left half of the image:
    # the lower piece in the scene collection, the upper one in a user collection.
    y = -8 + 0.2375
    mesh_object(scene, "wall_lo", [(-5, y, -5), (0, y, -5), (0, y, 1.6), (-5, y, 1.6)],
                [(0, 1, 2, 3)])
    hi = mesh_object(scene, "wall_hi", [(-5, y, 1.6), (0, y, 1.6), (0, y, 9), (-5, y, 9)],
                     [(0, 1, 2, 3)])
    walls = bpy.data.collections.new("Walls")
    scene.collection.children.link(walls)
    scene.collection.objects.unlink(hi)
    walls.objects.link(hi)
    # No new build_streaks: the streaks render in the layer the walls render in.
    d = api.streaks_for_frame(scene, scene.frame_current)
    cm = camera_model(scene)
    px, depth = cm.project(d["positions"])
    assert not np.any((depth < 0.2375) & (px[:, 0] < 34)), "no drop in front of the wall"
    hidden = render_layer(scene, tmp_path / "wall.exr")
    left, right = slice(0, 30), slice(34, 64)
    assert open_[:, left, 3].sum() > 0.5                      # there is rain behind the wall
    assert np.all(hidden[:, left, 3] == 0.0)                  # hidden: alpha 0...
    np.testing.assert_allclose(hidden[:, left, :3], 0.0, atol=1e-7)   # ... and no light
    np.testing.assert_allclose(hidden[:, right], open_[:, right], atol=1e-6)
    assert open_[:, right, 3].sum() > 0.5


def test_budget_caps_the_mesh(scene):
    street(scene, res=(1280, 720))
    scene.rain.drop_budget = 200
    api.build_streaks(scene)
    d = api.streaks_for_frame(scene, 1)
    assert len(d["ids"]) == 200 and d["count_total"] > 400
    assert d["budget_scale"] == pytest.approx(d["count_total"] / 200)
    scene.frame_set(1)
    Q, a, _ = mesh_quads(streaks._object(scene))
    area = np.linalg.norm(np.cross(Q[:, 1] - Q[:, 0], Q[:, 3] - Q[:, 0]), axis=1)
    assert (area > 0).sum() == 200
    scene.rain.use_streaks = False                 # the update hook empties the layer
    _, a, _ = mesh_quads(streaks._object(scene))
    assert np.all(a == 0)


def test_save_and_reload_keeps_the_layer(scene, tmp_path):
    street(scene, res=(640, 360))
    box(scene, "roof", (-3, -7, 2.8), (3, -3, 3.0))
    api.build_streaks(scene)
    path = str(tmp_path / "rain.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    sc = bpy.context.scene
    assert streaks.load_shadow(sc) is not None
    sc.frame_set(5)
    Q, a, _ = mesh_quads(streaks._object(sc))
    d = api.streaks_for_frame(sc, 5)
    n = len(d["ids"])
    assert n > 100
    np.testing.assert_allclose(a[:n], d["opacity"], rtol=1e-6)
    sc.frame_set(6)
    Q6, _, _ = mesh_quads(streaks._object(sc))
    assert not np.array_equal(Q6[:n], Q[:n])


def _handlers():
    """The add-on's streak handlers and hooks, wherever they are registered."""
    from rain_addon.blender import handlers, settings
    lists = (bpy.app.handlers.frame_change_post, bpy.app.handlers.load_post,
             bpy.app.handlers.render_init, bpy.app.handlers.depsgraph_update_post,
             *settings.HOOKS.values(), handlers.MAP_HOOKS)
    names = ("_on_frame_change", "_on_load_or_render", "_on_render_init",
             "_on_depsgraph_update", "_hook", "_map_hook")
    return [h for lst in lists for h in lst if getattr(h, "__qualname__", "") in names
            and getattr(h, "__module__", "").endswith("streaks")]


def test_reloading_the_addon_keeps_one_handler(scene, addon):
    street(scene, res=(640, 360))
    api.build_streaks(scene)
    assert len(_handlers()) == 6
    for _ in range(2):
        addon.unregister()
        assert len(_handlers()) == 0
        addon.register()
        assert len(_handlers()) == 6
    streaks.register()                            # a second register() of the module
    assert len(_handlers()) == 6
    assert len([h for h in bpy.app.handlers.frame_change_post
                if getattr(h, "__qualname__", "") == "_on_frame_change"]) == 1
    ob = streaks._object(bpy.context.scene)
    scene.frame_set(2)
    Q2 = mesh_quads(ob)[0]
    scene.frame_set(3)
    assert not np.array_equal(Q2, mesh_quads(ob)[0])       # the handler still runs


# --- Determinism across processes --------------------------------------------------------------

SCRIPT = textwrap.dedent("""
    import os, sys, tempfile
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp())
    sys.path.insert(0, {root!r})
    import bpy, numpy as np
    import rain_addon
    rain_addon.register()
    from rain_addon import api
    from rain_addon.blender import streaks
    bpy.ops.wm.open_mainfile(filepath={blend!r})
    sc = bpy.context.scene
    out = {{}}

    def dump(scene, depsgraph=None):
        ob = streaks._object(scene)
        me = ob.data
        a = np.empty(len(me.polygons) * 12, np.float32)
        me.attributes["position"].data.foreach_get("vector", a)
        out["mesh_%d" % scene.frame_current] = a
    bpy.app.handlers.render_post.append(dump)
    sc.frame_start, sc.frame_end = {start}, 4
    sc.render.filepath = {prefix!r}
    bpy.ops.render.render(animation=True)
    for f in (3, 4):
        d = api.streaks_for_frame(sc, f)
        for k in ("positions", "velocities", "diameters", "E_R", "opacity", "ids"):
            out["%s_%d" % (k, f)] = d[k]
    # What the render drew at frame 4 is the layer of frame 4 seen from the camera at frame 4.
    sc.frame_set(4)
    from rain_addon.physics.drops import streak_quads
    from rain_addon.blender.camera import camera_model
    ob = streaks._object(sc)
    out["ref_4"] = streak_quads(camera_model(sc), d["positions"], d["velocities"],
                                d["diameters"], d["widths"], d["exposure"], tuple(ob.location))
    np.savez({npz!r}, **out)
""")


def test_frames_3_4_alone_equal_1_to_4_in_other_processes(scene, tmp_path):
    street(scene, res=(64, 48), lens=300.0, rate=100.0)
    cam = scene.camera
    cam.keyframe_insert("location", frame=1)
    cam.location = (0.05, -7.9, 1.62)
    cam.keyframe_insert("location", frame=4)
    scene.frame_set(1)
    box(scene, "roof", (-0.05, -7.5, 1.7), (0.05, -6.0, 1.8))
    api.bake_ambient_map(scene)  # adaptive: drops by the roof take direct casts in each worker
    api.build_streaks(scene)
    r = scene.render
    r.engine = "CYCLES"
    scene.cycles.samples = 2
    scene.cycles.device = "CPU"
    scene.cycles.use_denoising = False
    r.use_compositing = True
    r.film_transparent = True         # the composite's alpha over the sky is the streaks'
    r.use_motion_blur = True          # motion steps visit subframes; streaks stay the frame's
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    blend = str(tmp_path / "det.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    res = {}
    for start in (3, 1):
        prefix = str(tmp_path / f"run{start}_")
        npz = str(tmp_path / f"run{start}.npz")
        code = SCRIPT.format(root=ROOT, blend=blend, start=start, prefix=prefix, npz=npz)
        env = dict(os.environ)
        subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=300,
                       capture_output=True)
        res[start] = (np.load(npz), prefix)
    a, b = res[3][0], res[1][0]
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    n = len(a["ids_4"])
    assert n > 10 and not np.array_equal(a["mesh_3"], a["mesh_4"])
    m = api.ambient_map(scene)
    assert m.exact is not None and m.hard(a["positions_4"]).any()
    np.testing.assert_allclose(a["mesh_4"].reshape(-1, 4, 3)[:n], a["ref_4"], atol=1e-5)
    pix = []
    for start in (3, 1):
        im = bpy.data.images.load(res[start][1] + "0004.exr")
        px = np.empty(64 * 48 * 4, np.float32)
        im.pixels.foreach_get(px)
        pix.append(px)
    assert pix[0][3::4].max() > 0.01
    np.testing.assert_array_equal(pix[0], pix[1])


ORDER_SCRIPT = textwrap.dedent("""
    import os, sys, tempfile
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp())
    sys.path.insert(0, {root!r})
    import bpy, numpy as np
    import rain_addon
    rain_addon.register()
    from rain_addon.blender import streaks
    bpy.ops.wm.open_mainfile(filepath={blend!r})
    sc = bpy.context.scene
    for f in {frames!r}:
        sc.frame_set(f)
    me = streaks._object(sc).data
    out = {{}}
    for name, width in ((streaks.EMISSION_ATTR, 1), (streaks.ALPHA_ATTR, 1), ("position", 12)):
        a = np.empty(len(me.polygons) * width, np.float32)
        key = "value" if width == 1 else "vector"
        me.attributes[name].data.foreach_get(key, a)
        out[name] = a
    np.savez({npz!r}, **out)
""")


def test_a_frame_is_the_same_whatever_frames_the_worker_drew_before(scene, tmp_path):
    """Issue 14: whatever a worker keeps between frames (the map read once, its lookup
    lattice, the exact evaluator's occluder, any cache of exact answers), frame 9 drawn after
    frame 5 is frame 9 drawn alone, bit for bit, with drops in the map's hard cells (lit by
    direct casts) in both frames."""
    street(scene, res=(64, 48), lens=300.0, rate=100.0)
    box(scene, "roof", (-0.05, -7.5, 1.7), (0.05, -6.0, 1.8))
    api.bake_ambient_map(scene)
    api.build_streaks(scene)
    m = api.ambient_map(scene)
    P5, P9 = (api.streaks_for_frame(scene, f)["positions"] for f in (5, 9))
    assert m.exact is not None and m.hard(P5).sum() > 5 and m.hard(P9).sum() > 5
    blend = str(tmp_path / "order.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    res = []
    for frames in ((5, 9), (9,)):
        npz = str(tmp_path / f"order{len(frames)}.npz")
        code = ORDER_SCRIPT.format(root=ROOT, blend=blend, frames=frames, npz=npz)
        subprocess.run([sys.executable, "-c", code], check=True, env=dict(os.environ),
                       timeout=300, capture_output=True)
        res.append(np.load(npz))
    e = res[0][streaks.EMISSION_ATTR]
    assert (e > 0).sum() > 10
    for k in res[0].files:
        np.testing.assert_array_equal(res[0][k], res[1][k], err_msg=k)


def test_operators(scene):
    street(scene, res=(640, 360))
    assert bpy.ops.rain.build_streaks() == {"FINISHED"}
    assert streaks._object(scene) is not None
    assert bpy.ops.rain.remove_streaks() == {"FINISHED"}
    assert streaks._object(scene) is None
    scene.camera = None
    assert not bpy.ops.rain.build_streaks.poll()


def test_composited_over_the_hazed_background(scene, tmp_path, monkeypatch):
    """Final picture = streak passes (premultiplied) + (1 - alpha) x the hazed picture without
    streaks. The picture without them is rendered with the same quads made invisible (alpha and
    emission 0): a camera path crossing a streak draws its next random numbers as after any
    transparent surface, so only with the quads in place are the two pictures' samples the same
    (without them the pixels behind streaks differ by sampling noise, nowhere else)."""
    street(scene, res=(64, 48), lens=300.0, rate=100.0)
    scene.rain.drop_min_diameter = 1.0
    box(scene, "far", (-3, 20, 0), (3, 22, 5))
    api.setup_sky_world(scene)
    api.build_streaks(scene)
    r = scene.render
    assert not r.film_transparent                   # the picture is rendered as the user has it
    scene.cycles.samples = 4
    scene.cycles.use_denoising = False
    r.engine = "CYCLES"
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    S = render_layer(scene, tmp_path / "layer.exr")
    full = render_exr(scene, tmp_path / "full.exr")
    monkeypatch.setattr(streaks, "update", lambda *a, **k: False)
    me = streaks._object(scene).data
    zero = np.zeros(len(me.polygons), np.float32)
    for name in (streaks.ALPHA_ATTR, streaks.EMISSION_ATTR):
        me.attributes[name].data.foreach_set("value", zero)
    me.update_tag()
    bg = render_exr(scene, tmp_path / "bg.exr")
    # a physical streak is a r D / w <= 0.033 x 0.5 opaque (D / (v T) <= 3.3% at 1/48 s);
    # overlapping streaks add up (0.027 measured)
    assert S[..., 3].max() > 0.01
    pred = S[..., :3] + (1 - S[..., 3:4]) * bg[..., :3]
    np.testing.assert_allclose(full[..., :3], pred, rtol=1e-5, atol=1e-6)
    assert np.abs(full[..., :3] - bg[..., :3]).max() > 1e-3   # the streaks do show


def test_two_scenes_keep_their_own_layers(scene):
    street(scene, res=(640, 360))
    api.build_streaks(scene)
    other = bpy.data.scenes.new("Other")
    bpy.context.window_manager  # noqa: B018 - no window needed in background
    plane(other, "ground2", (-60, -60), (60, 60), 0.0)
    cam = bpy.data.objects.new("Cam2", bpy.data.cameras.new("Cam2"))
    cam.location, cam.rotation_euler = (5, -8, 1.6), (np.pi / 2, 0, 0)
    other.collection.objects.link(cam)
    other.camera = cam
    other.render.resolution_x, other.render.resolution_y = 640, 360
    other.rain.rain_rate = 50.0
    ob2 = api.build_streaks(other)
    ob1 = streaks._object(scene)
    assert ob1 != ob2
    twins = [o for o in bpy.data.objects if o.get(keys.ROLE) == "streaks_viewport"]
    tw2 = next(o for o in twins if o.parent == ob2)
    assert len(twins) == 2 and tw2.data == ob2.data != ob1.data
    assert set(other.objects.keys()) == {"ground2", "Cam2", ob2.name, tw2.name}
    assert ob1.name in scene.objects and ob2.name not in scene.objects
    assert "ground" not in other.objects
    api.remove_streaks(other)
    assert streaks._object(scene) == ob1 and ob1.name in scene.objects
    assert set(other.objects.keys()) == {"ground2", "Cam2"}
    assert len(scene.objects) == 4              # ground, camera, ob1 and its twin


def test_a_new_map_bake_refreshes_a_stale_rain_shadow(scene):
    street(scene, res=(640, 360), rate=100.0)
    api.build_streaks(scene)
    before = api.streaks_for_frame(scene, 1)
    box(scene, "roof", (-3, -7, 2.8), (3, -3, 3.0))
    assert streaks.shadow_status(scene) == "stale"
    api.bake_ambient_map(scene, bounds=((-4, -8, 0), (4, 0, 4)), spacing=2.0, directions=8)
    assert streaks.shadow_status(scene) == "fresh"
    after = api.streaks_for_frame(scene, 1)
    P = after["positions"]
    assert not np.any((np.abs(P[:, 0]) < 3) & (P[:, 1] > -7) & (P[:, 1] < -3) & (P[:, 2] < 3))
    assert len(after["ids"]) < len(before["ids"])


def test_parallel_rain_shadow_bake_equals_serial(scene):
    street(scene)
    box(scene, "roof", (-3, -7, 2.8), (3, -3, 3.0))
    p = api.params_from_scene(scene)
    bounds = (np.array([-15.0, -15.0, 0.0]), np.array([15.0, 15.0, 3.0]))   # 361k columns
    a = streaks.bake_shadow(scene, p, bounds, parallel=True).maps[0]
    b = streaks.bake_shadow(scene, p, bounds, parallel=False).maps[0]
    assert a.heights.size > 200_000
    np.testing.assert_array_equal(a.heights, b.heights)
    # The roof's columns hold its top, the rest the ground.
    q = a.origin + a.spacing * np.indices(a.shape).reshape(2, -1).T
    roof = (np.abs(q[:, 0]) < 2.97) & (q[:, 1] > -6.97) & (q[:, 1] < -3.03)
    np.testing.assert_allclose(a.heights.ravel()[roof], 3.0, atol=1e-5)
    np.testing.assert_allclose(a.heights.ravel()[~roof & (np.abs(q[:, 0]) > 3.03)], 0.0,
                               atol=1e-5)

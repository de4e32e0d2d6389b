"""Streaks lit by the scene's lights in Blender (issue 15): which lights count and how they are
read, bad lights refused, the light part of E_R per drop (closed form, colour, phase, shadows),
the RGB streak mesh and its render, and the same frame in another process."""

import math
import os
import subprocess
import sys
import textwrap

import bpy
import numpy as np
import pytest

from rain_addon import api
from rain_addon.blender import light_visibility, streaks
from rain_addon.blender.camera import camera_model
from rain_addon.blender.geometry import Occluder, scene_triangles
from rain_addon.physics.drop_phase import phase
from rain_addon.physics import lights as lights_model
from rain_addon.physics import shadow_refine
from rain_addon.physics.errors import RainError
from rain_addon.physics.lights import LUMA, blackbody_rgb
from rain_addon.physics.photometry import LUMINOUS_EFFICACY

from .scenes import (box, camera, diffuse_material, mesh_object, plane, render_exr,
                     scene_snapshot)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def lamp(scene, kind="POINT", location=(0.0, 0.0, 4.0), name="Lamp", **data):
    ld = bpy.data.lights.new(name, kind)
    for k, v in data.items():
        setattr(ld, k, v)
    ob = bpy.data.objects.new(name, ld)
    ob.location = location
    scene.collection.objects.link(ob)
    return ob


def street(scene, res=(640, 360), rate=100.0):
    plane(scene, "ground", (-40, -40), (40, 40), 0.0)
    camera(scene, location=(0, -6, 1.6), lens=24.0)
    scene.render.resolution_x, scene.render.resolution_y = res
    scene.render.resolution_percentage = 100
    scene.rain.rain_rate = rate
    scene.rain.drop_budget = 20_000


# --- Which lights count, and how they are read -------------------------------------------------

def test_lights_are_read_with_exposure_colour_and_transform(scene):
    a = lamp(scene, "SPOT", (1.0, 2.0, 3.0), energy=500.0, exposure=1.5, color=(1.0, 0.5, 0.2),
             spot_size=math.radians(50), spot_blend=0.3, shadow_soft_size=0.2)
    a.scale = (2.0, 1.0, 1.0)
    lamp(scene, "AREA", (0.0, 0.0, 2.0), name="Window", energy=40.0, shape="ELLIPSE", size=2.0,
         size_y=0.5, spread=math.radians(90), use_temperature=True, temperature=3000.0)
    lamp(scene, "SUN", name="Sun", energy=3.0, angle=math.radians(2))
    got = {lt.name: lt for lt in api.scene_lights(scene)}
    assert list(got) == ["Lamp", "Sun", "Window"]            # sorted by name
    s = got["Lamp"]
    assert s.power == pytest.approx(500.0 * 2 ** 1.5) and s.color == pytest.approx((1, 0.5, 0.2))
    assert s.spot_size == pytest.approx(math.radians(50)) and s.radius == pytest.approx(0.2)
    np.testing.assert_allclose(np.reshape(s.axes, (3, 3)), np.diag([2.0, 1.0, 1.0]), atol=1e-7)
    w = got["Window"]
    np.testing.assert_allclose(w.color, blackbody_rgb(3000.0), rtol=1e-6)
    assert (w.shape, w.size, w.size_y) == ("ELLIPSE", 2.0, 0.5)
    assert got["Sun"].angle == pytest.approx(math.radians(2))


def test_which_lights_light_the_rain(scene):
    a = lamp(scene, name="A")
    b = lamp(scene, name="B")
    c = lamp(scene, name="C")
    c.hide_render = True
    names = lambda: [lt.name for lt in api.scene_lights(scene)]   # noqa: E731
    assert names() == ["A", "B"]
    api.set_lights_rain(b, False)
    assert names() == ["A"]
    bpy.ops.rain.toggle_lights_rain(light="B")                    # the panel's button
    assert names() == ["A", "B"]
    coll = bpy.data.collections.new("Lamps")
    scene.collection.children.link(coll)
    scene.rain.lights_from = "COLLECTION"
    assert names() == []                                          # none chosen: none count
    scene.rain.lights_collection = coll
    coll.objects.link(a)
    assert names() == ["A"]
    scene.rain.use_lights = False
    assert names() == []
    with pytest.raises(RainError, match="not a light"):
        api.set_lights_rain(bpy.data.objects.new("empty", None), True)


# Blender stores these as given (a negative radius it clamps to 0 itself).
@pytest.mark.parametrize("field,value", [("energy", float("nan")), ("energy", -5.0),
                                         ("energy", float("inf")),
                                         ("shadow_soft_size", float("nan"))])
def test_a_bad_light_is_refused_and_changes_nothing(scene, field, value):
    street(scene)
    ob = lamp(scene)
    setattr(ob.data, field, value)
    with pytest.raises(RainError, match="light 'Lamp'"):
        api.scene_lights(scene)
    before = scene_snapshot(scene)
    with pytest.raises(RainError, match="light 'Lamp'"):
        api.build_streaks(scene)
    assert scene_snapshot(scene) == before


# --- The light part of E_R ----------------------------------------------------------------------

def test_a_lamp_lights_drops_by_inverse_square_colour_and_phase(scene):
    street(scene)
    scene.rain.sky_illuminance = 100.0
    scene.rain.light_threshold = 0.0
    ob = lamp(scene, location=(0.0, 3.0, 3.0), energy=800.0, color=(1.0, 0.6, 0.2),
              shadow_soft_size=0.0)
    rgb = np.array(ob.data.color, np.float64)          # (1, 0.6, 0.2) as float32 holds them
    api.build_streaks(scene)
    d = api.streaks_for_frame(scene, 2)
    P = d["positions"]
    assert len(P) > 200 and d["light_pairs"] == len(P)
    v = np.array([0.0, 3.0, 3.0]) - P
    dist = np.linalg.norm(v, axis=1)
    # Nothing blocks: E = 110 P / (4 pi d^2) per unit of colour (the lights' part is worked
    # in float32 on the drops' offsets from the camera: 1e-6).
    E = LUMINOUS_EFFICACY * 800.0 / (4 * math.pi * dist ** 2)
    np.testing.assert_allclose(d["E_R_lights"], E[:, None] * rgb, rtol=1e-6)
    np.testing.assert_allclose(d["E_R"], d["E_R_sky"] + d["E_R_lights"] @ LUMA, rtol=1e-6)
    # The drop's radiance: p(Theta) E, Theta between the lamp's light and the way to the camera.
    cam = camera_model(scene).position
    view = (cam - P) / np.linalg.norm(cam - P, axis=1, keepdims=True)
    cos_t = np.einsum("ij,ij->i", -v / dist[:, None], view)
    # (float32: the phase's steepest bins turn the angle's rounding into up to 1e-5)
    np.testing.assert_allclose(d["I_lights"], (E * phase(cos_t))[:, None] * rgb, rtol=2e-5)
    r = scene.rain.drop_reflectance
    np.testing.assert_allclose(d["emission"], scene.rain.drop_k * d["E_R_sky"][:, None]
                               + d["I_lights"] / r, rtol=1e-12)
    # The mesh: strength = the largest channel / 110, colour = emission / that channel.
    scene.frame_set(2)
    me = streaks._object(scene).data
    n = len(P)
    e = np.empty(len(me.polygons), np.float32)
    me.attributes[streaks.EMISSION_ATTR].data.foreach_get("value", e)
    c = np.empty(len(me.polygons) * 4, np.float32)
    me.attributes[streaks.COLOR_ATTR].data.foreach_get("color", c)
    m = d["emission"].max(axis=1)
    np.testing.assert_allclose(e[:n], m / LUMINOUS_EFFICACY, rtol=1e-6)
    np.testing.assert_allclose(c.reshape(-1, 4)[:n, :3], d["emission"] / m[:, None], rtol=1e-6)


def test_without_lights_the_streaks_are_white_and_unchanged(scene):
    street(scene)
    api.build_streaks(scene)
    d = api.streaks_for_frame(scene, 2)
    assert d["light_pairs"] == 0 and np.all(d["E_R_lights"] == 0)
    np.testing.assert_array_equal(d["E_R"], d["E_R_sky"])
    k = float(scene.rain.drop_k)              # 0.13 as float32 holds it
    np.testing.assert_array_equal(d["emission"], np.repeat(k * d["E_R"][:, None], 3, 1))
    scene.frame_set(2)
    me = streaks._object(scene).data
    c = np.empty(len(me.polygons) * 4, np.float32)
    me.attributes[streaks.COLOR_ATTR].data.foreach_get("color", c)
    assert np.all(c == 1.0)                 # exactly white: the same pixels as before


def _mesh_arrays(scene) -> dict:
    me = streaks._object(scene).data
    out = {}
    for name, field, width in ((streaks.ALPHA_ATTR, "value", 1),
                               (streaks.EMISSION_ATTR, "value", 1),
                               (streaks.COLOR_ATTR, "color", 4), ("position", "vector", 3)):
        a = np.empty(len(me.attributes[name].data) * width, np.float32)
        me.attributes[name].data.foreach_get(field, a)
        out[name] = a
    return out


def test_the_day_street_without_lights_is_the_streaks_without_the_feature(scene):
    """The demo's street by day (no lights): with Scene Lights on, with it off, and with a lamp
    whose Lights Rain switch is off, the same drops and the same streak mesh bit for bit (the
    emission, alpha, colour and positions the render reads), and the emission the paper's
    k E_R of the sky alone in white: the pixels of before the lights."""
    from rain_addon.demo import street as demo_street
    demo_street.build_street_scene(scene, detail=0.25)
    scene.rain.rain_rate, scene.rain.drop_budget = 50.0, 20_000     # 640 x 360 by default
    api.build_streaks(scene)
    runs = {}
    for case in ("on", "off", "lamp not lighting the rain"):
        if case == "off":
            scene.rain.use_lights = False
        if case.startswith("lamp"):
            scene.rain.use_lights = True
            api.set_lights_rain(lamp(scene, location=(1.0, 4.0, 3.0), energy=2000.0), False)
        d = api.streaks_for_frame(scene, 3)
        scene.frame_set(3)
        runs[case] = (d, _mesh_arrays(scene))
    d0, m0 = runs["on"]
    assert len(d0["ids"]) > 100 and d0["light_pairs"] == 0
    for case, (d, m) in runs.items():
        for k in ("ids", "positions", "E_R", "opacity", "emission", "widths"):
            np.testing.assert_array_equal(d[k], d0[k], err_msg=f"{case}: {k}")
        for k in m0:
            np.testing.assert_array_equal(m[k], m0[k], err_msg=f"{case}: mesh {k}")
    k = float(scene.rain.drop_k)
    np.testing.assert_array_equal(d0["E_R"], d0["E_R_sky"])
    np.testing.assert_array_equal(d0["emission"], np.repeat(k * d0["E_R"][:, None], 3, 1))
    assert np.all(m0[streaks.COLOR_ATTR] == 1.0)


def _segment_blocked(occ, P, target):
    from mathutils import Vector
    out = []
    for p in P:
        d = np.asarray(target) - p
        L = np.linalg.norm(d)
        hit = occ.bvh.ray_cast(Vector(p - occ.origin), Vector(d / L), L - 1e-3)
        out.append(hit[0] is not None)
    return np.array(out)


@pytest.mark.parametrize("exact_edges", [False, True])
def test_a_wall_casts_the_lamps_shadow_on_the_rain(scene, exact_edges):
    street(scene)
    scene.rain.light_threshold = 0.0
    scene.rain.light_exact = exact_edges
    # A wall along the view, right of the camera; the lamp beyond it lights only its side.
    box(scene, "wall", (0.25, -9.0, 0.0), (0.35, 10.0, 5.0))
    lamp(scene, location=(2.0, -2.0, 4.0), energy=800.0, shadow_soft_size=0.0)
    api.build_streaks(scene)
    d = api.streaks_for_frame(scene, 2)
    P = d["positions"]
    occ = Occluder(*scene_triangles(scene))
    shade = _segment_blocked(occ, P, (2.0, -2.0, 4.0))
    assert 50 < shade.sum() < len(P) - 50
    lit = d["E_R_lights"][:, 0] > 0
    if exact_edges:           # every drop by its own ray where a shadow's edge is near
        np.testing.assert_array_equal(lit, ~shade)
    else:                     # the lattice: right wherever a finest cell's corners agree
        h = light_visibility.SPACING_FACTOR * scene.rain.lattice_spacing
        fine = h / 2 ** shadow_refine.REFINE_LEVELS     # the shadow's edge: the wall's plane
        far = np.abs(P[:, 0] - 0.3) > 0.05 + 1.01 * fine
        assert (np.abs(P[:, 0] - 0.3) < 1.5 * h).sum() > 20     # drops in the cut cells
        np.testing.assert_array_equal(lit[far], ~shade[far])
    st = light_visibility.frame_stats(scene)
    assert st["known"] > 0 and st["nodes"] > 0


def test_streak_colour_in_a_cycles_render(scene, tmp_path):
    from .test_streaks import render_layer
    street(scene, res=(160, 90))
    scene.render.motion_blur_shutter = 0.024    # 1/1000 s: streak alpha r D / (v T) ~ 0.1
    scene.rain.sky_illuminance = 1.0        # the lamp's light alone, nearly
    lamp(scene, location=(0.0, 0.0, 2.5), energy=2000.0, color=(1.0, 0.5, 0.1),
         shadow_soft_size=0.0)
    api.build_streaks(scene)
    A = render_layer(scene, tmp_path / "lit.exr", samples=2)
    px = A[A[..., 3] > 0.02]
    assert len(px) > 5
    # Emission over transparency: each pixel is alpha x emission, in the lamp's colour.
    ratio = px[:, :3] / px[:, :1]
    np.testing.assert_allclose(np.median(ratio, axis=0), [1.0, 0.5, 0.1], rtol=0.03)


def test_temperature_colour_matches_cycles(scene, tmp_path):
    # A white diffuse plane lit by a 2700 K light: Cycles' RGB against the physics' blackbody
    # (Planck through Wyman et al.'s fit of the CIE observer, not Blender's own fit): each
    # channel within 1% of the brightest (the blue of a 2700 K light, 0.1 of its red, is then
    # within 5% of itself).
    plane(scene, "probe", (-0.5, -0.5), (0.5, 0.5), 0.0)
    mat = bpy.data.materials.new("white")
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (1, 1, 1, 1)
    bsdf.inputs["Roughness"].default_value = 1.0
    scene.objects["probe"].data.materials.append(mat)
    lamp(scene, location=(0, 0, 2.0), energy=1000.0, use_temperature=True, temperature=2700.0,
         shadow_soft_size=0.0)
    cam = camera(scene, location=(0, 0, 1.0), rotation=(0, 0, 0))
    cam.data.type, cam.data.ortho_scale = "ORTHO", 0.1
    scene.render.engine, scene.cycles.samples, scene.cycles.device = "CYCLES", 16, "CPU"
    scene.render.resolution_x = scene.render.resolution_y = 8
    scene.render.image_settings.file_format, scene.render.image_settings.color_depth = \
        "OPEN_EXR", "32"
    px = render_exr(scene, tmp_path / "t.exr")[..., :3].reshape(-1, 3).mean(axis=0)
    want = blackbody_rgb(2700.0)
    np.testing.assert_allclose(px / px.max(), want / want.max(), atol=0.01)


# --- The final picture: a sodium lamp's rain is orange, the sky's grey -----------------------

SODIUM = (1.0, 0.45, 0.05)


def _composite_difference(engine: str, tmp_path, sodium: bool) -> np.ndarray:
    """(H, W, 3): the final composite (sky world, haze, streaks) less the same render without
    the streaks, for rain lit by the sky alone or under a sodium-coloured lamp in a dim sky.
    The ground is hidden from the camera; the camera sees a black wall 30 m away through the
    haze, grey and without noise, so that the streaks stand out."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    plane(sc, "ground", (-40, -40), (40, 40), 0.0).visible_camera = False
    wall = mesh_object(sc, "wall", [(-20, 24, -20), (20, 24, -20), (20, 24, 20), (-20, 24, 20)],
                       [(0, 1, 2, 3)])
    black = bpy.data.materials.new("black")
    black.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0, 0, 0, 1)
    black.node_tree.nodes["Principled BSDF"].inputs["Specular IOR Level"].default_value = 0.0
    wall.data.materials.append(black)
    camera(sc, location=(0, -6, 1.6), lens=300.0)      # a long lens: streaks many pixels long
    r = sc.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = 96, 54, 100
    r.image_settings.file_format, r.image_settings.color_depth = "OPEN_EXR", "32"
    r.filter_size = sc.cycles.filter_width = 0.01
    sc.rain.rain_rate, sc.rain.drop_budget = 100.0, 20_000
    if sodium:
        sc.rain.sky_illuminance = 10.0
        ob = lamp(sc, location=(0.0, 0.0, 2.5), energy=2000.0, color=SODIUM,
                  shadow_soft_size=0.0)
    r.engine = engine
    sc.cycles.device, sc.cycles.samples, sc.cycles.seed = "CPU", 4, 0
    sc.cycles.use_denoising = False
    sc.eevee.taa_render_samples = 2
    api.setup_sky_world(sc)
    api.build_streaks(sc)
    out = render_exr(sc, tmp_path / f"{engine}_{sodium}.exr")[..., :3]
    streaks._object(sc).hide_render = True
    bg = render_exr(sc, tmp_path / f"{engine}_{sodium}_bg.exr")[..., :3]
    assert np.ptp(bg, axis=2).max() < 1e-6            # the background is grey
    c = np.array(ob.data.color, np.float64) if sodium else np.ones(3)
    return out.astype(np.float64) - bg, c, float(out.max())


@pytest.mark.parametrize("engine", ["CYCLES", "BLENDER_EEVEE"])
def test_a_sodium_lamps_rain_is_orange_and_the_skys_grey_in_the_picture(engine, addon,
                                                                      tmp_path):
    """Each streak pixel of the final picture is out = (1 - a) B + a (k E_sky / 110 + I c),
    B the grey hazed background, a the coverage and c the lamp's colour (streak_slot.py): so
    out - B = grey + (a I) c, and the differences of its channels go as c's, exactly, whatever
    a and B are: (D_g - D_b) / (D_r - D_b) = (c_g - c_b) / (c_r - c_b). Under the sky alone
    they are zero (grey). Tolerance: the float precision of the picture (float32 in Cycles,
    EEVEE's half-float buffers: 2^-11 relative) on the brightest pixel, over the pixel's
    difference, times 4 (four values enter the ratio)."""
    eps = 2e-6 if engine == "CYCLES" else 2.0 ** -11
    D, c, top = _composite_difference(engine, tmp_path, sodium=True)
    span = D[..., 0] - D[..., 2]
    lit = span > 0.2 * span.max()
    assert lit.sum() >= 5 and span.max() > 100 * eps * top
    ratio = (D[..., 1] - D[..., 2])[lit] / span[lit]
    tol = 4 * eps * top / span[lit]
    want = (c[1] - c[2]) / (c[0] - c[2])
    assert np.all(np.abs(ratio - want) <= tol), (ratio, want, tol)
    assert np.all((D[..., 0] > D[..., 1])[lit] & (D[..., 1] > D[..., 2])[lit])   # orange
    # The channels themselves: the lamp's colour, but for the dim sky's grey part (10 lux
    # against the lamp's ~10^4 lux at the drops: under 1e-3 of each ratio).
    np.testing.assert_allclose(np.median(D[lit] / D[lit][:, :1], axis=0), c / c[0], atol=3e-3)
    D, _, top = _composite_difference(engine, tmp_path, sodium=False)
    rain = np.abs(D).max(axis=2) > 0.1 * np.abs(D).max()
    assert rain.sum() >= 5 and np.abs(D).max() > 100 * eps * top
    np.testing.assert_allclose(np.ptp(D, axis=2)[rain], 0.0, atol=4 * eps * top)   # grey


# --- Scene units -------------------------------------------------------------------------------

def _unit_lamps(scene, k: float):
    """Lamps of the street of test_units.street in metres times k scene units: a spot over the
    arcade's roof (which shadows the rain under it), a window on the building, a point light
    with Normalize off and a sun. The lights whose Cycles falloff is in scene units (power over
    an area) get k^2 times the power, so the picture is the metre street's."""
    lamp(scene, "SPOT", (1.0 * k, -4.0 * k, 3.5 * k), name="Spot", energy=900.0 * k * k,
         shadow_soft_size=0.15 * k, spot_size=math.radians(100), spot_blend=0.3)
    w = lamp(scene, "AREA", (1.95 * k, -2.0 * k, 1.5 * k), name="Window", energy=300.0 * k * k,
             shape="RECTANGLE", size=2.0 * k, size_y=1.5 * k, color=(1.0, 0.8, 0.5))
    w.rotation_euler = (0.0, math.pi / 2, 0.0)          # emits along -x, into the street
    lamp(scene, "POINT", (-1.5 * k, -3.0 * k, 2.5 * k), name="Lantern", energy=30.0,
         shadow_soft_size=0.3 * k, normalize=False, color=(1.0, 0.6, 0.3))
    sun = lamp(scene, "SUN", (0.0, 0.0, 20.0 * k), name="Sun", energy=0.05)
    sun.rotation_euler = (0.4, 0.2, 0.0)


def test_a_centimetre_scene_lights_the_rain_as_the_metre_scene(scene):
    """Scale 0.01, the street and its lamps 100 times larger in scene units and the lamps whose
    falloff Cycles computes in scene units 10^4 times brighter (what makes Cycles' picture the
    metre street's): the lights in metres, the same drops lit the same, shadows included.
    Tolerance: float32 coordinates at both scales (test_units: 1e-5)."""
    from .test_units import street as unit_street
    unit_street(scene, 1.0, res=(480, 360))
    B = bpy.data.scenes.new("cm")
    unit_street(B, 100.0, res=(480, 360))
    for sc, k in ((scene, 1.0), (B, 100.0)):
        sc.rain.rain_rate, sc.rain.light_threshold = 50.0, 0.0
        _unit_lamps(sc, k)
    a, b = api.scene_lights(scene), api.scene_lights(B)
    for x, y in zip(a, b):
        np.testing.assert_allclose(y.position, x.position, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(y.axes, x.axes, rtol=1e-6, atol=1e-6)
        assert (y.power, y.radius) == pytest.approx((x.power, x.radius), rel=1e-6), x.name
    api.build_streaks(scene)
    api.build_streaks(B)
    d, e = api.streaks_for_frame(scene, 1), api.streaks_for_frame(B, 1)
    np.testing.assert_array_equal(d["ids"], e["ids"])
    assert d["light_pairs"] == e["light_pairs"] > 2 * len(d["ids"]) > 100
    for key in ("E_R_lights", "I_lights", "emission"):
        np.testing.assert_allclose(e[key], d[key], rtol=1e-5, atol=1e-9, err_msg=key)
    for sc in (scene, B):                             # the drops read the lattice
        assert light_visibility.frame_stats(sc)["known"] > 0


def _probe_scene(scene, k: float):
    """A tiny white diffuse probe facing up at (1, 2, 0.5) m, seen from above by an
    orthographic camera, in metres times k scene units; a point light (radius 0) and a square
    area light (Normalize on) of k^2 times their metre powers; black world, direct light."""
    scene.unit_settings.scale_length = 1.0 / k
    c = np.array([1.0, 2.0, 0.5])
    plane(scene, "probe", tuple((c[:2] - 0.01) * k), tuple((c[:2] + 0.01) * k), c[2] * k)
    scene.objects["probe"].data.materials.append(diffuse_material("white"))
    cam = camera(scene, location=tuple((c + (0.0, 0.0, 0.3)) * k), rotation=(0, 0, 0))
    cam.data.type, cam.data.ortho_scale = "ORTHO", 0.01 * k
    cam.data.clip_start, cam.data.clip_end = 0.01 * k, 10.0 * k
    lamp(scene, "POINT", tuple((c + (0.6, -0.4, 1.5)) * k), name="Point", energy=1000.0 * k * k,
         shadow_soft_size=0.0)
    sq = lamp(scene, "AREA", tuple((c + (-0.3, 0.2, 0.8)) * k), name="Square",
              energy=200.0 * k * k, shape="SQUARE", size=0.5 * k)
    sq.rotation_euler = (0.3, 0.0, 0.0)
    scene.world = None
    scene.render.engine, scene.cycles.device = "CYCLES", "CPU"
    scene.cycles.samples, scene.cycles.seed, scene.cycles.max_bounces = 256, 0, 0
    scene.cycles.light_sampling_threshold = 0.0        # faint lights are not cut
    scene.cycles.use_denoising = scene.cycles.use_adaptive_sampling = False
    scene.render.resolution_x = scene.render.resolution_y = 4
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    return c


def test_cycles_lights_a_probe_as_the_rain_is_lit_at_any_scale(scene, tmp_path):
    """What Cycles renders on a diffuse probe (irradiance = pi x its radiance) is what the
    lights send a drop at the probe's place, in a metre and in a centimetre scene (Cycles'
    falloff is in scene units: the centimetre lamps need 10^4 times the power, and with it give
    the metre street's picture). Tolerance 1%: the area light's sampling noise at 256 samples x
    16 px (the point light alone is exact)."""
    got = {}
    for k in (1.0, 100.0):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        sc = bpy.context.scene
        c = _probe_scene(sc, k)
        cycles = math.pi * render_exr(sc, tmp_path / f"k{k:g}.exr")[..., 0].mean()
        ours = 0.0
        for light in api.scene_lights(sc):                   # in metres
            E, w = lights_model.illuminance(light, c[None])
            ours += E[0] * w[0][2]                            # on the probe's plane (+z)
        got[k] = (cycles, ours)
        assert ours == pytest.approx(cycles, rel=0.01), k
    assert got[100.0][0] == pytest.approx(got[1.0][0], rel=0.01)


# --- Determinism -----------------------------------------------------------------------------

SCRIPT = textwrap.dedent("""
    import os, sys, tempfile
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp())
    sys.path.insert(0, {root!r})
    import bpy, numpy as np
    import rain_addon
    rain_addon.register()
    from rain_addon import api
    bpy.ops.wm.open_mainfile(filepath={blend!r})
    d = api.streaks_for_frame(bpy.context.scene, 5)
    np.savez({npz!r}, **{{k: d[k] for k in ("E_R_lights", "I_lights", "emission", "ids")}})
""")


def test_lit_frame_is_the_same_in_another_process(scene, tmp_path):
    street(scene)
    box(scene, "wall", (0.25, -9.0, 0.0), (0.35, 10.0, 5.0))
    lamp(scene, "SPOT", (1.0, -4.0, 3.5), energy=900.0, shadow_soft_size=0.15,
         spot_size=math.radians(100))
    api.build_streaks(scene)
    blend = str(tmp_path / "lit.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    here = api.streaks_for_frame(scene, 5)
    npz = str(tmp_path / "other.npz")
    subprocess.run([sys.executable, "-c", SCRIPT.format(root=ROOT, blend=blend, npz=npz)],
                   check=True, capture_output=True, cwd=ROOT)
    other = np.load(npz)
    assert len(here["ids"]) > 50 and here["light_pairs"] > 0
    for k in ("E_R_lights", "I_lights", "emission", "ids"):
        np.testing.assert_array_equal(other[k], here[k], err_msg=k)


def test_set_up_bakes_the_lattice_the_frames_read(scene):
    street(scene)
    box(scene, "wall", (0.25, -9.0, 0.0), (0.35, 10.0, 5.0))
    lamp(scene, "SPOT", (1.0, -4.0, 3.5), energy=900.0, shadow_soft_size=0.15,
         spot_size=math.radians(100))
    api.build_streaks(scene)
    baked = light_visibility.frame_stats(scene)["nodes"]
    assert baked > 100
    for f in (2, 3, 4):
        api.streaks_for_frame(scene, f)
    st = light_visibility.frame_stats(scene)
    # The frames found their nodes baked (a drop whose light the nodes' skipping rule left out
    # may still need one), and answered most drops from the lattice without a ray.
    assert st["nodes"] - baked < 0.05 * baked
    assert st["exact"] == 0 and st["known"] > st["interpolated"] > 0


def test_streaks_of_a_file_from_before_colour_get_it(scene):
    street(scene)
    ob = api.build_streaks(scene)
    me, nt = ob.data, ob.data.materials[0].node_tree
    # What a file saved before issue 15 holds: no colour attribute, no colour node.
    me.attributes.remove(me.attributes[streaks.COLOR_ATTR])
    nt.nodes.remove(next(n for n in nt.nodes if getattr(n, "attribute_name", "")
                         == streaks.COLOR_ATTR))
    lamp(scene, location=(0.0, -3.0, 3.0), energy=800.0, color=(1.0, 0.5, 0.2))
    api.build_streaks(scene)
    assert me.attributes.get(streaks.COLOR_ATTR) is not None
    em = next(n for n in nt.nodes if n.bl_idname == "ShaderNodeEmission")
    link = em.inputs["Color"].links[0]
    assert link.from_node.attribute_name == streaks.COLOR_ATTR

"""Scene units and the ground (issue 13 item 4): a centimetre scene is the metre scene, and
the ground is found under the camera.

A scene whose unit scale is s holds x scene units = x s metres: the same street built 1/s
times larger in scene units must give the same light, drops and pixels as the metre street,
and the open sky at the ground the closed form, whatever s. With Ground on Detect, the ground
is where the street is, at any height.
"""

import bpy
import numpy as np
import pytest

from rain_addon import api
from rain_addon.blender import map_preview, map_store, streaks
from rain_addon.physics.sky import open_sky_illuminance
from rain_addon.ui import panels

from .scenes import (box, camera, cie_open_fraction, plane, rain_optical_depth, render_exr)


def open_street_E(rain_rate=4.0, z=0.0, E=10000.0):
    """The default models' open-sky E at height z (m) above the ground, sky measured on dry
    ground: E F(x_R(z)) / F(x_0(0)) (exponential integrals, scenes.py)."""
    return E * cie_open_fraction(rain_optical_depth(rain_rate, z=z)) / cie_open_fraction(
        rain_optical_depth(0.0))


def street(scene, k: float = 1.0, z0: float = 0.0, res=(160, 120), lens=50.0):
    """A street in metres times k scene units (unit scale 1/k), its ground at z0 m: a ground
    plane, a building and an arcade roof, the camera 1.6 m above the ground looking along +y.
    Coordinates are multiples of 0.5 m (exact in float32 at both scales) but the camera's
    height; the settings that are lengths are given in scene units."""
    scene.unit_settings.scale_length = 1.0 / k
    plane(scene, "Ground", (-40 * k, -40 * k), (40 * k, 40 * k), z0 * k)
    box(scene, "Building", (2 * k, -12 * k, z0 * k), (8 * k, 20 * k, (z0 + 12) * k))
    plane(scene, "Arcade", (0.5 * k, -12 * k), (2 * k, 20 * k), (z0 + 3) * k)
    cam = camera(scene, location=(0, -10 * k, (z0 + 1.6) * k), lens=lens)
    cam.data.clip_start, cam.data.clip_end = 0.1 * k, 500 * k
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = *res, 100
    s = scene.rain
    s.lattice_spacing, s.map_padding, s.map_mode = 0.5 * k, 1.0 * k, "UNIFORM"
    s.direction_count = 64
    return cam


def open_ground(scene, k: float = 1.0, z0: float = 0.0):
    """Only a ground plane (200 m square, at z0 m) and the camera 1.6 m above it, in metres
    times k scene units: every point on or over the ground sees the whole sky."""
    scene.unit_settings.scale_length = 1.0 / k
    plane(scene, "Ground", (-100 * k, -100 * k), (100 * k, 100 * k), z0 * k)
    camera(scene, location=(0, -10 * k, (z0 + 1.6) * k))


def test_a_centimetre_scene_is_the_metre_scene(scene):
    """Scale 0.01 and the street 100 times larger in scene units: the same settings in metres,
    the same near region, map, E by direct casts, drops (positions in m), and streak mesh
    (scene units = m / 0.01). Tolerances: float rounding of the float32 vertices and settings
    (1e-6 relative)."""
    street(scene, 1.0, res=(480, 360))
    B = bpy.data.scenes.new("cm")      # another scene than the context's, too
    street(B, 100.0, res=(480, 360))
    scene.rain.rain_rate = B.rain.rain_rate = 50.0
    for f in ("lattice_spacing", "ground_level", "cloud_base_height"):
        a, b = getattr(api.params_from_scene(scene), f), getattr(api.params_from_scene(B), f)
        assert b == pytest.approx(a, rel=1e-6), f
    P = np.array([(0.0, -9.0, 1.0), (1.0, 0.0, 1.0), (-5.0, 5.0, 0.0), (1.2, 3.0, 2.0)])
    np.testing.assert_allclose(api.sky_illuminance(P * 100.0, B), api.sky_illuminance(P, scene),
                               rtol=1e-6)
    m, c = api.bake_ambient_map(scene), api.bake_ambient_map(B)
    for a, b in zip(m.bounds, c.bounds):
        np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-6)
    assert m.shape == c.shape and m.shape[1] > 4       # the near region is metres deep
    np.testing.assert_allclose(c.E, m.E, rtol=1e-6)
    ob = map_preview.build_preview(B)           # markers at the map's points, in scene units
    co = np.empty(len(ob.data.vertices) * 3, np.float32)
    ob.data.vertices.foreach_get("co", co)
    np.testing.assert_allclose(co.reshape(-1, 6, 3).mean(axis=1) * 0.01,
                               map_preview.preview_points(c)[0], rtol=1e-6, atol=1e-6)
    api.build_streaks(scene)
    api.build_streaks(B)
    d, e = api.streaks_for_frame(scene, 1), api.streaks_for_frame(B, 1)
    assert len(d["ids"]) == len(e["ids"]) > 50
    np.testing.assert_array_equal(d["ids"], e["ids"])
    for key in ("positions", "E_R", "widths", "opacity"):
        np.testing.assert_allclose(e[key], d[key], rtol=1e-5, atol=1e-7, err_msg=key)
    qm, qc = mesh_positions(streaks._object(scene)), mesh_positions(streaks._object(B))
    np.testing.assert_allclose(qc * 0.01, qm, rtol=1e-5, atol=1e-5)


def mesh_positions(ob) -> np.ndarray:
    me = ob.data
    pos = np.empty(len(me.vertices) * 3, np.float32)
    me.attributes["position"].data.foreach_get("vector", pos)
    return pos.reshape(-1, 3).astype(np.float64) + np.array(ob.location)


def test_centimetre_and_metre_renders_have_the_same_pixels(scene, tmp_path):
    """The whole set-up (sky world, map, haze from the depth pass, streaks) rendered in Cycles
    at 40x30, 4 samples, at both scales: the same pixels (the path tracer's float32 rays at
    other magnitudes: 1e-3 of the brightest pixel). A 300 mm lens in 100 mm/h rain, so that
    streaks are drawn at this size."""
    out = {}
    for k in (1.0, 100.0):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        sc = bpy.context.scene
        street(sc, k, res=(40, 30), lens=300.0)
        sc.rain.rain_rate = 100.0
        sc.render.engine = "CYCLES"
        sc.cycles.samples, sc.cycles.use_denoising, sc.cycles.seed = 4, False, 0
        sc.render.image_settings.file_format = "OPEN_EXR"
        sc.render.image_settings.color_depth = "32"
        api.setup_rain(sc)
        assert len(api.streaks_for_frame(sc, 1)["ids"]) > 20
        out[k] = render_exr(sc, tmp_path / f"k{k:g}.exr")
    np.testing.assert_allclose(out[100.0], out[1.0], atol=1e-3 * float(out[1.0].max()))


@pytest.mark.parametrize("s", [0.01, 0.3048, 1.0, 1000.0])
def test_open_sky_at_the_ground_is_the_closed_form_at_any_scale(scene, s):
    """Points on the open ground and 2 m above it, at unit scale s: the closed form at 0 and
    2 m above the ground (exact for an open point: no ray is blocked; 1e-5 for the
    quadrature)."""
    k = 1.0 / s
    open_ground(scene, k)
    P = np.array([(-20.0, 0.0, 0.0), (-20.0, 5.0, 2.0)]) * k
    got = api.sky_illuminance(P, scene)
    np.testing.assert_allclose(got, [open_street_E(z=0.0), open_street_E(z=2.0)], rtol=1e-5)


@pytest.mark.parametrize("z0", [250.0, 2500.0])
def test_the_ground_is_detected_under_the_camera(scene, z0):
    """The street at z0 (2,500 m is above the 1,017 m cloud base of 4 mm/h measured from
    z = 0): on Detect, the open street gets the closed form's E at its own ground (4,803 lux at
    10 klx and 4 mm/h), by direct casts and from the baked map, whose bake sets Ground Level;
    the panel says which ground. On Manual at 0 the street is z0 above the ground."""
    open_ground(scene, 1.0, z0)
    scene.rain.direction_count, scene.rain.lattice_spacing = 64, 0.5
    P = np.array([(-20.0, 0.0, z0), (-20.0, 5.0, z0 + 2.0)])
    want = [open_street_E(z=0.0), open_street_E(z=2.0)]
    assert want[0] == pytest.approx(4803.25, abs=0.01)
    np.testing.assert_allclose(api.sky_illuminance(P, scene), want, rtol=1e-5)
    api.bake_ambient_map(scene, bounds=((-21, -1, z0), (-19, 6, z0 + 3)))
    assert scene.rain.ground_level == pytest.approx(z0, abs=1e-4)
    np.testing.assert_allclose(api.ambient_map(scene).sample(P), want, rtol=1e-4)
    st = map_store.cached_status(scene)
    assert st["state"] == "fresh" and st["ground_source"] == "detected"
    p = api.params_from_scene(scene)
    assert panels.open_sky_label(p) == f"Open sky at ground (z = {z0:,.2f} m): 4,803 lux"
    assert panels.ground_lines(scene, p, st) == [
        ("INFO", "Ground detected under the camera by the bake")]
    scene.rain.ground_mode, scene.rain.ground_level = "MANUAL", 0.0
    got = api.sky_illuminance(P[:1], scene)[0]
    assert got == pytest.approx(float(open_sky_illuminance(z0, api.params_from_scene(scene))[0]),
                                rel=1e-9)
    assert got > 1.3 * want[0]      # the street is above much of the rain: brighter
    assert map_store.cached_status(scene)["state"] == "stale"


def test_nothing_under_the_camera_keeps_ground_level(scene):
    """A camera over no geometry: Detect finds nothing, the bake keeps Ground Level as set and
    the panel says so."""
    box(scene, "Block", (5, 5, 40), (6, 6, 41))
    camera(scene, location=(0, -10, 30))
    scene.rain.ground_level, scene.rain.direction_count = 25.0, 16
    api.bake_ambient_map(scene, bounds=((-1, -1, 30), (1, 1, 32)), spacing=1.0)
    assert scene.rain.ground_level == 25.0
    st = map_store.cached_status(scene)
    assert st["ground_source"] == "set" and st["ground_level"] == 25.0
    lines = panels.ground_lines(scene, api.params_from_scene(scene), st)
    assert ("ERROR", "Nothing under the camera at the bake: Ground Level as set") in lines


def test_length_defaults_are_metres_at_any_scale(scene):
    """An untouched length setting is the table's default in metres at any unit scale (50 cm of
    lattice, not 0.5 cm); a typed value is in scene units and clamps to the limits in metres."""
    scene.unit_settings.scale_length = 0.01
    p = api.params_from_scene(scene)
    assert (p.lattice_spacing, p.cloud_base_height) == pytest.approx((0.5, 1000.0), rel=1e-6)
    s = scene.rain
    assert (s.lattice_spacing, s.map_padding) == pytest.approx((50.0, 100.0), rel=1e-6)
    assert tuple(s.map_bounds_max) == pytest.approx((1000.0, 1000.0, 1000.0), rel=1e-6)
    s.lattice_spacing, s.cloud_base_height = 25.0, 1e9
    p = api.params_from_scene(scene)
    assert p.lattice_spacing == pytest.approx(0.25, rel=1e-6)
    assert p.cloud_base_height == pytest.approx(20000.0, rel=1e-6)   # the 20 km limit

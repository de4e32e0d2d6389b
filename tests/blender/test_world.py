"""The CIE overcast world: values, updates, keeping and restoring the user's world, and Cycles
renders that measure the light it gives against open_sky_illuminance(ground_level) / (110 pi),
the map's open-sky E: the world is attenuated by the rain layer exactly as the map's sky is."""

import bpy
import numpy as np
import pytest

from rain_addon import api
from rain_addon.blender import keys
from rain_addon.blender import world as wo
from rain_addon.physics import photometry as ph
from rain_addon.physics import sky
from rain_addon.physics.errors import RainError

from .scenes import cie_open_fraction, diffuse_material, rain_optical_depth, render_exr


def _nodes(scene):
    nt = scene.world.node_tree
    return (nt.nodes[wo.HORIZON_NODE].outputs[0].default_value,
            nt.nodes[wo.GROUND_NODE].outputs[0].default_value)


def _depth(scene):
    return scene.world.node_tree.nodes[wo.DEPTH_NODE].outputs[0].default_value


def _expected(scene):
    """(L_h, sigma H, L_ground) from the closed forms, for the scene's settings."""
    p = api.params_from_scene(scene)
    E = p.sky_illuminance
    if p.method == "CONVENTIONAL":
        return 3 * E / (7 * np.pi) / 110, 0.0, p.ground_albedo * E / np.pi / 110
    E_open = sky.open_sky_illuminance(p.ground_level, p)[0]
    Ec = sky.cloud_base_illuminance(p)  # the boundary sky the rain layer dims
    return (3 * Ec / (7 * np.pi) / 110, sky.extinction_per_m(p) * sky.cloud_base_height(p),
            p.ground_albedo * E_open / np.pi / 110)


def _check(scene):
    L_h, depth, L_g = _expected(scene)
    assert _nodes(scene)[0] == pytest.approx(L_h, rel=1e-6)
    assert _depth(scene) == pytest.approx(depth, rel=1e-6, abs=1e-12)
    assert _nodes(scene)[1] == pytest.approx(L_g, rel=1e-6)


def test_values_and_scale(scene):
    scene.rain.sky_illuminance = 7000.0
    scene.rain.ground_albedo = 0.3
    w = api.setup_sky_world(scene)
    assert w.name == wo.WORLD_NAME and scene.world == w
    L_h, L_g = _nodes(scene)
    # E_soc is the dry ground's light: the boundary sky is E_soc / F(x_dry), F the CIE sky's
    # share through optical depth x (exponential integrals, scenes.py), x_dry = 0.26/km * 2 km.
    # rel 1e-6: the settings are float32 (0.26 -> 0.2599999905); the quadratures agree to 1e-13
    dry = cie_open_fraction(rain_optical_depth(0.0))
    Ec = sky.cloud_base_illuminance(api.params_from_scene(scene))
    assert Ec == pytest.approx(7000 / dry, rel=1e-6)
    assert L_h == pytest.approx(3 * Ec / (7 * np.pi) / 110, rel=1e-6)
    # 4 mm/h (default): sigma = (0.26 + 0.312 * 4^0.67) / 1000 per m, H = 1500 * 4^-0.28 m
    sigma = (0.26 + 0.312 * 4 ** 0.67) / 1000
    assert _depth(scene) == pytest.approx(sigma * 1500 * 4 ** -0.28, rel=1e-6)  # float32
    # the ground is lit by the attenuated open sky: F(x_4) / F(x_dry) of E_soc at 4 mm/h
    # (0.2211 / 0.4602); rel 1e-6 as above, the node value being float32 too
    wet = cie_open_fraction(rain_optical_depth(4.0))
    assert L_g == pytest.approx(0.3 * wet / dry * 7000 / np.pi / 110, rel=1e-6)
    assert scene.view_settings.exposure == ph.EXPOSURE_EV


def test_settings_update_without_rebuild(scene):
    api.setup_sky_world(scene)
    nt = scene.world.node_tree
    ptrs = sorted(n.as_pointer() for n in nt.nodes)
    scene.rain.sky_illuminance = 2000.0
    scene.rain.ground_albedo = 0.1
    _check(scene)
    # every setting of the rain layer reaches the world's light
    steps = [("rain_rate", 50.0), ("aerosol_extinction", 1.5), ("extinction_model", "LINEAR"),
             ("cloud_base_model", "FIXED"), ("cloud_base_height", 400.0),
             ("rain_rate", 0.0)]
    last = (_depth(scene), _nodes(scene)[1])
    for name, value in steps:
        setattr(scene.rain, name, value)
        _check(scene)
        now = (_depth(scene), _nodes(scene)[1])
        assert now != last, name
        last = now
    scene.rain.aerosol_extinction = 0.0
    assert _depth(scene) == 0.0  # no extinction: tau = 1 exactly
    assert _nodes(scene)[1] == pytest.approx(0.1 * 2000 / np.pi / 110, rel=1e-6)
    scene.rain.rain_rate = 20.0
    assert _depth(scene) > 0.0
    scene.rain.method = "CONVENTIONAL"  # the paper's earlier method: the unattenuated sky
    assert _depth(scene) == 0.0
    assert _nodes(scene)[1] == pytest.approx(0.1 * 2000 / np.pi / 110, rel=1e-6)
    assert sorted(n.as_pointer() for n in nt.nodes) == ptrs
    # the exposure stays fixed: a darker sky renders darker
    assert scene.view_settings.exposure == ph.EXPOSURE_EV


def test_old_world_without_the_rain_node_is_rebuilt(scene):
    w = api.setup_sky_world(scene)
    w.node_tree.nodes.remove(w.node_tree.nodes[wo.DEPTH_NODE])
    del w[keys.SKY_VERSION]
    scene.rain.rain_rate = 10.0
    assert w[keys.SKY_VERSION] == wo.WORLD_VERSION
    _check(scene)


def test_user_world_kept_and_restored(scene):
    user = bpy.data.worlds.new("Mine")
    scene.world = user
    scene.view_settings.exposure = 1.25
    api.setup_sky_world(scene)
    api.setup_sky_world(scene)  # twice: one world, the original kept
    assert scene.rain.previous_world == user
    assert [w.name for w in bpy.data.worlds if w.name.startswith(wo.WORLD_NAME)] == \
        [wo.WORLD_NAME]
    api.restore_world(scene)
    assert scene.world == user
    assert scene.view_settings.exposure == 1.25
    assert scene.rain.previous_world is None
    assert wo.WORLD_NAME not in bpy.data.worlds
    api.restore_world(scene)  # nothing to restore: unchanged
    assert scene.world == user


def test_no_user_world_restores_none(scene):
    assert scene.world is None
    api.setup_sky_world(scene)
    api.restore_world(scene)
    assert scene.world is None and scene.view_settings.exposure == 0.0


def test_bad_values_raise():
    with pytest.raises(RainError):
        wo.sky_radiances(float("nan"), 0.2)
    with pytest.raises(RainError):
        wo.sky_radiances(1000.0, 1.5)


def test_bad_settings_change_nothing(scene):
    scene.rain.ground_albedo = 0.2
    scene.rain.drop_min_diameter = scene.rain.drop_max_diameter  # invalid RainParams
    with pytest.raises(RainError):
        api.setup_sky_world(scene)
    assert scene.world is None and scene.view_settings.exposure == 0.0


def test_operators(scene):
    assert bpy.ops.rain.setup_sky_world() == {"FINISHED"}
    assert scene.world.name == wo.WORLD_NAME
    assert bpy.ops.rain.restore_world() == {"FINISHED"}
    assert scene.world is None


def _cycles(scene, w, h, samples):
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    scene.cycles.seed = 0
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = w, h, 100
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    return cam


_render = render_exr


def _white_plane(scene):
    bpy.ops.mesh.primitive_plane_add(size=200.0)
    plane = bpy.context.object
    plane.data.materials.append(diffuse_material("White"))
    return plane


def test_white_plane_radiance_is_open_sky_E_over_110_pi(scene, tmp_path):
    """Cycles under the sky world lights an upward white Lambertian plane at ground level with
    open_sky_illuminance(ground_level) / (110 pi): the map's lux and Blender's light are the same
    light, with and without rain. The EXR is linear: the fixed exposure (-5 EV, set by
    setup_sky_world) does not touch it."""
    E = 7500.0
    scene.rain.sky_illuminance = E
    scene.rain.rain_rate = 0.0
    scene.rain.aerosol_extinction = 0.0
    scene.rain.ground_level = 0.0
    cam = _cycles(scene, 16, 16, 512)
    cam.location = (0.0, 0.0, 3.0)  # looking straight down
    _white_plane(scene)
    api.setup_sky_world(scene)
    assert scene.view_settings.exposure == ph.EXPOSURE_EV
    px = _render(scene, tmp_path / "plane.exr")
    expected = E / 110 / np.pi  # no extinction: the whole sky, E / (110 pi)
    assert px[..., :3].mean() == pytest.approx(expected, rel=0.02)
    assert px[..., :3].mean() == pytest.approx(float(ph.lambertian_radiance(E)), rel=0.02)
    # 50 mm/h: the rain layer leaves F(x_50) / F(x_dry) (0.0488 / 0.4602) of the dry day's E
    # on the ground (exponential integrals, scenes.py; rel 1e-6 for the float32 settings), and
    # the world gives that light
    scene.rain.rain_rate = 50.0
    scene.rain.aerosol_extinction = 0.26
    E_open = float(sky.open_sky_illuminance(0.0, api.params_from_scene(scene))[0])
    assert E_open / E == pytest.approx(cie_open_fraction(rain_optical_depth(50.0))
                                       / cie_open_fraction(rain_optical_depth(0.0)), rel=1e-6)
    px2 = _render(scene, tmp_path / "plane2.exr")
    assert np.isfinite(px2).all()
    assert px2[..., :3].mean() == pytest.approx(E_open / 110 / np.pi, rel=0.02)
    # the conventional method has no rain model: the whole sky again
    scene.rain.method = "CONVENTIONAL"
    px3 = _render(scene, tmp_path / "plane3.exr")
    assert px3[..., :3].mean() == pytest.approx(expected, rel=0.02)


def test_sky_direction_zenith_horizon_and_ground(scene, tmp_path):
    """Generated coordinates in a world shader are the view direction (away from the camera):
    straight up shows the zenith 3 L_h, a level view the ground below and the sky above."""
    E = 10000.0
    scene.rain.sky_illuminance = E
    scene.rain.ground_albedo = 0.2
    scene.rain.rain_rate = 20.0
    cam = _cycles(scene, 9, 9, 1)
    api.setup_sky_world(scene)
    p = api.params_from_scene(scene)
    L_h = 3 * sky.cloud_base_illuminance(p) / (7 * np.pi) / 110
    E_open = sky.open_sky_illuminance(0.0, p)[0]
    cam.rotation_euler = (np.pi, 0.0, 0.0)  # looking up
    cam.data.angle = np.radians(1.0)
    px = _render(scene, tmp_path / "up.exr")
    tau_z = np.exp(-sky.extinction_per_m(p) * sky.cloud_base_height(p))  # 0.19 at 20 mm/h
    np.testing.assert_allclose(px[4, 4, :3], 3 * L_h * tau_z, rtol=1e-4)
    cam.rotation_euler = (np.pi / 2, 0.0, 0.0)  # level, 90 degree view, rays through centres
    cam.data.angle = np.radians(90.0)
    scene.cycles.filter_width = 0.01
    px = _render(scene, tmp_path / "level.exr")
    col = px[:, 4, 0].astype(np.float64)  # bottom row first
    t = (np.arange(9) + 0.5 - 4.5) / 4.5  # tan of the elevation at each row's centre
    sin_g = t / np.hypot(1.0, t)
    tau = np.exp(-sky.extinction_per_m(p) * sky.cloud_base_height(p) / np.maximum(sin_g, 1e-6))
    np.testing.assert_allclose(tau, sky.sky_transmittance(sin_g, p))
    expected = np.where(sin_g > 0, L_h * (1 + 2 * sin_g) * tau, 0.2 * E_open / np.pi / 110)
    rows = np.arange(9) != 4  # the centre row looks exactly at the horizon: either side
    np.testing.assert_allclose(col[rows], expected[rows], rtol=1e-4)
    assert np.isfinite(col).all()

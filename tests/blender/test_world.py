"""The CIE overcast world: values, updates, keeping and restoring the user's world, and a Cycles
render that measures the light it gives against E / (110 pi)."""

import bpy
import numpy as np
import pytest

from rain_addon import api
from rain_addon.blender import world as wo
from rain_addon.physics import photometry as ph
from rain_addon.physics.errors import RainError


def _nodes(scene):
    nt = scene.world.node_tree
    return (nt.nodes[wo.HORIZON_NODE].outputs[0].default_value,
            nt.nodes[wo.GROUND_NODE].outputs[0].default_value)


def test_values_and_scale(scene):
    scene.rain.sky_illuminance = 7000.0
    scene.rain.ground_albedo = 0.3
    w = api.setup_sky_world(scene)
    assert w.name == wo.WORLD_NAME and scene.world == w
    L_h, L_g = _nodes(scene)
    assert L_h == pytest.approx(3 * 7000 / (7 * np.pi) / 110, rel=1e-6)
    assert L_g == pytest.approx(0.3 * 7000 / np.pi / 110, rel=1e-6)
    assert scene.view_settings.exposure == ph.EXPOSURE_EV


def test_settings_update_without_rebuild(scene):
    api.setup_sky_world(scene)
    nt = scene.world.node_tree
    ptrs = sorted(n.as_pointer() for n in nt.nodes)
    scene.rain.sky_illuminance = 2000.0
    scene.rain.ground_albedo = 0.1
    L_h, L_g = _nodes(scene)
    assert L_h == pytest.approx(3 * 2000 / (7 * np.pi) / 110, rel=1e-6)
    assert L_g == pytest.approx(0.1 * 2000 / np.pi / 110, rel=1e-6)
    assert sorted(n.as_pointer() for n in nt.nodes) == ptrs
    # the exposure stays fixed: a darker sky renders darker
    assert scene.view_settings.exposure == ph.EXPOSURE_EV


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


def _render(scene, path):
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    im = bpy.data.images.load(str(path))
    w, h = im.size
    a = np.empty(w * h * 4, np.float32)
    im.pixels.foreach_get(a)
    bpy.data.images.remove(im)
    return a.reshape(h, w, 4)


def test_white_plane_radiance_is_E_over_110_pi(scene, tmp_path):
    """Cycles under the sky world lights an upward white Lambertian plane with E / 110: the map's
    lux and Blender's light are the same light. The EXR is linear: the fixed exposure (-5 EV,
    set by setup_sky_world) does not touch it."""
    E = 7500.0
    scene.rain.sky_illuminance = E
    cam = _cycles(scene, 24, 24, 256)
    cam.location = (0.0, 0.0, 3.0)  # looking straight down
    bpy.ops.mesh.primitive_plane_add(size=200.0)
    plane = bpy.context.object
    m = bpy.data.materials.new("White")
    nt = m.node_tree
    nt.nodes.clear()
    d = nt.nodes.new("ShaderNodeBsdfDiffuse")
    d.inputs["Color"].default_value = (1, 1, 1, 1)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(d.outputs[0], out.inputs[0])
    plane.data.materials.append(m)
    api.setup_sky_world(scene)
    assert scene.view_settings.exposure == ph.EXPOSURE_EV
    px = _render(scene, tmp_path / "plane.exr")
    expected = E / 110 / np.pi
    assert px[..., :3].mean() == pytest.approx(expected, rel=0.02)
    assert px[..., :3].mean() == pytest.approx(float(ph.lambertian_radiance(E)), rel=0.02)
    # Half the sky: exposure does not matter, the light does (heavier rain = darker)
    scene.rain.sky_illuminance = E / 2
    px2 = _render(scene, tmp_path / "plane2.exr")
    assert px2[..., :3].mean() == pytest.approx(expected / 2, rel=0.02)


def test_sky_direction_zenith_horizon_and_ground(scene, tmp_path):
    """Generated coordinates in a world shader are the view direction (away from the camera):
    straight up shows the zenith 3 L_h, a level view the ground below and the sky above."""
    E = 10000.0
    scene.rain.sky_illuminance = E
    scene.rain.ground_albedo = 0.2
    cam = _cycles(scene, 9, 9, 1)
    api.setup_sky_world(scene)
    L_h = 3 * E / (7 * np.pi) / 110
    cam.rotation_euler = (np.pi, 0.0, 0.0)  # looking up
    cam.data.angle = np.radians(1.0)
    px = _render(scene, tmp_path / "up.exr")
    np.testing.assert_allclose(px[4, 4, :3], 3 * L_h, rtol=1e-4)
    cam.rotation_euler = (np.pi / 2, 0.0, 0.0)  # level, 90 degree view, rays through centres
    cam.data.angle = np.radians(90.0)
    scene.cycles.filter_width = 0.01
    px = _render(scene, tmp_path / "level.exr")
    col = px[:, 4, 0].astype(np.float64)  # bottom row first
    t = (np.arange(9) + 0.5 - 4.5) / 4.5  # tan of the elevation at each row's centre
    sin_g = t / np.hypot(1.0, t)
    expected = np.where(sin_g > 0, L_h * (1 + 2 * sin_g), 0.2 * E / np.pi / 110)
    rows = np.arange(9) != 4  # the centre row looks exactly at the horizon: either side
    np.testing.assert_allclose(col[rows], expected[rows], rtol=1e-4)

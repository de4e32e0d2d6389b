"""The CIE overcast sky as the add-on's own World, in the add-on's one photometric scale.

World "Ambient Rain Sky": for a view direction D (unit, world space) with sin(gamma) = D.z,

    L = L_z (1 + 2 sin gamma) / 3 = L_h (1 + 2 D.z)     above the horizon (D.z > 0),
    L = albedo E / pi                                   below it (a Lambertian ground of
                                                        Scene.rain.ground_albedo under the
                                                        open sky: a constant, documented ground),

with L_z = 9 E / (7 pi), L_h = L_z / 3 = 3 E / (7 pi), E = Scene.rain.sky_illuminance, the
unattenuated sky (the sky itself; rain attenuation acts on the light reaching the ground, in the
map), all divided by photometry.LUMINOUS_EFFICACY = 110 lm/W. The direction is the Texture
Coordinate node's Generated output, which in a world shader is the view ray's direction pointing
away from the camera into the sky (Geometry > Incoming points the other way; the sign is checked
by tests/blender/test_world.py). A horizontal white Lambertian plane under this sky has radiance
E / (110 pi), which the same test measures in a Cycles render.

The two radiances are Value nodes updated by settings.UPDATE_HOOKS (no rebuild). The scene's
view exposure is set to the fixed photometry.EXPOSURE_EV; the user's world and exposure are kept
(Scene.rain.previous_world, a scene custom property) and restore_world puts them back.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..physics import photometry
from ..physics.errors import RainError

WORLD_NAME = "Ambient Rain Sky"
OWNED_KEY = "ambient_rain_sky"
PREV_EXPOSURE_KEY = "ambient_rain_prev_exposure"
HORIZON_NODE = "Sky Horizon Radiance"
GROUND_NODE = "Ground Radiance"


def sky_radiances(E: float, albedo: float) -> tuple[float, float]:
    """(L_h, L_ground) in Blender radiance: 3 E / (7 pi 110) and albedo E / (pi 110)."""
    if not (np.isfinite(E) and E >= 0.0):
        raise RainError(f"sky illuminance must be a finite number >= 0 lux, got {E}")
    if not (np.isfinite(albedo) and 0.0 <= albedo <= 1.0):
        raise RainError(f"ground albedo must be within 0..1, got {albedo}")
    L_h = float(photometry.radiance(3.0 * E / (7.0 * np.pi)))
    return L_h, float(photometry.lambertian_radiance(E, albedo))


def _is_own(world) -> bool:
    return world is not None and bool(world.get(OWNED_KEY))


def _build(world) -> None:
    nt = world.node_tree
    nt.nodes.clear()
    N, L = nt.nodes, nt.links
    tc = N.new("ShaderNodeTexCoord")
    sep = N.new("ShaderNodeSeparateXYZ")
    L.new(tc.outputs["Generated"], sep.inputs[0])
    z = sep.outputs["Z"]

    def math(op, a, b, c=None):
        n = N.new("ShaderNodeMath")
        n.operation = op
        for i, v in enumerate((a, b, c)):
            if v is None:
                continue
            if isinstance(v, (int, float)):
                n.inputs[i].default_value = float(v)
            else:
                L.new(v, n.inputs[i])
        return n.outputs[0]

    hv = N.new("ShaderNodeValue")
    hv.name = hv.label = HORIZON_NODE
    gv = N.new("ShaderNodeValue")
    gv.name = gv.label = GROUND_NODE
    sky = math("MULTIPLY", math("MULTIPLY_ADD", z, 2.0, 1.0), hv.outputs[0])
    above = math("GREATER_THAN", z, 0.0)
    # ground + above * (sky - ground): exact sky above, exact ground below
    L_out = math("MULTIPLY_ADD", above, math("SUBTRACT", sky, gv.outputs[0]), gv.outputs[0])
    bg = N.new("ShaderNodeBackground")
    bg.inputs["Strength"].default_value = 1.0
    L.new(L_out, bg.inputs["Color"])
    out = N.new("ShaderNodeOutputWorld")
    L.new(bg.outputs["Background"], out.inputs["Surface"])
    for i, n in enumerate((tc, sep, hv, gv, bg, out)):
        n.location = (-800 + 200 * i, 0)


def update_world(scene) -> bool:
    """Set the sky's radiances from the scene's settings; False when the world is not ours."""
    world = scene.world
    if not _is_own(world):
        return False
    L_h, L_g = sky_radiances(scene.rain.sky_illuminance, scene.rain.ground_albedo)
    world.node_tree.nodes[HORIZON_NODE].outputs[0].default_value = L_h
    world.node_tree.nodes[GROUND_NODE].outputs[0].default_value = L_g
    return True


def sky_world() -> bpy.types.World:
    world = bpy.data.worlds.get(WORLD_NAME)
    if world is None or not _is_own(world):
        world = bpy.data.worlds.new(WORLD_NAME)
        world[OWNED_KEY] = True
        _build(world)
    return world


def setup_sky_world(scene):
    """Make the add-on's CIE overcast world the scene's world (idempotent) and set the fixed
    exposure; the user's world and exposure are kept for restore_world. Returns the world."""
    sky_radiances(scene.rain.sky_illuminance, scene.rain.ground_albedo)  # validate first
    if not _is_own(scene.world):
        world = sky_world()
        scene.rain.previous_world = scene.world
        scene[PREV_EXPOSURE_KEY] = float(scene.view_settings.exposure)
        scene.world = world
    scene.view_settings.exposure = photometry.EXPOSURE_EV
    update_world(scene)
    return scene.world


def restore_world(scene) -> None:
    """Put back the user's world and exposure; delete the sky world when nothing uses it."""
    if not _is_own(scene.world):
        return
    own = scene.world
    scene.world = scene.rain.previous_world
    scene.rain.previous_world = None
    if PREV_EXPOSURE_KEY in scene:
        scene.view_settings.exposure = float(scene[PREV_EXPOSURE_KEY])
        del scene[PREV_EXPOSURE_KEY]
    if own.users == 0:
        bpy.data.worlds.remove(own)


def _hook(scene) -> None:
    try:
        update_world(scene)
    except RainError as e:
        print(f"Ambient Rain: sky not updated: {e}")


def _drop_hook(lst) -> None:
    key = (__name__.rsplit(".", 1)[-1], _hook.__qualname__)
    lst[:] = [h for h in lst if (getattr(h, "__module__", "").rsplit(".", 1)[-1],
                                 getattr(h, "__qualname__", "")) != key]


def register() -> None:
    from . import settings
    _drop_hook(settings.UPDATE_HOOKS)
    settings.UPDATE_HOOKS.append(_hook)


def unregister() -> None:
    from . import settings
    _drop_hook(settings.UPDATE_HOOKS)

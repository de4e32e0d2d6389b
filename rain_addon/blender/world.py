"""The CIE overcast sky as the add-on's own World, in the add-on's one photometric scale: the
same light as the ambient-light map.

World "Ambient Rain Sky": for a view direction D (unit, world space) with sin(gamma) = D.z,

    L = L_h (1 + 2 D.z) tau(D)      above the horizon (D.z > 0),
    L = albedo E_open / pi          below it (a Lambertian ground of Scene.rain.ground_albedo
                                    lit by the open sky at ground level: a constant ground),

with L_h = L_z / 3 = 3 E / (7 pi), E = Scene.rain.sky_illuminance, all divided by
photometry.LUMINOUS_EFFICACY = 110 lm/W, and for the 'PHYSICAL' method

    tau(D) = exp(-sigma H / max(D.z, 1e-6)),   E_open = sky.open_sky_illuminance(ground_level),

the rain layer's transmittance from the cloud base down to the ground (physics/sky.py
sky_transmittance: the same tau as the map, sigma = sky.extinction_per_m, H = cloud_base_height,
evaluated at z = ground_level; grazing directions give exactly 0, never NaN or inf). So the world
lights a horizontal white plane at ground level with E_open / (110 pi) -- 0.46 E with no rain and
the default aerosol, 0.22 E at 4 mm/h, 0.05 E at 50 mm/h -- exactly the open-sky value the map,
the haze's airlight (k_s E_hv) and the streaks (k E_R) use: heavier rain renders darker, and the
haze and streaks sit on a background lit by the same light. The 'CONVENTIONAL' method (the
paper's earlier rendering, no rain model) keeps the unattenuated sky: tau = 1, E_open = E.
tests/blender/test_world.py measures both in a Cycles render.

The direction is the Texture Coordinate node's Generated output, which in a world shader is the
view ray's direction pointing away from the camera into the sky (Geometry > Incoming points the
other way; the sign is checked by tests/blender/test_world.py).

Camera rays see the sky as the hazed render shows it: the compositor's haze counts the world
as infinitely far, so every background pixel comes out as the airlight A (compositor.py; f = 1
there), and the world gives camera rays (Light Path: Is Camera Ray) A instead of the attenuated
sky while the haze is on. Other rays (the light on the scene, the map) see the sky above, and the
final picture is unchanged; the viewport, which has no compositor's haze, then shows the sky the
render shows instead of a near-black horizon. Two Value nodes hold A and the switch (haze on:
sigma > 0), driven by the haze node's inputs (link_camera_sky, with the haze; simple-expression
drivers, no Python needed), so an animated camera's per-frame airlight follows too.

The three values (horizon radiance L_h/110, optical depth sigma H, ground radiance) are Value
nodes updated by settings.HOOKS['world'] (sky illuminance, albedo, rain rate, aerosol, extinction
model, cloud base, ground level, method) without a rebuild. The scene's view exposure is set to
the fixed photometry.EXPOSURE_EV; the user's world and exposure are kept
(Scene.rain.previous_world, scene custom properties) and restore_world puts them back, keeping
what the user changed since (another world, another exposure).
"""

from __future__ import annotations

import bpy
import numpy as np

from ..physics import photometry, sky
from ..log import LOG
from ..physics.errors import RainError
from . import keys, settings
from .nodes import math_node, role_node
from .settings import params_from_scene

WORLD_NAME = "Ambient Rain Sky"
HORIZON_NODE = "Sky Horizon Radiance"
GROUND_NODE = "Ground Radiance"
DEPTH_NODE = "Sky Optical Depth"
CAMERA_SKY_NODE = "Camera Sky Airlight"
CAMERA_HAZE_NODE = "Camera Sky Hazed"
#: Bumped when the world's nodes change, so a world from an older file is rebuilt.
WORLD_VERSION = 3


def sky_radiances(E: float, albedo: float) -> tuple[float, float]:
    """(L_h, L_ground) in Blender radiance: 3 E / (7 pi 110) and albedo E / (pi 110)."""
    if not (np.isfinite(E) and E >= 0.0):
        raise RainError(f"sky illuminance must be a finite number >= 0 lux, got {E}")
    if not (np.isfinite(albedo) and 0.0 <= albedo <= 1.0):
        raise RainError(f"ground albedo must be within 0..1, got {albedo}")
    L_h = float(photometry.radiance(3.0 * E / (7.0 * np.pi)))
    return L_h, float(photometry.lambertian_radiance(E, albedo))


def sky_values(p) -> tuple[float, float, float]:
    """(L_h, sigma H, L_ground) of the world for RainParams p, Blender radiance and optical depth.

    'PHYSICAL': L_h = 3 E / (7 pi 110), sigma H = extinction_per_m * cloud_base_height (the sky
    shows L_h (1 + 2 z) exp(-sigma H / max(z, 1e-6))), L_ground = albedo E_open / (pi 110) with
    E_open = open_sky_illuminance(ground_level) and L_h from the boundary sky E_cloud
    (sky.cloud_base_illuminance). 'CONVENTIONAL': sigma H = 0, E_open = E.
    """
    if p.method == "CONVENTIONAL":
        L_h, L_g = sky_radiances(p.sky_illuminance, p.ground_albedo)
        return L_h, 0.0, L_g
    # The boundary sky (E_cloud, see sky.cloud_base_illuminance) seen through the rain layer.
    L_h, _ = sky_radiances(sky.cloud_base_illuminance(p), p.ground_albedo)
    depth = float(sky.extinction_per_m(p) * sky.cloud_base_height(p))
    E_open = float(sky.open_sky_illuminance(p.ground_level, p)[0])
    return L_h, depth, float(photometry.lambertian_radiance(E_open, p.ground_albedo))


def _is_own(world) -> bool:
    return world is not None and bool(world.get(keys.SKY_WORLD))


def _build(world) -> None:
    nt = world.node_tree
    nt.nodes.clear()
    N, L = nt.nodes, nt.links
    tc = N.new("ShaderNodeTexCoord")
    sep = N.new("ShaderNodeSeparateXYZ")
    L.new(tc.outputs["Generated"], sep.inputs[0])
    z = sep.outputs["Z"]

    def math(op, a, b, c=None):
        return math_node(nt, op, a, b, c)

    hv = N.new("ShaderNodeValue")
    hv.name = hv.label = HORIZON_NODE
    gv = N.new("ShaderNodeValue")
    gv.name = gv.label = GROUND_NODE
    dv = N.new("ShaderNodeValue")
    dv.name = dv.label = DEPTH_NODE
    # tau = exp(-sigma H / max(z, 1e-6)): 0 at grazing (exp of -huge), 1 for sigma H = 0
    tau = math("EXPONENT", math("DIVIDE", math("MULTIPLY", dv.outputs[0], -1.0),
                                math("MAXIMUM", z, sky.GRAZING_Z)), None)
    sky_L = math("MULTIPLY", math("MULTIPLY", math("MULTIPLY_ADD", z, 2.0, 1.0), hv.outputs[0]),
                 tau)
    above = math("GREATER_THAN", z, 0.0)
    # ground + above * (sky - ground): exact sky above, exact ground below
    L_out = math("MULTIPLY_ADD", above, math("SUBTRACT", sky_L, gv.outputs[0]), gv.outputs[0])
    bg = N.new("ShaderNodeBackground")
    bg.inputs["Strength"].default_value = 1.0
    L.new(L_out, bg.inputs["Color"])
    # Camera rays with the haze on: the airlight (what the compositor makes of the background).
    # A Mix Shader, so Cycles skips the sky for those rays and the airlight for all others, and
    # folds the mix away while the switch is a constant 0 (no haze).
    cv = N.new("ShaderNodeValue")
    cv.name = cv.label = CAMERA_SKY_NODE
    ch = N.new("ShaderNodeValue")
    ch.name = ch.label = CAMERA_HAZE_NODE
    ch.outputs[0].default_value = 0.0
    lp = N.new("ShaderNodeLightPath")
    air = N.new("ShaderNodeBackground")
    air.inputs["Strength"].default_value = 1.0
    L.new(cv.outputs[0], air.inputs["Color"])
    mix = N.new("ShaderNodeMixShader")
    L.new(math("MULTIPLY", lp.outputs["Is Camera Ray"], ch.outputs[0]), mix.inputs["Fac"])
    L.new(bg.outputs["Background"], mix.inputs[1])
    L.new(air.outputs["Background"], mix.inputs[2])
    out = N.new("ShaderNodeOutputWorld")
    L.new(mix.outputs["Shader"], out.inputs["Surface"])
    for i, n in enumerate((tc, sep, hv, gv, dv, bg, cv, ch, lp, air, mix, out)):
        n.location = (-800 + 200 * i, 0)
    world[keys.SKY_VERSION] = WORLD_VERSION


def _camera_sky_sockets(world):
    nodes = world.node_tree.nodes
    return nodes[CAMERA_SKY_NODE].outputs[0], nodes[CAMERA_HAZE_NODE].outputs[0]


def link_camera_sky(scene, node) -> bool:
    """Drive the sky camera rays see from the haze node ``node`` (of the scene's compositor):
    A = its Airlight, on while its Sigma > 0. False when the world is not ours."""
    world = scene.world
    if not _is_own(world) or CAMERA_SKY_NODE not in world.node_tree.nodes:
        return False
    tree = node.id_data
    for sock, (inp, expr) in zip(_camera_sky_sockets(world), (("Airlight", "a"),
                                                               ("Sigma", "1.0 if a > 0 else 0.0"))):
        sock.driver_remove("default_value")
        drv = sock.driver_add("default_value").driver
        drv.type = "SCRIPTED"
        var = drv.variables.new()
        var.name, var.type = "a", "SINGLE_PROP"
        var.targets[0].id_type = "NODETREE"
        var.targets[0].id = tree
        var.targets[0].data_path = node.inputs[inp].path_from_id("default_value")
        drv.expression = expr
    return True


def unlink_camera_sky(scene) -> None:
    """Camera rays see the attenuated sky again (this scene's haze is gone; a world shared
    with another scene keeps following that scene's haze)."""
    world = scene.world
    if not _is_own(world) or CAMERA_SKY_NODE not in world.node_tree.nodes:
        return
    ad = world.node_tree.animation_data
    targets = {v.targets[0].id for d in (ad.drivers if ad else ()) for v in d.driver.variables}
    if targets and scene.compositing_node_group not in targets:
        return
    for sock in _camera_sky_sockets(world):
        sock.driver_remove("default_value")
    _camera_sky_sockets(world)[1].default_value = 0.0


def update_world(scene) -> bool:
    """Set the sky's radiances from the scene's settings; False when the world is not ours."""
    world = scene.world
    if not _is_own(world):
        return False
    L_h, depth, L_g = sky_values(params_from_scene(scene))
    if world.get(keys.SKY_VERSION) != WORLD_VERSION or DEPTH_NODE not in world.node_tree.nodes:
        _build(world)  # a world saved by an older version of the add-on
    nodes = world.node_tree.nodes
    nodes[HORIZON_NODE].outputs[0].default_value = L_h
    nodes[DEPTH_NODE].outputs[0].default_value = depth
    nodes[GROUND_NODE].outputs[0].default_value = L_g
    return True


def sky_world() -> bpy.types.World:
    world = bpy.data.worlds.get(WORLD_NAME)
    if world is None or not _is_own(world):
        world = bpy.data.worlds.new(WORLD_NAME)
        world[keys.SKY_WORLD] = True
        _build(world)
    return world


def sky_set_up(scene) -> bool:
    """Whether the scene shows the sky world or holds what setting it up changed."""
    return _is_own(scene.world) or keys.PREV_EXPOSURE in scene


def setup_sky_world(scene):
    """Make the add-on's CIE overcast world the scene's world (idempotent) and set the fixed
    exposure; the user's world and exposure are kept for restore_world. Returns the world.

    Set up again over a world the user chose since (or with the sky world deleted), the
    exposure kept is still the one from before the first set-up, not the add-on's."""
    sky_values(params_from_scene(scene))  # validate first
    if not _is_own(scene.world):
        world = sky_world()
        if keys.PREV_EXPOSURE not in scene:
            scene[keys.PREV_EXPOSURE] = float(scene.view_settings.exposure)
        if scene.world is not None or keys.PREV_WORLD not in scene:
            scene.rain.previous_world = scene.world
            scene[keys.PREV_WORLD] = scene.world.name if scene.world is not None else ""
        scene.world = world
    scene.view_settings.exposure = photometry.EXPOSURE_EV
    update_world(scene)
    haze = role_node(scene.compositing_node_group, "haze")
    if haze is not None:
        link_camera_sky(scene, haze)
    return scene.world


def restore_world(scene) -> None:
    """Put back the user's world and exposure; delete the sky world when nothing uses it.

    The user's later edits win: a world the user chose since, or an exposure other than the
    add-on's, stays. With the sky world deleted, the user's world is put back. Raises RainError,
    after all the rest, if the user's own world was deleted since."""
    if not sky_set_up(scene):
        return
    problems = []
    if scene.world is None or _is_own(scene.world):
        scene.world = scene.rain.previous_world
        name = scene.get(keys.PREV_WORLD, "")
        if scene.world is None and name:
            problems.append(f"the world '{name}' the scene had before set-up was deleted: "
                            "the scene has no world now")
    if keys.PREV_EXPOSURE in scene:
        if scene.view_settings.exposure == photometry.EXPOSURE_EV:   # float32-exact
            scene.view_settings.exposure = float(scene[keys.PREV_EXPOSURE])
    scene.rain.previous_world = None
    _remove_orphans()
    for key in (keys.PREV_EXPOSURE, keys.PREV_WORLD):
        if key in scene:
            del scene[key]
    if problems:
        raise RainError("; ".join(problems))


def _remove_orphans() -> None:
    """Delete the add-on's sky worlds that no scene uses (nor a fake user keeps)."""
    for w in [w for w in bpy.data.worlds if _is_own(w) and w.users == 0]:
        bpy.data.worlds.remove(w)


def _hook(scene) -> None:
    try:
        update_world(scene)
    except RainError as e:
        LOG.warning(f"sky not updated: {e}")


def register() -> None:
    settings.add_hook("world", _hook)


def unregister() -> None:
    settings.remove_hook("world", _hook)

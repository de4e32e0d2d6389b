"""Cycles references for bench_lights.py: the irradiance on a small diffuse probe, and the mean
radiance of a glass sphere under a sun (issue 15).

Probe: a white Diffuse square (PROBE_SIZE) at the point, turned to face the light, seen by an
orthographic camera along its normal; the world black, direct light only (max bounces 0),
Cycles' light threshold off. Its radiance is E / pi, so E = pi x the mean pixel.
"""

from __future__ import annotations

import math
import os
import tempfile

import bpy
import numpy as np

from tests.blender.scenes import diffuse_material

PROBE_SIZE = 0.01
#: Cycles' seed for the next scene.
SEED = 1
_TMP = tempfile.mkdtemp(prefix="rain_bench_lights_")


def empty_scene(samples: int, res: int = 8):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    c = sc.cycles
    c.device, c.samples, c.use_denoising, c.seed = "CPU", samples, False, SEED
    c.light_sampling_threshold = 0.0
    c.use_adaptive_sampling = False
    sc.render.resolution_x = sc.render.resolution_y = res
    sc.render.resolution_percentage = 100
    sc.render.image_settings.file_format = "OPEN_EXR"
    sc.render.image_settings.color_depth = "32"
    sc.view_settings.view_transform = "Standard"
    w = bpy.data.worlds.new("black")
    w.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    sc.world = w
    return sc


def box(sc, name, lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    f = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    me = bpy.data.meshes.new(name)
    me.from_pydata(v, [], f)
    ob = bpy.data.objects.new(name, me)
    sc.collection.objects.link(ob)
    return ob


def add_light(sc, kind, location, rotation=(0.0, 0.0, 0.0), scale=(1.0, 1.0, 1.0), **data):
    ld = bpy.data.lights.new("L", kind)
    for k, v in data.items():
        setattr(ld, k, v)
    ob = bpy.data.objects.new("L", ld)
    ob.location, ob.rotation_euler, ob.scale = location, rotation, scale
    sc.collection.objects.link(ob)
    return ob


def _look_along(ob, forward):
    """Point an object's -Z along ``forward`` (its +Y up as far as possible)."""
    from mathutils import Vector
    ob.rotation_euler = Vector(forward).to_track_quat("-Z", "Y").to_euler()


def render_mean(sc) -> np.ndarray:
    path = os.path.join(_TMP, "r.exr")
    sc.render.filepath = path
    bpy.ops.render.render(write_still=True)
    im = bpy.data.images.load(path)
    a = np.empty(im.size[0] * im.size[1] * 4, np.float32)
    im.pixels.foreach_get(a)
    bpy.data.images.remove(im)
    return a.reshape(-1, 4)[:, :3].astype(np.float64)


def probe_irradiance(sc, point, normal) -> np.ndarray:
    """Cycles' irradiance (W/m^2, RGB) on a tiny white diffuse square at ``point`` facing
    ``normal``: pi x its mean radiance."""
    point, normal = np.asarray(point, float), np.asarray(normal, float)
    normal = normal / np.linalg.norm(normal)
    h = PROBE_SIZE / 2
    me = bpy.data.meshes.new("probe")
    me.from_pydata([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)], [], [(0, 1, 2, 3)])
    me.materials.append(diffuse_material("white"))
    pr = bpy.data.objects.new("probe", me)
    pr.location = point
    _look_along(pr, -normal)                 # its +Z (the face) toward the light
    pr.visible_shadow = False
    sc.collection.objects.link(pr)
    cd = bpy.data.cameras.new("probe_cam")
    cd.type, cd.ortho_scale, cd.clip_start = "ORTHO", 0.8 * PROBE_SIZE, 1e-4
    cam = bpy.data.objects.new("probe_cam", cd)
    cam.location = point + 0.02 * normal
    _look_along(cam, -normal)
    sc.collection.objects.link(cam)
    sc.camera = cam
    sc.cycles.max_bounces = 0
    try:
        return math.pi * render_mean(sc).mean(axis=0)
    finally:
        bpy.data.objects.remove(pr)
        bpy.data.objects.remove(cam)


def glass_sphere_radiance(theta: float, sun_angle: float, samples: int, res: int = 48,
                          ior: float = 1.33) -> float:
    """Mean radiance over the disk of a glass sphere (radius 1, IOR ior) lit by a sun of
    strength 1 and angular diameter sun_angle, seen at scattering angle theta (rad) between the
    sun's light and the way to the camera. Black world; camera and sun invisible."""
    sc = empty_scene(samples, res)
    c = sc.cycles
    c.max_bounces = c.glossy_bounces = c.transmission_bounces = 24
    c.caustics_reflective = c.caustics_refractive = True
    c.blur_glossy = 0.0
    c.sample_clamp_direct = c.sample_clamp_indirect = 0.0
    bpy.ops.mesh.primitive_uv_sphere_add(segments=256, ring_count=128, radius=1.0)
    sph = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    mat = bpy.data.materials.new("glass")
    nt = mat.node_tree
    nt.nodes.clear()
    out, g = nt.nodes.new("ShaderNodeOutputMaterial"), nt.nodes.new("ShaderNodeBsdfGlass")
    g.inputs["IOR"].default_value = ior
    g.inputs["Roughness"].default_value = 0.0
    g.inputs["Color"].default_value = (1, 1, 1, 1)
    nt.links.new(g.outputs[0], out.inputs[0])
    sph.data.materials.append(mat)
    sun = add_light(sc, "SUN", (0, 0, 5), energy=1.0, angle=sun_angle)
    sun.visible_camera = False                  # the sun shines down -z: travel (0, 0, -1)
    view = np.array([math.sin(theta), 0.0, -math.cos(theta)])   # from the sphere to the camera
    cd = bpy.data.cameras.new("cam")
    cd.type, cd.ortho_scale = "ORTHO", 2.2
    cam = bpy.data.objects.new("cam", cd)
    cam.location = 10.0 * view
    _look_along(cam, -view)
    sc.collection.objects.link(cam)
    sc.camera = cam
    pix = render_mean(sc)
    area_px = (2.2 / res) ** 2
    return float(pix.mean(axis=1).sum() * area_px / math.pi)

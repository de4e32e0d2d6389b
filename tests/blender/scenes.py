"""Small test scenes built from boxes and planes (world coordinates, metres)."""

import math

import bpy
import numpy as np


def mesh_object(scene, name, verts, faces, location=(0, 0, 0)):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(map(float, v)) for v in verts], [], [tuple(f) for f in faces])
    me.update()
    ob = bpy.data.objects.new(name, me)
    ob.location = location
    scene.collection.objects.link(ob)
    return ob


def box(scene, name, lo, hi):
    """A closed axis-aligned box with outward normals."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    f = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return mesh_object(scene, name, v, f)


def plane(scene, name, lo, hi, z):
    return mesh_object(scene, name, [(lo[0], lo[1], z), (hi[0], lo[1], z), (hi[0], hi[1], z),
                                     (lo[0], hi[1], z)], [(0, 1, 2, 3)])


def disc(scene, name, radius, z, segments=512, center=(0.0, 0.0)):
    a = np.arange(segments) * 2 * np.pi / segments
    v = [(center[0], center[1], z)] + [(center[0] + radius * np.cos(t),
                                        center[1] + radius * np.sin(t), z) for t in a]
    f = [(0, 1 + i, 1 + (i + 1) % segments) for i in range(segments)]
    return mesh_object(scene, name, v, f)


def camera(scene, location=(0, -10, 1.6), rotation=(np.pi / 2, 0, 0), lens=35.0):
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = lens
    cam.location = location
    cam.rotation_euler = rotation
    scene.collection.objects.link(cam)
    scene.camera = cam
    return cam


def diffuse_material(name, albedo: float = 1.0):
    """A Lambertian material (Diffuse BSDF, roughness 0) of grey ``albedo``."""
    m = bpy.data.materials.new(name)
    nt = m.node_tree
    nt.nodes.clear()
    d = nt.nodes.new("ShaderNodeBsdfDiffuse")
    d.inputs["Color"].default_value = (albedo, albedo, albedo, 1.0)
    d.inputs["Roughness"].default_value = 0.0
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(d.outputs[0], out.inputs[0])
    return m


def load_exr(path) -> np.ndarray:
    """Pixels (h, w, 4) float32 of an image file, bottom row first; the image is freed."""
    im = bpy.data.images.load(str(path))
    try:
        w, h = im.size
        a = np.empty(w * h * 4, np.float32)
        im.pixels.foreach_get(a)
        return a.reshape(h, w, 4)
    finally:
        bpy.data.images.remove(im)


def render_exr(scene, path) -> np.ndarray:
    """Render the scene as set up to ``path`` and read the pixels back."""
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return load_exr(path)


def no_extinction(scene):
    scene.rain.rain_rate = 0.0
    scene.rain.aerosol_extinction = 0.0


def _tree(nt):
    """Nodes (name, type, unlinked input values) and links of a node tree, or None."""
    if nt is None:
        return None

    def value(s):
        v = getattr(s, "default_value", None)
        return tuple(v) if hasattr(v, "__len__") and not isinstance(v, str) else v
    nodes = sorted((n.name, n.bl_idname, tuple((s.identifier, value(s)) for s in n.inputs
                                               if not s.is_linked)) for n in nt.nodes)
    links = sorted((lk.from_node.name, lk.from_socket.identifier, lk.to_node.name,
                    lk.to_socket.identifier) for lk in nt.links)
    return {"name": nt.name, "nodes": nodes, "links": links}


def scene_snapshot(scene) -> dict:
    """What a set-up may change and a removal must put back: objects, collections, view layers
    and their passes (AOVs included), world (and its nodes), compositor group (nodes, values,
    links), view exposure, transparent film, use_compositing, Cycles transparent bounces, custom
    keys (but 'rain')."""
    passes = {vl.name: {p.identifier: getattr(vl, p.identifier) for p in vl.bl_rna.properties
                        if p.identifier.startswith("use_pass_")} for vl in scene.view_layers}
    for vl in scene.view_layers:   # EEVEE's passes and the shader AOVs too
        passes[vl.name].update({"eevee." + p.identifier: getattr(vl.eevee, p.identifier)
                                for p in vl.eevee.bl_rna.properties
                                if p.identifier.startswith("use_pass_")},
                               aovs=[(a.name, a.type) for a in vl.aovs])
    w = scene.world
    return {
        "objects": sorted(o.name for o in scene.objects),
        "collections": sorted(c.name for c in scene.collection.children_recursive),
        "passes": passes,
        "world": None if w is None else (w.name, _tree(w.node_tree)),
        "compositor": _tree(scene.compositing_node_group),
        "exposure": scene.view_settings.exposure,
        "view_transform": scene.view_settings.view_transform,
        "film_transparent": scene.render.film_transparent,
        "use_compositing": scene.render.use_compositing,
        "transparent_max_bounces": scene.cycles.transparent_max_bounces,
        "keys": sorted(k for k in scene.keys() if k != "rain"),
    }


def expn(n: int, x: float) -> float:
    """Exponential integral E_n(x) = int_1^inf e^(-x t) t^-n dt, n >= 2, 0 <= x <= 5: E_1 from
    its power series (Abramowitz & Stegun 5.1.11), then n E_(n+1) = e^-x - x E_n (5.1.14).
    Written here, apart from the add-on's quadrature, as an independent reference."""
    assert n >= 2 and 0.0 <= x <= 5.0
    if x == 0.0:
        return 1.0 / (n - 1)
    s, term = 0.0, 1.0
    for k in range(1, 80):       # terms fall below 1e-17 of the sum well before k = 80
        term *= -x / k
        s += term / k
    e = -0.5772156649015329 - math.log(x) - s
    for m in range(1, n):
        e = (math.exp(-x) - x * e) / m
    return e


def cie_open_fraction(x: float) -> float:
    """E_open / E_cloud: the share of a CIE overcast sky's horizontal illuminance that crosses a
    layer of vertical optical depth x = sigma (H - z) (tau = e^(-x / mu), mu = sin altitude):
    2 pi int_0^1 L(mu) e^(-x/mu) mu dmu / E with L = (9 E / 7 pi)(1 + 2 mu) / 3, and
    int_0^1 mu^k e^(-x/mu) dmu = E_(k+2)(x), so (6/7)(E_3(x) + 2 E_4(x)); 1 at x = 0."""
    return 6.0 / 7.0 * (expn(3, x) + 2.0 * expn(4, x))


def rain_optical_depth(rain_rate: float, aerosol_per_km: float = 0.26, z: float = 0.0) -> float:
    """x = sigma (H - z) for the default models, from their published forms: sigma = aerosol +
    0.312 R^0.67 per km (Weber 2015 power law), H = 1500 R^-0.28 m clamped to 300..2000 m, 2000 m
    without rain (rain-physics.md cloud-base heuristic); z above ground level, in metres."""
    sigma = (aerosol_per_km + (0.312 * rain_rate ** 0.67 if rain_rate > 0 else 0.0)) / 1000.0
    H = 2000.0 if rain_rate <= 0 else min(max(1500.0 * rain_rate ** -0.28, 300.0), 2000.0)
    return sigma * (H - z)

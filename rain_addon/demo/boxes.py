"""The batch entry's small built-in scene (--builtin boxes): quick to bake and render."""

from __future__ import annotations


def build_boxes_scene(scene) -> None:
    """A small test scene: ground, three boxes of different heights, a roof on posts (the sky
    blocked under it), and a camera that moves a little over frames 1-3."""
    import bpy
    boxes = [((0, 0, -0.05), (30, 30, 0.1)), ((-4, 6, 2), (3, 3, 4)), ((4, 7, 4), (3, 3, 8)),
             ((0, 12, 1), (4, 2, 2)), ((0, 4, 3), (4, 3, 0.2)),
             ((-1.8, 2.7, 1.5), (0.2, 0.2, 3)), ((1.8, 2.7, 1.5), (0.2, 0.2, 3))]
    verts, faces = [], []
    for (cx, cy, cz), (sx, sy, sz) in boxes:
        b = len(verts)
        verts += [(cx + dx * sx / 2, cy + dy * sy / 2, cz + dz * sz / 2)
                  for dx in (-1, 1) for dy in (-1, 1) for dz in (-1, 1)]
        faces += [(b + i, b + j, b + k, b + m) for i, j, k, m in
                  ((0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4),
                   (1, 5, 7, 3))]
    me = bpy.data.meshes.new("Boxes")
    me.from_pydata(verts, [], faces)
    me.update()
    mat = bpy.data.materials.new("Boxes")
    mat.diffuse_color = (0.5, 0.5, 0.5, 1.0)
    me.materials.append(mat)
    ob = bpy.data.objects.new("Boxes", me)
    scene.collection.objects.link(ob)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = 24.0
    cam.data.clip_end = 200.0
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.rotation_euler = (1.48, 0.0, 0.0)
    for f, y in ((1, -6.0), (3, -5.0)):
        cam.location = (0.0, y, 1.6)
        cam.keyframe_insert("location", frame=f)
    scene.frame_start, scene.frame_end = 1, 3
    scene.frame_set(1)
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 4
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = 64, 48
    scene.render.resolution_percentage = 100
    s = scene.rain
    s.lattice_spacing = 1.5
    s.direction_count = 64
    s.drop_budget = 2000

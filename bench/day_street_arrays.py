"""The demo's day street (no lights), frame 3: the streak mesh's arrays and a tiny Cycles picture,
saved to an .npz to compare two checkouts (issue 15: the same pixels as before the lights).

    .venv/bin/python bench/day_street_arrays.py OUT.npz     (run from the checkout to compare)
"""
import os
import sys
import tempfile
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp())
sys.path.insert(0, os.getcwd())
import bpy  # noqa: E402
import numpy as np  # noqa: E402
import rain_addon  # noqa: E402
rain_addon.register()
from rain_addon import api  # noqa: E402
from rain_addon.blender import streaks  # noqa: E402
from rain_addon.demo import street  # noqa: E402
bpy.ops.wm.read_factory_settings(use_empty=True)
sc = bpy.context.scene
street.build_street_scene(sc, detail=0.25)
sc.rain.rain_rate = 50.0
sc.render.resolution_x, sc.render.resolution_y = 640, 360
api.build_streaks(sc)
sc.frame_set(3)
me = streaks._object(sc).data
out = {}
for name, field, w in ((streaks.ALPHA_ATTR, "value", 1), (streaks.EMISSION_ATTR, "value", 1),
                       ("position", "vector", 3)):
    a = np.empty(len(me.attributes[name].data) * w, np.float32)
    me.attributes[name].data.foreach_get(field, a)
    out[name] = a
sc.render.resolution_x, sc.render.resolution_y = 160, 90
sc.render.engine = "CYCLES"
sc.cycles.samples, sc.cycles.seed, sc.cycles.device, sc.cycles.use_denoising = 4, 0, "CPU", False
sc.render.image_settings.file_format, sc.render.image_settings.color_depth = "OPEN_EXR", "32"
path = os.path.join(tempfile.mkdtemp(), "p.exr")
sc.render.filepath = path
bpy.ops.render.render(write_still=True)
im = bpy.data.images.load(path)
px = np.empty(im.size[0] * im.size[1] * 4, np.float32)
im.pixels.foreach_get(px)
out["pixels"] = px
np.savez(sys.argv[1], **out)
print("DROPS", len(api.streaks_for_frame(sc, 3)["ids"]))

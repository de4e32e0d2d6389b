"""EEVEE (issue 13): the streaks are drawn in every frame of an animation, after a reload and on a
farm worker; the streak material blends and casts no shadow as in Cycles; Workbench is refused
before anything changes.

EEVEE runs on software GL here (a 64x48 1-sample frame takes 2-6 s): the images are tiny and
rendered at 1 TAA sample (EEVEE's 1-sample render is deterministic: one fixed sub-pixel jitter).
"""

import os
import subprocess
import sys

import bpy
import numpy as np
import pytest
from mathutils import Vector

from rain_addon import api, batch
from rain_addon.blender import keys, streaks
from rain_addon.blender.camera import camera_model
from rain_addon.physics import drops as dr
from rain_addon.physics.errors import RainError

from .scenes import camera, diffuse_material, load_exr, plane, render_exr, scene_snapshot
from .test_streaks import mesh_quads, street

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
W, H = 64, 48


def rain_scene(scene):
    """The street of test_streaks at 64x48 (300 mm lens: some 30-40 streaks a frame), rain set
    up with a bake, EEVEE at 1 sample writing 32-bit EXR."""
    street(scene, res=(W, H), lens=300.0, rate=100.0)
    scene.rain.drop_min_diameter = 1.0
    scene.render.engine = "BLENDER_EEVEE"
    scene.eevee.taa_render_samples = 1
    api.setup_rain(scene)
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"


def near_streaks(scene, frame, grow: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """(core, near) pixel masks (H, W), bottom row first, of a frame's streaks, from the drops
    (not the mesh): core = pixel centres inside a streak quad; near = pixels within ``grow``
    pixels of one (EEVEE's film filter reaches 1.5 px)."""
    d = api.streaks_for_frame(scene, frame)
    cm = camera_model(scene)
    Q = dr.streak_quads(cm, d["positions"], d["velocities"], d["diameters"], d["widths"],
                        d["exposure"])
    q = cm.project(Q.reshape(-1, 3))[0].reshape(-1, 4, 2)
    y, x = np.mgrid[0:H, 0:W] + 0.5
    core = np.zeros((H, W), bool)
    for c in q:
        s = [(c[(k + 1) % 4, 0] - c[k, 0]) * (y - c[k, 1]) - (c[(k + 1) % 4, 1] - c[k, 1]) *
             (x - c[k, 0]) for k in range(4)]
        core |= np.all(np.array(s) >= 0, 0) | np.all(np.array(s) <= 0, 0)
    # Points along each streak's axis, 0.1 px apart, mark the pixels a thin streak crosses.
    t = np.linspace(0.0, 1.0, 2000)[:, None]
    for c in q:
        a, b = 0.5 * (c[0] + c[1]), 0.5 * (c[2] + c[3])
        p = np.floor(a + t * (b - a)).astype(int)
        ok = (p[:, 0] >= 0) & (p[:, 0] < W) & (p[:, 1] >= 0) & (p[:, 1] < H)
        core[p[ok, 1], p[ok, 0]] = True
    near = core.copy()
    for _ in range(grow):
        g = near.copy()
        g[1:] |= near[:-1]
        g[:-1] |= near[1:]
        g[:, 1:] |= near[:, :-1]
        g[:, :-1] |= near[:, 1:]
        near = g
    return core, near


def check_frame(F, B, core, near, frame):
    """The frame's streaks, and nothing else, changed the picture."""
    changed = np.any(F != B, axis=2)
    assert not np.any(changed & ~near), f"frame {frame}: pixels changed away from its streaks"
    # Every pixel a streak covers changes: alpha a ~ 0.01 and |emission - background| ~ 3% of
    # the background give ~3e-4 of it, far above EEVEE's half-float steps (5e-4 relative of
    # a's transmittance: a covered pixel never rounds back to the background).
    assert changed[core].mean() > 0.9, f"frame {frame}: streaks missing"


def render_animation(scene, prefix, frames=(1, 100)) -> dict:
    scene.frame_start, scene.frame_end = frames[0], frames[-1]
    scene.frame_step = frames[-1] - frames[0]
    scene.render.filepath = str(prefix)
    bpy.ops.render.render(animation=True)
    return {f: load_exr(f"{prefix}{f:04d}.exr") for f in frames}


def background(scene, path):
    """The picture without streaks (their layer emptied), at the current frame."""
    scene.rain.use_streaks = False
    try:
        return render_exr(scene, path)
    finally:
        scene.rain.use_streaks = True


# --- The mesh's bounds ------------------------------------------------------------------------

def test_mesh_bounds_follow_the_streaks(scene):
    """EEVEE culls an object by its bounds: they must hold each frame's streaks (before the
    fix they stayed the zero box of the mesh as first built)."""
    street(scene, res=(W, H), lens=300.0, rate=100.0)
    scene.rain.drop_min_diameter = 1.0
    api.build_streaks(scene)
    ob = streaks._object(scene)
    for f in (1, 40, 100):
        scene.frame_set(f)
        n = len(api.streaks_for_frame(scene, f)["ids"])
        assert n > 10
        Q = mesh_quads(ob)[0][:n].reshape(-1, 3)
        lo_q = np.minimum(Q.min(0), ob.location)   # the collapsed quads sit at the origin
        hi_q = np.maximum(Q.max(0), ob.location)
        ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
        bb = np.array([ev.matrix_world @ Vector(c) for c in ev.bound_box])
        # float32 corners of a box a few metres across: 1e-5 m.
        np.testing.assert_allclose(bb.min(0), lo_q, atol=1e-5, err_msg=f"frame {f}")
        np.testing.assert_allclose(bb.max(0), hi_q, atol=1e-5, err_msg=f"frame {f}")


# --- Renders: every frame, after a reload, on a farm worker -------------------------------------

def test_eevee_draws_the_streaks_of_every_frame_and_after_a_reload(scene, tmp_path):
    rain_scene(scene)
    scene.frame_set(1)
    B = background(scene, tmp_path / "bg.exr")      # the camera is still: one background
    frames = render_animation(scene, tmp_path / "anim_")
    masks = {f: near_streaks(scene, f) for f in frames}
    for f, F in frames.items():
        check_frame(F, B, *masks[f], f)
    moved = np.any(frames[100] != B, axis=2) & ~masks[1][1]
    assert moved.sum() > 10, "frame 100 shows other streaks than frame 1"
    # Saved at frame 1 and opened again: the same pictures at frames 1 and 100.
    path = str(tmp_path / "rain.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    again = render_animation(bpy.context.scene, tmp_path / "reload_")
    for f in frames:
        np.testing.assert_array_equal(again[f], frames[f], err_msg=f"frame {f} after reload")


def test_a_farm_worker_renders_the_streaks(scene, tmp_path):
    """A fresh process renders frames of the saved file with the batch entry (the farm
    recipe: --no-setup --no-bake), as EEVEE in this process does."""
    rain_scene(scene)
    scene.frame_set(99)
    path = str(tmp_path / "shot.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    r = subprocess.run([sys.executable, "-m", "rain_addon", path, "--no-setup", "--no-bake",
                        "--engine", "BLENDER_EEVEE", "--frames", "99-100", "--output",
                        str(tmp_path / "worker_####.exr")], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    B = background(scene, tmp_path / "bg.exr")
    scene.frame_set(100)
    here = render_exr(scene, tmp_path / "here.exr")
    for f in (99, 100):
        worker = load_exr(tmp_path / f"worker_{f:04d}.exr")
        check_frame(worker, B, *near_streaks(scene, f), f)
    np.testing.assert_array_equal(worker, here)


# --- The material -------------------------------------------------------------------------------

def _quad_scene(scene, quads, alpha, emission, res):
    """The add-on's streak object and material holding the given quads (world corners), not
    driven by the frame handler; a camera at the origin looking down -z with a 36 mm lens, so
    the frame is 1 m wide at 1 m."""
    camera(scene, location=(0, 0, 0), rotation=(0, 0, 0), lens=36.0)
    scene.render.resolution_x, scene.render.resolution_y = res
    scene.render.resolution_percentage = 100
    scene.render.engine = "BLENDER_EEVEE"
    scene.eevee.taa_render_samples = 1
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    ob = streaks._object(scene, create=True)
    del scene[keys.STREAKS_OBJECT]                 # the handlers leave it as written here
    me = ob.data
    n = len(me.polygons)
    P = np.zeros((n, 4, 3), np.float32)
    P[:len(quads)] = quads
    a = np.zeros(n, np.float32)
    e = np.zeros(n, np.float32)
    a[:len(quads)], e[:len(quads)] = alpha, emission
    me.attributes["position"].data.foreach_set("vector", P.ravel())
    me.attributes[streaks.ALPHA_ATTR].data.foreach_set("value", a)
    me.attributes[streaks.EMISSION_ATTR].data.foreach_set("value", e)
    me.vertices[0].co = me.vertices[0].co          # positions changed: bounds follow
    me.update_tag()
    return ob


def _quad(x0, x1, depth, flip=False):
    """A full-height quad across x0..x1 (fractions of the frame width, -0.5..0.5) at a depth."""
    z = depth
    q = [(x0 * z, -z, -z), (x1 * z, -z, -z), (x1 * z, z, -z), (x0 * z, z, -z)]
    return q[::-1] if flip else q


def test_streak_material_blends_in_eevee(scene, tmp_path):
    """Pixel-aligned quads on a transparent film, 8x4 pixels (a pixel is 1/8 of the width):
    a front quad (alpha 0.3) over the left half, a rear one (alpha 0.5) over the middle half,
    a back-facing one (alpha 0.2) over the right quarter, all of radiance 2. Over the
    transparent background a pixel is alpha = 1 - prod(1 - a_i) and light = 2 alpha (all
    emit alike, so the order does not matter). Dithered transparency gives 0 or 1 at one
    sample; without overlap only the front quad is drawn; culling drops the back face."""
    scene.render.film_transparent = True
    _quad_scene(scene, [_quad(-0.5, 0.0, 2.0), _quad(-0.25, 0.25, 4.0),
                        _quad(0.25, 0.5, 3.0, flip=True)], (0.3, 0.5, 0.2), 2.0, (8, 4))
    A = render_exr(scene, tmp_path / "blend.exr")
    alpha = np.array([0.3, 0.3, 1 - 0.7 * 0.5, 1 - 0.7 * 0.5, 0.5, 0.5, 0.2, 0.2])
    # EEVEE keeps the transmittance in half floats, rounded down: alpha up to 1/2048 high;
    # the light in half floats too: within 2^-10 of it.
    for row in A:
        assert np.all(row[:, 3] >= alpha - 1e-6) and np.all(row[:, 3] <= alpha + 1 / 2048)
        np.testing.assert_allclose(row[:, :3], np.repeat(2 * alpha[:, None], 3, 1), rtol=2**-10)


def test_streaks_cast_no_shadow_in_eevee(scene, tmp_path):
    """An opaque streak quad (alpha 1) 1 m above a plane, under a sun 45 degrees off the
    vertical: the plane where its shadow would fall is as bright as far from it."""
    _quad_scene(scene, [[(-0.4, -0.4, -2.0), (0.4, -0.4, -2.0), (0.4, 0.4, -2.0),
                         (-0.4, 0.4, -2.0)]], 1.0, 2.0, (16, 16))
    floor = plane(scene, "floor", (-5, -5), (5, 5), -3.0)
    # Lambertian (Diffuse BSDF at its default colour): the lit floor is uniform
    floor.data.materials.append(diffuse_material("matte", 0.8))
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy, sun.data.angle = 3.0, 0.0
    sun.rotation_euler = (0.0, np.pi / 4, 0.0)      # light falls towards -z and -x
    scene.collection.objects.link(sun)
    scene.world = None
    A = render_exr(scene, tmp_path / "shadow.exr")[..., 0]
    # At 3 m the frame is 3 m wide, 0.1875 m a pixel. The quad (x, y in [-0.4, 0.4] m at 2 m)
    # covers pixels 5..10; its shadow, 1 m lower at 45 degrees, would fall 1 m towards -x on
    # the floor: x in [-1.4, -0.6] m, pixels 1..4, y in [-0.4, 0.4] m, rows 6..9.
    shadow = A[6:10, 1:3]                            # x in [-1.31, -0.94] m: in the shadow
    lit = A[6:10, 13:15]                             # x in [0.94, 1.31] m: never shadowed
    # A Lambertian floor of albedo 0.8 lit at 45 degrees by 3 W/m^2: 0.8 x 3 cos45 / pi. EEVEE
    # keeps it in half floats (steps of 2^-11 here) through its render target and film, whose
    # store rounds up: 0.15% high, within 4 steps (2^-9).
    E = 0.8 * 3.0 * np.cos(np.pi / 4) / np.pi
    np.testing.assert_allclose(lit, E, rtol=2**-9)
    np.testing.assert_allclose(shadow, E, rtol=2**-9)


# --- Workbench ------------------------------------------------------------------------------------

@pytest.mark.parametrize("entry", ["setup_rain", "build_haze", "build_streaks"])
def test_workbench_is_refused_before_anything_changes(scene, entry):
    street(scene, res=(W, H))
    scene.render.engine = "BLENDER_WORKBENCH"
    before = scene_snapshot(scene)
    with pytest.raises(RainError) as e:
        getattr(api, entry)(scene)
    msg = str(e.value)
    assert "\n" not in msg and "Workbench" in msg and "Cycles or EEVEE" in msg
    assert scene_snapshot(scene) == before
    assert api.rain_parts(scene) == []


def test_batch_refuses_workbench(scene, capsys):
    """Exit 1 (a failure, as for any set-up the add-on refuses; 2 is for an option that does
    not parse, and BLENDER_WORKBENCH is a valid engine name), with the one-line reason, before
    any bake."""
    code = batch.main(["--builtin", "boxes", "--engine", "BLENDER_WORKBENCH", "--no-render"],
                      exit=False)
    out = capsys.readouterr()
    assert code == 1
    assert "error: rain renders with Cycles or EEVEE only: Workbench" in out.err
    assert len(out.err.strip().splitlines()) == 1
    assert "bak" not in out.out                       # refused before the map's bake

"""What the rain adds to a frame's render time (issue 14: target <= 10%), and what the add-on's
streak passes change in the pixels against the earlier design's streak view layer.

    .venv/bin/python -m bench.bench_frame [--scene street|city] [--engine CYCLES|BLENDER_EEVEE]
        [--res 640 360] [--samples 16] [--rounds 3] [--rate 25] [--out DIR] [--threads N]
        [--variants] [--no-legacy] [--warm N]

One process, one frame (frame 1), rendered interleaved --rounds times in the order
A (no rain: the overcast sky world only), B (haze + the earlier streak layer, bench/legacy_layer.py)
and C (haze + the add-on's streak passes); medians of the wall times and of the process CPU times
(all render threads; steadier on a shared machine), the least CPU time of each case, the median
[range] of each round's CPU time over that round's A (neighbours in time share the load), the wall
time of the sampling itself (render_stats) and of what follows it (compositing, saving), and
their ratios to A. On a machine other processes load, --threads 1 keeps the CPU time closest to the
work itself (no render thread waits for another one descheduled). The scene is the demo
street or the box city (tests/blender/city.py; a camera down one of its streets), with the demo's
render settings (Cycles CPU, no adaptive sampling, no denoiser, 4 bounces, BSDF-sampled world,
shutter 1/1000 s, no motion blur) and a coarse ambient map (2 m, 64 directions: the light of the
streaks does not change the render time). EEVEE: --samples is its TAA sample count.

Pixels, from the last round: the composite C against B over the streak pixels (either design's
streak alpha > 0), over those of them at occlusion edges (depth changes by more than 10% to a
neighbour), and over all other pixels (those at depth edges, the silhouettes against the sky
included, and the rest); the streak passes themselves (light, alpha) against the
earlier layer's image; all as max and RMS, linear, and relative to the RMS of what the streaks
add to the picture there (B - A). C's picture is sampled anew behind each streak (a camera path
crossing a streak draws new random numbers), so its background there differs from B's by
sampling noise: the noise floor is A rendered with another seed against A, over the same pixels.
With --variants two more cases time the ways the earlier layer could have been made cheaper:
L0, the streak layer with every user collection excluded instead of held out (only the streaks
in it: occlusion would then need a depth test in the compositor), and L4, the earlier layer at 4
samples (ViewLayer.samples). With --no-streaks, H is C with the streak object hidden from the
render (the haze, the world's camera-ray airlight, the passes and the slot without the
streaks: what the streaks themselves cost is C - H). Nothing is asserted.

Where the streaks' own cost goes (issue 14): --cases A,C,C-inst,... times C with one thing
changed (_c_variant: an instance, no camera visibility, a bare shader, spatial splits, another
streak count, no spare quads, ...) and H less parts (_ablate); a case named X@N renders with N
bounces (X@0: camera rays and their transparent steps only). --border F renders the middle F x F
of the frame (the whole frame's streaks, fewer pixels) and --prime an untimed render first. Each
case also prints the least sampling time over the rounds (the render least disturbed by other
processes) and the CPU time of the render threads (read from /proc in the render_stats handler).

Issue 14's first way out: --cases A,C,S,S4 times S, the streaks in a view layer of their own
(bench/streak_view_layer.py: only the rain collection in it, no world, S<n> at n samples),
occluded per pixel by a depth test in the compositor; each round's line gives the second
layer's own sampling time. With C and an S case, the last round's S composite and streak
passes are compared with C's (pixels_s: max and RMS over the streak pixels, at occlusion
edges and elsewhere, and the count of pixels differing by > 0.01); --occluder D puts a plane D
m in front of the camera over half the view, among the streaks. The user's objects linked
straight into the scene collection are moved into a collection first (for every case: a view
layer cannot exclude them).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_bench_"))

import bpy  # noqa: E402
import mathutils  # noqa: E402
import numpy as np  # noqa: E402

import rain_addon  # noqa: E402
from rain_addon import api  # noqa: E402
from rain_addon.blender import (compositor, keys, streak_layer, streak_slot,  # noqa: E402
                                streaks, world)

from . import legacy_layer, streak_view_layer  # noqa: E402


def _street(scene):
    from rain_addon.demo.street import build_street_scene
    info = build_street_scene(scene)
    return info["bounds"]


def _city(scene):
    from tests.blender.city import build_city
    info = build_city(scene, seed=0, blocks=3)
    cd = bpy.data.cameras.new("City Camera")
    cd.lens, cd.clip_start = 35.0, 0.1
    cam = bpy.data.objects.new("City Camera", cd)
    scene.collection.objects.link(cam)
    cam.location = (11.0, -30.0, 1.6)            # in the street x = 7..15, looking along +y
    cam.rotation_euler = (np.radians(94.0), 0.0, np.radians(-8.0))
    scene.camera = cam
    return info["bounds"]


def _settings(scene, a) -> None:
    r = scene.render
    r.engine = a.engine
    scene.cycles.device = "CPU"
    scene.cycles.samples = a.samples
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.cycles.seed = 0
    scene.cycles.max_bounces = _BOUNCES
    scene.eevee.taa_render_samples = a.samples
    r.resolution_x, r.resolution_y = a.res
    r.resolution_percentage = 100
    if a.threads:
        r.threads_mode, r.threads = "FIXED", a.threads
    if a.border < 1.0:   # the middle of the frame only; the streaks are still the whole frame's
        r.use_border, r.use_crop_to_border = True, True
        r.border_min_x = r.border_min_y = 0.5 - 0.5 * a.border
        r.border_max_x = r.border_max_y = 0.5 + 0.5 * a.border
    r.use_motion_blur = False
    r.motion_blur_shutter = 0.001 * r.fps / r.fps_base
    r.image_settings.media_type = "IMAGE"
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    scene.rain.rain_rate = _RATE[0] = a.rate


def _occluder(scene, d: float) -> None:
    """A plane ``d`` m in front of the camera over the left half of its view (among the
    streaks: occlusion at its edge, down the middle of the frame, slanted by 1/50 so that it
    crosses pixels at every offset)."""
    me = bpy.data.meshes.new("bench occluder")
    me.from_pydata([(-50.0, -50.0, 0.0), (-1.0, -50.0, 0.0), (1.0, 50.0, 0.0),
                    (-50.0, 50.0, 0.0)], [], [(0, 1, 2, 3)])
    ob = bpy.data.objects.new("bench occluder", me)
    scene.collection.objects.link(ob)
    bpy.context.view_layer.update()           # the camera's matrix_world from its transform
    ob.matrix_world = scene.camera.matrix_world @ mathutils.Matrix.Translation((0.0, 0.0, -d))


def build(a):
    rain_addon.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    bounds = (_street if a.scene == "street" else _city)(scene)
    if a.occluder:
        _occluder(scene, a.occluder)
    streak_view_layer.gather_scene_objects(scene)     # the S cases exclude collections
    _settings(scene, a)
    api.setup_sky_world(scene)
    scene.world.cycles.sampling_method = "NONE"
    scene.frame_set(1)
    api.bake_ambient_map(scene, bounds=bounds, spacing=2.0, directions=64)
    return scene


def _load(path) -> np.ndarray:
    im = bpy.data.images.load(path)
    try:
        px = np.empty(im.size[0] * im.size[1] * 4, np.float32)
        im.pixels.foreach_get(px)
        return px.reshape(im.size[1], im.size[0], 4)
    finally:
        bpy.data.images.remove(im)


def _file_output(scene, out, prefix, sources):
    """Write Render Layers outputs ``sources`` {item: (node, output name) or socket} next to
    the frame."""
    tree = scene.compositing_node_group
    fo = tree.nodes.new("CompositorNodeOutputFile")
    fo[_BENCH] = True
    fo.directory, fo.file_name = out + "/", prefix
    fo.format.media_type, fo.format.file_format, fo.format.color_depth = "IMAGE", "OPEN_EXR", "32"
    for item, src in sources.items():
        fo.file_output_items.new("RGBA", item)
        tree.links.new(src if isinstance(src, bpy.types.NodeSocket)
                       else src[0].outputs[src[1]], fo.inputs[item])


_STATS: list = []
_BOUNCES = 4
_RATE = [25.0]
_BENCH = "rain_bench_frame_output"


def _drop_outputs(scene) -> None:
    """Remove the File Output nodes an earlier case added (they would write again)."""
    tree = scene.compositing_node_group
    for n in [n for n in tree.nodes if n.get(_BENCH)] if tree is not None else ():
        tree.nodes.remove(n)


def _thread_times() -> dict:
    """CPU seconds (user + system) of each thread of this process but its main one (Linux
    /proc; empty elsewhere)."""
    out, me = {}, str(os.getpid())
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                parts = f.read().rsplit(")", 1)[1].split()
            if tid != me:
                out[tid] = (int(parts[11]) + int(parts[12])) / _TICK
        except (OSError, IndexError, ValueError):
            pass
    return out


_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
_THREADS: dict = {}


def _on_stats(msg) -> None:
    _STATS.append((time.perf_counter(), str(msg)))
    _THREADS.update(_thread_times())     # the render threads end with the render: read them now
    ee = re.search(r"Rendering (\d+) / (\d+) samples", str(msg))
    if str(msg).endswith("| Finished") or (ee and ee[1] == ee[2]):   # a view layer done
        _LAYER_CPU.append(sum(_THREADS.values()))


_LAYER_CPU: list = []


def _render(scene, path) -> tuple[float, ...]:
    """Render a still: (wall s, CPU s, wall s of sampling, wall s after the last sample:
    compositing and saving, render threads' CPU s, wall s of sampling the view layers after
    the first, render threads' CPU s to the end of the first layer, and after it). The
    sampling is read from render_stats ('Sample 0/' to 'Finished', summed over the view
    layers; EEVEE: 'Rendering 1 / N samples' to 'Rendering N / N samples')."""
    scene.render.filepath = path
    _STATS.clear()
    _THREADS.clear()
    _LAYER_CPU.clear()
    before = _thread_times()
    t, c = time.perf_counter(), time.process_time()
    bpy.ops.render.render(write_still=True)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    threads = sum(v - before.get(k, 0.0) for k, v in _THREADS.items())
    sampling, start, last, layers = 0.0, None, t, []
    for ts, m in _STATS:
        ee = re.search(r"Rendering (\d+) / (\d+) samples", m)     # EEVEE's messages
        if ("| Sample 0/" in m or (ee and ee[1] == "1")) and start is None:
            start = ts
        elif (m.endswith("| Finished") or (ee and ee[1] == ee[2])) and start is not None:
            layers.append(ts - start)
            sampling, start, last = sampling + ts - start, None, ts
    first = _LAYER_CPU[0] - sum(before.get(k, 0.0) for k in _THREADS) if _LAYER_CPU else 0.0
    later = _LAYER_CPU[-1] - _LAYER_CPU[0] if _LAYER_CPU else 0.0
    return wall, cpu, sampling, t + wall - last, threads, sum(layers[1:]), first, later


def _prepare(scene, case: str, out: str, last: bool) -> None:
    """Set the scene up for a case (with the pass outputs on the last round)."""
    _drop_outputs(scene)
    streak_view_layer.remove(scene)
    scene.cycles.debug_use_spatial_splits = False
    case, _, bounces = case.partition("@")      # A@0: A with that many bounces
    scene.cycles.max_bounces = int(bounces) if bounces else _BOUNCES
    api.remove_streaks(scene)                  # also converts the earlier layer away
    scene.rain.rain_rate = _RATE[0]
    api.remove_haze(scene)
    assert len(scene.view_layers) == 1, "the earlier streak layer was left"
    if case == "A":
        return
    api.build_haze(scene)
    api.build_streaks(scene)
    scene.frame_set(1)
    tree = scene.compositing_node_group
    rl = tree.nodes[compositor.haze_node(scene)["rlayers"]]
    if case[0] in "BL":
        srl = legacy_layer.build(scene)
        if case == "B" and last:
            _file_output(scene, out, "B_", {"streak": (srl, "Image"), "depth": (rl, "Depth")})
        legacy_layer.variant(scene, case)
    elif case == "C" and last:   # the streaks' light and alpha: Cycles' AOVs, EEVEE's pass
        light, alpha = (streak_slot.AOV_LIGHT, streak_slot.AOV_ALPHA) \
            if scene.render.engine == "CYCLES" else ("Transparent", "Transparent")
        _file_output(scene, out, "C_", {"light": (rl, light), "alpha": (rl, alpha)})
    elif case[0] == "H":           # all of C but the streaks themselves
        streaks._object(scene).hide_render = True
        _ablate(scene, case[2:], rl)
    elif case.startswith("C-"):
        _c_variant(scene, case[2:])
    elif case[0] == "S":           # the streaks' own layer, depth-tested (S<n>: n samples)
        sources = streak_view_layer.build(scene, int(case[1:] or 0))
        if last:
            _file_output(scene, out, f"{case}_", sources)
    if scene.render.engine != "CYCLES":
        streaks._object(scene).data.update()  # EEVEE culls by the bounds (until they follow)


def _ablate(scene, what: str, rl) -> None:
    """H-<what>[+<what>...]: H with more parts of the set-up taken out again (--cases): 'aov'
    the two shader AOVs, 'tr' the Transparent pass, 'z' the Z pass, 'world' the world's
    camera-ray airlight drivers, 'comp' the compositor (use_compositing off)."""
    vl = scene.view_layers[rl.layer]
    for part in what.split("+") if what else ():
        if part == "aov":
            for aov in [x for x in vl.aovs
                        if x.name in (streak_slot.AOV_LIGHT, streak_slot.AOV_ALPHA)]:
                vl.aovs.remove(aov)
        elif part == "tr":
            vl.eevee.use_pass_transparent = False
        elif part == "z":
            vl.use_pass_z = False
        elif part == "world":
            world.unlink_camera_sky(scene)
        elif part == "comp":
            scene.render.use_compositing = False


def _streak_count() -> int:
    """Streaks the last mesh update wrote."""
    return int(streaks.LAST_TIMINGS.get("count", -1))


def _c_variant(scene, what: str) -> None:
    """C-<what>[+<what>...]: C changed where the streaks' cost might be (--cases): 'away' the
    streak object moved 10 km below (its quads in the BVH, no ray near them), 'inst' a second
    object sharing the streak mesh, 10 km below (Cycles then keeps the mesh an instance with
    its own BVH, masked at the instance, instead of flattening it into the scene's), 'plain'
    the render material a bare Transparent BSDF (no AOVs), 'nocam' the streaks visible to
    volume-scatter rays only (in the BVH every ray traverses, hit by none), 'split' Cycles'
    spatial splits (Embree's high build quality), 'rate<R>' the streaks of rain rate R mm/h
    (another count), 'tight' the mesh exactly as many quads as streaks (no collapsed spare
    quads), 'shift' the streak object moved 1 cm (C-shift against C-shift+inst: a transform
    applied to the vertices against one applied to the rays; they differ only by float
    rounding at the quads' edges, if at all), 'tb' the transparent-bounce limit as it was
    before the set-up."""
    ob = streaks._object(scene)
    for part in what.split("+"):
        if part == "away":
            ob.delta_location = (0.0, 0.0, -1.0e4)
        elif part == "shift":      # a transform Cycles applies when it flattens the mesh
            ob.delta_location = (0.01, 0.0, 0.0)
        elif part == "inst":
            g = bpy.data.objects.new("bench ghost", ob.data)
            g[keys.OWNED], g[keys.OWNER] = True, scene
            ob.users_collection[0].objects.link(g)
            g.delta_location = (0.0, 0.0, -1.0e4)
            g.material_slots[0].link = "OBJECT"
            g.material_slots[0].material = ob.material_slots[0].material
            for flag in streak_layer._VISIBILITY:
                setattr(g, flag, False)
        elif part == "nocam":      # traversed by every ray, hit by none
            ob.visible_camera = False
            ob.visible_volume_scatter = True
        elif part == "plain":
            mat = bpy.data.materials.new("bench plain transparent")
            mat[keys.OWNED], mat[keys.OWNER] = True, scene
            nt = mat.node_tree
            nt.nodes.clear()
            out = nt.nodes.new("ShaderNodeOutputMaterial")
            tr = nt.nodes.new("ShaderNodeBsdfTransparent")
            nt.links.new(tr.outputs["BSDF"], out.inputs["Surface"])
            ob.material_slots[0].material = mat
        elif part == "split":
            scene.cycles.debug_use_spatial_splits = True
        elif part.startswith("rate"):   # another rain rate (mm/h): another streak count
            scene.rain.rain_rate = float(part[4:])
            streaks.update(scene)
            print(f"    {what}: {len(ob.data.polygons)} quads, "
                  f"{_streak_count()} streaks", flush=True)
        elif part == "tight":   # the mesh exactly as large as the frame's streaks
            n = _streak_count()
            streaks._set_capacity(ob.data, n)
            streaks._BUFFERS.clear()
            streaks.update(scene)
            print(f"    {what}: {len(ob.data.polygons)} quads, {n} streaks", flush=True)
        elif part == "tb":
            scene.cycles.transparent_max_bounces = int(
                scene[keys.STREAKS_STATE]["transparent_max_bounces"])
        else:
            raise SystemExit(f"unknown C variant {part!r}")


def _stats(d, mask) -> tuple[float, float]:
    v = np.abs(d[mask])
    return (float(v.max()), float(np.sqrt(np.mean(v ** 2)))) if v.size else (0.0, 0.0)


def _edges(depth) -> np.ndarray:
    z = np.log(np.maximum(depth, 1e-3))
    e = np.zeros(z.shape, bool)
    e[:, 1:] |= np.abs(np.diff(z, axis=1)) > np.log(1.1)
    e[1:, :] |= np.abs(np.diff(z, axis=0)) > np.log(1.1)
    e[:, :-1] |= e[:, 1:]
    e[:-1, :] |= e[1:, :]
    return e


def pixels(out: str, i: int, eevee: bool = False) -> dict:
    """The last round's composites and passes compared (see the module's docstring); with
    EEVEE the streaks' alpha is the Transparent pass's."""
    A, B, C = (_load(os.path.join(out, f"{k}{i}.exr"))[..., :3] for k in "ABC")
    A1 = _load(os.path.join(out, "A_seed1.exr"))[..., :3]
    old = _load(os.path.join(out, "B_streak.exr"))
    light = _load(os.path.join(out, "C_light.exr"))[..., :3]
    alpha = _load(os.path.join(out, "C_alpha.exr"))[..., 3 if eevee else 0]
    streak = (old[..., 3] > 0) | (alpha > 0)
    edges = _edges(_load(os.path.join(out, "B_depth.exr"))[..., 0])
    edge = streak & edges
    size = float(np.sqrt(np.mean((B - A)[streak] ** 2))) if streak.any() else 0.0
    return {"streak_px": int(streak.sum()), "edge_px": int(edge.sum()),
            "streak_size_rms": size, "C-B streak": _stats(C - B, streak),
            "C-B edge": _stats(C - B, edge), "C-B other": _stats(C - B, ~streak),
            "C-B other, edges": _stats(C - B, ~streak & edges),
            "C-B other, rest": _stats(C - B, ~streak & ~edges),
            "light new-old": _stats(light - old[..., :3], streak),
            "alpha new-old": _stats(alpha - old[..., 3], streak),
            "noise floor": _stats(A1 - A, streak)}


def pixels_s(out: str, i: int, case: str, eevee: bool = False) -> dict:
    """The last round's S (case ``case``) against C, today's composite: over the streak pixels
    (either's streak alpha > 0), those at occlusion edges and all others; the streak light and
    alpha the slot reads; the pixels whose composite differs by > 0.01 in a channel."""
    C, S, A = (_load(os.path.join(out, f"{k}{i}.exr"))[..., :3] for k in ("C", case, "A"))
    A1 = _load(os.path.join(out, "A_seed1.exr"))[..., :3]
    c_light = _load(os.path.join(out, "C_light.exr"))[..., :3]
    c_alpha = _load(os.path.join(out, "C_alpha.exr"))[..., 3 if eevee else 0]
    s_light = _load(os.path.join(out, f"{case}_light.exr"))[..., :3]
    s_alpha, s_raw = (_load(os.path.join(out, f"{case}_{k}.exr"))[..., 0]
                      for k in ("alpha", "raw"))
    streak = (c_alpha > 0) | (s_raw > 0)
    edges = _edges(_load(os.path.join(out, f"{case}_depth.exr"))[..., 0])
    d = S - C
    big = np.abs(d).max(axis=-1) > 0.01
    size = float(np.sqrt(np.mean((C - A)[streak] ** 2))) if streak.any() else 0.0
    return {"streak_px": int(streak.sum()), "edge_px": int((streak & edges).sum()),
            "streak_size_rms": size, "differ": (int(big.sum()), int((big & streak).sum()),
                                                int((big & streak & edges).sum())),
            "S-C streak": _stats(d, streak), "S-C edge": _stats(d, streak & edges),
            "S-C other": _stats(d, ~streak),
            "light S-C": _stats(s_light - c_light, streak),
            "alpha S-C": _stats(s_alpha - c_alpha, streak),
            "alpha masked off": _stats(s_raw - s_alpha, streak),
            "noise floor": _stats(A1 - A, streak)}


def _report_s(a, out: str, case: str) -> None:
    p = pixels_s(out, a.rounds - 1, case, a.engine != "CYCLES")
    n, ns, ne = p.pop("differ")
    print(f"  pixels {case} vs C: {p.pop('streak_px')} streak pixels ({p.pop('edge_px')} at "
          f"occlusion edges); RMS of what the streaks add there (C - A): "
          f"{p['streak_size_rms']:.4g}; composite differs by > 0.01 at {n} pixels ({ns} "
          f"streak pixels, {ne} of them at edges)")
    size = p.pop("streak_size_rms") or 1.0
    for k, (mx, rms) in p.items():
        print(f"  {k:<16} max {mx:.4g}  RMS {rms:.4g}  (RMS / streaks' {rms / size:.3f})")


def _options(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", choices=("street", "city"), default="street")
    ap.add_argument("--engine", default="CYCLES", choices=("CYCLES", "BLENDER_EEVEE"))
    ap.add_argument("--res", type=int, nargs=2, default=(640, 360))
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--rate", type=float, default=25.0, help="rain rate, mm/h")
    ap.add_argument("--out", default=None)
    ap.add_argument("--threads", type=int, default=0,
                    help="render threads (0: Blender's automatic count)")
    ap.add_argument("--variants", action="store_true",
                    help="also time the earlier layer with the user's collections excluded "
                    "(L0: only the streaks in it) and at 4 samples (L4)")
    ap.add_argument("--no-streaks", action="store_true",
                    help="also time H: all of C (haze, world, passes, slot) but the streak "
                    "object, hidden from the render (what the streaks themselves cost)")
    ap.add_argument("--cases", default=None,
                    help="the cases to time, comma-separated (A first), in place of the "
                    "options above; H-aov, H-tr, H-z, H-world, H-comp (or several: "
                    "H-aov+tr+z): H less those parts")
    ap.add_argument("--no-legacy", action="store_true",
                    help="time A and C only (no earlier layer B, so no pixel comparison)")
    ap.add_argument("--border", type=float, default=1.0,
                    help="render only the middle of the frame, this fraction of its width and "
                    "height (a quicker render with the whole frame's streaks)")
    ap.add_argument("--occluder", type=float, default=0.0,
                    help="a plane this many metres in front of the camera over the left half "
                    "of the view (streaks hidden by it: the S cases' depth test at its edge)")
    ap.add_argument("--prime", action="store_true",
                    help="one untimed render of A before the rounds (the process's first "
                    "render is slower than the later ones)")
    ap.add_argument("--warm", type=int, default=0,
                    help="untimed renders of each case before its timed one (EEVEE compiles "
                    "its shaders on the first render after a set-up; an animation does so once)")
    return ap.parse_args(argv)


def _report(a, times: dict, out: str) -> None:
    med = {k: np.median(np.array(v), axis=0) for k, v in times.items()}
    best = {k: np.min(np.array(v), axis=0) for k, v in times.items()}
    per = {k: np.array(v)[:, 1] / np.array(times["A"])[:, 1] for k, v in times.items()}
    thr = {k: np.array(v)[:, 4] / np.array(times["A"])[:, 4] for k, v in times.items()}
    labels = {"A": "no rain", "B": "earlier streak layer", "C": "streak passes",
              "L0": "layer, streaks only", "L4": "layer, 4 samples", "H": "C, streaks hidden",
              "S": "streaks' own layer"}
    for k in med:
        base, _, bounces = k.partition("@")
        label = labels.get(base) or (f"H less {base[2:]}" if base.startswith("H-")
                                     else f"S, {base[1:]} samples" if base[0] == "S"
                                     else f"C with {base[2:]}")
        label += f", {bounces} bounces" if bounces else ""
        print(f"  {k:<5} {label:<22} wall {med[k][0]:7.2f} s ({med[k][0] / med['A'][0]:.3f})   "
              f"CPU {med[k][1]:7.2f} s ({med[k][1] / med['A'][1]:.3f})   best CPU "
              f"{best[k][1]:7.2f} s ({best[k][1] / best['A'][1]:.3f})   CPU / A's in the same "
              f"round {np.median(per[k]):.3f} [{per[k].min():.3f}-{per[k].max():.3f}]   sampling "
              f"{med[k][2]:7.2f} s, before it {med[k][0] - med[k][2] - med[k][3]:.2f} s, after it "
              f"{med[k][3]:.2f} s (best sampling {best[k][2]:.2f} s: "
              f"{best[k][2] / best['A'][2]:.3f})"
              f"   render threads' CPU {med[k][4]:.2f} s "
              f"({med[k][4] / med['A'][4]:.3f}), best {best[k][4]:.2f} s "
              f"({best[k][4] / best['A'][4]:.3f}), same round {np.median(thr[k]):.3f}")
    if "B" not in times:
        return
    p = pixels(out, a.rounds - 1, a.engine != "CYCLES")    # B and C of the last round
    print(f"  pixels: {p.pop('streak_px')} streak pixels ({p.pop('edge_px')} at occlusion "
          f"edges); RMS of what the streaks add there (B - A): {p['streak_size_rms']:.4g}")
    size = p.pop("streak_size_rms") or 1.0
    for k, (mx, rms) in p.items():
        print(f"  {k:<16} max {mx:.4g}  RMS {rms:.4g}  (RMS / streaks' {rms / size:.3f})")


def main(argv=None) -> None:
    a = _options(argv)
    out = a.out or tempfile.mkdtemp(prefix="rain_bench_frame_")
    os.makedirs(out, exist_ok=True)
    scene = build(a)
    bpy.app.handlers.render_stats.append(_on_stats)
    cases = ("A", "C") if a.no_legacy else ("A", "B", "C") + (("L0", "L4") if a.variants else ())
    cases += ("H",) if a.no_streaks else ()
    cases = tuple(a.cases.split(",")) if a.cases else cases
    times = {k: [] for k in cases}
    if a.prime:             # the process's first render is slower (kernels, caches): untimed
        _prepare(scene, "A", out, False)
        _render(scene, os.path.join(out, "prime.exr"))
    for i in range(a.rounds):
        for k in cases:
            last = i == a.rounds - 1
            _prepare(scene, k, out, last)
            warm = [_render(scene, os.path.join(out, f"{k}{i}.exr"))[0] for _ in range(a.warm)]
            times[k].append(_render(scene, os.path.join(out, f"{k}{i}.exr")))
            if warm:
                print(f"    {k}: first render {warm[0]:.2f} s (untimed)", flush=True)
        print(f"  round {i + 1}: " + ", ".join(
            f"{k} {times[k][-1][0]:.2f} s (CPU {times[k][-1][1]:.2f} s, sampling "
            f"{times[k][-1][2]:.2f} s" + (f", of it the second layer {times[k][-1][5]:.2f} s; "
                                           f"render threads' CPU first layer "
                                           f"{times[k][-1][6]:.2f} s, second "
                                           f"{times[k][-1][7]:.2f} s)"
                                           if times[k][-1][5] else ")")
            for k in cases), flush=True)
    if "B" in cases or any(k[0] == "S" for k in cases):
        _prepare(scene, "A", out, False)                   # the noise floor: another seed
        scene.cycles.seed = 1
        _render(scene, os.path.join(out, "A_seed1.exr"))
    n = len(api.streaks_for_frame(scene, 1)["ids"])
    print(f"{a.scene}, {a.engine} {a.res[0]}x{a.res[1]} {a.samples} samples, {a.rate} mm/h, "
          f"{n} streaks in frame 1, {os.cpu_count()} CPUs, render threads "
          f"{a.threads or 'auto'}, {a.rounds} rounds (medians; best: the least CPU time), "
          f"{a.warm} untimed renders first, load average {os.getloadavg()[0]:.1f}:")
    _report(a, times, out)
    for k in [k for k in cases if k[0] == "S" and "@" not in k] if "C" in cases else ():
        _report_s(a, out, k)
    rain_addon.unregister()


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)

"""A long camera move (issue 13 item 3): the demo street with a camera flying 150 m along the
carriageway over 100 frames at 1920x1080, once along the street's axis and once with the whole
scene turned 45 degrees about z (the same shot, a diagonal flight: its box is ~6x larger).

    .venv/bin/python -m bench.bench_flight [--quick] [--mode ADAPTIVE|UNIFORM] [--points 400]

For each flight it bakes the map (the add-on's defaults) in a forked process of its own and
prints: the box and the baked region (root cells), points, rays, bake time, the bake's own time
estimate, the longest wait between two progress updates, the peak memory of the baking process
above what it held when the bake started (VmHWM - VmRSS, /proc/self/status; the fork workers
only cast and hold a chunk each), and the error of the map against a dense reference
(--reference directions) at --points random points of random frames' near regions (outside
geometry), as fractions of E = E_open at the ground. --quick: a 20 m flight over 10 frames at
640x360 (a minute, not an hour). --root-factor: the adaptive map's root cells in lattice
spacings (bake_adaptive.ROOT_FACTOR, default 2). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_bench_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import rain_addon  # noqa: E402
from rain_addon import api  # noqa: E402
from rain_addon.blender import bake_common  # noqa: E402
from rain_addon.blender import camera as cam_mod  # noqa: E402
from rain_addon.demo.street import _fcurves, build_street_scene  # noqa: E402
from rain_addon.physics.directions import overcast_directions  # noqa: E402
from rain_addon.physics.illuminance import illuminance  # noqa: E402
from rain_addon.physics.sky import open_sky_illuminance  # noqa: E402


def flight_scene(turn_deg: float, length: float, frames: int, res) -> bpy.types.Scene:
    """The demo street, its camera flying ``length`` m down the carriageway (x = 0, eye
    height, looking along it) over ``frames`` frames; everything turned ``turn_deg`` about z."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    info = build_street_scene(scene)
    cam = info["camera"]
    cam.animation_data_clear()
    cam.rotation_euler = (math.radians(94.0), 0.0, 0.0)
    for f, y in ((1, -10.0), (frames, -10.0 + length)):
        cam.location = (0.0, y, 1.6)
        cam.keyframe_insert("location", frame=f)
    for c in _fcurves(cam.animation_data.action):
        for k in c.keyframe_points:
            k.interpolation = "LINEAR"
    scene.frame_start, scene.frame_end = 1, frames
    scene.render.resolution_x, scene.render.resolution_y = res
    if turn_deg:
        turn = bpy.data.objects.new("Flight Turn", None)
        scene.collection.objects.link(turn)
        turn.rotation_euler = (0.0, 0.0, math.radians(turn_deg))
        for ob in list(info["objects"].values()):
            ob.parent = turn
    scene.frame_set(1)
    bpy.context.view_layer.update()
    return scene


def rss() -> tuple[float, float]:
    """(VmRSS, VmHWM) of this process, bytes."""
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(("VmRSS:", "VmHWM:")):
                out[line.split(":")[0]] = float(line.split()[1]) * 1024
    return out["VmRSS"], out["VmHWM"]


def reset_peak() -> None:
    """Reset VmHWM to the current RSS (Linux: writing 5 to clear_refs)."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def near_points(scene, p, n: int, rng) -> np.ndarray:
    """Random points, uniform in the near pyramids of random frames of the shot."""
    models = cam_mod.camera_models_over_frames(scene)
    out = np.empty((n, 3))
    for i, m in enumerate(rng.integers(0, len(models), n)):
        cam = models[m]
        far = bake_common.near_depth(cam, p)
        d = far * rng.random() ** (1.0 / 3.0)  # uniform in the pyramid's volume
        x0, x1, y0, y1 = cam.frame
        c = np.array([(x0 + (x1 - x0) * rng.random()) * d, (y0 + (y1 - y0) * rng.random()) * d,
                      -d, 1.0])
        out[i] = (np.asarray(cam.matrix) @ c)[:3]
    return out


def reference_error(scene, amap, p, n: int, ref_dirs: int, seed: int = 5) -> dict:
    occ = api.occluder(scene)
    rng = np.random.default_rng(seed)
    P = near_points(scene, p, 2 * n, rng)
    dirs = overcast_directions(ref_dirs, 12345)
    b, bf = occ.visibility(P, dirs)
    inside = b.all(axis=1) & (bf.sum(axis=1) > 0.5 * ref_dirs)
    P, b = P[~inside][:n], b[~inside][:n]
    Eref, _ = illuminance(P[:, 2], dirs, b, p)
    E = float(open_sky_illuminance(p.ground_level, p)[0])
    d = (amap.sample(P) - Eref) / E
    return {"ref_points": len(P), "rms_E": float(np.sqrt(np.mean(d * d))),
            "max_E": float(np.abs(d).max()), "covered": float(np.mean(amap.covers(P)))
            if hasattr(amap, "covers") else 1.0}


def bake_in_child(scene, p, args) -> dict:
    """Bake in a forked process (its own peak memory); returns the figures."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        out = {}
        try:
            out = bake_and_measure(scene, p, args)
        except Exception as e:  # noqa: BLE001 - reported to the parent
            out = {"error": f"{type(e).__name__}: {e}"}
        finally:
            os.write(w, json.dumps(out).encode())
            os.close(w)
            os._exit(0)
    os.close(w)
    data = b""
    while chunk := os.read(r, 1 << 16):
        data += chunk
    os.close(r)
    os.waitpid(pid, 0)
    return json.loads(data)


def bake_and_measure(scene, p, args) -> dict:
    reset_peak()
    rss0, _ = rss()
    gaps, last = [], [time.perf_counter()]

    def progress(frac, msg):
        now = time.perf_counter()
        gaps.append(now - last[0])
        last[0] = now
    t = time.perf_counter()
    amap = api.bake_ambient_map(scene, progress=progress)
    wall = time.perf_counter() - t
    _, peak = rss()
    i = amap.info
    out = {"wall": wall, "peak_above": peak - rss0, "rss0": rss0, "max_gap": max(gaps),
           "updates": len(gaps), **{k: i.get(k) for k in (
               "points", "baked_points", "rays_cast", "bake_seconds", "estimated_seconds",
               "estimated_rays", "root_cells", "error_rms", "hard_leaves", "bounds_min",
               "bounds_max")}}
    if hasattr(amap, "root"):
        out["region_volume"] = float(i["root_cells"] * np.prod(amap.root))
    out.update(reference_error(scene, amap, p, args.points, args.reference))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--mode", default="ADAPTIVE", choices=("ADAPTIVE", "UNIFORM"))
    ap.add_argument("--points", type=int, default=400)
    ap.add_argument("--reference", type=int, default=4096)
    ap.add_argument("--turns", default="0,45")
    ap.add_argument("--root-factor", type=float, default=None)
    ap.add_argument("--max-minutes", type=float, default=600.0)
    args = ap.parse_args()
    length, frames, res = (20.0, 10, (640, 360)) if args.quick else (150.0, 100, (1920, 1080))
    rain_addon.register()
    if args.root_factor is not None:
        from rain_addon.blender import bake_adaptive
        bake_adaptive.ROOT_FACTOR = args.root_factor
    print(f"{os.cpu_count()} cores; camera flying {length:g} m over {frames} frames at "
          f"{res[0]}x{res[1]}, map type {args.mode}"
          + (f", root cells {args.root_factor:g} lattice spacings" if args.root_factor else ""))
    for turn in (float(t) for t in args.turns.split(",")):
        scene = flight_scene(turn, length, frames, res)
        scene.rain.map_mode = args.mode
        scene.rain.max_bake_minutes = args.max_minutes  # bake it whatever the machine's load
        p = api.params_from_scene(scene)
        o = bake_in_child(scene, p, args)
        if "error" in o:
            print(f"\nturned {turn:g} deg: {o['error']}")
            continue
        lo, hi = np.array(o["bounds_min"]), np.array(o["bounds_max"])
        ext = hi - lo
        print(f"\nturned {turn:g} deg: box {ext[0]:.1f} x {ext[1]:.1f} x {ext[2]:.1f} m "
              f"({np.prod(ext):,.0f} m3)" + (
                  f", baked region {o['root_cells']:,} root cells = "
                  f"{o['region_volume']:,.0f} m3" if "region_volume" in o else
                  f", {o['baked_points']:,} of {o['points']:,} lattice points cast"))
        print(f"  {o['points']:,} map points, {o['rays_cast'] / 1e6:,.1f} M rays, bake "
              f"{o['bake_seconds']:.1f} s (estimate {o['estimated_seconds']:.1f} s, ratio "
              f"{o['bake_seconds'] / o['estimated_seconds']:.2f}), {o['updates']} progress "
              f"updates, longest wait {o['max_gap']:.2f} s")
        print(f"  peak memory {o['peak_above'] / 2**20:,.0f} MiB above the "
              f"{o['rss0'] / 2**20:,.0f} MiB held at the start "
              f"({o['peak_above'] / max(o['points'], 1):,.0f} bytes per map point)")
        print(f"  error against {args.reference} directions at {o['ref_points']} near-region "
              f"points: RMS {o['rms_E'] * 100:.3f}%, max {o['max_E'] * 100:.3f}% of E_open; "
              f"bake's own estimate {o['error_rms'] * 100:.3f}% of E_soc; "
              f"{o['covered'] * 100:.1f}% of them in baked cells")
    rain_addon.unregister()


if __name__ == "__main__":
    main()

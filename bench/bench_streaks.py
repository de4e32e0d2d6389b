"""Streak-layer benchmark (issue 4): one frame of 100k streaks generated and uploaded, and
memory over a 250-frame animation.

    .venv/bin/python -m bench.bench_streaks [--frames 250] [--repeats 15] [--res 3840 2160]
                                               [--rate 100] [--lens 50] [--wind 0 0]
                                               [--exact-repeats 0] [--exact-spacing 1.0]
                                               [--exact-options]

Scene: a ground plane and a few roofs (rain shadow), a 50 mm camera at 3840x2160, 100 mm/h
(more than 100k resolvable drops, so the default drop budget of 100,000 caps the layer), a
synthetic 61x61x11 ambient-light map (per-drop E_R). Prints the median and best of the
per-frame work split into: reading inputs (settings, stored maps), cell query, generation
(hashing the drops of those cells), culling (frustum, per-drop visible distance, rain shadow,
drop budget), light (E_R from the map, width, opacity), quad build, upload (the position and
two face attributes), and frame_set() as a whole (all add-on handlers). Target: cells through
upload <= 30 ms. Then what keeping the mesh's bounds right costs (the positions tag, and the
evaluation that recomputes them). Then steps through --frames
frames and prints the process RSS (VmRSS from /proc/self/status) at the start and end and its
peak in between: the layer should not grow.

Then, with ``--exact-repeats N`` (N > 0; 3 for the report), Exact Near Walls (issue 14,
target 4: a frame with the exact answers <= 1.5x the same frame without them): the same scene
with two buildings along the street, an adaptive map of the camera's near region baked with
Exact Near Walls on at ``--exact-spacing`` (1 m: the default 0.5 m bakes 4x longer for the
same share of drops in hard cells), then per round the same frame's streaks (streaks.update:
cells through upload) with the map's exact evaluator attached and detached (what Exact Near
Walls off does to a frame's light: the interpolant in the hard cells), in alternating order;
medians of the wall time and of the CPU time of the process and its fork workers (the exact
answers are cast there). Prints the drops in hard cells, the ratio, the cost per hard drop
and the error the interpolant makes against the exact answers of the frame. With
``--exact-options``, cheaper ways to those answers against them (exact_options).
Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_bench_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import rain_addon  # noqa: E402
from rain_addon import api  # noqa: E402
from rain_addon.blender import map_store, streaks  # noqa: E402
from rain_addon.physics.ambient_map import AmbientMap  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _mesh(name, verts, faces):
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


#: The scene's lone roofs (open squares 3 m wide: centre (x, y) and height z, m).
ROOFS = (((-4.0, 2.0), 3.0), ((3.0, 6.0), 4.0), ((-2.0, 12.0), 5.0))


def build_scene(res, rate: float = 100.0, lens: float = 50.0,
                wind=(0.0, 0.0)) -> bpy.types.Scene:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    _mesh("ground", [(-80, -80, 0), (80, -80, 0), (80, 80, 0), (-80, 80, 0)], [(0, 1, 2, 3)])
    for i, ((x, y), z) in enumerate(ROOFS):
        _mesh(f"roof{i}", [(x - 1.5, y - 1.5, z), (x + 1.5, y - 1.5, z), (x + 1.5, y + 1.5, z),
                           (x - 1.5, y + 1.5, z)], [(0, 1, 2, 3)])
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = lens
    cam.location = (0.0, -8.0, 1.6)
    cam.rotation_euler = (np.pi / 2, 0.0, 0.0)
    sc.collection.objects.link(cam)
    sc.camera = cam
    # Animated, so the memory loop also moves the camera.
    cam.keyframe_insert("location", frame=1)
    cam.location = (3.0, 4.0, 1.8)
    cam.keyframe_insert("location", frame=250)
    sc.frame_start, sc.frame_end = 1, 250
    sc.render.resolution_x, sc.render.resolution_y = res
    sc.render.resolution_percentage = 100
    sc.rain.rain_rate = rate
    sc.rain.wind = wind
    sc.rain.drop_budget = 100_000
    shape = (61, 61, 11)
    amap = AmbientMap(origin=np.array([-30.0, -20.0, -1.0]), spacing=np.ones(3),
                      E=np.zeros(shape), valid=np.ones(shape, bool))
    g = amap.points()
    amap.E[:] = (4000 + 30 * g[:, 0] + 200 * g[:, 2]).reshape(shape)
    map_store.store_map(sc, amap)
    return sc


def bounds_cost(sc, repeats: int) -> None:
    """What keeping the mesh's bounds right costs (EEVEE culls by them). The positions are
    written as write_mesh writes them (the position attribute), moved by 1 m each time, then
    each way of telling Blender: its own cost, the evaluation after it (which recomputes the
    bounds, and the normals, when the positions were tagged as changed), and whether the
    evaluated bound box then holds the positions. Medians, wall and process CPU time."""
    from mathutils import Matrix
    ob = streaks._object(sc)
    me = ob.data
    pos = next(iter(streaks._BUFFERS.values()))[0].reshape(-1, 3).copy()
    ident = Matrix.Identity(4)
    ways = (("update_tag() alone", lambda p: None), ("me.update()", lambda p: me.update()),
            ("vertices[0].co = itself (write_mesh)",
             lambda p: setattr(me.vertices[0], "co", me.vertices[0].co)),
            ("me.transform(identity)", lambda p: me.transform(ident)),
            ("vertices.foreach_set('co') instead", lambda p: me.vertices.foreach_set("co", p)))
    print(f"bounds ({len(me.vertices):,} vertices; medians, wall / CPU ms):")
    for k, (name, way) in enumerate(ways):
        rows, right = [], True
        for i in range(repeats):
            p = (pos + np.float32(k * repeats + i + 1)).ravel()
            me.attributes["position"].data.foreach_set("vector", p)
            t0, c0 = time.perf_counter(), time.process_time()
            way(p)
            me.update_tag()
            t1, c1 = time.perf_counter(), time.process_time()
            bpy.context.view_layer.update()
            bb = np.array(ob.evaluated_get(bpy.context.evaluated_depsgraph_get()).bound_box)
            rows.append([t1 - t0, c1 - c0, time.perf_counter() - t1, time.process_time() - c1])
            q = p.reshape(-1, 3)
            right &= bool(np.allclose(bb.min(0), q.min(0), atol=1e-3)
                          and np.allclose(bb.max(0), q.max(0), atol=1e-3))
        m = np.median(np.array(rows), axis=0) * 1e3
        print(f"  {name:<38} call {m[0]:7.2f} / {m[1]:7.2f}   evaluation {m[2]:5.2f} / "
              f"{m[3]:5.2f}   bounds {'right' if right else 'STALE'}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=250)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--res", type=int, nargs=2, default=(3840, 2160))
    ap.add_argument("--rate", type=float, default=100.0, help="rain rate, mm/h")
    ap.add_argument("--lens", type=float, default=50.0, help="focal length, mm")
    ap.add_argument("--wind", type=float, nargs=2, default=(0.0, 0.0), help="m/s")
    ap.add_argument("--exact-repeats", type=int, default=0,
                    help="rounds of the Exact Near Walls comparison (0, the default: skip it; "
                         "bench.report reads this command's last lines)")
    ap.add_argument("--exact-spacing", type=float, default=1.0,
                    help="lattice spacing (m) of that comparison's map")
    ap.add_argument("--exact-options", action="store_true",
                    help="also measure cheaper ways to the exact answers (a cache, fewer "
                         "directions, faint drops) against them")
    a = ap.parse_args(argv)
    rain_addon.register()
    sc = build_scene(tuple(a.res), a.rate, a.lens, tuple(a.wind))
    t0 = time.perf_counter()
    api.build_streaks(sc)
    print(f"build_streaks (rain-shadow bake, mesh, layer): {time.perf_counter() - t0:.2f} s, "
          f"{len(streaks.load_shadow(sc).maps)} rain-shadow map(s)")
    keys = ("inputs", "cells", "generate", "cull", "light", "quads", "upload")
    rows, total, cpu = [], [], []
    for i in range(a.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        sc.frame_set(10 + i)
        total.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        rows.append([streaks.LAST_TIMINGS[k] for k in keys])
    T = np.array(rows) * 1e3
    L = streaks.LAST_TIMINGS
    d = api.streaks_for_frame(sc, sc.frame_current)
    print(f"streaks in the frame: {L['count']:,} (of {round(d['count_total']):,} resolvable; "
          f"budget scale {d['budget_scale']:.3f}); mesh capacity "
          f"{len(streaks._object(sc).data.polygons):,} quads; light from {d['light_source']}")
    print(f"{'step':<10}{'median ms':>10}{'best ms':>10}")
    for k, col in zip(keys, T.T):
        print(f"{k:<10}{np.median(col):>10.2f}{col.min():>10.2f}")
    work = T[:, 1:].sum(axis=1)
    print(f"{'streaks':<10}{np.median(work):>10.2f}{work.min():>10.2f}   "
          "(cells..upload; target <= 30 ms)")
    ft = np.array(total) * 1e3
    print(f"{'frame_set':<10}{np.median(ft):>10.2f}{ft.min():>10.2f}   (all handlers)")
    ct = np.array(cpu) * 1e3
    print(f"{'cpu time':<10}{np.median(ct):>10.2f}{ct.min():>10.2f}   (process CPU time of "
          f"frame_set: the work without other processes' share; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")

    bounds_cost(sc, a.repeats)
    r0 = rss_mb()
    trace = []
    t0 = time.perf_counter()
    for f in range(1, a.frames + 1):
        sc.frame_set(f)
        if f % 50 == 0 or f == 1:
            trace.append(f"{f}:{rss_mb():.1f}")
    el = time.perf_counter() - t0
    print(f"animation: {a.frames} frames in {el:.1f} s ({el / a.frames * 1e3:.1f} ms/frame); "
          f"RSS start {r0:.1f} MB, end {rss_mb():.1f} MB")
    print("RSS MB by frame: " + "  ".join(trace))
    if a.exact_repeats > 0:
        exact_cost(tuple(a.res), a.rate, a.exact_spacing, a.exact_repeats, a.exact_options)
    rain_addon.unregister()


#: The Exact Near Walls scene's two buildings (closed boxes: min and max corner, m).
BUILDINGS = (("building_left", (-9.0, -4.0, 0.0), (-4.0, 30.0, 8.0)),
             ("building_right", (3.5, -4.0, 0.0), (8.0, 30.0, 6.0)))


def exact_scene(res, rate: float, spacing: float) -> bpy.types.Scene:
    """build_scene with the two buildings along the street, set for an adaptive map with
    Exact Near Walls at ``spacing`` (m)."""
    from tests.blender.scenes import box
    sc = build_scene(res, rate)
    for name, lo, hi in BUILDINGS:
        box(sc, name, lo, hi)
    sc.rain.map_mode, sc.rain.map_exact, sc.rain.lattice_spacing = "ADAPTIVE", True, spacing
    return sc


def exact_cost(res, rate: float, spacing: float, repeats: int, options: bool = False) -> None:
    """Issue 14, target 4: one frame's streaks with and without the exact answers."""
    sc = exact_scene(res, rate, spacing)
    t0 = time.perf_counter()
    api.bake_ambient_map(sc, progress=lambda f, m: None)
    bake_s = time.perf_counter() - t0
    api.build_streaks(sc)
    amap = map_store.load_map(sc)
    info = amap.info
    vol = float(np.prod(amap.leaf_sizes()[amap.leaf_hard], axis=1).sum())
    print(f"exact near walls: adaptive map at {spacing:g} m baked in {bake_s:.1f} s "
          f"({info['hard_leaves']:,} hard leaves of {info['leaves']:,}, {vol:,.0f} m^3; "
          f"{info['directions']} directions)")
    exact = amap.exact
    seen = {}

    def recording(P):
        E = exact(P)
        seen["P"], seen["E"] = np.array(P), np.array(E)
        return E
    rows = {"on": [], "off": []}
    cpus = {"on": [], "off": []}
    light = {"on": [], "off": []}
    for i in range(repeats):
        amap.attach_exact(None)
        sc.frame_set(10 + i)
        for mode in (("on", "off") if i % 2 == 0 else ("off", "on")):
            amap.attach_exact(recording if mode == "on" else None)
            t0, c0 = time.perf_counter(), _cpu()
            streaks.update(sc)
            rows[mode].append(time.perf_counter() - t0)
            cpus[mode].append(_cpu() - c0)
            light[mode].append(streaks.LAST_TIMINGS["light"])
    amap.attach_exact(exact)
    n, nh = streaks.LAST_TIMINGS["count"], len(seen["P"])
    on, off = np.median(rows["on"]) * 1e3, np.median(rows["off"]) * 1e3
    c_on, c_off = np.median(cpus["on"]) * 1e3, np.median(cpus["off"]) * 1e3
    print(f"  frame {9 + repeats}: {n:,} drops, {nh:,} in hard cells ({nh / n:.0%}); "
          f"{repeats} rounds, medians, ms of wall time and of CPU time (this process and its "
          f"fork workers; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    print(f"  streaks (cells..upload) with the exact answers {on:9.1f} wall {c_on:9.1f} CPU "
          f"(light {np.median(light['on']) * 1e3:.1f} wall)")
    print(f"  streaks (cells..upload) without them         {off:9.1f} wall {c_off:9.1f} CPU "
          f"(light {np.median(light['off']) * 1e3:.1f} wall)")
    print(f"  ratio {on / off:.1f}x wall, {c_on / c_off:.1f}x CPU (target <= 1.5x); per hard "
          f"drop {(on - off) / max(nh, 1):.3f} ms wall, {(c_on - c_off) / max(nh, 1):.3f} ms CPU")
    Ei = amap.sample(seen["P"], exact=False)
    d = (Ei - seen["E"]) / max(float(seen["E"].max()), 1e-12)
    print(f"  the interpolant against the exact answers at those drops (of the frame's largest "
          f"E): {_errors(d)}")
    if options:
        exact_options(sc, amap, exact, seen["P"], seen["E"], 9 + repeats)


def _cpu() -> float:
    """CPU seconds of this process and of its children that have been waited for (the fork
    workers of the casts are joined before the casts return)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _errors(d) -> str:
    return (f"RMS {np.sqrt(np.mean(d ** 2)):.2%}, p99 {np.quantile(np.abs(d), 0.99):.2%}, "
            f"max {np.abs(d).max():.2%}")


def exact_options(sc, amap, exact, P, E, frame, sample: int = 2000) -> None:
    """Ways to make the exact answers cheaper, each against the exact answers E at the hard
    drops P of ``frame`` (errors as fractions of the frame's largest E): a per-shot cache
    keyed by the position quantised to q (its value the exact answer at the cell's centre:
    the error, and how many of the next frame's hard drops would find their key), fewer
    directions (``sample`` of the drops: time and error), and how faint the hard drops are
    (opacity: what skipping the faint ones could save)."""
    import dataclasses
    import json
    from rain_addon.blender.bake_paced import evaluate
    from rain_addon.blender.settings import params_from_scene
    from rain_addon.blender.sky_light import occluder
    from rain_addon.physics.directions import overcast_directions
    Emax = max(float(E.max()), 1e-12)
    amap.attach_exact(None)
    nxt = api.streaks_for_frame(sc, frame + 1)
    Pn = nxt["positions"][amap.hard(nxt["positions"])]
    here = api.streaks_for_frame(sc, frame)
    alpha = here["opacity"][amap.hard(here["positions"])]
    amap.attach_exact(exact)
    print("  options against those exact answers:")
    for q in (0.05, 0.1, 0.2):
        K = np.floor(P / q)
        Ec = exact((K + 0.5) * q)
        keys = {tuple(k) for k in K.astype(np.int64).tolist()}
        kn = np.floor(Pn / q).astype(np.int64).tolist()
        found = np.mean([tuple(k) in keys for k in kn])
        print(f"    cache at q = {q:g} m: {len(keys):,} keys for {len(P):,} drops, "
              f"{found:.0%} of frame {frame + 1}'s hard drops find theirs; "
              f"{_errors((Ec - E) / Emax)}")
    p = params_from_scene(sc)
    p = dataclasses.replace(p, **json.loads(amap.info.get("map_params", "{}")))
    occ = occluder(sc)
    s = np.random.default_rng(0).choice(len(P), min(sample, len(P)), replace=False)
    for n in (int(amap.info["directions"]), 192, 96, 48):
        t0 = time.perf_counter()
        En = evaluate(occ, P[s], overcast_directions(n, p.seed), p)[0]
        dt = time.perf_counter() - t0
        print(f"    {n:4d} directions: {dt / len(s) * 1e3:.3f} ms per drop (wall); "
              f"{_errors((En - E[s]) / Emax)}")
    # For scale: the exact answer and the interpolant against a dense reference.
    r = s[:500]
    Er = evaluate(occ, P[r], overcast_directions(4096, 12345), p)[0]
    Ei = amap.sample(P[r], exact=False)
    print(f"    against 4096 directions (seed 12345) at {len(r)} of them: the exact answer "
          f"{_errors((E[r] - Er) / Emax)}; the interpolant {_errors((Ei - Er) / Emax)}")
    q = np.quantile(alpha, [0.0, 0.1, 0.5, 0.9, 1.0])
    print(f"    opacity of the hard drops: min {q[0]:.4f}, 10% {q[1]:.4f}, median {q[2]:.4f}, "
          f"90% {q[3]:.4f}, max {q[4]:.4f}")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)

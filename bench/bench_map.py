"""Ambient-map benchmark (issue 2): rays per second, error against a dense reference for several
direction counts, and the default bake of the ~20k-triangle demo street.

    .venv/bin/python -m bench.bench_map
    .venv/bin/python -m bench.bench_map --targets [--repeats 3] [--only 1920]

--targets (issue 14, target 2): the default bake (Scene.rain's defaults, Map Type Adaptive)
against the uniform lattice of the same spacing, baked interleaved --repeats times in one
process (medians of wall time; rays are the same every time), on the demo street at its
camera's 640x360, 1280x720 and 1920x1080 near regions (0.5 m) and on the 5x5-block box city
(tests/blender/city.py) over (-61, -61, 0)..(61, 61, 26) m at 2 m. Error: at 400 uniform random
points of the map's box that are not inside geometry (street_points: 64 directions all blocked,
most from behind), against REF_DIRECTIONS direct casts, as % of E = E_open at the ground; the
adaptive map answers points in its hard leaves with its exact (direct) answer, as a drop gets.

Prints its figures; nothing is asserted (targets are read off the output).
"""

from __future__ import annotations

import os
import tempfile
import time

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_bench_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import rain_addon  # noqa: E402
from rain_addon import api  # noqa: E402
from rain_addon.demo.street import build_street_scene  # noqa: E402
from rain_addon.physics.directions import overcast_directions  # noqa: E402
from rain_addon.physics.illuminance import illuminance  # noqa: E402
from rain_addon.physics.sky import open_sky_illuminance  # noqa: E402

REF_DIRECTIONS = 16384


def street_points(scene, occ, n, lo, hi, seed=0):
    """Random points in the box that are not inside geometry (as the dense cast tells)."""
    rng = np.random.default_rng(seed)
    P = lo + rng.random((n * 2, 3)) * (np.asarray(hi) - lo)
    dirs = overcast_directions(64, 99)
    b, bf = occ.visibility(P, dirs)
    inside = b.all(axis=1) & (bf.sum(axis=1) > 32)
    return P[~inside][:n]


def _bake_pair(scene, bounds, repeats: int) -> dict:
    """Uniform and default adaptive bakes of scene, interleaved; {mode: (median s, map)}."""
    out = {"UNIFORM": [], "ADAPTIVE": []}
    for _ in range(repeats):
        for mode in out:
            scene.rain.map_mode = mode
            t = time.perf_counter()
            amap = api.bake_ambient_map(scene, bounds=bounds, progress=lambda f, m: None)
            out[mode].append((time.perf_counter() - t, amap))
    return {m: (float(np.median([t for t, _ in v])), v[-1][1]) for m, v in out.items()}


def targets(repeats: int, only: str = "") -> None:
    """The --targets table (see the module docstring); ``only``: the cases whose name holds
    it (e.g. "1920", "city")."""
    from tests.blender.city import build_city
    rain_addon.register()
    cases = [("demo street", r, None) for r in ((640, 360), (1280, 720), (1920, 1080))]
    cases.append(("box city 5x5", None, ((-61.0, -61.0, 0.0), (61.0, 61.0, 26.0))))
    print(f"{os.cpu_count()} cores; {repeats} interleaved bakes per map, median wall time")
    print("| scene | uniform: s, M rays, RMS, max | default adaptive: s, M rays, RMS, max, "
          "points cast at query | time ratio | ray ratio |")
    print("|---|---|---|---:|---:|")
    for name, res, bounds in cases:
        name = f"{name} {res[0]}x{res[1]}" if res else name
        if only not in name:
            continue
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        if res is None:
            build_city(scene, seed=0, blocks=5)
            scene.rain.lattice_spacing = 2.0
        else:
            build_street_scene(scene)
            scene.render.resolution_x, scene.render.resolution_y = res
        scene.rain.max_bake_minutes = 600.0
        p = api.params_from_scene(scene)
        occ = api.occluder(scene)
        E_open = float(open_sky_illuminance(p.ground_level, p)[0])
        got = _bake_pair(scene, bounds, repeats)
        blo, bhi = got["ADAPTIVE"][1].bounds
        Q = street_points(scene, occ, 400, blo, bhi, seed=5)
        ref_dirs = overcast_directions(REF_DIRECTIONS, 12345)
        Eq, _ = illuminance(Q[:, 2], ref_dirs, occ.visibility(Q, ref_dirs)[0], p)
        cells = []
        for mode in ("UNIFORM", "ADAPTIVE"):
            t, amap = got[mode]
            d = (amap.sample(Q) - Eq) / E_open
            cell = (f"{t:.2f} s, {amap.info['rays_cast'] / 1e6:.2f} M, "
                    f"{np.sqrt(np.mean(d * d)) * 100:.2f}%, {np.abs(d).max() * 100:.2f}%")
            if mode == "ADAPTIVE":
                cell += f", {amap.hard(Q).mean() * 100:.0f}% cast"
            cells.append(cell)
        (tu, um), (ta, am) = got["UNIFORM"], got["ADAPTIVE"]
        print(f"| {name} | {cells[0]} | {cells[1]} | {ta / tu:.2f} | "
              f"{am.info['rays_cast'] / um.info['rays_cast']:.2f} |", flush=True)
    rain_addon.unregister()


def main() -> None:
    import argparse
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", default="", help="with --targets: the cases whose name holds it")
    args = ap.parse_args()
    if args.targets:
        return targets(args.repeats, args.only)
    rain_addon.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    info = build_street_scene(scene)
    p = api.params_from_scene(scene)
    print(f"demo street: {info['triangles']:,} triangles; E = {p.sky_illuminance:.0f} lux, "
          f"R = {p.rain_rate} mm/h; {os.cpu_count()} cores")
    t = time.perf_counter()
    occ = api.occluder(scene)
    print(f"gather triangles + build BVHTree: {time.perf_counter() - t:.3f} s")

    lo, hi = (np.asarray(v, float) for v in info["bounds"])
    P = street_points(scene, occ, 400, lo, hi)
    ref_dirs = overcast_directions(REF_DIRECTIONS, 12345)
    t = time.perf_counter()
    b, _ = occ.visibility(P, ref_dirs)
    t_ref = time.perf_counter() - t
    E_ref, _ = illuminance(P[:, 2], ref_dirs, b, p)
    cast = int(occ.candidate_distances(P - occ.origin, ref_dirs).astype(bool).sum())
    print(f"reference: {len(P)} points x {REF_DIRECTIONS} directions, {cast:,} rays cast "
          f"(of {len(P) * REF_DIRECTIONS:,}) in {t_ref:.2f} s = {cast / t_ref / 1e6:.2f} M rays/s "
          f"on {os.cpu_count()} workers")
    for w in (1, os.cpu_count()):
        t = time.perf_counter()
        occ.visibility(P[:200], ref_dirs[:2048], workers=w)
        dt = time.perf_counter() - t
        c = int(occ.candidate_distances(P[:200] - occ.origin, ref_dirs[:2048]).astype(bool).sum())
        print(f"  {w} worker(s): {c / dt / 1e6:.2f} M rays/s")

    print("\nsky_illuminance error against the reference (relative to E), street points:")
    print(f"{'directions':>10} {'RMS %':>8} {'max %':>8} {'time s':>8}")
    Es = p.sky_illuminance
    for M in (32, 64, 128, 256, 384, 512, 1024, 2048):
        t = time.perf_counter()
        E = api.sky_illuminance(P, scene, directions=M, occluder_=occ)
        dt = time.perf_counter() - t
        d = (E - E_ref) / Es
        print(f"{M:>10} {np.sqrt(np.mean(d * d)) * 100:>8.3f} {np.abs(d).max() * 100:>8.3f} "
              f"{dt:>8.3f}")

    E_open = float(open_sky_illuminance(0.0, p)[0])
    for res in ((640, 360), (1280, 720), (1920, 1080)):
        scene.render.resolution_x, scene.render.resolution_y = res
        for mode in ("ADAPTIVE", "UNIFORM"):
            scene.rain.map_mode = mode
            what = ("the default bake (Scene.rain defaults: adaptive map, root cells of twice "
                    f"the {scene.rain.lattice_spacing:g} m lattice spacing refined to half of "
                    "it within the budget)" if mode == "ADAPTIVE" else
                    f"the uniform lattice ({scene.rain.lattice_spacing:g} m, the paper's map)")
            print(f"\n{what} of the street at {res[0]}x{res[1]}, over the camera near region "
                  "across the frame range:")
            t = time.perf_counter()
            amap = api.bake_ambient_map(scene, progress=lambda f, m: None)
            dt = time.perf_counter() - t
            i = amap.info
            blo, bhi = amap.bounds
            Q = street_points(scene, occ, 400, blo, bhi, seed=5)
            bq, _ = occ.visibility(Q, ref_dirs)
            Eq, _ = illuminance(Q[:, 2], ref_dirs, bq, p)
            t = time.perf_counter()
            Em = amap.sample(Q)
            t_q = time.perf_counter() - t
            d = Em - Eq
            rms, mx = np.sqrt(np.mean(d * d)), np.abs(d).max()
            print(f"  {i['points']:,} points x {i['directions']} directions, "
                  f"{i['rays_cast']:,} rays cast, {dt:.2f} s wall ({os.cpu_count()} cores)")
            print(f"  measured error at {len(Q)} random points: RMS {rms / Es * 100:.3f}% of "
                  f"E_soc ({rms / E_open * 100:.3f}% of the open-sky E_open = {E_open:.0f} "
                  f"lux), max {mx / Es * 100:.3f}% of E_soc")
            print(f"  the bake's own estimate: {i['error_rms'] * 100:.3f}% of E_soc (sampling "
                  f"{i['error_sampling_rms'] * 100:.3f}%, interpolation "
                  f"{i['error_interp_rms'] * 100:.3f}%)")
            cast = None
            if getattr(amap, "exact", None) is not None:
                hq = amap.hard(Q)
                di = amap.sample(Q, exact=False) - Eq
                cast = t_q / max(int(hq.sum()), 1)
                irms = np.sqrt(np.mean(di * di)) / Es
                print(f"  exact near walls: {hq.mean() * 100:.1f}% of the points lie in hard "
                      f"leaves and cast their own {i['directions']} rays ({cast * 1e3:.2f} ms "
                      f"per cast point); the interpolant alone: RMS {irms * 100:.3f}%, max "
                      f"{np.abs(di).max() / Es * 100:.2f}% of E_soc")
            # What a frame of streaks pays to read it: 100k drops, the map as stored.
            D = blo + np.random.default_rng(3).random((100_000, 3)) * (bhi - blo)
            m = api.ambient_map(scene)
            ts = []
            for _ in range(4):
                t = time.perf_counter()
                m.sample(D, exact=False) if mode == "ADAPTIVE" else m.sample(D)
                ts.append(time.perf_counter() - t)
            first = " (it builds its lookup lattice)" if mode == "ADAPTIVE" else ""
            print(f"  sampling 100k drops: {ts[0] * 1e3:.1f} ms the first time{first}, then "
                  f"{np.median(ts[1:]) * 1e3:.1f} ms" + (
                      " (the interpolant; drops in hard leaves add the cast time above each)"
                      if cast is not None else ""))
    scene.rain.map_mode = "ADAPTIVE"
    rain_addon.unregister()


if __name__ == "__main__":
    main()

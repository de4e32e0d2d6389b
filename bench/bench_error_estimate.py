"""The maps' own error estimates against measured errors, and the maps against closed forms.

    .venv/bin/python -m bench.bench_error_estimate [--seeds 0-7] [--only city,canyon,wall,hard]

For each seed (Scene.rain.seed: it moves the bake's direction sets and its check points), on
the 2 m lattice of the tests:
- city: the box city of tests/blender/test_adaptive_bake.py (3x3 blocks), the uniform lattice,
  the adaptive map at the uniform lattice's cost and the default adaptive map, RMS at 400 street
  points against dense casts (2048 directions, bench/city.py reference), fractions of E_open;
- canyon: the demo street canyon, adaptive and uniform, RMS at 500 points (fractions of E_soc);
- wall: a long 10 m wall at 4 and 50 mm/h, both maps, RMS, worst and mean error at 400 points
  against the closed form (tests/closed_forms.py), fractions of E_open;
- hard: the closed-form points of tests/blender/test_hard_cases_map.py (a wall face, the roof,
  a grazing point, the open well's axis), direct casts and both maps, % of E_open.
Each line gives the bake's estimate and estimate / measured. Prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_bench_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import rain_addon  # noqa: E402
from bench.options import equal_cost_options  # noqa: E402
from tests import closed_forms as cf  # noqa: E402
from tests.blender.city import build_city, reference, region_points, street_points  # noqa: E402
from rain_addon import api  # noqa: E402
from rain_addon.physics.sky import open_sky_illuminance  # noqa: E402
from tests.blender import scenes  # noqa: E402


def _fresh(seed, mode="ADAPTIVE"):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.rain.lattice_spacing, sc.rain.seed, sc.rain.map_mode = 2.0, seed, mode
    return sc


def _rms(sc, amap, Q, unit):
    p = api.params_from_scene(sc)
    Eref, inside = reference(api.occluder(sc), Q, p, 2048, with_inside=True)
    e = (amap.sample(Q) - Eref)[~inside] / unit
    return float(np.sqrt(np.mean(e ** 2)))


def city(seed):
    from rain_addon.blender import bake, bake_adaptive
    sc = _fresh(seed)
    c = build_city(sc, seed=0, blocks=3)
    p = api.params_from_scene(sc)
    Eo = float(open_sky_illuminance(p.ground_level, p)[0])
    Q = street_points(400, c["bounds"], c["boxes"], seed=8)
    bakes = [("uniform lattice", bake.bake_iter, {}),
             ("adaptive, equal cost", bake_adaptive.bake_iter,
              equal_cost_options(2.0)),
             ("adaptive, default", bake_adaptive.bake_iter, {})]
    for name, it, kw in bakes:
        amap = api.run_to_end(it(sc, p, bounds=c["bounds"], **kw))
        rms = _rms(sc, amap, Q, Eo)
        est = amap.info["error_rms"] * p.sky_illuminance / Eo
        print(f"seed {seed} city {name}: RMS {rms:.3%} estimate {est:.3%} ({est / rms:.2f}x)")


def canyon(seed):
    from rain_addon.demo.street import build_canyon
    for mode in ("ADAPTIVE", "UNIFORM"):
        sc = _fresh(seed, mode)
        d = build_canyon(sc, detail=0.5)
        lo, hi = (np.asarray(b, float) for b in d["bounds"])
        bounds = (lo + (0.3, 0, 0), hi - (0.3, 0, 0))
        amap = api.bake_ambient_map(sc, bounds=bounds)
        rms = _rms(sc, amap, region_points(500, bounds, seed=2), sc.rain.sky_illuminance)
        est = amap.info["error_rms"]
        print(f"seed {seed} canyon {mode.lower()}: RMS {rms:.3%} of E_soc estimate {est:.3%} "
              f"({est / rms:.2f}x)")


def wall(seed):
    H = 10.0
    bounds = ((-6.0, -12.0, 0.5), (6.0, -0.2, 8.0))
    for mode in ("UNIFORM", "ADAPTIVE"):
        for rate in (4.0, 50.0):
            sc = _fresh(seed, mode)
            sc.rain.rain_rate = rate
            scenes.box(sc, "Wall", (-2000, 0, 0), (2000, 0.5, H))
            amap = api.bake_ambient_map(sc, bounds=bounds)
            Q = region_points(400, bounds, seed=5)
            sky = cf.Sky(sc.rain)
            ref = []
            for q in Q:
                b, k = cf.wall(-q[1], H - q[2])
                ref.append(sky.E(q[2], lambda mu, b=b: 1.0 - b(mu), k))
            Eo = sky.E_open(0.0)
            e = (amap.sample(Q) - np.array(ref)) / Eo
            rms = float(np.sqrt(np.mean(e ** 2)))
            est = amap.info["error_rms"] * sc.rain.sky_illuminance / Eo
            print(f"seed {seed} wall {mode.lower()} {rate:g} mm/h: RMS {rms:.3%} worst "
                  f"{np.abs(e).max():.3%} mean {e.mean():+.3%} estimate {est:.3%} "
                  f"({est / rms:.2f}x)")


def hard(seed):
    for mode in ("UNIFORM", "ADAPTIVE"):
        sc = _fresh(seed, mode)
        scenes.box(sc, "Block", (-4, -4, 0), (4, 4, 8))
        scenes.plane(sc, "Ground", (-30, -30), (30, 30), 0.0)
        amap = api.bake_ambient_map(sc, bounds=((-10, -10, 0), (10, 10, 10)))
        sky = cf.Sky(sc.rain)
        on = np.array([[0.0, 0.0, 8.0], [4.0, 0.0, 3.0], [4.0, 4.0, 8.0]])
        ref = np.array([sky.E_open(8.0), sky.E_open(3.0) / 2, sky.E_open(8.0)])
        Eo = sky.E_open(0.0)
        print(f"seed {seed} {mode.lower()} roof / wall face / roof corner: direct "
              f"{np.round((api.sky_illuminance(on, sc) - ref) / Eo * 100, 3)} map "
              f"{np.round((amap.sample(on) - ref) / Eo * 100, 3)} % E_open")
        sc = _fresh(seed, mode)
        scenes.no_extinction(sc)
        E = sc.rain.sky_illuminance
        scenes.box(sc, "Wall", (-100, -0.5, 0), (100, 0.0, 20))
        P = np.array([[0.0, 1e-4, 1.0], [10.0, 1e-4, 5.0]])
        amap = api.bake_ambient_map(sc, bounds=((-4, 0.0, 0), (12, 8, 8)))
        print(f"seed {seed} {mode.lower()} grazing: direct "
              f"{np.round((api.sky_illuminance(P, sc) - E / 2) / E * 100, 3)} map "
              f"{np.round((amap.sample(P) - E / 2) / E * 100, 3)} % E")
        sc = _fresh(seed, mode)
        scenes.no_extinction(sc)
        v = [(x, y, z) for x in (-3, 3) for y in (-3, 3) for z in (0, 6)]
        f = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4)]
        scenes.mesh_object(sc, "Well", v, f)
        fin_v = [(8, 0, 0), (8, 0, 5), (12, 0, 0), (12, 0, 5), (8, 4, 0), (8, 4, 5), (5, -3, 0),
                 (5, -3, 5)]
        scenes.mesh_object(sc, "Fin", fin_v, [(0, 2, 3, 1), (0, 1, 5, 4), (0, 6, 7, 1)])
        sky = cf.Sky(sc.rain)
        P = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 3.0]])
        ref = np.array([sky.E(z, *cf.square_opening(3.0, 6.0 - z)) for z in P[:, 2]])
        amap = api.bake_ambient_map(sc, bounds=((-5, -5, 0), (14, 6, 7)))
        print(f"seed {seed} {mode.lower()} well axis: direct "
              f"{np.round((api.sky_illuminance(P, sc) - ref) / E * 100, 3)} map "
              f"{np.round((amap.sample(P) - ref) / E * 100, 3)} % E")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-7")
    ap.add_argument("--only", default="city,canyon,wall,hard")
    a = ap.parse_args(argv)
    lo, _, hi = a.seeds.partition("-")
    seeds = range(int(lo), int(hi or lo) + 1)
    rain_addon.register()
    for part in a.only.split(","):
        for s in seeds:
            globals()[part](s)
            sys.stdout.flush()


if __name__ == "__main__":
    main()

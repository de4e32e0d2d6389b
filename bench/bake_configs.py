"""Bake configurations against the uniform lattice: rays, wall time, error at near-region points
(issue 14: how bake_adaptive's defaults were chosen; bench/report.md quotes it).

    .venv/bin/python -m bench.bake_configs SCENE 'CONFIGS'

SCENE: street640, street1280, street1920 (the demo street, its camera's near region at that
resolution, 0.5 m) or city3, city5 (the box city of tests/blender/city.py, 2 m; city3 over its
own 10 m box, city5 over (-61, -61, 0)..(61, 61, 26) m). CONFIGS: a JSON list of [name,
keywords]: "uniform" bakes bake.bake_iter, any other name bake_adaptive.bake_iter(**keywords)
({} is the default; "noise" sets adaptive_lattice.NOISE_ALLOWANCE). Error: at 800 points (the
street: uniform in random frames' near pyramids, bench_flight.near_points; the city: uniform in
its box) not inside geometry, against 4096 directions, % of E_open at the ground; 'hard' is
the share of them answered by direct casts; the three worst points follow. Nothing asserted.
"""
import json
import os
import sys
import tempfile
import time
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_bk_"))
import bpy
import numpy as np
import rain_addon
from rain_addon import api
from rain_addon.blender import bake, bake_adaptive
from rain_addon.demo.street import build_street_scene
from rain_addon.physics.sky import open_sky_illuminance
from tests.blender.city import build_city, reference
from bench.bench_flight import near_points

CONFIGS = json.loads(sys.argv[2])
which = sys.argv[1]
rain_addon.register()
bpy.ops.wm.read_factory_settings(use_empty=True)
sc = bpy.context.scene
bounds = None
if which.startswith("street"):
    build_street_scene(sc)
    w, h = {"street640": (640, 360), "street1280": (1280, 720), "street1920": (1920, 1080)}[which]
    sc.render.resolution_x, sc.render.resolution_y = w, h
else:
    blocks = 3 if which == "city3" else 5
    c = build_city(sc, seed=0, blocks=blocks)
    sc.rain.lattice_spacing = 2.0
    if blocks == 5:
        bounds = ((-61.0, -61.0, 0.0), (61.0, 61.0, 26.0))
    else:
        bounds = c["bounds"]
sc.rain.max_bake_minutes = 600
p = api.params_from_scene(sc)
occ = api.occluder(sc)
Eo = float(open_sky_illuminance(p.ground_level, p)[0])
rng = np.random.default_rng(5)
if bounds is None:
    P = near_points(sc, p, 1600, rng)
else:
    lo, hi = (np.asarray(b, float) for b in bounds)
    P = lo + rng.random((1600, 3)) * (hi - lo)
Eref, inside = reference(occ, P, p, 4096, with_inside=True)
P, Eref = P[~inside][:800], Eref[~inside][:800]
print(which, "points", len(P), flush=True)
from rain_addon.physics import adaptive_lattice  # noqa: E402
for name, kw in CONFIGS:
    adaptive_lattice.NOISE_ALLOWANCE = kw.pop("noise", 2.0)
    t = time.perf_counter()
    if name == "uniform":
        amap = api.run_to_end(bake.bake_iter(sc, p, bounds=bounds))
    else:
        amap = api.run_to_end(bake_adaptive.bake_iter(sc, p, bounds=bounds, **kw))
    dt = time.perf_counter() - t
    d = (amap.sample(P) - Eref) / Eo
    hard = float(amap.hard(P).mean()) if hasattr(amap, "hard") else 0.0
    i = amap.info
    print(f"{which} {name:12s} {dt:7.2f} s {i['rays_cast']/1e6:8.2f} Mrays pts {i['points']:>8,} "
          f"rms {np.sqrt(np.mean(d*d))*100:.3f}% max {np.abs(d).max()*100:.2f}% hard {hard:.0%} "
          f"est {i.get('error_rms',0)*p.sky_illuminance/Eo*100:.3f}%", flush=True)
    if hasattr(amap, "hard"):
        hq = amap.hard(P)
        k = np.argsort(-np.abs(d))[:3]
        worst = [(round(float(d[j]) * 100, 2), bool(hq[j]), tuple(np.round(P[j], 2))) for j in k]
        print("   worst:", worst,
              "max interp", round(float(np.abs(d[~hq]).max()) * 100, 2),
              "max hard", round(float(np.abs(d[hq]).max(initial=0)) * 100, 2))

"""Streaks lit by the scene's lights (issue 15): the numbers to meet.

    .venv/bin/python -m bench.bench_lights [--probes] [--phase] [--frame] [--spacing]
                                           [--determinism] [--samples 1024] [--repeats 9]
                                           [--bare-update]

--probes: E_R from each light (the add-on: physics/lights.py with its shadow lattice and rays)
  against Cycles' irradiance on a small diffuse probe facing the light at the same point
  (bench/lights_cycles.py), at points in a lamp's cone, at a spot's blend edge, in a penumbra,
  behind an occluder, close to area lights of each shape and spread, the hard cases, and four
  of them again in a scene of 1 cm units; the error is a fraction of that light's unoccluded
  value there (target 2%).
--phase: the water-sphere phase function (physics/drop_phase.py, averaged over the sun's disk,
  unpolarised like Cycles' glass) against the mean radiance of a Cycles glass sphere (IOR
  1.33) under a sun, at several scattering angles.
--frame: per-frame streak update (generation, lighting, upload: cells..upload as in
  bench_streaks) at 1920x1080, 100 mm/h, on a night street with 10 lights against the same
  frame with none, interleaved in one run (medians); target <= 2x. The update is called as
  the frame handler calls it: with the scene's depsgraph, evaluated first (untimed), as a
  frame change does before frame_change_post. --bare-update calls it without one (its first
  look at the depsgraph then evaluates the streak mesh the last update wrote, a cost the frame
  without lights, which never looks, does not pay: the earlier stops' protocol).
--spacing: the visibility lattice at half and at the map's spacing against exact rays at the
  frame's drops (error of the visible fraction, nodes cast).
--determinism: the same frame of the lit street in two fresh processes: identical arrays.
With no option, all five. Nothing is asserted; the figures go to bench/report.md.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import os
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_bench_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import rain_addon  # noqa: E402
from bench import lights_cycles as cy  # noqa: E402
from rain_addon.blender import light_visibility  # noqa: E402
from rain_addon.blender.settings import params_from_scene  # noqa: E402
from rain_addon.physics import drop_phase  # noqa: E402
from rain_addon.physics import lights as lt  # noqa: E402

R = math.radians


# --- Probes ---------------------------------------------------------------------------------

def _spot_blend_point(half, blend, frac, d):
    """A point at distance d below a spot (looking down) at ``frac`` of its blend band."""
    c = math.cos(half)
    phi = math.acos(c + frac * (1 - c) * blend)
    return (d * math.sin(phi), 0.0, 3.0 - d * math.cos(phi))


def cases():
    """(name, build(scene) -> None, point): each case's scene and drop position."""
    down = (0.0, 0.0, 0.0)
    edge = lambda sc: cy.box(sc, "edge", (-2, -2, 1.9), (0.0, 2, 2.0))   # noqa: E731
    return [
        ("point, in the open", lambda sc: cy.add_light(sc, "POINT", (0, 0, 3), energy=1000,
                                                       shadow_soft_size=0), (0.4, 0.2, 1.0)),
        ("point r 0.25, soft falloff, 0.6 m", lambda sc: cy.add_light(
            sc, "POINT", (0, 0, 3), energy=1000, shadow_soft_size=0.25), (0.2, 0.0, 2.45)),
        ("point r 0.25, no soft falloff, 0.6 m", lambda sc: cy.add_light(
            sc, "POINT", (0, 0, 3), energy=1000, shadow_soft_size=0.25,
            use_soft_falloff=False), (0.2, 0.0, 2.45)),
        ("spot 60, in its cone", lambda sc: cy.add_light(
            sc, "SPOT", (0, 0, 3), rotation=down, energy=1000, spot_size=R(60),
            spot_blend=0.3, shadow_soft_size=0), (0.3, 0.2, 1.0)),
        ("spot 60, half way up its blend", lambda sc: cy.add_light(
            sc, "SPOT", (0, 0, 3), energy=1000, spot_size=R(60), spot_blend=0.3,
            shadow_soft_size=0), _spot_blend_point(R(30), 0.3, 0.5, 2.0)),
        ("spot 60, a fifth up its blend", lambda sc: cy.add_light(
            sc, "SPOT", (0, 0, 3), energy=1000, spot_size=R(60), spot_blend=0.3,
            shadow_soft_size=0), _spot_blend_point(R(30), 0.3, 0.2, 2.0)),
        ("spot r 0.1 behind an edge (penumbra)", lambda sc: (edge(sc), cy.add_light(
            sc, "SPOT", (0, 0, 3), energy=1000, spot_size=R(120), spot_blend=0.1,
            shadow_soft_size=0.1)), (0.05, 0.0, 0.9)),
        ("point r 0.3 behind an edge (penumbra)", lambda sc: (edge(sc), cy.add_light(
            sc, "POINT", (0, 0, 3), energy=1000, shadow_soft_size=0.3)), (-0.05, 0.3, 1.0)),
        ("point behind an occluder (umbra)", lambda sc: (edge(sc), cy.add_light(
            sc, "POINT", (0, 0, 3), energy=1000, shadow_soft_size=0.1)), (-0.8, 0.0, 0.5)),
        ("square 1 m, 0.1 m below, off centre", lambda sc: cy.add_light(
            sc, "AREA", (0, 0, 1), energy=100, shape="SQUARE", size=1.0), (0.3, 0.1, 0.9)),
        ("rectangle 2 x 0.5, 0.3 m, past its end", lambda sc: cy.add_light(
            sc, "AREA", (0, 0, 1), energy=100, shape="RECTANGLE", size=2.0, size_y=0.5),
            (1.2, 0.1, 0.7)),
        ("disk 1 m, 0.05 m below", lambda sc: cy.add_light(
            sc, "AREA", (0, 0, 1), energy=100, shape="DISK", size=1.0), (0.2, 0.0, 0.95)),
        ("ellipse 1.2 x 0.4, 0.2 m", lambda sc: cy.add_light(
            sc, "AREA", (0, 0, 1), energy=100, shape="ELLIPSE", size=1.2, size_y=0.4),
            (0.3, 0.1, 0.8)),
        ("square, spread 60, 0.5 m", lambda sc: cy.add_light(
            sc, "AREA", (0, 0, 1), energy=100, shape="SQUARE", size=1.0, spread=R(60)),
            (0.3, 0.0, 0.5)),
        ("square, spread 60, 3 m", lambda sc: cy.add_light(
            sc, "AREA", (0, 0, 1), energy=100, shape="SQUARE", size=1.0, spread=R(60)),
            (0.5, 0.0, -2.0)),
        ("rectangle scaled x2, 1 m", lambda sc: cy.add_light(
            sc, "AREA", (0, 0, 1), scale=(2, 1, 1), energy=100, shape="RECTANGLE",
            size=1.0, size_y=0.5), (0.8, 0.3, 0.0)),
        ("sun 30 deg", lambda sc: cy.add_light(sc, "SUN", (0, 0, 5), rotation=(R(30), 0, 0),
                                               energy=3.0), (0.0, 0.0, 0.0)),
        ("sun 5 deg wide behind an edge", lambda sc: (edge(sc), cy.add_light(
            sc, "SUN", (0, 0, 5), energy=3.0, angle=R(5))), (0.02, 0.0, 1.0)),
        ("hard: drop 3 cm from a soft point light's centre", lambda sc: cy.add_light(
            sc, "POINT", (0, 0, 1), energy=1000, shadow_soft_size=0.1), (0.0, 0.0, 0.97)),
        ("hard: drop exactly at a soft point light's centre", lambda sc: cy.add_light(
            sc, "POINT", (0, 0, 1), energy=1000, shadow_soft_size=0.1), (0.0, 0.0, 1.0)),
        ("hard: light inside a box", lambda sc: (cy.box(sc, "shade", (-0.2, -0.2, 2.8),
                                                        (0.2, 0.2, 3.2)), cy.add_light(
            sc, "POINT", (0, 0, 3), energy=1000, shadow_soft_size=0.05)), (0.3, 0.0, 1.0)),
        ("hard: area light of size 0.001", lambda sc: cy.add_light(
            sc, "AREA", (0, 0, 1), energy=100, shape="SQUARE", size=0.001), (0.3, 0.0, 0.0)),
        ("hard: area light 1 km, 1 m below", lambda sc: cy.add_light(
            sc, "AREA", (0, 0, 1), energy=1e8, shape="SQUARE", size=1000.0), (5.0, 3.0, 0.0)),
        ("hard: spot 180, to the side", lambda sc: cy.add_light(
            sc, "SPOT", (0, 0, 3), energy=1000, spot_size=R(180), spot_blend=0.0,
            shadow_soft_size=0), (2.0, 0.0, 2.9)),
        ("hard: spot 1 (the least), on its axis", lambda sc: cy.add_light(
            sc, "SPOT", (0, 0, 3), energy=1000, spot_size=R(1), spot_blend=0.0,
            shadow_soft_size=0), (0.0, 0.0, 0.0)),
        ("colour: 2700 K, orange tint", lambda sc: cy.add_light(
            sc, "POINT", (0, 0, 3), energy=1000, shadow_soft_size=0, color=(1.0, 0.8, 0.6),
            use_temperature=True, temperature=2700.0), (0.0, 0.0, 1.0)),
        ("point, Normalize off, r 0.3", lambda sc: cy.add_light(
            sc, "POINT", (0, 0, 3), energy=100, shadow_soft_size=0.3, normalize=False),
            (0.0, 0.5, 1.0)),
        ("spot scaled (2, 1, 1), 25 deg off axis in x", lambda sc: cy.add_light(
            sc, "SPOT", (0, 0, 3), scale=(2, 1, 1), energy=1000, spot_size=R(60),
            spot_blend=0.2, shadow_soft_size=0), (2.0 * math.tan(R(25)), 0.0, 1.0)),
    ] + centimetre_cases()


#: Scene units per metre of the centimetre cases (unit scale 1 / CM).
CM = 100.0


def centimetre_cases():
    """Cases of the list in a scene of 1 cm units (scale 0.01): coordinates and sizes times
    100, and the power of the lights whose falloff Cycles computes in scene units times 10^4
    (what gives the metre scene's picture). The point is in scene units; ``ours`` reads the
    lights in metres."""
    k, k2 = CM, CM * CM
    edge = lambda sc: cy.box(sc, "edge", (-2 * k, -2 * k, 1.9 * k), (0.0, 2 * k, 2.0 * k))  # noqa
    return [
        ("cm scene: point r 0.25, soft falloff, 0.6 m", lambda sc: cy.add_light(
            sc, "POINT", (0, 0, 3 * k), energy=1000 * k2, shadow_soft_size=0.25 * k),
            (0.2 * k, 0.0, 2.45 * k)),
        ("cm scene: spot r 0.1 behind an edge (penumbra)", lambda sc: (edge(sc), cy.add_light(
            sc, "SPOT", (0, 0, 3 * k), energy=1000 * k2, spot_size=R(120), spot_blend=0.1,
            shadow_soft_size=0.1 * k)), (0.05 * k, 0.0, 0.9 * k)),
        ("cm scene: square 1 m, 0.1 m below, off centre", lambda sc: cy.add_light(
            sc, "AREA", (0, 0, k), energy=100 * k2, shape="SQUARE", size=k),
            (0.3 * k, 0.1 * k, 0.9 * k)),
        ("cm scene: point, Normalize off, r 0.3 (power as in metres)", lambda sc: cy.add_light(
            sc, "POINT", (0, 0, 3 * k), energy=100, shadow_soft_size=0.3 * k, normalize=False),
            (0.0, 0.5 * k, 1.0 * k)),
    ]


def ours(sc, point, exact_edges: bool):
    """The add-on's E (W/m^2, RGB), its unoccluded value and the direction to the light."""
    sc.rain.light_exact = exact_edges
    light_visibility.clear_cache()
    dg = bpy.context.evaluated_depsgraph_get()
    lights, vis = light_visibility.for_frame(sc, params_from_scene(sc), dg)
    assert len(lights) == 1
    P = np.asarray(point, float)[None] * sc.unit_settings.scale_length     # metres
    E, w = lt.illuminance(lights[0], P)
    V = vis(0, P)[0] if vis is not None else 1.0
    rgb = np.asarray(lights[0].color)
    return E[0] * V * rgb, E[0] * rgb, w[0]


def _error(name, mine, ref, open_) -> float:
    """|ours - Cycles| as a fraction of the unoccluded value (luminance; per channel for the
    colour case)."""
    y = lambda c: float(lt.LUMA @ c)  # noqa: E731
    if "colour" in name:
        return float(np.max(np.abs(mine - ref)) / max(np.max(open_), 1e-12))
    return abs(y(mine) - y(ref)) / max(y(open_), 1e-12)


def run_probes(samples: int) -> None:
    print(f"\n## E_R from lights against Cycles probes ({samples} samples x 64 px, direct "
          "light only)\n")
    print("| case | Cycles (W/m^2, Y) | ours, lattice (default) | error | ours, exact edges | "
          "error |")
    print("|---|---:|---:|---:|---:|---:|")
    worst = {False: 0.0, True: 0.0}
    for name, build, point in cases():
        sc = cy.empty_scene(samples)
        if name.startswith("cm scene"):
            sc.unit_settings.scale_length = 1.0 / CM   # length settings: their metre defaults
        build(sc)
        got = {mode: ours(sc, point, mode) for mode in (False, True)}
        ref = cy.probe_irradiance(sc, point, got[True][2])
        cells = []
        for mode in (False, True):
            mine, open_, _ = got[mode]
            err = _error(name, mine, ref, open_)
            if "exactly at" not in name:
                worst[mode] = max(worst[mode], err)
            cells.append(f"{float(lt.LUMA @ mine):.5g} | {100 * err:.2f}%")
        print(f"| {name} | {float(lt.LUMA @ ref):.5g} | " + " | ".join(cells) + " |")
    print(f"\nworst error, % of the light's unoccluded value (target 2%): lattice "
          f"{100 * worst[False]:.2f}, exact edges {100 * worst[True]:.2f} (the drop exactly at "
          "a light's centre left out: see its row)")


# --- The phase function against a glass sphere ------------------------------------------------

PHASE_ANGLES = (10, 30, 60, 90, 120, 138, 150, 170)
SUN_ANGLE = 16.0     # degrees: a wide sun, so its glint on the sphere covers many pixels


def run_phase(samples: int) -> None:
    iso = 1 / (4 * math.pi)
    print(f"\n## Phase function against a Cycles glass sphere (IOR 1.33, sun {SUN_ANGLE:g} deg "
          f"wide, 64 x 64 px, {samples} samples, seeds 1 and 2)\n")
    print("| Theta (deg) | Cycles, seed 1 / 2 (1/sr) | ours, unpolarised (1/sr) | error | "
          "ours, polarised (1/sr) |")
    print("|---:|---:|---:|---:|---:|")
    for deg in PHASE_ANGLES:
        refs = []
        for seed in (1, 2):
            cy.SEED = seed
            refs.append(cy.glass_sphere_radiance(R(deg), R(SUN_ANGLE), samples, res=64))
        ref = float(np.mean(refs))
        mine = drop_phase.cap_average(R(deg), R(SUN_ANGLE / 2), n=1.33, polarized=False)[0]
        pol = drop_phase.cap_average(R(deg), R(SUN_ANGLE / 2), n=1.33)[0]
        print(f"| {deg} | {refs[0]:.5f} / {refs[1]:.5f} | {mine:.5f} | "
              f"{100 * (mine / ref - 1):+.1f}% ({100 * (mine - ref) / iso:+.2f}% of 1/4pi) | "
              f"{pol:.5f} |")


# --- Per-frame cost and determinism on a night street ---------------------------------------

def night_street(res=(1920, 1080), rate: float = 100.0, n_lights: int = 10):
    """A street (ground, two rows of blocks, lamp posts) at night: spot street lamps on both
    sides (5 m, 100 deg cones, radius 0.1 m, 2700 K), a few warm point lanterns and one shop
    window (an area light); 100 mm/h; a synthetic sky map (0.5 lux of skyglow) over the whole
    near region."""
    from bench.bench_streaks import build_scene
    from rain_addon.blender import map_store
    from rain_addon.physics.ambient_map import AmbientMap
    sc = build_scene(res, rate=rate)
    for ob in list(sc.objects):
        if ob.name.startswith("roof"):
            bpy.data.objects.remove(ob)
    cy.box(sc, "block_right", (6.0, -20.0, 0.0), (14.0, 60.0, 12.0))
    cy.box(sc, "block_left", (-14.0, -20.0, 0.0), (-6.0, 60.0, 12.0))
    kinds = []
    for k in range(n_lights):
        side = -1 if k % 2 else 1
        y = -6.0 + 4.0 * k
        cy.box(sc, f"post{k}", (side * 4.6 - 0.06, y - 0.06, 0.0), (side * 4.6 + 0.06,
                                                                    y + 0.06, 5.0))
        if k % 5 == 4:
            ob = cy.add_light(sc, "AREA", (side * 5.95, y, 1.5), rotation=(0, side * R(90), 0),
                              energy=300.0, shape="RECTANGLE", size=3.0, size_y=2.0,
                              color=(1.0, 0.85, 0.6))
        elif k % 5 == 3:
            ob = cy.add_light(sc, "POINT", (side * 4.2, y, 3.0), energy=400.0,
                              shadow_soft_size=0.15, color=(1.0, 0.7, 0.4))
        else:
            ob = cy.add_light(sc, "SPOT", (side * 4.0, y, 5.0), energy=1500.0,
                              spot_size=R(100), spot_blend=0.3, shadow_soft_size=0.1,
                              use_temperature=True, temperature=2700.0)
        kinds.append(ob.data.type)
    # 0.5 lux of skyglow over a box that holds the whole near region (no drop needs direct
    # sky rays, which would weigh on the frame without lights as much as with them).
    shape = (61, 141, 31)
    amap = AmbientMap(origin=np.array([-30.0, -20.0, -1.0]), spacing=np.ones(3),
                      E=np.full(shape, 0.5), valid=np.ones(shape, bool))
    map_store.store_map(sc, amap)
    return sc, kinds


#: How the timed update is called: as the frame handler calls it (the scene's depsgraph
#: evaluated first, not timed, and handed over: a frame change evaluates it before
#: frame_change_post), or bare (--bare-update: the update's own first look at the depsgraph
#: then evaluates the streak mesh the last update wrote; the earlier stops' figures).
AS_HANDLER = [True]


def _timed_update(sc) -> tuple[float, dict]:
    """Wall seconds of one update, and its steps' timings with its process and thread CPU
    seconds (see AS_HANDLER)."""
    from rain_addon.blender import streaks
    from rain_addon.blender.geometry import scene_depsgraph
    dg = scene_depsgraph(sc) if AS_HANDLER[0] else None
    t0, c0, h0 = time.perf_counter(), time.process_time(), time.thread_time()
    streaks.update(sc, dg, force=True)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    return dt, dict(streaks.LAST_TIMINGS, cpu=dc, thread=time.thread_time() - h0)


MODES = (("no lights", False, False), ("10 lights, lattice", True, False),
         ("10 lights, exact edges", True, True))


def run_frame(repeats: int) -> None:
    from rain_addon import api
    sc, kinds = night_street()
    for ob in sc.objects:
        if ob.type == "CAMERA":
            ob.animation_data_clear()             # a still camera: the near region stays
    t0 = time.perf_counter()
    api.build_streaks(sc)
    build = time.perf_counter() - t0
    nodes = light_visibility.frame_stats(sc)["nodes"]
    keys = ("inputs", "cells", "generate", "cull", "light", "quads", "upload", "thread", "cpu")
    rows = {m[0]: [] for m in MODES}
    for i in range(repeats + 1):
        sc.frame_set(10 + i)
        order = MODES if i % 2 else MODES[::-1]
        for name, use, exact in order:
            sc.rain.use_lights, sc.rain.light_exact = use, exact   # hooks redraw (not timed)
            dt, T = _timed_update(sc)
            if i:
                rows[name].append([dt] + [T[k] for k in keys])
    sc.rain.use_lights, sc.rain.light_exact = True, False
    d = api.streaks_for_frame(sc, sc.frame_current)
    st = light_visibility.frame_stats(sc)
    print(f"\n## Per-frame streak update, 1920x1080, 100 mm/h, {len(kinds)} lights "
          f"({', '.join(sorted(set(kinds)))}), {repeats} frames, interleaved, called "
          + ("as the frame handler calls it (depsgraph evaluated first)\n" if AS_HANDLER[0]
             else "bare (--bare-update)\n"))
    print(f"build_streaks {build:.1f} s, of it the visibility lattice's {nodes:,} nodes; "
          f"drops per frame {len(d['ids']):,}, lit drop-light pairs {d['light_pairs']:,}; "
          f"over the run {st['known']:,} answers read from the lattice, "
          f"{st['interpolated']:,} interpolated in cut cells, {st['exact']:,} cast; "
          f"{st['nodes'] - nodes:,} nodes cast after the build\n")
    print("| step (ms, median) | " + " | ".join(m[0] for m in MODES) + " |")
    print("|---|" + "---:|" * len(MODES))
    arr = {k: np.array(v) * 1e3 for k, v in rows.items()}
    for j, k in enumerate(("update (wall)",) + keys[:-2] + ("update (its thread's CPU)",
                                                            "update (process CPU)")):
        print(f"| {k} | " + " | ".join(f"{np.median(arr[m[0]][:, j]):.2f}" for m in MODES)
              + " |")
    base, cpu = np.median(arr[MODES[0][0]][:, 0]), np.median(arr[MODES[0][0]][:, -1])
    own = np.median(arr[MODES[0][0]][:, -2])
    for name, _, _ in MODES[1:]:
        print(f"\n{name}: {np.median(arr[name][:, 0]) / base:.2f} x the update without lights "
              f"(wall), {np.median(arr[name][:, -2]) / own:.2f} x (its thread's CPU), "
              f"{np.median(arr[name][:, -1]) / cpu:.2f} x (process CPU, with numpy's BLAS "
              "threads) (medians; target <= 2)")
    print(f"\nrays for every drop-light pair, no lattice (one update): "
          f"{_rays_only_update(sc) * 1e3:.0f} ms")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


def _rays_only_update(sc) -> float:
    """One update with every lit drop-light pair answered by its own shadow rays (the
    lattice's lookup replaced by light_shadow.exact): what the lattice saves."""
    from rain_addon.physics import light_shadow
    call = light_shadow.LightShadow.__call__

    def rays(self, P):
        P = np.asarray(P, np.float64).reshape(-1, 3)
        if not self.light.cast_shadow or self.blocked is None or len(P) == 0:
            return np.ones(len(P))
        return light_shadow.exact(self.light, P, self.blocked)
    sc.rain.use_lights, sc.rain.light_exact = True, False       # (the hook's redraw first)
    at = light_shadow.FrameLookup.at
    light_shadow.LightShadow.__call__ = rays
    light_shadow.FrameLookup.at = lambda self, i, keep=None: self.shadows[i](
        self.P if keep is None else self.P[keep])           # (no answer from the lattice)
    try:
        return _timed_update(sc)[0]
    finally:
        light_shadow.LightShadow.__call__ = call
        light_shadow.FrameLookup.at = at


def run_spacing(n_points: int = 1500) -> None:
    """The visibility lattice at half and at the map's spacing against exact rays at drops
    of the night street's frame: the error of the visible fraction and the nodes it takes."""
    from rain_addon import api
    from rain_addon.physics import light_shadow
    sc, _ = night_street()
    p = params_from_scene(sc)
    P = api.streaks_for_frame(sc, 3)["positions"]
    lights, _ = light_visibility.for_frame(sc, p)
    blocked = light_visibility._CACHE[sc.as_pointer()]["blocked"]
    rng = np.random.default_rng(0)
    picks = [P[rng.choice(len(P), min(n_points, len(P)), replace=False)] for _ in lights]
    want = [light_shadow.exact(lt_, Q, blocked) for lt_, Q in zip(lights, picks)]
    print(f"\n## Visibility lattice spacing ({len(lights)} lights x {len(picks[0])} drops of the "
          "night street's frame 3, |lattice - exact rays| of the visible fraction)\n")
    print("| spacing | cut cells | nodes | finer nodes | share of pairs in cut cells | RMS | p99 "
          "| max | pairs > 0.02 | seconds |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for fac, refine in ((0.5, True), (1.0, True), (1.0, False)):
        t0 = time.perf_counter()
        errs, nodes, fine, cut = [], 0, 0, 0
        for lt_, Q, W in zip(lights, picks, want):
            sh = light_shadow.LightShadow(lt_, fac * p.lattice_spacing, blocked)
            if not refine:
                sh.refine = False
            errs.append(np.abs(sh(Q) - W))
            nodes, cut = nodes + sh.counts["nodes"], cut + sh.counts["interpolated"]
            fine += sh.counts["fine"]
        e = np.concatenate(errs)
        print(f"| {fac:g} x map ({fac * p.lattice_spacing:g} m) | "
              f"{'refined' if refine else 'blended (before)'} | {nodes:,} | {fine:,} | "
              f"{cut / len(e):.1%} | {np.sqrt(np.mean(e ** 2)):.4f} | {np.quantile(e, 0.99):.3f} "
              f"| {e.max():.3f} | {np.mean(e > 0.02):.2%} | {time.perf_counter() - t0:.1f} |")


def frame_digest() -> str:
    from rain_addon import api
    sc, _ = night_street()
    d = api.streaks_for_frame(sc, 7)
    h = hashlib.sha1()
    for k in ("positions", "E_R", "E_R_sky", "E_R_lights", "I_lights", "emission", "opacity"):
        h.update(np.ascontiguousarray(d[k]).tobytes())
    return f"{len(d['ids'])} {d['light_pairs']} {h.hexdigest()}"


def run_determinism() -> None:
    code = ("import bench.bench_lights as b, rain_addon; rain_addon.register(); "
            "print('DIGEST', b.frame_digest())")
    out = []
    for _ in range(2):
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        out.append(next((ln for ln in r.stdout.splitlines() if ln.startswith("DIGEST")),
                        r.stderr[-300:]))
    print("\n## Determinism: frame 7 of the lit street in two fresh processes\n")
    for o in out:
        print(f"    {o}")
    print(f"identical: {out[0] == out[1]}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    for flag in ("probes", "phase", "frame", "spacing", "determinism"):
        ap.add_argument(f"--{flag}", action="store_true")
    ap.add_argument("--samples", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--bare-update", action="store_true",
                    help="--frame: call the update bare, not as the frame handler does")
    a = ap.parse_args(argv)
    AS_HANDLER[0] = not a.bare_update
    every = not (a.probes or a.phase or a.frame or a.spacing or a.determinism)
    rain_addon.register()
    if a.probes or every:
        run_probes(a.samples)
    if a.phase or every:
        run_phase(a.samples)
    if a.frame or every:
        run_frame(a.repeats)
    if a.spacing or every:
        run_spacing()
    if a.determinism or every:
        run_determinism()
    rain_addon.unregister()


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)

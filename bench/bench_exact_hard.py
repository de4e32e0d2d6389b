"""Where the drops that take exact answers are, and what a bake could take off them (issue 14,
target 4: a frame with Exact Near Walls <= 1.5x the same frame without them).

    .venv/bin/python -m bench.bench_exact_hard [--repeats 3] [--frame 12] [--ref 600]
                                               [--configs default,h/4,h/8] [--uncut]

The scene, map and frame of bench_streaks' ``--exact-repeats`` (exact_scene: two buildings
along the street, three lone roofs, 3840x2160, 100 mm/h, adaptive map of the near region at
1 m). First the uniform lattice's bake of that region (time, rays). Then per bake
configuration (CONFIGS: the add-on's default; cells refined to h/4, or h/8, with no ray
budget; h/4 with every cut cell split to the finest level, split_every_cut): bake time and
rays, then the frame's drops in hard leaves, split by what made the leaf hard (a corner
inside geometry: 'cut'; none: 'varying', the cell's indicator above the tolerance when
refinement stopped), by the indicator of the test that made the leaf (in units of the
tolerance), and by where they are (``labels``: within 0.5 m of a lone roof's plane, of a
convex edge, of a wall, of the ground; 'open' otherwise), each with the interpolant's error
against the exact answers (of the frame's largest E; drops the exact answer puts inside
geometry, E = 0, are counted apart: the wall hides them).

Then what one call of the exact answers costs for 20 to 5,000 of those drops (batch_costs:
the fixed part is what a frame with few hard drops still pays). Then acceptance rules
(accept): a hard leaf is kept interpolated when the indicator of the test that made it is
at most K times the tolerance, a cut one only at the finest level (its ghost values
extrapolate from a test at the parent's spacing, and coarser cut leaves next to a
wall-ground corner err by 25% there); with ``--uncut``, also the same K with a cut leaf
kept hard at every level ('K 8 uncut'). Per rule: the hard drops left, the error of the drops
it hands to the interpolant against the exact answers and, at ``--ref`` of the hard drops,
against 4,096 directions (the exact answer's own error beside it, for scale), and the
frame's cost with the exact answers against without them (streaks.update, cells through
upload, interleaved rounds, medians of wall and CPU time with the fork workers' included),
as bench_streaks measures it. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import time

from bench.bench_streaks import BUILDINGS, ROOFS, _cpu, _errors, exact_scene  # noqa: I001

import numpy as np  # noqa: E402

import rain_addon  # noqa: E402
from rain_addon import api  # noqa: E402
from rain_addon.blender import bake_adaptive, map_store, streaks  # noqa: E402

#: Bake configurations: bake_adaptive constants set for the bake.
CONFIGS = {"default": {}, "h/4": {"MIN_FACTOR": 0.25, "BUDGET": 1e9},
           "h/8": {"MIN_FACTOR": 0.125, "BUDGET": 1e9},
           "h/4 cut": {"MIN_FACTOR": 0.25, "BUDGET": 1e9, "split_every_cut": True}}
#: Acceptance factors K (None: today's hard leaves).
RULES = (None, 4.0, 8.0, 16.0)
#: Bins of the indicator, in tolerances.
BINS = (0.0, 2.0, 4.0, 8.0, 16.0, np.inf)
LABELS = ("open", "ground", "wall", "convex edge", "roof plane")


def labels(P: np.ndarray, reach: float = 0.5) -> np.ndarray:
    """Where each point (N, 3) is in exact_scene, the nearest of: a lone roof's plane over its
    footprint, a convex edge (the buildings' edges off the ground, the lone roofs' rims), a
    building's face, the ground; within ``reach`` (m), else 'open'."""
    n = len(P)
    best = np.full(n, reach)
    lab = np.full(n, "open", dtype=object)

    def take(d, name):
        m = d < best
        best[m] = d[m]
        lab[m] = name
    for lo, hi in (np.array(b[1:], float) for b in BUILDINGS):
        out = np.maximum(lo - P, 0.0) + np.maximum(P - hi, 0.0)
        fd = np.minimum(np.abs(P - lo), np.abs(P - hi))
        inb = ~out.any(axis=1)  # inside the box: the distance to its nearest face
        take(np.where(inb, fd.min(axis=1), np.linalg.norm(out, axis=1)), "wall")
        low = np.abs(P[:, 2] - lo[2]) < np.abs(P[:, 2] - hi[2])  # edges on the ground: concave
        for a, b, c in ((0, 1, 2), (0, 2, 1), (1, 2, 0)):
            along = (P[:, c] >= lo[c]) & (P[:, c] <= hi[c]) & ((c == 2) | ~low)
            take(np.where(along, np.hypot(fd[:, a], fd[:, b]), np.inf), "convex edge")
    for (x, y), z in ROOFS:
        dx = np.maximum(np.abs(P[:, 0] - x) - 1.5, 0.0)
        dy = np.maximum(np.abs(P[:, 1] - y) - 1.5, 0.0)
        dz = np.abs(P[:, 2] - z)
        ex, ey = np.abs(np.abs(P[:, 0] - x) - 1.5), np.abs(np.abs(P[:, 1] - y) - 1.5)
        take(np.minimum(np.sqrt(ex ** 2 + dy ** 2 + dz ** 2),
                        np.sqrt(ey ** 2 + dx ** 2 + dz ** 2)), "convex edge")
        take(np.where((dx == 0) & (dy == 0), dz, np.inf), "roof plane")
    take(np.where(lab == "open", np.abs(P[:, 2]), np.inf), "ground")
    return lab


@contextlib.contextmanager
def split_every_cut(on: bool):
    """With ``on``, refinement also splits every cell cut by geometry (a test point inside it,
    one outside) above the finest level, however well its linear fit passed: a prototype for
    this benchmark only (it patches the refinement's split rule for the bake)."""
    from rain_addon.physics import adaptive_refine as ar
    R = ar._Refinement
    old_tv, old_split = R._test_values, R._split

    def _test_values(self, pk):
        out = yield from old_tv(self, pk)
        v = out[1]
        self._bench_cut = v.any(axis=1) & ~v.all(axis=1)
        return out

    def _split(self, L, ind, cut27):
        split = old_split(self, L, ind, cut27)
        return split | self._bench_cut if L + 1 < self.D else split
    if on:
        R._test_values, R._split = _test_values, _split
    try:
        yield
    finally:
        R._test_values, R._split = old_tv, old_split


def bake(sc, consts: dict):
    """Bake the scene's map with bake_adaptive's constants set to ``consts`` (and
    split_every_cut); returns the stored map (with the per-leaf indicators of the bake),
    seconds and rays."""
    consts = dict(consts)
    every_cut = consts.pop("split_every_cut", False)
    old = {k: getattr(bake_adaptive, k) for k in consts}
    try:
        for k, v in consts.items():
            setattr(bake_adaptive, k, v)
        t0 = time.perf_counter()
        with split_every_cut(every_cut):
            baked = api.bake_ambient_map(sc, progress=lambda f, m: None)
        dt = time.perf_counter() - t0
    finally:
        for k, v in old.items():
            setattr(bake_adaptive, k, v)
    amap = map_store.load_map(sc)
    amap._leaf_indicator = baked._leaf_indicator
    return amap, dt, int(baked.info["rays_cast"])


def leaf_cut(amap) -> np.ndarray:
    """(K,) bool: leaves with a corner inside geometry."""
    j = amap._corner_index(np.arange(len(amap.leaf_level)))
    return ~amap.vvalid[j].all(axis=1)


def accept(amap, hard0: np.ndarray, K: float | None, tol: float,
           uncut_only: bool = False) -> np.ndarray:
    """The hard flags under rule K (see the module docstring); with ``uncut_only`` a cut leaf
    stays hard at every level (only leaves with no corner inside geometry are handed over)."""
    if K is None:
        return hard0.copy()
    finest = np.zeros_like(hard0) if uncut_only else amap.leaf_level == amap.max_level
    ok = (amap._leaf_indicator <= K * tol) & (~leaf_cut(amap) | finest)
    return hard0 & ~ok


def set_hard(amap, flags: np.ndarray) -> None:
    amap.leaf_hard = flags
    amap._dense_hard = None


def timed(sc, amap, exact, frame: int, repeats: int):
    """Medians (ms) of wall and CPU time of the frame's streaks with and without the exact
    answers, interleaved rounds."""
    rows = {"on": [], "off": []}
    amap.attach_exact(None)
    sc.frame_set(frame)
    for i in range(repeats):
        for mode in (("on", "off") if i % 2 == 0 else ("off", "on")):
            amap.attach_exact(exact if mode == "on" else None)
            t0, c0 = time.perf_counter(), _cpu()
            streaks.update(sc)
            rows[mode].append((time.perf_counter() - t0, _cpu() - c0))
    amap.attach_exact(exact)
    return {k: np.median(np.array(v), axis=0) * 1e3 for k, v in rows.items()}


def batch_costs(exact, P: np.ndarray, repeats: int, sizes=(20, 150, 500, 1500, 5000)):
    """(n, (wall ms, CPU ms)) of one exact call for the first n of the points P, medians."""
    out = []
    for n in sizes:
        if n > len(P):
            break
        t = []
        for _ in range(max(repeats, 1)):
            t0, c0 = time.perf_counter(), _cpu()
            exact(P[:n])
            t.append((time.perf_counter() - t0, _cpu() - c0))
        out.append((n, tuple(np.median(np.array(t), axis=0) * 1e3)))
    return out


def reference(sc, amap, P: np.ndarray) -> np.ndarray:
    """E at P from 4,096 directions (seed 12345) with the map's settings."""
    from rain_addon.blender.bake_paced import evaluate
    from rain_addon.blender.settings import params_from_scene
    from rain_addon.blender.sky_light import occluder
    from rain_addon.physics.directions import overcast_directions
    p = params_from_scene(sc)
    p = dataclasses.replace(p, **json.loads(amap.info.get("map_params", "{}")))
    return evaluate(occluder(sc), P, overcast_directions(4096, 12345), p)[0]


def _err(d: np.ndarray) -> str:
    return _errors(d) if len(d) else "-"


def run_config(sc, name: str, consts: dict, a) -> None:
    from rain_addon.physics.sky import open_sky_illuminance
    from rain_addon.blender.settings import params_from_scene
    amap, bake_s, rays = bake(sc, consts)
    api.build_streaks(sc)
    amap = map_store.load_map(sc)
    exact = amap.exact
    info = amap.info
    p = dataclasses.replace(params_from_scene(sc), **json.loads(info["map_params"]))
    tol = float(info["tolerance"]) * float(open_sky_illuminance(info["ground_level"], p)[0])
    hard0 = amap.leaf_hard.copy()
    print(f"{name}: {consts or 'the add-on defaults'}: baked in {bake_s:.1f} s, {rays / 1e6:.2f} "
          f"M rays, {len(amap.vkeys):,} points, {int(hard0.sum()):,} hard leaves of "
          f"{len(hard0):,} ({np.prod(amap.leaf_sizes()[hard0], axis=1).sum():,.0f} m^3); "
          f"tolerance {tol:.2f} lux")
    amap.attach_exact(None)
    d = api.streaks_for_frame(sc, a.frame)
    P = d["positions"]
    h = amap.hard(P)
    Ph = P[h]
    t0 = time.perf_counter()
    Eh = np.asarray(exact(Ph), np.float64)
    t_exact = time.perf_counter() - t0
    Ei = amap.sample(Ph, exact=False)
    Emax = max(float(Eh.max(initial=0.0)), float(amap.sample(P[~h], exact=False).max(initial=0)))
    leaf, _ = amap.locate(Ph)
    cut = leaf_cut(amap)[leaf]
    r = amap._leaf_indicator[leaf] / tol
    lab = labels(Ph)
    inside = Eh <= 0.0
    dv = (Ei - Eh) / Emax
    print(f"  frame {a.frame}: {len(P):,} drops, {len(Ph):,} in hard leaves ({len(Ph) / len(P):.1%}"
          f"), their exact answers {t_exact * 1e3:.0f} ms wall in one call; {inside.sum()} of "
          f"them inside geometry (exact E = 0: left out of the errors below)")
    print("  hard drops by place and cause: count, the interpolant against the exact answers "
          "(of the frame's largest E)")
    for L in LABELS:
        for c, cname in ((False, "varying"), (True, "cut")):
            m = (lab == L) & (cut == c) & ~inside
            if m.any():
                print(f"    {L:<12} {cname:<8} {m.sum():7,d}  {_err(dv[m])}")
    print("  hard drops by the indicator of the test that made their leaf (x tolerance):")
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        for c, cname in ((False, "varying"), (True, "cut")):
            m = (r > lo) & (r <= hi) & (cut == c) & ~inside if lo > 0 else \
                (r <= hi) & (cut == c) & ~inside
            if m.any():
                print(f"    {lo:g}-{hi:g} {cname:<8} {m.sum():7,d}  {_err(dv[m])}")
    print("  the exact answers' cost by batch size (one call, median of 3; wall and CPU ms with "
          "the fork workers'): " + ", ".join(
              f"{n:,}: {w:.1f} / {c:.1f}" for n, (w, c) in batch_costs(exact, Ph, a.repeats)))
    rng = np.random.default_rng(5)
    s = np.sort(rng.choice(len(Ph), min(a.ref, len(Ph)), replace=False))
    Er = reference(sc, amap, Ph[s])
    ins = np.zeros(len(Ph), bool)
    ins[s] = True
    Eref = np.zeros(len(Ph))
    Eref[s] = Er
    print(f"  rules (a hard leaf kept interpolated when its test's indicator <= K x tolerance; "
          f"a cut one only at the finest level); errors of the drops it hands to the "
          f"interpolant; reference 4096 directions at {len(s)} of the hard drops; load "
          f"average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    rules = [(K, False) for K in RULES]
    if a.uncut:
        rules += [(K, True) for K in RULES if K is not None]
    for K, uncut_only in rules:
        flags = accept(amap, hard0, K, tol, uncut_only)
        set_hard(amap, flags)
        left = amap.hard(Ph)
        moved = ~left & ~inside
        ref = moved & ins
        t = timed(sc, amap, exact, a.frame, a.repeats)
        on, off = t["on"], t["off"]
        name = "today" if K is None else f"{K:g}" + (" uncut" if uncut_only else "")
        print(f"    K {name:>5}: {int(flags.sum()):6,d} hard leaves"
              f", {left.sum():6,d} hard drops; handed over {moved.sum():6,d}: against the exact"
              f" {_err(dv[moved])}; at {ref.sum()} against 4096: interpolant "
              f"{_err((Ei - Eref)[ref] / Emax)}, exact {_err((Eh - Eref)[ref] / Emax)}")
        where = ", ".join(f"{L} {np.sum(left & (lab == L)):,}" for L in LABELS)
        print(f"           hard drops left: {where}")
        if uncut_only and moved.any():
            by = "; ".join(f"{L} {np.sum(moved & (lab == L)):,}: {_err(dv[moved & (lab == L)])}"
                           for L in LABELS if np.any(moved & (lab == L)))
            print(f"           handed over by place, against the exact: {by}")
            w = np.flatnonzero(moved)[np.argmax(np.abs(dv[moved]))]
            print(f"           the worst: at {np.round(Ph[w], 2).tolist()} m ({lab[w]}, level "
                  f"{amap.leaf_level[leaf[w]]} of {amap.max_level}, indicator {r[w]:.1f} x "
                  f"tolerance), interpolant {Ei[w]:.0f} lux, exact {Eh[w]:.0f}, largest E "
                  f"{Emax:.0f}")
        print(f"           frame with exact answers {on[0]:8.1f} ms wall {on[1]:8.1f} CPU, without "
              f"{off[0]:6.1f} wall {off[1]:6.1f} CPU: {on[0] / off[0]:.1f}x wall, "
              f"{on[1] / off[1]:.1f}x CPU (target <= 1.5x)")
    set_hard(amap, hard0)


def uniform_cost(sc) -> None:
    """The uniform lattice at the same spacing over the same near region: time and rays (issue
    14, target 2: the default bake <= 2x its cost)."""
    sc.rain.map_mode = "UNIFORM"
    t0 = time.perf_counter()
    m = api.bake_ambient_map(sc, progress=lambda f, m: None)
    print(f"uniform lattice at {sc.rain.lattice_spacing:g} m: baked in "
          f"{time.perf_counter() - t0:.1f} s, {int(m.info['rays_cast']) / 1e6:.2f} M rays")
    sc.rain.map_mode = "ADAPTIVE"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frame", type=int, default=12)
    ap.add_argument("--ref", type=int, default=600)
    ap.add_argument("--spacing", type=float, default=1.0)
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--uncut", action="store_true",
                    help="after RULES, the same K with only uncut leaves handed over")
    a = ap.parse_args(argv)
    rain_addon.register()
    sc = exact_scene((3840, 2160), 100.0, a.spacing)
    uniform_cost(sc)
    for name in a.configs.split(","):
        run_config(sc, name, CONFIGS[name], a)
    rain_addon.unregister()


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)

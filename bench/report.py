"""Speed against error (issue 6): writes bench/report.md and bench/report.png.

    .venv/bin/python -m bench.report [--points 800] [--reference 4096] [--repeats 3]
        [--cap-seconds 20] [--quick] [--no-frames]

For each scene (the open square, the street canyon, the demo street, a random box city) it casts
a dense reference (--reference directions of the default sampler, another seed) at random
street points (outside geometry) and measures, against it, as fractions of E_soc:

* per point, direct casts with uniform random directions (weights L cos dw, same BVHTree) and
  with the default sampler (L cos importance-sampled Fibonacci lattice), an independent direction
  set per group of points and several realisations per count (per_point, measure): casting time
  against expected RMS error, and the speed-up of the default sampler at 0.5% RMS;
* in the street canyon, the default sampler with one shared set against sets turned or shifted
  per group or point, per point and in the 2 m map (canyon_study, canyon_map_study);
* the ambient-light maps: a uniform lattice at the lattice spacing baked with uniform random
  directions, the same lattice with the default sampler (bake.bake_iter), and the adaptive map
  (bake_adaptive.bake_iter) at the uniform lattice's cost (equal_cost_options) and with the
  add-on's defaults: bake time, RMS, p99 and
  maximum error at the street points, each bake's own error estimate, and for adaptive maps the
  share of the points answered by direct casts in hard leaves, the time to sample the points,
  and the interpolant's error alone.

Then the per-frame costs of haze and streaks (frame_costs: runs bench.bench_haze and
bench.bench_streaks when they exist). Every figure in report.md comes from this run, except
its last section (KEPT: the other benchmarks' and the demo's figures, each with the command that
makes it), which is copied over from the report.md it replaces.
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
import zlib

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_report_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import rain_addon  # noqa: E402
from rain_addon import api  # noqa: E402
from rain_addon.blender import bake, bake_adaptive  # noqa: E402
from rain_addon.blender.geometry import Occluder, _worker_count, scene_triangles  # noqa: E402
from rain_addon.physics.ambient_map import AmbientMap, lattice_points, lattice_shape  # noqa: E402
from rain_addon.physics.directions import (overcast_directions,  # noqa: E402
                                           uniform_random_directions)
from rain_addon.physics.illuminance import illuminance  # noqa: E402
from rain_addon.physics.sky import (cloud_base_height, cloud_base_illuminance,  # noqa: E402
                                    extinction_per_m, open_sky_illuminance, overcast_luminance,
                                    transmittance)

from bench.options import equal_cost_options  # noqa: E402
from tests.blender.city import build_city, reference  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
TARGET_RMS = 0.005
#: The heading of report.md's last section, which this script keeps as it is.
KEPT = "## Figures from the other benchmarks and the demo"


# --- Scenes -----------------------------------------------------------------------------------

def scene_builders():
    """(name, builder(scene) -> bounds) for every scene of the report; the demo builders are
    rain_addon/demo/street.py's."""
    from rain_addon.demo import street

    def demo(fn):
        def build(sc):
            return fn(sc)["bounds"]
        return build

    def city(sc):
        return build_city(sc, seed=0, blocks=3)["bounds"]

    return [("open square", demo(street.build_open_square)),
            ("street canyon", demo(street.build_canyon)),
            ("demo street", demo(street.build_street_scene)),
            ("box city (3x3 blocks)", city)]


def fresh_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


# --- Per-point direction sets -----------------------------------------------------------------
#
# A Monte Carlo estimator's error is a random variable over its directions. Measured with one
# direction set shared by every point, the RMS over points is (mostly) one draw of it: for uniform
# random directions the set's error in integrating L cos(theta) is the same at every open point,
# so one seed gives 0.07% and the next 3.6%. So each method here draws an independent set per
# group of points (GROUPS groups, one seed each) and the RMS is the expectation over REPEATS
# realisations (other seeds): sqrt(mean over repeats and points of the squared error).

#: Groups of points with independent direction sets, and realisations per count.
GROUPS = 32
REPEATS = 3

_GJOB = None


def group_spans(n_points: int, groups: int) -> list[tuple[int, int]]:
    """[(start, end)] of `groups` contiguous, near-equal groups of the points (at most one group
    per point). The points are uniform random, so contiguous groups are random groups."""
    edges = np.linspace(0, n_points, min(groups, n_points) + 1).round().astype(int)
    return list(zip(edges[:-1].tolist(), edges[1:].tolist()))


def _cast_group(g):
    occ, P, spans, sets = _GJOB
    s, e = spans[g]
    return occ.visibility(P[s:e], sets[g], workers=1)[0]


def cast_groups(occ, P, spans, sets) -> list[np.ndarray]:
    """Blocked flags (n_g, M_g) of each group of points against its own direction set.

    Same BVHTree and the same worker rule as Occluder.visibility (one process below 200,000
    rays, else a fork pool of os.cpu_count() workers); the pool spreads whole groups over the
    workers, each casting its group with Occluder.visibility(workers=1)."""
    global _GJOB
    rays = sum((e - s) * len(d) for (s, e), d in zip(spans, sets))
    workers = min(_worker_count(None, rays), len(spans))
    _GJOB = (occ, P, spans, sets)
    try:
        if workers <= 1:
            return [_cast_group(g) for g in range(len(spans))]
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            return pool.map(_cast_group, range(len(spans)), chunksize=1)
    finally:
        _GJOB = None


def uniform_random_E(occ, P, n, p, seed=0, groups=GROUPS):
    """E_h (lux) by plain Monte Carlo with uniform random hemisphere directions:
    sum tau L V cos dw, dw = 2 pi / n, with an independent set of n directions per group of
    points (uniform_random_directions(n, seed * G + g) for group g of G); groups=1 is one set
    shared by every point."""
    spans = group_spans(len(P), groups)
    sets = [uniform_random_directions(n, seed * len(spans) + g) for g in range(len(spans))]
    blocked = cast_groups(occ, P, spans, [d for d, _ in sets])
    sigma, H = extinction_per_m(p), p.ground_level + cloud_base_height(p)
    E = np.empty(len(P))
    for (s, e), (d, w), b in zip(spans, sets, blocked):
        tau = transmittance(P[s:e, 2][:, None], d[None, :, 2], sigma, H)
        L = overcast_luminance(d[:, 2], cloud_base_illuminance(p))  # the boundary sky
        E[s:e] = (tau * ~b * (L * d[:, 2] * w)[None, :]).sum(axis=1)
    return E


def rotate_z(d: np.ndarray, phi: float) -> np.ndarray:
    """Directions d (n, 3) turned by phi (radians) about the zenith."""
    c, s = np.cos(phi), np.sin(phi)
    return np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=-1)


def sampler_E(occ, P, n, p, seed=0, groups=GROUPS, rotate=False):
    """E_h (lux) by the default sampler (overcast_directions + the ratio estimator of
    illuminance()). rotate=False: an independent set per group of points, its own
    Cranley-Patterson shift (overcast_directions(n, seed * G + g)); groups=1 is the add-on's
    case, one set shared by every point. rotate=True: the one set overcast_directions(n, seed)
    for all, turned about the zenith by a random azimuth per group."""
    spans = group_spans(len(P), groups)
    if rotate:
        base = overcast_directions(n, seed)
        rng = np.random.default_rng([0xA21, int(seed)])
        sets = [rotate_z(base, a) for a in rng.uniform(0.0, 2.0 * np.pi, len(spans))]
    else:
        sets = [overcast_directions(n, seed * len(spans) + g) for g in range(len(spans))]
    blocked = cast_groups(occ, P, spans, sets)
    E = np.empty(len(P))
    for (s, e), d, b in zip(spans, sets, blocked):
        E[s:e] = illuminance(P[s:e, 2], d, b, p)[0]
    return E


def e_ref(p) -> float:
    """E of the error fractions: the open-sky illuminance at ground level in this rain (what an
    unobstructed point gets; 'the foot of a long wall = E/2')."""
    return float(open_sky_illuminance(p.ground_level, p)[0])


def measure(fn, occ, P, Eref, p, n, repeats=REPEATS, **kw):
    """One count of one estimator over `repeats` realisations (seeds 0..repeats-1):
    (median seconds of a realisation: all groups' directions, casts and estimates; expected RMS
    sqrt(mean of squared error over realisations and points); lowest and highest RMS of a
    single realisation; p99 and maximum of |error| pooled over realisations), as fractions of E.
    """
    Es = e_ref(p)
    ts, mse, errs = [], [], []
    for r in range(repeats):
        t0 = time.perf_counter()
        E = fn(occ, P, n, p, seed=r, **kw)
        ts.append(time.perf_counter() - t0)
        e = np.abs(E - Eref) / Es
        mse.append(np.mean(e ** 2))
        errs.append(e)
    errs = np.concatenate(errs)
    return (float(np.median(ts)), float(np.sqrt(np.mean(mse))), float(np.sqrt(min(mse))),
            float(np.sqrt(max(mse))), float(np.percentile(errs, 99)), float(errs.max()))


METHODS = (("uniform random", uniform_random_E), ("default sampler", sampler_E))


def per_point(occ, P, Eref, p, counts_u, counts_s, repeats=REPEATS, cap_s=20.0, n_max=65536,
              log=print):
    """[(method, n, seconds, rms, rms_lo, rms_hi, p99, max)] of direct casts at P (measure()).
    After its listed counts a method goes on doubling n while its RMS is above TARGET_RMS, the
    doubled count is projected (twice the last median time) to take at most cap_s per
    realisation, and n <= n_max; time_at extrapolates (flagged) where that stops short."""
    rows = []
    for name, fn in METHODS:
        counts = list(counts_u if name == "uniform random" else counts_s)
        k = 0
        while k < len(counts):
            n = counts[k]
            m = measure(fn, occ, P, Eref, p, n, repeats)
            rows.append((name, n) + m)
            log(f"   {name:<16} {n:6d} dirs {m[0]:7.3f} s  rms {m[1] * 100:.3f}% "
                f"({m[2] * 100:.3f}-{m[3] * 100:.3f}%)")
            if (k == len(counts) - 1 and m[1] > TARGET_RMS and 2 * m[0] <= cap_s
                    and 2 * n <= n_max):
                counts.append(2 * n)
            k += 1
    return rows


def time_at(rows, method, target=TARGET_RMS):
    """(casting time at which a method reaches the target RMS, flag): log-log interpolation
    between the two counts around it (flag ''); the time at the smallest count when that is
    already below the target (an upper bound, flag '<='); else extrapolation() (flag
    'extrap.')."""
    r = sorted([(x[1], x[2], x[3]) for x in rows if x[0] == method])
    t = np.log([x[1] for x in r])
    e = np.log([max(x[2], 1e-12) for x in r])
    lt = np.log(target)
    if e[0] <= lt:
        return float(np.exp(t[0])), "<="
    for i in range(len(r) - 1):
        if e[i] >= lt >= e[i + 1]:
            f = (lt - e[i]) / (e[i + 1] - e[i])
            return float(np.exp(t[i] + f * (t[i + 1] - t[i]))), ""
    return extrapolation(rows, method, target)["t"], "extrap."


def extrapolation(rows, method, target=TARGET_RMS):
    """Where a method stops short of the target, from its last three counts n_i (times t_i,
    expected RMS e_i): {'k': the fitted exponent of e ~ n^k (a check), 'n': the count and 't':
    the time at the target, 'law': how}. Uniform random directions are independent, so their
    mean squared error is exactly (mean variance) / n: n = mean(e_i^2 n_i) / target^2, and
    t = c n with c the least-squares seconds per direction through the origin. The default
    sampler (no such law) gets the fitted power laws e ~ n^k and t ~ n^j."""
    r = sorted([(x[1], x[2], x[3]) for x in rows if x[0] == method])[-3:]
    n, t, e = (np.array([x[i] for x in r], float) for i in range(3))
    k, c0 = np.polyfit(np.log(n), np.log(e), 1)
    if method == "uniform random":
        n_t = float(np.mean(e ** 2 * n) / target ** 2)
        t_t = float(np.sum(t * n) / np.sum(n * n) * n_t)
        law = "MSE ~ 1/n, time ~ n"
    elif k < 0:
        n_t = float(np.exp((np.log(target) - c0) / k))
        j, d0 = np.polyfit(np.log(n), np.log(t), 1)
        t_t = float(np.exp(d0 + j * np.log(n_t)))
        law = "fitted power laws"
    else:
        n_t = t_t = float("inf")
        law = "not converging"
    return {"k": float(k), "n": n_t, "t": t_t, "law": law, "counts": n.astype(int).tolist()}


def speedup_text(tu, fu, ts, fs) -> str:
    """'12.3x' with its qualifiers: a lower bound when the sampler's time is an upper bound."""
    x = tu / ts
    s = f"{x:,.0f}x" if x >= 1000 else f"{x:.3g}x"
    if fs == "<=":
        s = ">= " + s
    q = [x for x in (fu, fs) if x == "extrap."]
    return s + (" (extrap.)" if q else "")


# --- The street canyon: the default sampler's error on a narrow sky slit -----------------------

#: Seeds of the one shared set in the canyon study.
SHARED_SEEDS = 12

CANYON_VARIANTS = (
    ("one set shared by all points (the add-on's bake)", dict(groups=1)),
    (f"one set, turned by a random azimuth per group ({GROUPS})", dict(groups=GROUPS,
                                                                     rotate=True)),
    ("one set, turned by a random azimuth per point", dict(groups=None, rotate=True)),
    ("own shifted set per point", dict(groups=None)),
)


def canyon_study(occ, P, Eref, p, rows, counts, repeats=REPEATS, shared_seeds=None,
                 log=print):
    """[(variant, n, seconds, rms, rms_lo, rms_hi, p99, max)] of the default sampler at P with
    the direction set shared (shared_seeds seeds: its RMS over points is one draw per seed, so
    it needs more of them), turned per group or point, or shifted per point (repeats seeds);
    the per-group shifted set of the per-point table (rows) is added as it is."""
    shared_seeds = shared_seeds or SHARED_SEEDS
    out = []
    for n in counts:
        for name, kw in CANYON_VARIANTS:
            kw = dict(kw, groups=kw["groups"] or len(P))
            m = measure(sampler_E, occ, P, Eref, p, n,
                        shared_seeds if kw["groups"] == 1 else repeats, **kw)
            out.append((name, n) + m)
            log(f"   {name:<52} {n:5d} dirs rms {m[1] * 100:.3f}% ({m[2] * 100:.3f}-"
                f"{m[3] * 100:.3f}%) max {m[5] * 100:.2f}%")
        out += [(f"own shifted set per group ({GROUPS}), as in the table above",) + r[1:]
                for r in rows if r[0] == "default sampler" and r[1] == n]
    return out


def canyon_map_study(sc, occ, lo, hi, P, Eref, p, repeats=REPEATS, shared_seeds=None):
    """[(variant, rms, rms_lo, rms_hi, p99, max)] at P of the 2 m map of bake.bake_iter (its
    validity and links) with its node values recast by the default sampler (direction_count
    directions): one set shared by all nodes (shared_seeds seeds; seed p.seed is the bake's own
    values), or the one set turned by a random azimuth per node (repeats seeds)."""
    shared_seeds = shared_seeds or SHARED_SEEDS
    base = _run(bake.bake_iter(sc, p, bounds=(lo, hi)))
    N = base.points()
    Es = e_ref(p)
    out = []
    for name, kw, seeds in (("one set shared by all nodes (the add-on's bake)", dict(groups=1),
                             shared_seeds),
                            ("one set, turned by a random azimuth per node",
                             dict(groups=len(N), rotate=True), repeats)):
        mse, errs = [], []
        for s in range(seeds):
            E = sampler_E(occ, N, p.direction_count, p, seed=s, **kw)
            m = AmbientMap(origin=base.origin, spacing=base.spacing, E=E.reshape(base.shape),
                           valid=base.valid, links=base.links)
            e = np.abs(m.sample(P) - Eref) / Es
            mse.append(np.mean(e ** 2))
            errs.append(e)
        errs = np.concatenate(errs)
        out.append((name, seeds, float(np.sqrt(np.mean(mse))), float(np.sqrt(min(mse))),
                    float(np.sqrt(max(mse))), float(np.percentile(errs, 99)), float(errs.max())))
    return out


def slope(rows, variant):
    """Least-squares exponent k of rms ~ n^k over a variant's counts."""
    r = [(x[1], x[3]) for x in rows if x[0] == variant]
    return float(np.polyfit(np.log([a for a, _ in r]), np.log([b for _, b in r]), 1)[0])


def canyon_section(canyon, repeats, reference) -> list[str]:
    """report.md's section on the street canyon's default-sampler error (canyon_study rows)."""
    rows, ref_rms, P, Eref, p, maps = canyon
    shared = CANYON_VARIANTS[0][0]
    counts = sorted({r[1] for r in rows})
    rms = {(r[0], r[1]): r for r in rows}
    deep = float(np.mean(Eref / e_ref(p)))
    out = ["## The street canyon: the default sampler on a narrow sky slit", "",
           f"The canyon's points see a slit of sky (E_h = {np.min(Eref / e_ref(p)):.2f}-"
           f"{np.max(Eref / e_ref(p)):.2f} E, mean {deep:.2f} E): only about "
           f"{deep * 100:.0f}% of the weight of the L cos-sampled directions gets through, "
           "each direction worth about 1/n of E, so the error is the count of lattice "
           "directions inside the slit against its area, an edged integrand. Default sampler "
           f"at the same points, {repeats} realisations (seeds) per row, {SHARED_SEEDS} for "
           "the one shared set (its RMS over the points is one draw per seed); a second "
           f"{reference}-direction reference "
           f"(seed 978) differs from the first by {ref_rms * 100:.3f}% RMS, the floor of "
           "these measurements.", "",
           "| direction sets | n | time (s) | expected RMS | RMS of one realisation | p99 | "
           "max |", "|---|---:|---:|---:|---:|---:|---:|"]
    for n in counts:
        for r in rows:
            if r[1] == n:
                out.append(f"| {r[0]} | {n} | {r[2]:.2f} | {r[3] * 100:.3f}% | "
                           f"{r[4] * 100:.3f}-{r[5] * 100:.3f}% | {r[6] * 100:.2f}% | "
                           f"{r[7] * 100:.2f}% |")
    ks = {v: slope(rows, v) for v in dict.fromkeys(r[0] for r in rows)} if len(counts) > 1 else {}
    a, b = (rms[(shared, n)] for n in (256, 384)) if {256, 384} <= set(counts) else (None, None)
    out += ["", "Fitted exponents k of RMS ~ n^k over n = "
            f"{counts[0]}..{counts[-1]}: " + "; ".join(f"{v}: {k:.2f}" for v, k in ks.items())
            + " (N^-3/4 is the rate for edged visibility, N^-1/2 for independent random "
            "directions)."]
    if a is not None:
        out += ["", f"The one shared set (the add-on's case) goes from {a[3] * 100:.3f}% at 256 "
                f"to {b[3] * 100:.3f}% at 384 directions in expectation, with single seeds "
                f"spanning {a[4] * 100:.3f}-{a[5] * 100:.3f}% and {b[4] * 100:.3f}-"
                f"{b[5] * 100:.3f}%: whether 384 beats 256 depends on the seed (the lattice's "
                "shift), and the fall goes on past 384 at the fitted rate, so the flat step of "
                "one seed is scatter, not a convergence limit."]
    n_half = n_at(rows, shared)
    if len(counts) > 1:
        pp = CANYON_VARIANTS[3][0]
        lo_s = min(rms[(shared, n)][4] / rms[(shared, n)][3] for n in counts)
        hi_s = max(rms[(shared, n)][5] / rms[(shared, n)][3] for n in counts)
        lo_p = min(rms[(pp, n)][4] / rms[(pp, n)][3] for n in counts)
        hi_p = max(rms[(pp, n)][5] / rms[(pp, n)][3] for n in counts)
        out += ["", "Randomising per point (a random azimuth of the one set, or an own shift per "
                "point or group) leaves each point's error distribution as it is: a shared set "
                "with a random seed is already a uniformly random shift of the lattice at every "
                "point, and a turn about the zenith is a shift of its azimuth coordinate. So the "
                "expected RMS per point does not change (the rows above agree within their "
                "spread). What changes is the spread and the correlation: one shared set's RMS "
                f"over the points is a lottery over its seed ({lo_s:.2f}-{hi_s:.2f} times the "
                f"expectation here), per-point sets give the expectation every time ({lo_p:.2f}-"
                f"{hi_p:.2f}), and the points' errors become independent instead of shared by "
                "every point of the same slit (the canyon is nearly the same along its length)."]
    if maps:
        sh, ro = maps
        out += ["", "Independent errors are what a map can use: trilinear interpolation averages "
                "eight nodes. The 2 m map of `bake.bake_iter` (its validity and links), node "
                f"values recast with {p.direction_count} directions, at the same points:", "",
                "| node direction sets | seeds | expected RMS | RMS of one seed | p99 | max |",
                "|---|---:|---:|---:|---:|---:|"]
        out += [f"| {r[0]} | {r[1]} | {r[2] * 100:.3f}% | {r[3] * 100:.3f}-{r[4] * 100:.3f}% | "
                f"{r[5] * 100:.2f}% | {r[6] * 100:.2f}% |" for r in maps]
        out += ["", "Recommendation (not applied; rain_addon/ unchanged): keep the fixed "
                "Fibonacci set, whose per-point error here falls as n^"
                f"{ks.get(shared, float('nan')):.2f} against n^-1/2 for random directions; "
                "0.5% RMS per point in this canyon takes "
                + (f"about {n_half:.0f} directions (interpolated from the shared set's "
                   "expectation)" if n_half else f"more than {counts[-1]} directions")
                + ". A random "
                "azimuth per lattice node in the bake would take the 2 m map from "
                f"{sh[2] * 100:.2f}% to {ro[2] * 100:.2f}% RMS here "
                f"({(1 - ro[2] / sh[2]) * 100:.0f}% less) and remove the seed lottery, with "
                "the same rays; it needs "
                "Occluder.visibility to take a direction set per point (or a rotation per "
                "point), and it turns a smooth error into node-to-node noise of the same size."]
    return out


def n_at(rows, variant, target=TARGET_RMS):
    """Direction count at which a variant's expected RMS crosses the target (log-log
    interpolation between its counts), or None outside them."""
    r = sorted((x[1], x[3]) for x in rows if x[0] == variant)
    for (n0, e0), (n1, e1) in zip(r, r[1:]):
        if e0 >= target >= e1:
            f = np.log(target / e0) / np.log(e1 / e0)
            return float(np.exp(np.log(n0) + f * np.log(n1 / n0)))
    return None


# --- Maps -------------------------------------------------------------------------------------

def uniform_lattice_random_dirs(occ, lo, hi, spacing, n, p):
    """The uniform lattice baked with uniform random directions (the same BVHTree)."""
    t0 = time.perf_counter()
    shape = lattice_shape(lo, hi, spacing)
    P = lattice_points(np.asarray(lo, float), np.full(3, spacing), shape)
    d, w = uniform_random_directions(n, p.seed)
    blocked, back = occ.visibility(P, d)
    tau = transmittance(P[:, 2][:, None], d[None, :, 2], extinction_per_m(p),
                        p.ground_level + cloud_base_height(p))
    L = overcast_luminance(d[:, 2], cloud_base_illuminance(p))  # the boundary sky
    E = (tau * ~blocked * (L * d[:, 2] * w)[None, :]).sum(axis=1)
    valid = ~(blocked.all(axis=1) & (back.sum(axis=1) > 0.5 * n))
    m = AmbientMap(origin=np.asarray(lo, float), spacing=np.full(3, spacing),
                   E=E.reshape(shape), valid=valid.reshape(shape))
    m.info = {"bake_seconds": time.perf_counter() - t0, "points": len(P)}
    return m


def _run(it):
    return api.run_to_end(it)


#: The uniform lattice and the adaptive map at its cost are timed as the median of this many
#: bakes (one bake's wall time on this shared machine scatters by +-20%).
TIME_REPEATS = 3


def map_rows(sc, occ, lo, hi, P, Eref, p):
    """[(method, seconds, points, rays, rms, p99, max, estimate, cast, query_seconds,
    interp_rms, interp_max)] of the maps at P; the bake's own estimate (a fraction of E_soc in
    .info) converted to a fraction of E_open too. For adaptive maps with exact answers: cast, the
    share of P in hard leaves (answered by direct casts); query_seconds, the time to sample all
    of P (casts included); interp_rms/max, the interpolant alone (exact answers off)."""
    Es = e_ref(p)
    out = []

    def add(name, m):
        t0 = time.perf_counter()
        E = m.sample(P)
        tq = time.perf_counter() - t0
        e = np.abs(E - Eref) / Es
        est = m.info.get("error_rms")
        cast = ei = None
        if getattr(m, "exact", None) is not None:
            cast = float(m.hard(P).mean())
            ei = np.abs(m.sample(P, exact=False) - Eref) / Es
        out.append((name, m.info["bake_seconds"], m.info["points"], m.info.get("rays_cast"),
                    float(np.sqrt(np.mean(e ** 2))), float(np.percentile(e, 99)),
                    float(e.max()), None if est is None else est * p.sky_illuminance / Es,
                    cast, tq, None if ei is None else float(np.sqrt(np.mean(ei ** 2))),
                    None if ei is None else float(ei.max())))

    def timed(make, repeats=TIME_REPEATS):
        """The bake made `repeats` times: the last map, with the median bake time."""
        ts = []
        for _ in range(repeats):
            m = make()
            ts.append(m.info["bake_seconds"])
        m.info["bake_seconds"] = float(np.median(ts))
        return m

    h = p.lattice_spacing
    add(f"uniform {h:g} m, uniform random dirs ({p.direction_count})",
        uniform_lattice_random_dirs(occ, lo, hi, h, p.direction_count, p))
    add(f"uniform {h:g} m, default sampler ({p.direction_count}; median of {TIME_REPEATS} "
        "bakes)", timed(lambda: _run(bake.bake_iter(sc, p, bounds=(lo, hi)))))
    add(f"uniform {h / 2:g} m, default sampler ({p.direction_count})",
        _run(bake.bake_iter(sc, dataclasses.replace(p, lattice_spacing=h / 2), bounds=(lo, hi))))
    add(f"adaptive at the uniform lattice's cost (equal_cost_options; median of {TIME_REPEATS} "
        "bakes)", timed(lambda: _run(bake_adaptive.bake_iter(
            sc, p, bounds=(lo, hi), **equal_cost_options(h)))))
    add("adaptive (the add-on's default)", _run(bake_adaptive.bake_iter(sc, p, bounds=(lo, hi))))
    add("adaptive, Exact Near Walls off (the pure map, default budget)",
        _run(bake_adaptive.bake_iter(sc, dataclasses.replace(p, map_exact=False),
                                     bounds=(lo, hi))))
    return out


# --- Per-frame costs of haze and streaks (other helpers' benchmarks) ---------------------------

def frame_costs(quick: bool) -> list[str]:
    """=== FRAME COSTS === Runs bench.bench_haze and bench.bench_streaks (written for issues
    3 and 4) with small settings and returns their summary lines; reports them as missing when
    the scripts are not there."""
    lines = []
    py = sys.executable
    jobs = [("bench_haze.py", ["--samples", "1", "--repeats", "1", "--res", "480", "270"]
             if quick else ["--samples", "2", "--repeats", "2", "--res", "960", "540"]),
            ("bench_streaks.py", ["--frames", "24", "--repeats", "3", "--res", "960", "540"]
             if quick else ["--frames", "48", "--repeats", "5", "--res", "1920", "1080"])]
    for script, args in jobs:
        module = "bench." + script.removesuffix(".py")
        if not os.path.exists(os.path.join(HERE, script)):
            lines.append(f"- `{module}`: missing (not written yet), no figure")
            continue
        cmd = [py, "-m", module] + args
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=1800)
        el = time.perf_counter() - t0
        keep = [ln for ln in r.stdout.splitlines() if ln.strip()
                and not ln.startswith(("Ambient Rain:", "Fra:", "Info:", "Saved:"))]
        lines.append(f"- `python -m {module} {' '.join(args)}` (exit {r.returncode}, {el:.0f} s):")
        lines.append("")
        lines.append("  ```")
        lines += ["  " + ln for ln in keep[-14:]]
        lines.append("  ```")
    return lines


def kept_section(path: str) -> list[str]:
    """The KEPT section of the report.md at path (from its heading to the end), as lines
    preceded by a blank one, or [] when there is none: those figures come from other commands,
    each named there, and are kept over a rerun of this script."""
    try:
        with open(path) as f:
            text = f.read()
    except FileNotFoundError:
        return []
    i = text.find("\n" + KEPT + "\n")
    return ["", *text[i + 1:].rstrip("\n").split("\n")] if i >= 0 else []


# --- PNG plot without matplotlib ----------------------------------------------------------------

_FONT = {  # 3x5 digits and a few letters, rows top to bottom
    "0": "111101101101111", "1": "010110010010111", "2": "111001111100111",
    "3": "111001111001111", "4": "101101111001001", "5": "111100111001111",
    "6": "111100111101111", "7": "111001001001001", "8": "111101111101111",
    "9": "111101111001111", ".": "000000000000010", "%": "101001010100101",
    "s": "000011110001110", "m": "000110101101101", "-": "000000111000000",
}


def _text(img, x, y, s, color, scale=2):
    for ch in s:
        g = _FONT.get(ch)
        if g is not None:
            for r in range(5):
                for c in range(3):
                    if g[r * 3 + c] == "1":
                        img[y + r * scale:y + (r + 1) * scale,
                            x + c * scale:x + (c + 1) * scale] = color
        x += 4 * scale


def _line(img, x0, y0, x1, y1, color, w=2):
    n = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
    xs = np.linspace(x0, x1, n).round().astype(int)
    ys = np.linspace(y0, y1, n).round().astype(int)
    for dx in range(-(w // 2), w - w // 2):
        for dy in range(-(w // 2), w - w // 2):
            xx = np.clip(xs + dx, 0, img.shape[1] - 1)
            yy = np.clip(ys + dy, 0, img.shape[0] - 1)
            img[yy, xx] = color


def write_png(path, img):
    h, w, _ = img.shape
    raw = b"".join(b"\x00" + img[y].astype(np.uint8).tobytes() for y in range(h))

    def chunk(tag, data):
        c = zlib.crc32(tag + data) & 0xFFFFFFFF
        return len(data).to_bytes(4, "big") + tag + data + c.to_bytes(4, "big")
    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", w.to_bytes(4, "big") + h.to_bytes(4, "big")
                                        + bytes([8, 2, 0, 0, 0]))
           + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))
    with open(path, "wb") as f:
        f.write(png)


COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189)]


def plot(path, panels):
    """One log-log panel per scene: RMS error (y, % of E_soc) against time (x, s). Lines are
    the per-point direction sets (blue: uniform random, orange: default sampler); markers the
    maps (green: uniform lattice + default sampler, red: adaptive, purple: uniform + random)."""
    W, H, m = 360, 300, 40
    img = np.full((H, W * len(panels), 3), 255, np.uint8)
    for k, (name, rows, maps) in enumerate(panels):
        ox = k * W
        ts = [r[2] for r in rows] + [r[1] for r in maps]
        es = [r[3] for r in rows] + [r[4] for r in maps]
        tl, th = np.log10(min(ts)) - 0.1, np.log10(max(ts)) + 0.1
        el, eh = np.log10(max(min(es), 1e-5)) - 0.1, np.log10(max(es)) + 0.1

        def xy(t, e):
            x = ox + m + (np.log10(t) - tl) / (th - tl) * (W - 2 * m)
            y = H - m - (np.log10(max(e, 1e-5)) - el) / (eh - el) * (H - 2 * m)
            return x, y
        _line(img, ox + m, H - m, ox + W - m, H - m, (0, 0, 0), 1)
        _line(img, ox + m, m, ox + m, H - m, (0, 0, 0), 1)
        # the 0.5% target
        _, yt = xy(10 ** tl, TARGET_RMS)
        if m < yt < H - m:
            _line(img, ox + m, yt, ox + W - m, yt, (170, 170, 170), 1)
            _text(img, ox + W - m - 34, int(yt) - 12, "0.5%", (120, 120, 120))
        for j, method in enumerate(("uniform random", "default sampler")):
            pts = sorted([(r[2], r[3]) for r in rows if r[0] == method])
            for a, b in zip(pts, pts[1:]):
                _line(img, *xy(*a), *xy(*b), COLORS[j])
        for r in maps:
            c = (COLORS[4] if "random" in r[0] else COLORS[3] if "adaptive" in r[0]
                 else COLORS[2])
            x, y = xy(r[1], r[4])
            img[int(y) - 4:int(y) + 5, int(x) - 4:int(x) + 5] = c
        # axis labels: decades
        for d in range(int(np.ceil(tl)), int(np.floor(th)) + 1):
            x, _ = xy(10.0 ** d, 1e-2)
            _text(img, int(x) - 8, H - m + 6, f"{10.0 ** d:g}s".replace("0.", "."), (0, 0, 0))
        for d in range(int(np.ceil(el)), int(np.floor(eh)) + 1):
            _, y = xy(1.0, 10.0 ** d)
            _text(img, ox + 2, int(y) - 5, f"{100 * 10.0 ** d:g}%", (0, 0, 0))
        _text(img, ox + m, 8, f"{k + 1}", (0, 0, 0), scale=3)
    write_png(path, img)


# --- Main -------------------------------------------------------------------------------------

def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=800)
    ap.add_argument("--reference", type=int, default=4096)
    ap.add_argument("--quick", action="store_true", help="fewer points and counts")
    ap.add_argument("--no-frames", action="store_true", help="skip the haze/streak benches")
    ap.add_argument("--repeats", type=int, default=REPEATS,
                    help="realisations (seeds) per count of the per-point casts")
    ap.add_argument("--cap-seconds", type=float, default=20.0,
                    help="per-point counts go on doubling only while one realisation is "
                         "projected to take at most this long")
    ap.add_argument("--out", default=HERE)
    a = ap.parse_args(argv)
    rain_addon.register()
    n_pts = 300 if a.quick else a.points
    counts_u = [64, 256, 1024] if a.quick else [64, 256, 1024, 4096]
    counts_s = [16, 64, 256] if a.quick else [8, 16, 32, 64, 128, 256, 384, 512, 1024]
    counts_c = [256] if a.quick else [128, 256, 384, 512, 1024]
    t_all = time.perf_counter()
    sections, panels, speedups, adaptive_summary, canyon = [], [], [], [], None
    for name, build in scene_builders():
        sc = fresh_scene()
        lo, hi = (np.asarray(b, float) for b in build(sc))
        sc.rain.lattice_spacing = 2.0  # the 2 m lattice (the add-on's default is 0.5 m)
        p = api.params_from_scene(sc)
        V, T = scene_triangles(sc)
        occ = Occluder(V, T)
        rng = np.random.default_rng([0x5EED, 6])
        Q = lo + rng.random((2 * n_pts, 3)) * (hi - lo)
        t0 = time.perf_counter()
        Eref, inside = reference(occ, Q, p, a.reference, seed=977, with_inside=True)
        t_ref = time.perf_counter() - t0
        Q, Eref = Q[~inside][:n_pts], Eref[~inside][:n_pts]
        print(f"[{name}] {occ.n_triangles:,} triangles, bounds {lo.round(1)}..{hi.round(1)}, "
              f"{len(Q)} street points, reference {a.reference} dirs {t_ref:.1f} s", flush=True)
        rows = per_point(occ, Q, Eref, p, counts_u, counts_s, repeats=a.repeats,
                         cap_s=a.cap_seconds, log=lambda s: print(s, flush=True))
        tu, xu = time_at(rows, "uniform random")
        ts, xs = time_at(rows, "default sampler")
        speedups.append((name, tu, xu, ts, xs))
        if name == "street canyon":
            E2 = reference(occ, Q, p, a.reference, seed=978)
            ref_rms = float(np.sqrt(np.mean(((E2 - Eref) / e_ref(p)) ** 2)))
            print(f"   second reference (seed 978): rms {ref_rms * 100:.3f}%", flush=True)
            canyon = (canyon_study(occ, Q, Eref, p, rows, counts_c, a.repeats,
                                   log=lambda s: print(s, flush=True)), ref_rms, Q, Eref, p,
                      canyon_map_study(sc, occ, lo, hi, Q, Eref, p, a.repeats))
            for r in canyon[-1]:
                print(f"   map: {r[0]:<48} rms {r[2] * 100:.3f}% ({r[3] * 100:.3f}-"
                      f"{r[4] * 100:.3f}%)", flush=True)
        maps = map_rows(sc, occ, lo, hi, Q, Eref, p)
        for r in maps:
            print(f"   {r[0]:<44} {r[1]:7.2f} s  rms {r[4] * 100:.2f}%  max {r[6] * 100:.1f}%",
                  flush=True)
        panels.append((name, rows, maps))
        sec = [f"### {len(panels)}. {name}", "",
               f"{occ.n_triangles:,} triangles; map bounds {tuple(lo.round(1))} .. "
               f"{tuple(hi.round(1))} m; {len(Q)} random points outside geometry; reference "
               f"{a.reference} directions (default sampler, another seed).", "",
               f"Per point, direct casts (same BVHTree; an independent direction set per group "
               f"of points, {GROUPS} groups; {a.repeats} realisations per count):", "",
               f"| directions | n | time per realisation (s, median of {a.repeats}) | "
               "expected RMS (% of E) | RMS of one realisation (lowest-highest) | p99 | max |",
               "|---|---:|---:|---:|---:|---:|---:|"]
        sec += [f"| {m} | {n} | {t:.3f} | {e * 100:.3f} | {lo_ * 100:.3f}-{hi_ * 100:.3f} | "
                f"{q * 100:.2f} | {mx * 100:.2f} |" for m, n, t, e, lo_, hi_, q, mx in rows]
        word = {"": "", "<=": " (at most: below 0.5% at its smallest count)",
                "extrap.": " (extrapolated)"}
        sec += ["", f"Time to 0.5% RMS: uniform random {tu:.3g} s{word[xu]}, default sampler "
                f"{ts:.3g} s{word[xs]}: **{speedup_text(tu, xu, ts, xs)}** faster."]
        for m_, f_ in (("uniform random", xu), ("default sampler", xs)):
            if f_ == "extrap.":
                x = extrapolation(rows, m_)
                sec[-1] += (f" {m_.capitalize()} extrapolated from n = {x['counts'][0]}.."
                            f"{x['counts'][-1]} ({x['law']}): 0.5% at about {x['n']:,.0f} "
                            f"directions; its fitted RMS ~ n^{x['k']:.2f} there.")
        sec += ["",
                "Maps, sampled at the same points:", "",
                f"| map | bake (s) | points | rays | RMS | p99 | max | bake's estimate | points "
                f"cast at query (exact near walls) | sampling the {len(Q)} points (s) | "
                "interpolant alone: RMS, max |",
                "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in maps:
            est = f"{r[7] * 100:.2f}%" if r[7] is not None else "-"
            rays = f"{r[3]:,}" if r[3] is not None else "-"
            cast = f"{r[8] * 100:.0f}%" if r[8] is not None else "-"
            alone = f"{r[10] * 100:.2f}%, {r[11] * 100:.1f}%" if r[10] is not None else "-"
            sec.append(f"| {r[0]} | {r[1]:.2f} | {r[2]:,} | {rays} | {r[4] * 100:.2f}% | "
                       f"{r[5] * 100:.2f}% | {r[6] * 100:.1f}% | {est} | {cast} | {r[9]:.3f} | "
                       f"{alone} |")
        sections.append("\n".join(sec))
        ad = next(r for r in maps if r[0].startswith("adaptive at the uniform"))
        df = next(r for r in maps if r[0].startswith("adaptive (the add-on"))
        un = next(r for r in maps if "default sampler" in r[0]
                  and r[0].startswith(f"uniform {p.lattice_spacing:g} m"))
        adaptive_summary.append((name, un, ad, df))
    os.makedirs(a.out, exist_ok=True)
    png = os.path.join(a.out, "report.png")
    plot(png, panels)
    frames = [] if a.no_frames else frame_costs(a.quick)
    md = ["# Speed against error", "",
          f"Written by `python -m bench.report{' --quick' if a.quick else ''}` on "
          f"{os.cpu_count()} CPUs "
          f"in {time.perf_counter() - t_all:.0f} s (bpy {bpy.app.version_string}). Errors are "
          "fractions of E = E_open(ground), the illuminance an unobstructed point at ground "
          "level gets in this rain (default settings: 4 mm/h), measured at random points "
          "outside geometry in each scene's map bounds. Times are wall-clock on a shared "
          "machine: compare them within one run.", "",
          "![RMS error against time per scene](report.png)", "",
          "Plot: one panel per scene (numbered as below), log-log, RMS error against time. "
          "Lines: per-point casts, blue uniform random directions, orange the default sampler. "
          "Squares: maps; green uniform lattice + default sampler, red adaptive, purple uniform "
          "lattice + uniform random directions. Grey: 0.5% RMS.", "",
          "## Targets", "",
          "| scene | default sampler speed-up at 0.5% RMS (target >= 10x) | uniform map: bake "
          "time, RMS, max | adaptive map at the uniform map's cost: bake time, RMS, max (target "
          "<= uniform time, <= 1%, <= 5%); points cast at query | adaptive map, the add-on's "
          "default: bake time, RMS, max; points cast |",
          "|---|---:|---|---|---|"]

    def cast_txt(r):
        return f"; {r[8] * 100:.0f}% cast" if r[8] is not None else ""
    for (name, tu, xu, ts, xs), (_, un, ad, df) in zip(speedups, adaptive_summary):
        md.append(f"| {name} | {speedup_text(tu, xu, ts, xs)} | "
                  f"{un[1]:.2f} s, {un[4] * 100:.2f}%, {un[6] * 100:.1f}% | "
                  f"{ad[1]:.2f} s, {ad[4] * 100:.2f}%, {ad[6] * 100:.1f}%{cast_txt(ad)} | "
                  f"{df[1]:.2f} s, {df[4] * 100:.2f}%, {df[6] * 100:.1f}%{cast_txt(df)} |")
    md += ["", "Adaptive maps answer the points in their hard leaves (cut by geometry, or still "
           "varying when refinement stopped) by direct casts with the bake's own directions "
           "(Exact Near Walls, the default): 'cast' is the share of the street points that took "
           "that path, and the scene tables give the time to sample all the points with it and "
           "the interpolant's error without it. Each cast point costs one point of the bake "
           "(the map's direction count)."]
    md += ["", "## How the per-point speed-up is measured", "",
           "Both per-point methods are Monte Carlo estimators of E_h, so their error is a random "
           "variable over the directions drawn. Cast with one direction set shared by every "
           "point and a single seed, the RMS over points is essentially one draw of it: for "
           "uniform random directions the set's error in integrating L cos(theta) over the "
           "open sky is one number, the same at every open point (the previous report's "
           "open-square rows went 0.07% at 128 directions, 3.6% at 512). Here each method "
           f"instead splits the points into {GROUPS} groups (contiguous slices of the random "
           "points), each with its own set: `uniform_random_directions(n, seed)` with weights "
           "L cos dw (plain Monte Carlo), or `overcast_directions(n, seed)`, its own "
           "Cranley-Patterson shift of the lattice, with the ratio estimator of "
           "`illuminance()` (randomised quasi-Monte Carlo). The casts use the same BVHTree and "
           "the same worker rule as `Occluder.visibility` (from 200,000 rays a fork pool of "
           f"{os.cpu_count()} workers, here over the groups). Every count is repeated "
           f"{a.repeats} times with other seeds: the RMS is the expectation sqrt(mean over "
           "realisations and points of the squared error), the time the median over "
           "realisations of one realisation's total (directions, casts and estimates for all "
           f"points). The reference is shared by both methods ({a.reference} directions of the "
           "default sampler, seed 977); its own error adds in quadrature (see the canyon "
           "section).", "",
           "The time to 0.5% RMS is interpolated log-log between the two counts around it. A "
           "method's counts go on doubling until its RMS is below 0.5% or one realisation "
           f"would take more than {a.cap_seconds:g} s; past that the time is extrapolated from "
           "the last three counts (marked extrap.). For uniform random directions, which are "
           "independent, the mean squared error is exactly the points' mean variance over n, "
           "so the count at 0.5% is mean(RMS^2 n)/0.5%^2 and its time that count times the "
           "least-squares seconds per direction (the fitted exponent printed with it is a check: "
           "the rows use the same seeds at every count and the open points of a group share "
           "its set, so it scatters about -1/2). Time ~ n favours uniform random: past 30,000 "
           "directions the casting loop's 60,000-ray chunks hold one point each, so the "
           "per-chunk setup (a mathutils Vector per direction) is paid per point. A default "
           "sampler that stops short would get fitted power laws in n. Where the default "
           "sampler is already below 0.5% at its smallest count its time there is an upper "
           "bound, and the speed-up a lower bound (>=). The grouping costs the faster method most: "
           f"{GROUPS} visibility calls instead of one."]
    if canyon is not None:
        md += [""] + canyon_section(canyon, a.repeats, a.reference)
    md += ["", "## Scenes", ""] + [s + "\n" for s in sections]
    md += ["## Per-frame costs of haze and streaks", ""] + (frames or ["(skipped: --no-frames)"])
    md += kept_section(os.path.join(a.out, "report.md"))
    with open(os.path.join(a.out, "report.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    print(f"wrote {os.path.join(a.out, 'report.md')} and {png}")


if __name__ == "__main__":
    main(sys.argv[1:])

"""Rays per second per core (issue 14, target 5): the add-on's casting loop against the
BVHTree's own ceiling and a compiled reference caster.

    .venv/bin/python -m bench.bench_rays [--points 400] [--directions 384] [--rounds 5]

Scene: the box city of the tests (tests/blender/city.py, 3x3 blocks, 28 buildings and a ground
plane), the Occluder the add-on builds from it, street points (outside buildings, 0-10 m up)
and the map's overcast directions. Every method casts the same rays: the (point, direction)
pairs the Occluder's box test leaves to cast (a ray that misses the geometry's box is not
cast by any of them), each up to the box's exit. One core each (workers=1); the rounds are
interleaved (a, b, c, d, a, b, ...) and the table gives medians of the process's CPU time
(on a shared machine the wall time also counts other processes' share). Methods:

- visibility: ``Occluder.visibility(points, dirs, workers=1)``, the add-on's casting loop
  (geometry._cast) with its box test, its hit stepping (hits closer than eps) and flags.
- the same before issue 14: with the box test as it was ((N, M, 3) temporaries, same
  lengths), and each box test alone (per ray it leaves to cast).
- bake's cast: ``bake_paced.evaluate(..., workers=1)``, what a bake point costs (the
  inside pre-test on every 16th direction, then the rest, then E), per ray cast.
- ceiling: one ``bvh.ray_cast(o, d, length)`` per ray in a tight loop over prebuilt
  ``Vector`` objects and lengths (no flags, no stepping): what BVHTree costs from Python.
- compiled: a C ray caster built here with gcc -O3 into a temporary folder (a median-split
  BVH of up to 4 triangles per leaf, near child first, double-precision Moller-Trumbore,
  closest hit in [eps, length]), called once through ctypes for all rays: a reference point
  for what the rays cost without Python, not an option of the add-on (no compiler is needed there).

It also prints how many rays the methods disagree on (blocked or not): float32 BVHTree against
float64 C, so a few grazing rays along a wall may differ. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import shutil
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_bench_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import rain_addon  # noqa: E402
from rain_addon.blender.bake_paced import evaluate  # noqa: E402
from rain_addon.blender.geometry import Occluder, scene_triangles  # noqa: E402
from rain_addon.blender.settings import params_from_scene  # noqa: E402
from rain_addon.physics.directions import overcast_directions  # noqa: E402
from tests.blender.city import build_city, street_points  # noqa: E402

C_SOURCE = r"""/* Reference ray caster for bench/bench_rays.py (never used by the add-on): a
 * median-split BVH over triangles, closest hit within [eps, tmax] per ray (Moller-Trumbore,
 * double precision), so "blocked" means what Occluder.visibility means: a hit beyond eps
 * within the ray's length.
 * Built at bench time with gcc -O3 into a temporary folder. */
#include <stdlib.h>
#include <math.h>

typedef struct { double lo[3], hi[3]; int left, right, start, count, axis; } Node;

static const double *gV; static const long *gT; static int *gIdx; static double *gC;
static Node *gN; static int gNodes;

static void bounds(int s, int n, double lo[3], double hi[3]) {
    for (int k = 0; k < 3; k++) { lo[k] = 1e300; hi[k] = -1e300; }
    for (int i = s; i < s + n; i++)
        for (int v = 0; v < 3; v++) {
            const double *p = gV + 3 * gT[3 * gIdx[i] + v];
            for (int k = 0; k < 3; k++) {
                if (p[k] < lo[k]) lo[k] = p[k];
                if (p[k] > hi[k]) hi[k] = p[k];
            }
        }
}

static int gAxis;
static int cmp(const void *a, const void *b) {
    double x = gC[3 * *(const int *)a + gAxis], y = gC[3 * *(const int *)b + gAxis];
    return (x > y) - (x < y);
}

static int build(int s, int n) {
    int id = gNodes++;
    Node *nd = &gN[id];
    bounds(s, n, nd->lo, nd->hi);
    nd->start = s; nd->count = n; nd->left = nd->right = -1;
    if (n <= 4) return id;
    double e[3] = {nd->hi[0] - nd->lo[0], nd->hi[1] - nd->lo[1], nd->hi[2] - nd->lo[2]};
    gAxis = e[0] > e[1] ? (e[0] > e[2] ? 0 : 2) : (e[1] > e[2] ? 1 : 2);
    qsort(gIdx + s, n, sizeof(int), cmp);
    int h = n / 2, axis = gAxis;
    int l = build(s, h), r = build(s + h, n - h);
    gAxis = axis;
    gN[id].left = l; gN[id].right = r; gN[id].count = 0; gN[id].axis = gAxis;
    return id;
}

static int box_hit(const Node *nd, const double o[3], const double inv[3], double tmax) {
    double t0 = 0.0, t1 = tmax;
    for (int k = 0; k < 3; k++) {
        double a = (nd->lo[k] - o[k]) * inv[k], b = (nd->hi[k] - o[k]) * inv[k];
        if (a > b) { double t = a; a = b; b = t; }
        if (a > t0) t0 = a;
        if (b < t1) t1 = b;
        if (t0 > t1) return 0;
    }
    return 1;
}

/* Returns t of the closest hit in [eps, tmax] (or -1) and sets *backface. */
static double cast(const double o[3], const double d[3], double tmax, double eps, int *backface) {
    double inv[3] = {1.0 / d[0], 1.0 / d[1], 1.0 / d[2]};
    int stack[128], sp = 0; stack[sp++] = 0;
    double best = tmax; int hit = -1;
    while (sp) {
        const Node *nd = &gN[stack[--sp]];
        if (!box_hit(nd, o, inv, best)) continue;
        if (nd->left >= 0) {  /* the near child (by the ray's sign on the split axis) first */
            if (d[nd->axis] >= 0) { stack[sp++] = nd->right; stack[sp++] = nd->left; }
            else { stack[sp++] = nd->left; stack[sp++] = nd->right; }
            continue;
        }
        for (int i = nd->start; i < nd->start + nd->count; i++) {
            const long *t = gT + 3 * gIdx[i];
            const double *a = gV + 3 * t[0], *b = gV + 3 * t[1], *c = gV + 3 * t[2];
            double e1[3], e2[3], p[3], q[3], s[3];
            for (int k = 0; k < 3; k++) {
                e1[k] = b[k] - a[k]; e2[k] = c[k] - a[k]; s[k] = o[k] - a[k];
            }
            p[0] = d[1] * e2[2] - d[2] * e2[1]; p[1] = d[2] * e2[0] - d[0] * e2[2];
            p[2] = d[0] * e2[1] - d[1] * e2[0];
            double det = e1[0] * p[0] + e1[1] * p[1] + e1[2] * p[2];
            if (fabs(det) < 1e-300) continue;
            double f = 1.0 / det;
            double u = f * (s[0] * p[0] + s[1] * p[1] + s[2] * p[2]);
            if (u < 0.0 || u > 1.0) continue;
            q[0] = s[1] * e1[2] - s[2] * e1[1]; q[1] = s[2] * e1[0] - s[0] * e1[2];
            q[2] = s[0] * e1[1] - s[1] * e1[0];
            double v = f * (d[0] * q[0] + d[1] * q[1] + d[2] * q[2]);
            if (v < 0.0 || u + v > 1.0) continue;
            double tt = f * (e2[0] * q[0] + e2[1] * q[1] + e2[2] * q[2]);
            if (tt >= eps && tt <= best) {
                best = tt; hit = gIdx[i];
                /* the face normal e1 x e2 against d: positive, the ray meets it from behind */
                double n0 = e1[1] * e2[2] - e1[2] * e2[1], n1 = e1[2] * e2[0] - e1[0] * e2[2],
                       n2 = e1[0] * e2[1] - e1[1] * e2[0];
                *backface = (n0 * d[0] + n1 * d[1] + n2 * d[2]) > 0.0;
            }
        }
    }
    return hit >= 0 ? best : -1.0;
}

int rays_build(const double *V, const long *T, int nt) {
    gV = V; gT = T;
    free(gIdx); free(gC); free(gN);
    gIdx = malloc(sizeof(int) * (nt ? nt : 1)); gC = malloc(sizeof(double) * 3 * (nt ? nt : 1));
    gN = malloc(sizeof(Node) * (2 * (nt ? nt : 1)));
    gNodes = 0;
    for (int i = 0; i < nt; i++) {
        gIdx[i] = i;
        for (int k = 0; k < 3; k++)
            gC[3 * i + k] = (V[3 * T[3 * i] + k] + V[3 * T[3 * i + 1] + k]
                             + V[3 * T[3 * i + 2] + k]) / 3.0;
    }
    if (nt) build(0, nt);
    return gNodes;
}

/* n rays: origins O (n,3), directions D (n,3), lengths L (n); out: blocked (n), back (n). */
void rays_cast(int n, const double *O, const double *D, const double *L, double eps,
               unsigned char *blocked, unsigned char *back) {
    for (int i = 0; i < n; i++) {
        int bf = 0;
        double t = gNodes ? cast(O + 3 * i, D + 3 * i, L[i], eps, &bf) : -1.0;
        blocked[i] = t >= 0.0; back[i] = t >= 0.0 && bf;
    }
}
"""


def compiled_caster(V_local: np.ndarray, T: np.ndarray):
    """``cast(O, D, L, eps) -> (blocked, back)`` from the C source above, compiled now; None
    without gcc."""
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        return None
    tmp = tempfile.mkdtemp(prefix="rain_rays_")
    src, lib = os.path.join(tmp, "rays.c"), os.path.join(tmp, "rays.so")
    with open(src, "w") as f:
        f.write(C_SOURCE)
    subprocess.run([gcc, "-O3", "-shared", "-fPIC", "-o", lib, src, "-lm"], check=True)
    so = ctypes.CDLL(lib)
    dp = np.ctypeslib.ndpointer(np.float64, flags="C")
    lp = np.ctypeslib.ndpointer(np.int64, flags="C")
    bp = np.ctypeslib.ndpointer(np.uint8, flags="C")
    so.rays_build.argtypes = [dp, lp, ctypes.c_int]
    so.rays_cast.argtypes = [ctypes.c_int, dp, dp, dp, ctypes.c_double, bp, bp]
    keep = (np.ascontiguousarray(V_local, np.float64), np.ascontiguousarray(T, np.int64))
    so.rays_build(keep[0], keep[1], len(T))

    def cast(origins, D, L, eps):
        n = len(origins)
        b, k = np.zeros(n, np.uint8), np.zeros(n, np.uint8)
        so.rays_cast(n, np.ascontiguousarray(origins, np.float64),
                     np.ascontiguousarray(D, np.float64),
                     np.ascontiguousarray(L, np.float64), float(eps), b, k)
        _ = keep
        return b.astype(bool), k.astype(bool)
    return cast


def box_test_before(occ, P_local, D):
    """The Occluder's box test before issue 14 ((N, M, 3) temporaries), for the before/after
    row: the same lengths."""
    lo = occ.lo - occ.origin - 2 * occ.eps
    hi = occ.hi - occ.origin + 2 * occ.eps
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / D
        t1 = (lo[None, None, :] - P_local[:, None, :]) * inv[None, :, :]
        t2 = (hi[None, None, :] - P_local[:, None, :]) * inv[None, :, :]
    t1 = np.nan_to_num(t1, nan=-np.inf)
    t2 = np.nan_to_num(t2, nan=np.inf)
    tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
    zero = D[None, :, :] == 0
    outside = (P_local[:, None, :] < lo) | (P_local[:, None, :] > hi)
    tmin = np.where(zero & outside, np.inf, np.where(zero, -np.inf, tmin))
    tmax = np.where(zero & outside, -np.inf, np.where(zero, np.inf, tmax))
    t_enter = np.maximum(tmin.max(axis=2), 0.0)
    t_exit = tmax.min(axis=2)
    return np.where(t_exit > t_enter, t_exit, 0.0)


def scene(points: int):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    city = build_city(sc)
    V, T = scene_triangles(sc)
    occ = Occluder(V, T)
    P = street_points(points, city["bounds"], city["boxes"], seed=3)
    return sc, occ, P, V, T


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=400)
    ap.add_argument("--directions", type=int, default=384)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args(argv)
    rain_addon.register()
    sc, occ, P, V, T = scene(a.points)
    p = params_from_scene(sc)
    dirs = overcast_directions(a.directions, p.seed)
    Pl = P - occ.origin
    dist = occ.candidate_distances(Pl, dirs)
    ii, jj = np.nonzero(dist)
    n_rays = len(ii)
    from mathutils import Vector
    pv = [Vector(q) for q in Pl]
    dv = [Vector(d) for d in dirs]
    rays = [(pv[i], dv[j], L) for i, j, L in zip(ii.tolist(), jj.tolist(),
                                                  dist[ii, jj].tolist())]
    cast_c = compiled_caster(V - occ.origin, T)
    origins, D, L = Pl[ii], dirs[jj], dist[ii, jj]
    out = {}

    def visibility(key="vis"):
        n0 = occ.rays_cast
        out[key] = occ.visibility(P, dirs, workers=1)
        return occ.rays_cast - n0

    def before(f, key):
        """``f`` with the box test as it was before issue 14."""
        def run():
            occ.candidate_distances = lambda P_, D_: box_test_before(occ, P_, D_)
            try:
                return f(key)
            finally:
                del occ.candidate_distances
        return run

    def box_test():
        occ.candidate_distances(Pl, dirs)
        return n_rays

    def box_test_old():
        box_test_before(occ, Pl, dirs)
        return n_rays

    def bake(key="bake"):
        n0 = occ.rays_cast
        out[key] = evaluate(occ, P, dirs, p, workers=1)[0]
        return occ.rays_cast - n0

    def ceiling():
        rc = occ.bvh.ray_cast
        for o, d, t in rays:
            rc(o, d, t)
        return n_rays

    def compiled():
        out["c"] = cast_c(origins, D, L, occ.eps)
        return n_rays

    methods = {"visibility (Occluder.visibility, workers=1)": visibility,
               "  visibility, box test before issue 14": before(visibility, "vis before"),
               "  of which the box test": box_test,
               "  of which the box test before issue 14": box_test_old,
               "bake's cast (bake_paced.evaluate, workers=1)": bake,
               "  bake's cast, box test before issue 14": before(bake, "bake before"),
               "ceiling (bvh.ray_cast, tight loop)": ceiling}
    if cast_c is not None:
        methods["compiled (C BVH, gcc -O3, one call)"] = compiled
    times = {k: [] for k in methods}
    walls = {k: [] for k in methods}
    counts = {}
    for _ in range(a.rounds):
        for k, f in methods.items():
            t0, c0 = time.perf_counter(), time.process_time()
            counts[k] = f()
            times[k].append(time.process_time() - c0)
            walls[k].append(time.perf_counter() - t0)
    print(f"box city: {occ.n_triangles:,} triangles, {len(P)} street points x {len(dirs)} "
          f"directions = {len(P) * len(dirs):,} rays, {n_rays:,} cast (the rest miss the "
          f"geometry's box); {a.rounds} interleaved rounds, medians, one core each; load "
          f"average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    ceil = n_rays / np.median(times["ceiling (bvh.ray_cast, tight loop)"])
    print("rays per CPU second of the process (one core: nothing here forks), and wall time")
    print(f"{'method':<48}{'rays':>10}{'CPU s':>8}{'wall s':>8}{'M rays/s':>10}"
          f"{'vs ceiling':>12}")
    for k in methods:
        t = float(np.median(times[k]))
        r = counts[k] / t
        print(f"{k:<48}{counts[k]:>10,}{t:>8.3f}{np.median(walls[k]):>8.3f}{r / 1e6:>10.3f}"
              f"{r / ceil:>11.2f}x")
    same = all(np.array_equal(x, y) for x, y in zip(out["vis"], out["vis before"]))
    same &= bool(np.array_equal(out["bake"], out["bake before"]))
    print(f"visibility's flags and the bake's E the same with either box test: {same}")
    if cast_c is not None:
        b = out["vis"][0][ii, jj]
        bk = out["vis"][1][ii, jj]
        cb, ck = out["c"]
        print(f"blocked: {b.mean():.4f} of the cast rays (visibility), {cb.mean():.4f} "
              f"(compiled); they disagree on {int(np.count_nonzero(b != cb)):,} rays, on the "
              f"backface flag of {int(np.count_nonzero((bk != ck) & b & cb)):,} blocked ones")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)

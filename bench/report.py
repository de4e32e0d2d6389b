"""Speed against error (issue 6): writes bench/report.md and bench/report.png.

    .venv/bin/python bench/report.py [--points 800] [--reference 4096] [--quick] [--no-frames]

For each scene (the open square, the street canyon, the demo street, a random box city) it casts
a dense reference (--reference directions of the default sampler, another seed) at random
street points (outside geometry) and measures, against it, as fractions of E_soc:

* per point, direct casts with uniform random directions (weights L cos dw, same BVHTree) and
  with the default sampler (L cos importance-sampled Fibonacci lattice), for several direction
  counts: casting time against RMS error, and the speed-up of the default sampler at 0.5% RMS;
* the ambient-light maps: a uniform lattice at the lattice spacing baked with uniform random
  directions, the same lattice with the default sampler (bake.bake_iter), and the adaptive map
  (bake_adaptive.bake_iter) at its default budget and without a budget: bake time, RMS, p99 and
  maximum error at the street points, and each bake's own error estimate.

Then the per-frame costs of haze and streaks (frame_costs: runs bench/bench_haze.py and
bench/bench_streaks.py when they exist). Every figure in report.md comes from this run.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import zlib

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_report_"))
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import rain_addon  # noqa: E402
from rain_addon import api  # noqa: E402
from rain_addon.blender import bake, bake_adaptive  # noqa: E402
from rain_addon.blender.geometry import Occluder, scene_triangles  # noqa: E402
from rain_addon.physics.ambient_map import AmbientMap, lattice_points, lattice_shape  # noqa: E402
from rain_addon.physics.directions import (overcast_directions,  # noqa: E402
                                           uniform_random_directions)
from rain_addon.physics.illuminance import illuminance  # noqa: E402
from rain_addon.physics.sky import (cloud_base_height, cloud_base_illuminance,  # noqa: E402
                                    extinction_per_m, open_sky_illuminance, overcast_luminance,
                                    transmittance)

sys.path.insert(0, os.path.join(ROOT, "bench"))
from city import build_city, reference  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
TARGET_RMS = 0.005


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

def uniform_random_E(occ, P, n, p, seed=0):
    """E_h (lux) by uniform random hemisphere directions: sum tau L V cos dw, dw = 2 pi / n."""
    d, w = uniform_random_directions(n, seed)
    blocked, _ = occ.visibility(P, d)
    tau = transmittance(P[:, 2][:, None], d[None, :, 2], extinction_per_m(p),
                        p.ground_level + cloud_base_height(p))
    L = overcast_luminance(d[:, 2], cloud_base_illuminance(p))  # the boundary sky
    return (tau * ~blocked * (L * d[:, 2] * w)[None, :]).sum(axis=1)


def sampler_E(occ, P, n, p, seed=0):
    d = overcast_directions(n, seed)
    blocked, _ = occ.visibility(P, d)
    return illuminance(P[:, 2], d, blocked, p)[0]


def e_ref(p) -> float:
    """E of the error fractions: the open-sky illuminance at ground level in this rain (what an
    unobstructed point gets; 'the foot of a long wall = E/2')."""
    return float(open_sky_illuminance(p.ground_level, p)[0])


def per_point(occ, P, Eref, p, counts_u, counts_s, repeats=1):
    """[(method, n, seconds, rms)] of direct casts at P."""
    Es = e_ref(p)
    rows = []
    for name, fn, counts in (("uniform random", uniform_random_E, counts_u),
                             ("default sampler", sampler_E, counts_s)):
        for n in counts:
            best = np.inf
            for r in range(repeats):
                t0 = time.perf_counter()
                E = fn(occ, P, n, p, seed=r)
                best = min(best, time.perf_counter() - t0)
            rms = float(np.sqrt(np.mean(((E - Eref) / Es) ** 2)))
            rows.append((name, n, best, rms))
    return rows


def time_at(rows, method, target=TARGET_RMS):
    """Casting time at which a method reaches the target RMS: log-log interpolation between the
    two counts around it, or extrapolation by a power law through the last two (flagged)."""
    r = sorted([(n, t, e) for m, n, t, e in rows if m == method])
    t = np.log([x[1] for x in r])
    e = np.log([max(x[2], 1e-12) for x in r])
    for i in range(len(r) - 1):
        if e[i] >= np.log(target) >= e[i + 1]:
            f = (np.log(target) - e[i]) / (e[i + 1] - e[i])
            return float(np.exp(t[i] + f * (t[i + 1] - t[i]))), False
    if e[0] < np.log(target):  # already below at the smallest count: an upper bound
        return float(np.exp(t[0])), False
    # Not reached: extrapolate with a least-squares power law log t = a + k log e.
    k, a = np.polyfit(e, t, 1)
    if not k < 0:
        return float("inf"), True
    return float(np.exp(a + k * np.log(target))), True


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


def map_rows(sc, occ, lo, hi, P, Eref, p):
    """[(method, seconds, points, rays, rms, p99, max, estimate)] of the maps at P; the bake's
    own estimate (a fraction of E_soc in .info) converted to a fraction of E_open too."""
    Es = e_ref(p)
    out = []

    def add(name, m):
        e = np.abs(m.sample(P) - Eref) / Es
        est = m.info.get("error_rms")
        out.append((name, m.info["bake_seconds"], m.info["points"], m.info.get("rays_cast"),
                    float(np.sqrt(np.mean(e ** 2))), float(np.percentile(e, 99)),
                    float(e.max()), None if est is None else est * p.sky_illuminance / Es))

    h = p.lattice_spacing
    add(f"uniform {h:g} m, uniform random dirs ({p.direction_count})",
        uniform_lattice_random_dirs(occ, lo, hi, h, p.direction_count, p))
    add(f"uniform {h:g} m, default sampler ({p.direction_count})",
        _run(bake.bake_iter(sc, p, bounds=(lo, hi))))
    add(f"uniform {h / 2:g} m, default sampler ({p.direction_count})",
        _run(bake.bake_iter(sc, p, bounds=(lo, hi), spacing=h / 2)))
    add("adaptive (default budget)", _run(bake_adaptive.bake_iter(sc, p, bounds=(lo, hi))))
    add("adaptive (no budget)", _run(bake_adaptive.bake_iter(sc, p, bounds=(lo, hi),
                                                            budget=None)))
    return out


# --- Per-frame costs of haze and streaks (other helpers' benchmarks) ---------------------------

def frame_costs(quick: bool) -> list[str]:
    """=== FRAME COSTS === Runs bench/bench_haze.py and bench/bench_streaks.py (written for issues
    3 and 4) with small settings and returns their summary lines; reports them as missing when
    the scripts are not there."""
    lines = []
    py = sys.executable
    jobs = [("bench_haze.py", ["--samples", "1", "--repeats", "1", "--res", "480", "270"]
             if quick else ["--samples", "2", "--repeats", "2", "--res", "960", "540"]),
            ("bench_streaks.py", ["--frames", "24", "--repeats", "3", "--res", "960", "540"]
             if quick else ["--frames", "48", "--repeats", "5", "--res", "1920", "1080"])]
    for script, args in jobs:
        path = os.path.join(HERE, script)
        if not os.path.exists(path):
            lines.append(f"- `{script}`: missing (not written yet), no figure")
            continue
        cmd = [py, path] + args
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=1800)
        el = time.perf_counter() - t0
        keep = [ln for ln in r.stdout.splitlines() if ln.strip()
                and not ln.startswith(("Ambient Rain:", "Fra:", "Info:", "Saved:"))]
        lines.append(f"- `bench/{script} {' '.join(args)}` (exit {r.returncode}, {el:.0f} s):")
        lines.append("")
        lines.append("  ```")
        lines += ["  " + ln for ln in keep[-14:]]
        lines.append("  ```")
    return lines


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
    ap.add_argument("--out", default=HERE)
    a = ap.parse_args(argv)
    rain_addon.register()
    n_pts = 300 if a.quick else a.points
    counts_u = [64, 256, 1024] if a.quick else [64, 128, 256, 512, 1024, 2048]
    counts_s = [16, 64, 256] if a.quick else [16, 32, 64, 128, 256, 384]
    t_all = time.perf_counter()
    sections, panels, speedups, adaptive_summary = [], [], [], []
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
        rows = per_point(occ, Q, Eref, p, counts_u, counts_s)
        tu, xu = time_at(rows, "uniform random")
        ts, xs = time_at(rows, "default sampler")
        speedups.append((name, tu, xu, ts, xs))
        maps = map_rows(sc, occ, lo, hi, Q, Eref, p)
        for r in maps:
            print(f"   {r[0]:<44} {r[1]:7.2f} s  rms {r[4] * 100:.2f}%  max {r[6] * 100:.1f}%",
                  flush=True)
        panels.append((name, rows, maps))
        sec = [f"### {len(panels)}. {name}", "",
               f"{occ.n_triangles:,} triangles; map bounds {tuple(lo.round(1))} .. "
               f"{tuple(hi.round(1))} m; {len(Q)} random points outside geometry; reference "
               f"{a.reference} directions (default sampler, another seed).", "",
               "Per point, direct casts (same BVHTree, both cores):", "",
               "| directions | n | casting time (s) | RMS error (% of E) |",
               "|---|---:|---:|---:|"]
        sec += [f"| {m} | {n} | {t:.3f} | {e * 100:.3f} |" for m, n, t, e in rows]
        sec += ["", f"Time to 0.5% RMS: uniform random {tu:.3g} s{' (extrapolated)' if xu else ''}"
                f", default sampler {ts:.3g} s{' (extrapolated)' if xs else ''}: "
                f"**{tu / ts:.3g}x** faster.", "",
                "Maps, sampled at the same points:", "",
                "| map | bake (s) | points | rays | RMS | p99 | max | bake's estimate |",
                "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for r in maps:
            est = f"{r[7] * 100:.2f}%" if r[7] is not None else "-"
            rays = f"{r[3]:,}" if r[3] is not None else "-"
            sec.append(f"| {r[0]} | {r[1]:.2f} | {r[2]:,} | {rays} | {r[4] * 100:.2f}% | "
                       f"{r[5] * 100:.2f}% | {r[6] * 100:.1f}% | {est} |")
        sections.append("\n".join(sec))
        ad = next(r for r in maps if r[0].startswith("adaptive (default"))
        un = next(r for r in maps if "default sampler" in r[0]
                  and r[0].startswith(f"uniform {p.lattice_spacing:g} m"))
        adaptive_summary.append((name, un, ad))
    png = os.path.join(a.out, "report.png")
    plot(png, panels)
    frames = [] if a.no_frames else frame_costs(a.quick)
    md = ["# Speed against error", "",
          f"Written by `bench/report.py{' --quick' if a.quick else ''}` on {os.cpu_count()} CPUs "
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
          "| scene | default sampler speed-up at 0.5% RMS (target >= 10x) | uniform map: time, "
          "RMS, max | adaptive map: time, RMS, max (target <= uniform time, <= 1%, <= 5%) |",
          "|---|---:|---|---|"]
    for (name, tu, xu, ts, xs), (_, un, ad) in zip(speedups, adaptive_summary):
        md.append(f"| {name} | {tu / ts:.3g}x{' (extrap.)' if xu or xs else ''} | "
                  f"{un[1]:.2f} s, {un[4] * 100:.2f}%, {un[6] * 100:.1f}% | "
                  f"{ad[1]:.2f} s, {ad[4] * 100:.2f}%, {ad[6] * 100:.1f}% |")
    md += ["", "## Scenes", ""] + [s + "\n" for s in sections]
    md += ["## Per-frame costs of haze and streaks", ""] + (frames or ["(skipped: --no-frames)"])
    with open(os.path.join(a.out, "report.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    print(f"wrote {os.path.join(a.out, 'report.md')} and {png}")


if __name__ == "__main__":
    main(sys.argv[1:])

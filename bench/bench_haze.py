"""Haze benchmark (issue 3): the compositor's share of a frame's render time at 1920x1080,
Cycles CPU, on the ~20k-triangle demo street under the overcast sky world.

    .venv/bin/python -m bench.bench_haze [--samples 2] [--repeats 2] [--res 1920 1080]

Renders the same frame without the haze (no compositor tree) and with it (the haze group and
the Depth pass it needs), alternating, and prints the best wall time of each. Their difference
is at the mercy of other load on a shared machine, so the compositor's own time is also read
from Blender's render_stats messages: from 'Compositing' to the end, less the file saving it
reports, and the share of the hazed frame's time it makes (target <= 5%). Also prints the haze
build and settings-update times. Nothing is asserted: targets are read off the output.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_bench_"))

import bpy  # noqa: E402

import rain_addon  # noqa: E402
from rain_addon import api  # noqa: E402
from rain_addon.demo.street import build_street_scene  # noqa: E402


_STATS: list = []


def _on_stats(msg) -> None:
    _STATS.append((time.perf_counter(), msg))


def _render(scene, path) -> dict:
    """Render one frame; returns its wall time and, from the render_stats messages, the time
    after the last sample ('Finished') and the time from 'Compositing' to the end, both less the
    file saving Blender reports."""
    scene.render.filepath = path
    _STATS.clear()
    t0 = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    total = time.perf_counter() - t0
    t_fin = next((t for t, m in _STATS if m.endswith("| Finished")), None)
    t_s0 = next((t for t, m in _STATS if "| Sample 0/" in m), None)
    t_comp = next((t for t, m in _STATS if m == "Compositing"), None)
    t_end, saving = _STATS[-1][0], 0.0
    m = re.search(r"Saving: (\d+):(\d+\.\d+)", _STATS[-1][1])
    if m:
        saving = 60 * float(m.group(1)) + float(m.group(2))
    return {"total": total, "before_samples": (t_s0 - t0) if t_s0 else float("nan"),
            "after_samples": (t_end - t_fin - saving) if t_fin else float("nan"),
            "compositing": (t_end - t_comp - saving) if t_comp else 0.0}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--res", type=int, nargs=2, default=(1920, 1080))
    a = ap.parse_args(argv)
    rain_addon.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    build_street_scene(scene)
    scene.frame_set(1)
    api.setup_sky_world(scene)
    r = scene.render
    r.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = a.samples
    scene.cycles.use_denoising = False
    scene.cycles.use_adaptive_sampling = False
    r.resolution_x, r.resolution_y = a.res
    r.resolution_percentage = 100
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    out = tempfile.mkdtemp(prefix="rain_bench_haze_")
    t0 = time.perf_counter()
    api.build_haze(scene)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    scene.rain.rain_rate = scene.rain.rain_rate  # one settings update through the hooks
    t_update = time.perf_counter() - t0
    print(f"haze build {t_build * 1000:.1f} ms (frames {scene.frame_start}-{scene.frame_end}, "
          f"camera track keyed), one settings update {t_update * 1000:.1f} ms", flush=True)
    api.remove_haze(scene)
    bpy.app.handlers.render_stats.append(_on_stats)
    runs = {"plain": [], "haze": []}
    for i in range(a.repeats):
        runs["plain"].append(_render(scene, os.path.join(out, f"plain_{i}.exr")))
        api.build_haze(scene)
        runs["haze"].append(_render(scene, os.path.join(out, f"haze_{i}.exr")))
        api.remove_haze(scene)
        p, h = runs["plain"][-1], runs["haze"][-1]
        print(f"  round {i + 1}: plain {p['total']:.2f} s (before samples "
              f"{p['before_samples']:.2f} s, after {p['after_samples']:.3f} s), haze "
              f"{h['total']:.2f} s (before samples {h['before_samples']:.2f} s, after "
              f"{h['after_samples']:.3f} s, compositing {h['compositing']:.3f} s)", flush=True)
    tp = min(r["total"] for r in runs["plain"])
    th = min(r["total"] for r in runs["haze"])
    comp = min(r["compositing"] for r in runs["haze"])
    extra = min(r["after_samples"] for r in runs["haze"]) - \
        min(r["after_samples"] for r in runs["plain"])
    print(f"{a.res[0]}x{a.res[1]} Cycles CPU {a.samples} spp, {os.cpu_count()} CPUs, best of "
          f"{a.repeats}: frame without haze {tp:.2f} s, with haze {th:.2f} s (difference "
          f"{th - tp:+.2f} s, noisy on a shared machine)")
    print(f"compositor (haze) time {comp:.3f} s = {comp / th * 100:.2f}% of the hazed frame; "
          f"extra time after the last sample vs no haze {extra:.3f} s = "
          f"{max(extra, 0.0) / th * 100:.2f}% (target <= 5%)")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)

"""The lights' part of one frame of bench_lights' night street, captured and timed alone.

    .venv/bin/python -m bench.lights_frame_profile [--repeats 15] [--top 25]

Builds the night street (bench_lights.night_street: 1920x1080, 100 mm/h, 10 lights), sets the
streaks up, captures the arguments of physics/drop_lighting.drop_light on frame 12, then times
drop_light on them alone (the thread's CPU time, median of --repeats: other processes' load
does not enter it) with the visibility look-ups (physics/light_shadow.py) it makes, and prints
a cProfile of 10 more calls, --top functions by their own time. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_bench_"))

import numpy as np  # noqa: E402

import rain_addon  # noqa: E402


def capture():
    """(drop_light, its arguments) on frame 12 of the night street, set up."""
    from bench.bench_lights import night_street
    from rain_addon import api
    from rain_addon.blender import streaks
    from rain_addon.physics import drop_lighting
    sc, _ = night_street()
    for ob in sc.objects:
        if ob.type == "CAMERA":
            ob.animation_data_clear()
    api.build_streaks(sc)
    got = {}
    real = drop_lighting.drop_light

    def spy(lights, P, cam, E_sky, threshold, visibility=None):
        got["args"] = (lights, np.array(P), np.array(cam), np.array(E_sky), threshold,
                       visibility)
        return real(lights, P, cam, E_sky, threshold, visibility)
    drop_lighting.drop_light = spy
    try:
        sc.frame_set(12)
        streaks.update(sc, force=True)
    finally:
        drop_lighting.drop_light = real
    return real, got["args"]


def main(argv=None) -> None:
    import cProfile
    import pstats
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args(argv)
    rain_addon.register()
    fn, a = capture()
    for _ in range(3):
        fn(*a)
    ts = []
    for _ in range(args.repeats):
        t = time.thread_time()
        fn(*a)
        ts.append(time.thread_time() - t)
    print(f"drop_light on {len(a[1]):,} drops x {len(a[0])} lights: {1e3 * np.median(ts):.2f} ms "
          f"of thread CPU (median of {args.repeats})")
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(10):
        fn(*a)
    pr.disable()
    pstats.Stats(pr).sort_stats("tottime").print_stats(args.top)


if __name__ == "__main__":
    main()

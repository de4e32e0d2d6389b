"""The Fig. 5 demo's renders: a still with its wall and CPU time, a case without its streak
layer, and the animation of (c) timed per frame."""

from __future__ import annotations

import os
import time
from typing import TYPE_CHECKING

import numpy as np

from .measure import _drop_stats, load_png

if TYPE_CHECKING:
    from .fig5 import Quality


def _render(scene, path: str) -> tuple[float, float]:
    """Render a still to ``path``; (wall seconds, CPU seconds of this process). The CPU time
    counts every render thread and is steadier than the wall time on a shared machine."""
    import bpy
    scene.render.filepath = path
    t, c = time.perf_counter(), time.process_time()
    bpy.ops.render.render(write_still=True)
    return time.perf_counter() - t, time.process_time() - c


def _render_without_streaks(scene, path: str) -> np.ndarray:
    """The current case rendered with the streak layer emptied (use_streaks off), the
    reference for what the streaks change; the file is removed, the pixels returned."""
    from ..blender import streaks as streaks_mod
    scene.rain.use_streaks = False
    try:
        streaks_mod.update(scene)
        _render(scene, path)
        img = load_png(path)
        os.remove(path)
    finally:
        scene.rain.use_streaks = True
        streaks_mod.update(scene)
    return img


class _FrameTimer:
    """render_pre/render_post wall times per frame of an animation render."""

    def __init__(self):
        import bpy
        self.times, self._t = {}, None
        self._h = bpy.app.handlers
        self._h.render_pre.append(self._pre)
        self._h.render_post.append(self._post)

    def _pre(self, scene, *_):
        self._t = (scene.frame_current, time.perf_counter())

    def _post(self, scene, *_):
        if self._t is not None:
            self.times[self._t[0]] = time.perf_counter() - self._t[1]

    def close(self):
        for lst, fn in ((self._h.render_pre, self._pre), (self._h.render_post, self._post)):
            if fn in lst:
                lst.remove(fn)


def _animation(scene, out_dir: str, q: Quality) -> dict:
    import bpy
    f0 = scene.frame_start
    f1 = f0 + q.anim_frames - 1
    keep = (scene.frame_start, scene.frame_end, scene.render.filepath)
    drops = [_drop_stats(scene, f) for f in range(f0, f1 + 1)]
    scene.frame_start, scene.frame_end = f0, f1
    scene.render.filepath = os.path.join(out_dir, "animation_c", "c_####")
    timer = _FrameTimer()
    t = time.perf_counter()
    try:
        bpy.ops.render.render(animation=True)
    finally:
        timer.close()
        scene.frame_start, scene.frame_end, scene.render.filepath = keep
    total = time.perf_counter() - t
    return {"frames": [f0, f1], "total_s": total,
            "frame_s": {str(k): v for k, v in sorted(timer.times.items())},
            "drops": drops}

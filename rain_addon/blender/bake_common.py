"""What the uniform and the adaptive bake share: the region, the inside test, the time
estimate and the bake's info record."""

from __future__ import annotations

import dataclasses
import datetime
import math
import os
import threading
import time

import numpy as np

from ..physics.adaptive_lattice import SIZE_ADVICE, choice_label, setting_label  # noqa: F401
from ..physics.camera import FrustumUnion, frustum_union
from ..physics.directions import overcast_directions
from ..physics.errors import RainError
from ..physics.params import MAP_FIELDS, RainParams
from . import camera as cam_mod
from . import units
from .geometry import Occluder

#: Random points at which each bake checks its interpolation against direct ray casts.
CHECK_POINTS = 1024


def bake_region(scene, p: RainParams, bounds=None):
    """(lo, hi, region) of a bake, in metres: the custom ``bounds`` (two 3-vectors in scene
    units; region None, the whole box is baked), or the box of the camera's near region and the
    region itself (a FrustumUnion: only the cells that meet it are baked)."""
    if bounds is not None:
        return units.to_m(scene, bounds[0]), units.to_m(scene, bounds[1]), None
    region = near_region(scene, p)
    lo, hi = region.bounds
    return lo, hi, region


def near_box(cam, p: RainParams, pad: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Box over one camera's near region: from its clip start (or half the far end) to where the
    largest drop covers one pixel (at most clip_end), padded by ``pad`` (m)."""
    c = cam.corners(min(cam.clip_start, near_depth(cam, p) * 0.5), near_depth(cam, p))
    return c.min(axis=0) - pad, c.max(axis=0) + pad


def near_depth(cam, p: RainParams) -> float:
    """Depth (m) of a camera's near region: where the largest drop covers one pixel, at most
    clip_end."""
    return float(min(cam.clip_end, cam.visible_distance(p.drop_max_diameter / 1000.0)))


def near_region(scene, p: RainParams) -> FrustumUnion:
    """The camera's near region over the frame range: per frame read, the pyramid from the
    camera to its near_depth, padded by Scene.rain.map_padding (scene units), and, when frames
    were skipped (camera_models_over_frames reads at most MAX_FRAME_SAMPLES), by half the most a
    corner of it moves between two frames read."""
    models = cam_mod.camera_models_over_frames(scene)
    far = [near_depth(m, p) for m in models]
    pad = units.to_m(scene, float(scene.rain.map_padding))
    if 1 < len(models) < scene.frame_end - scene.frame_start + 1:
        c = np.stack([m.corners(0.0, f) for m, f in zip(models, far)])
        pad += 0.5 * float(np.linalg.norm(np.diff(c, axis=0), axis=2).max())
    return frustum_union(models, far, pad)


def near_region_bounds(scene, p: RainParams) -> tuple[np.ndarray, np.ndarray]:
    """Box over the camera's near region across the frame range (see near_region)."""
    return near_region(scene, p).bounds


#: Horizontal directions that confirm a point is inside closed geometry (horizontal: a floor
#: coplanar with the ground would make downward rays ambiguous).
_SIDE = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0],
                  [0.6, 0.8, 0.0], [-0.6, -0.8, 0.0]])
_DOWN = np.array([[0.0, 0.0, -1.0]])


def confirm_inside(occ: Occluder, P: np.ndarray, candidates: np.ndarray,
                   ground_level: float | None = None) -> np.ndarray:
    """Of the points whose sky rays call them inside (all blocked, most from behind), those
    that are buried: their horizontal rays are blocked, most from behind, too (inside a closed
    box), or, below ground_level, nothing faces them from below (under a single-sided ground
    plane, whose back face is all they see above). A point under a lone single-sided roof
    (normal up) also sees only back faces above, but has open sides: not inside."""
    out = np.asarray(candidates, bool).copy()
    idx = np.nonzero(out)[0]
    if len(idx) and occ.bvh is not None:
        Pi = np.asarray(P, np.float64)[idx]
        b, bk = occ.visibility(Pi, _SIDE)
        boxed = b.all(axis=1) & (bk.sum(axis=1) > 0.5 * len(_SIDE))
        underground = np.zeros(len(idx), bool)
        if ground_level is not None:
            low = Pi[:, 2] < ground_level
            if low.any():
                bd, bkd = occ.visibility(Pi[low], _DOWN)
                underground[low] = ~(bd & ~bkd)[:, 0]
        out[idx] = boxed | underground
    return out


#: Rays per second and core assumed until a bake has timed its own casts (bench/bench_map.py
#: measures it).
RAYS_PER_SECOND_PER_CORE = 5e5
#: Casting is cut into steps of about this long (at the speed measured so far); the bakes yield
#: progress once YIELD_SECONDS have passed, after the step that ends them, so Blender redraws
#: and Esc cancels within a fraction of a second.
STEP_SECONDS = 0.2
YIELD_SECONDS = 0.1
#: A step casts at most this many point-direction pairs: its flags and weights take about 30
#: bytes a pair (~30 MB), whatever the region or the direction count.
STEP_PAIRS = 1 << 20
#: The time estimate casts at most this many sample points along this many directions.
ESTIMATE_POINTS = 256
ESTIMATE_DIRECTIONS = 64
#: What to change when a bake is refused as too long (the panel's own names; SIZE_ADVICE: too
#: large).
TIME_ADVICE = (f"raise {setting_label('lattice_spacing')}, lower "
               f"{setting_label('direction_count')}, bake a smaller region "
               f"({setting_label('map_bounds_mode')}: "
               f"{choice_label('map_bounds_mode', 'CUSTOM')}, or a shorter frame range) or "
               f"raise {setting_label('max_bake_minutes')}")


def cores() -> int:
    return os.cpu_count() or 1


def rays_per_second() -> float:
    """The casting speed assumed on all cores before a bake has measured its own."""
    return RAYS_PER_SECOND_PER_CORE * cores()


def minutes(seconds: float) -> str:
    """A duration for messages: seconds under 90 s, else minutes rounded up."""
    return f"{seconds:.0f} s" if seconds < 90 else f"{math.ceil(seconds / 60):.0f} min"


def refuse_if_too_long(rays: float, max_minutes: float, rate: float | None = None,
                       spent: float = 0.0) -> float:
    """Seconds a bake would take that has run ``spent`` seconds and casts ``rays`` more at
    ``rate`` rays/s (default: the assumed speed); RainError if over ``max_minutes``."""
    seconds = spent + rays / (rate or rays_per_second())
    if seconds > max_minutes * 60.0:
        raise RainError(f"the bake would cast about {rays:,.0f} rays, roughly {minutes(seconds)} "
                        f"on this machine, more than {setting_label('max_bake_minutes')} = "
                        f"{max_minutes:g}: {TIME_ADVICE}")
    return seconds


def sample_casts(occ: Occluder, P: np.ndarray, M: int, seed: int, above: float = np.inf
                 ) -> tuple[float, float]:
    """The share of point-direction pairs a bake of points P with M directions casts (the rest
    cannot reach the geometry's box, or start at or above ``above``, where the adaptive bake
    knows the answer), and the casting speed (rays/s) measured doing so: a fixed sample of
    ESTIMATE_POINTS of the points along ESTIMATE_DIRECTIONS directions of the same
    distribution, whatever len(P) and M. The speed is the assumed one when too few rays were
    cast to time (a first guess: each bake times its pilot before it commits)."""
    if occ.bvh is None or len(P) == 0:
        return 0.0, rays_per_second()
    S = np.asarray(P, np.float64)[np.unique(np.linspace(0, len(P) - 1, ESTIMATE_POINTS)
                                            .astype(np.int64))]
    D = overcast_directions(int(min(M, ESTIMATE_DIRECTIONS)), seed + 3)
    n0, t = occ.rays_cast, time.perf_counter()
    occ.visibility(S[S[:, 2] < above], D, workers=1 if occ._pool is None else None)
    cast, dt = occ.rays_cast - n0, time.perf_counter() - t
    # Cast in-process (no pool yet): the speed on all cores is taken as cores() times it.
    n = cores() if occ._pool is None else 1
    return cast / (len(S) * len(D)), (n * cast / dt if cast >= 2000 else rays_per_second())


def sample_cells(rng, n: int, lo, hi, size, dims, cells=None) -> np.ndarray:
    """(n, 3) random points, uniform over the box [lo, hi] or, given ``cells`` (flat indices,
    x slowest, of a grid from lo with cells of ``size`` (3,) and ``dims`` (3,) per axis), over
    those cells."""
    lo = np.asarray(lo, np.float64)
    if cells is None or len(cells) == 0:
        return lo + rng.random((n, 3)) * (np.asarray(hi, np.float64) - lo)
    dims = np.asarray(dims, np.int64)
    c = np.asarray(cells)[rng.integers(0, len(cells), n)]
    ijk = np.stack([c // (dims[1] * dims[2]), c // dims[2] % dims[1], c % dims[2]], axis=1)
    return lo + (ijk + rng.random((n, 3))) * np.asarray(size, np.float64)


_THREADS: list = []


def threaded(fn, frac: float, msg: str):
    """Generator: run fn() (numpy work, no bpy) in a daemon thread, yielding (frac, msg) every
    YIELD_SECONDS while it runs, so a long array step (an adaptive map's finalize) does not
    freeze the panel's Bake; returns fn's result or raises its exception. Closed meanwhile,
    the thread is left to finish alone (finish_threads waits for it before the next bake)."""
    box: dict = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as e:  # noqa: BLE001 - re-raised in the generator
            box["error"] = e
    th = threading.Thread(target=run, daemon=True)
    _THREADS.append(th)
    th.start()
    while True:
        th.join(YIELD_SECONDS)
        if not th.is_alive():
            break
        yield frac, msg
    _THREADS.remove(th)
    if "error" in box:
        raise box["error"]
    return box["value"]


def finish_threads() -> None:
    """Wait for the array work of a closed bake still running (a bake forks its workers: not
    while another thread may hold a lock)."""
    for th in list(_THREADS):
        th.join()
        if th in _THREADS:
            _THREADS.remove(th)


class Pace:
    """Cuts casting into steps of about STEP_SECONDS at the speed measured so far (and at
    most STEP_PAIRS point-direction pairs); ``rate`` (rays/s) is the speed to start from."""

    def __init__(self, rate: float | None = None):
        self.rate = float(rate or rays_per_second())
        self._last = time.perf_counter()

    def due(self) -> bool:
        """Whether it is time to yield progress (YIELD_SECONDS since the last time it was)."""
        now = time.perf_counter()
        if now - self._last < YIELD_SECONDS:
            return False
        self._last = now
        return True

    def points(self, m: int) -> int:
        """Points a step of m directions each may hold (sized as if every pair were cast)."""
        m = max(int(m), 1)
        return int(max(1, min(STEP_PAIRS // m, self.rate * STEP_SECONDS / m)))

    def spans(self, n: int, m: int):
        """(start, end) of the steps over n points of m directions."""
        s = 0
        while s < n:
            e = min(n, s + self.points(m))
            yield s, e
            s = e

    def record(self, rays: int, seconds: float) -> None:
        """Time a step: ``rays`` cast in ``seconds`` (too few to time: ignored)."""
        if rays >= 10_000 and seconds > 1e-4:
            self.rate = float(np.clip(rays / seconds, 1e4, 1e10))


def bake_info(t0: float, p: RainParams, directions: int, rays: int, triangles: int,
              geometry_digest: str, lo, hi) -> dict:
    """The info record both bakes store with their map (the panel and map_status read it)."""
    return {
        "baked_at": datetime.datetime.now().isoformat(timespec="seconds"),
        "bake_seconds": time.perf_counter() - t0,
        "directions": int(directions),
        "rays_cast": int(rays),
        "triangles": int(triangles),
        "settings_digest": dataclasses.replace(p, direction_count=int(directions)).digest(
            MAP_FIELDS),
        "geometry_digest": geometry_digest,
        "bounds_min": [float(v) for v in lo],
        "bounds_max": [float(v) for v in hi],
    }

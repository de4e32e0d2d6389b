"""A long camera move (issue 13 item 3): the map covers the frames' near regions, not their
box; casting goes in bounded, paced steps; the time estimate is honest and cheap; refusals name
the panel's settings."""

import dataclasses
import math
import time
import tracemalloc

import bpy
import numpy as np
import pytest

from . import scenes


def flight(scene, turn_deg=0.0, length=12.0, frames=10, res=(640, 360)):
    """A street (ground, box buildings at 4 m < |x| < 8 m) and a camera at eye height flying
    ``length`` m along it (+y) over ``frames`` frames; everything turned ``turn_deg`` about z.
    The near region reaches 3.7 m ahead at 640 px (a 6 mm drop covers a pixel there)."""
    obs = [scenes.plane(scene, "Ground", (-60, -60), (60, 60), 0.0)]
    for i, y in enumerate(np.arange(-10.0, 30.0, 5.0)):
        for sx in (-1, 1):
            obs.append(scenes.box(scene, f"B{i}{sx}", (4 * sx if sx > 0 else -8, y, 0),
                                  (8 if sx > 0 else -4, y + 4, 6 + (i % 3) * 2)))
    cam = scenes.camera(scene, location=(0, 0, 1.6), rotation=(math.radians(94), 0, 0))
    for f, y in ((1, 0.0), (frames, length)):
        cam.location = (0, y, 1.6)
        cam.keyframe_insert("location", frame=f)
    scene.frame_start, scene.frame_end = 1, frames
    scene.render.resolution_x, scene.render.resolution_y = res
    scene.render.resolution_percentage = 100
    if turn_deg:
        turn = bpy.data.objects.new("Turn", None)
        scene.collection.objects.link(turn)
        turn.rotation_euler = (0, 0, math.radians(turn_deg))
        for ob in obs + [cam]:
            ob.parent = turn
    scene.frame_set(1)
    bpy.context.view_layer.update()
    scene.rain.lattice_spacing = 1.0
    scene.rain.direction_count = 64
    return cam


def _bake(scene, mode="ADAPTIVE", progress=None):
    from rain_addon import api
    scene.rain.map_mode = mode
    return api.bake_ambient_map(scene, progress=progress or (lambda f, m: None))


def _record_casts(monkeypatch):
    """Record every (points, directions) batch the bakes hand to Occluder.visibility."""
    from rain_addon.blender import geometry
    calls = []
    real = geometry.Occluder.visibility

    def visibility(self, points, dirs, *a, **k):
        calls.append((np.array(points, np.float64).reshape(-1, 3), len(np.reshape(dirs, (-1, 3)))))
        return real(self, points, dirs, *a, **k)
    monkeypatch.setattr(geometry.Occluder, "visibility", visibility)
    return calls


def test_map_covers_the_frames_near_regions_not_their_box(scene, monkeypatch):
    """A point of the shot's box that no frame's padded pyramid reaches is not baked: it lies
    in a hole of the adaptive map (its value there is the open sky's, no vertex near it), and
    the uniform bake casts no lattice point there; points in the near regions are covered."""
    from rain_addon import api
    from rain_addon.blender import bake_adaptive, bake_common
    # The region is baked by whole root cells: with the default 2h roots the cell around the
    # last corner also meets the last pyramid, so this case is posed on roots of h.
    monkeypatch.setattr(bake_adaptive, "ROOT_FACTOR", 1.0)
    flight(scene, turn_deg=45.0)
    p = api.params_from_scene(scene)
    region = bake_common.near_region(scene, p)
    lo, hi = region.bounds
    # The flight runs from (0, 0) toward (-x, +y): the box's other two corners, and the one
    # past its end, lie metres from every frame's pyramid.
    corner = np.array([[lo[0] + 0.5, lo[1] + 0.5, 1.0], [hi[0] - 0.5, hi[1] - 0.5, 1.0],
                       [lo[0] + 0.3, hi[1] - 0.3, 1.0]])
    assert not region.contains(corner).any()
    amap = _bake(scene)
    assert not amap.covers(corner).any()
    assert amap.covers(np.array(list(_camera_points(scene)))).all()
    V = amap.points()
    assert np.linalg.norm(V[:, None, :] - corner[None, :2], axis=2).min() > 2.0
    from rain_addon.physics.sky import open_sky_illuminance
    np.testing.assert_allclose(amap.sample(corner, exact=False),
                               open_sky_illuminance(corner[:, 2], p), rtol=1e-3)
    # The uniform bake casts no lattice point near them either.
    calls = _record_casts(monkeypatch)
    umap = _bake(scene, "UNIFORM")
    cast = np.concatenate([c[0] for c in calls])
    assert np.linalg.norm(cast[:, None, :] - corner[None, :2], axis=2).min() > 2.0
    assert umap.info["baked_points"] < 0.7 * umap.info["points"]


def _camera_points(scene):
    """The camera's position and a point 2 m ahead of it at every frame (in the region)."""
    from rain_addon.blender import camera as cam_mod
    for m in cam_mod.camera_models_over_frames(scene):
        yield m.position
        yield m.position - 2.0 * np.asarray(m.matrix)[:3, 2]


def test_a_diagonal_flight_costs_what_the_axis_aligned_one_does(scene):
    """The same shot turned 45 degrees: its box is several times larger, the bake is not (root
    cells and rays within 15%: the lattice cuts the turned pyramids differently; points within
    30%: walls diagonal to the lattice cut more cells, which refine, and their extra points
    are mostly inside geometry, cast with a sixteenth of the directions)."""
    from rain_addon.blender import bake_common
    from rain_addon import api
    out = []
    for turn in (0.0, 45.0):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        sc = bpy.context.scene
        flight(sc, turn_deg=turn, length=30.0, frames=20, res=(960, 540))
        sc.rain.lattice_spacing = 0.5
        lo, hi = bake_common.near_region_bounds(sc, api.params_from_scene(sc))
        i = _bake(sc).info
        out.append((np.prod(hi - lo), i["root_cells"], i["points"], i["rays_cast"]))
    (box0, *a), (box1, *b) = out
    print(out)
    assert box1 > 2.5 * box0
    for x, y, rel in zip(a, b, (0.15, 0.3, 0.15)):
        assert y == pytest.approx(x, rel=rel)


@pytest.mark.parametrize("mode", ["ADAPTIVE", "UNIFORM"])
def test_estimate_progress_and_chunks_of_a_bake_of_a_few_seconds(scene, monkeypatch, mode):
    """A bake of a few seconds: its own time estimate is within 2x of its time; it reports
    progress at least every second (the gaps between its yields, measured; before, a level was
    one call); and no batch handed to the occluder holds more than STEP_PAIRS point-direction
    pairs (what bounds the flags and weights a step allocates)."""
    from rain_addon.blender import bake_common
    flight(scene, length=30.0, frames=20, res=(960, 540))
    scene.rain.direction_count = 64 if mode == "ADAPTIVE" else 128
    calls = _record_casts(monkeypatch)
    # Long enough for the estimate and the gaps to mean something (> 1.5 s) on a machine of
    # any speed: a finer lattice (about 2.9x the points each time) until it is.
    for spacing in np.array([0.5, 0.35, 0.25, 0.18]) * (1.0 if mode == "ADAPTIVE" else 0.7):
        scene.rain.lattice_spacing = float(spacing)
        calls.clear()
        times = [time.perf_counter()]
        amap = _bake(scene, mode, progress=lambda f, m: times.append(time.perf_counter()))
        i = amap.info
        if i["bake_seconds"] > 1.5:
            break
    assert i["bake_seconds"] > 1.5
    assert 0.5 < i["bake_seconds"] / i["estimated_seconds"] < 2.0
    assert np.diff(times).max() < 1.0
    assert max(len(P) * m for P, m in calls) <= bake_common.STEP_PAIRS
    # (How large a step is depends on the machine's speed: the pace sizes it, see
    # test_a_step_is_what_the_measured_speed_casts_in_step_seconds.)


def test_a_step_is_what_the_measured_speed_casts_in_step_seconds():
    """The pace: a step holds the points whose pairs take STEP_SECONDS at the rate measured so
    far (the last timed step's), never more than STEP_PAIRS pairs, at least one point; steps
    tile the points."""
    from rain_addon.blender.bake_common import STEP_PAIRS, STEP_SECONDS, Pace
    pace = Pace(rate=1e6)
    assert pace.points(100) == int(1e6 * STEP_SECONDS / 100)
    pace.record(rays=400_000, seconds=0.1)                 # a faster machine: 4e6 rays/s
    assert pace.points(100) == int(4e6 * STEP_SECONDS / 100)
    pace.record(rays=5_000, seconds=1.0)                   # too few rays to time: kept
    assert pace.rate == 4e6
    assert Pace(rate=1e9).points(100) == STEP_PAIRS // 100  # the bound
    assert Pace(rate=1e4).points(10 ** 5) == 1
    spans = list(Pace(rate=1e6).spans(12_345, 100))
    assert spans[0] == (0, 2000) and spans[-1][1] == 12_345
    assert all(a[1] == b[0] for a, b in zip(spans, spans[1:]))


def test_closing_the_bake_stops_it_at_once_and_keeps_the_previous_map(scene):
    """What Esc does in the modal operator: close the generator mid-level; it returns within a
    second (the fork pool is terminated), and the stored map is the previous one."""
    from rain_addon import api
    flight(scene, length=30.0, frames=20, res=(960, 540))
    scene.rain.lattice_spacing = 2.0
    first = _bake(scene)
    scene.rain.lattice_spacing = 0.5
    it = api.bake_iter(scene)
    while next(it)[0] < 0.3:  # into the levels
        pass
    t = time.perf_counter()
    it.close()
    assert time.perf_counter() - t < 1.0
    assert api.ambient_map(scene).info["baked_at"] == first.info["baked_at"]
    assert len(api.ambient_map(scene).vkeys) == len(first.vkeys)


def _panel_labels():
    from rain_addon.physics import settings_table
    labels = {s.label for s in settings_table.TABLE if s.panel}
    return labels | {c.label for s in settings_table.TABLE if s.panel for c in s.choices or ()}


@pytest.mark.parametrize("mode", ["ADAPTIVE", "UNIFORM"])
def test_refusals_name_settings_of_the_panel(scene, mode):
    """Too long and too large bakes are refused naming what to change, in the panel's words
    (labels of settings the panel draws), not internal ones (root cell, bounds)."""
    from rain_addon import api
    from rain_addon.physics.errors import RainError
    flight(scene, length=30.0, frames=20, res=(960, 540))
    scene.rain.map_mode = mode
    labels = _panel_labels()
    scene.rain.max_bake_minutes = 0.0001
    with pytest.raises(RainError) as long_:
        api.bake_ambient_map(scene)
    scene.rain.max_bake_minutes = 30.0
    scene.rain.max_lattice_points = 50
    with pytest.raises(RainError) as large:
        api.bake_ambient_map(scene)
    for err, names in ((long_, ("Max Bake Time (min)", "Lattice Spacing", "Directions",
                                "Map Region", "Custom Box")),
                       (large, ("Max Map Points", "Lattice Spacing", "Map Region",
                                "Custom Box"))):
        msg = str(err.value)
        for name in names:
            assert name in labels and name in msg, (name, msg)
        assert "root cell" not in msg and "bounds" not in msg
    assert api.ambient_map(scene) is None


def test_huge_direction_counts_are_refused_at_once_without_big_allocations(scene):
    """10 million directions (or the allowed 65,536 over a large box) would take hours: both
    bakes refuse in under a second, allocating under 32 MB on the way (tracemalloc: numpy's
    arrays included), before any direction set of that size is made."""
    from rain_addon import api
    from rain_addon.blender import bake, bake_adaptive
    from rain_addon.physics.errors import RainError
    flight(scene, length=30.0, frames=20, res=(960, 540))
    scene.rain.lattice_spacing = 0.5
    p = api.params_from_scene(scene)
    big = ((-30, -30, 0), (30, 30, 10))
    cases = [(bake_adaptive.bake_iter, None, {"directions": 10 ** 7}, p),
             (bake_adaptive.bake_iter, big, {}, dataclasses.replace(p, direction_count=65536)),
             (bake.bake_iter, big, {}, dataclasses.replace(p, direction_count=65536))]
    for fn, bounds, kw, q in cases:
        tracemalloc.start()
        t = time.perf_counter()
        with pytest.raises(RainError, match="more than Max Bake Time"):
            api.run_to_end(fn(scene, q, bounds, **kw))
        dt = time.perf_counter() - t
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert dt < 1.0 and peak < 32 * 2 ** 20, (fn.__module__, kw, dt, peak)

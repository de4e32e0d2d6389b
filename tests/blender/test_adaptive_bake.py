"""The adaptive bake on real geometry: accuracy against dense casts, its own error estimate,
no rays where the answer is known, storage and the API switch."""

import numpy as np
import pytest

from .city import build_city, reference, region_points, street_points

from . import scenes


#: Band for the bake's own error estimate over the RMS it estimates (measured against a dense
#: reference or a closed form). Measured over seeds 0-7 (the seed moves the bake's directions
#: and check points): box city at equal cost 0.89-1.34x, box city default 1.10-1.30x, street
#: canyon 1.03-1.31x, the uniform lattice in the canyon 0.97-1.18x, a long wall in rain
#: against its closed form 1.08-1.41x (tests/blender/test_references.py). Mostly above 1: the
#: adaptive estimate compares with a 768-direction reference whose own noise adds in, the
#: uniform one adds the subsets' spread, which overstates a lattice set's error; the spread
#: comes from the few hundred check points (errors near walls are heavy-tailed). 0.8-1.7 holds
#: every measured case, and an estimate off by x2 (>= 1.78x) or x0.55 (<= 0.78x) falls outside
#: on each of them.
ESTIMATE_BAND = (0.8, 1.7)


@pytest.fixture(autouse=True)
def _two_metre_lattice(scene):
    """These cases are posed on the issue's 2 m lattice (the default is finer, 0.5 m)."""
    scene.rain.lattice_spacing = 2.0


def _run(it):
    from rain_addon import api
    return api.run_to_end(it)


def _bake(scene, bounds, **kw):
    from rain_addon import api
    from rain_addon.blender import bake_adaptive
    p = api.params_from_scene(scene)
    return _run(bake_adaptive.bake_iter(scene, p, bounds=bounds, **kw)), p


def _measure(scene, amap, p, Q, directions=2048, of="E_soc"):
    """RMS and max error of the map at Q against dense casts, as fractions of E_soc (the unit
    of the bake's own estimate) or of E_open at the ground ('E', what the targets refer to)."""
    from rain_addon import api
    from rain_addon.physics.sky import open_sky_illuminance
    Eref, inside = reference(api.occluder(scene), Q, p, directions, with_inside=True)
    E = p.sky_illuminance if of == "E_soc" else open_sky_illuminance(p.ground_level, p)[0]
    e = (amap.sample(Q) - Eref)[~inside] / E
    return float(np.sqrt(np.mean(e ** 2))), float(np.abs(e).max())


def test_city_target_at_the_uniform_lattice_cost_and_the_estimate(scene):
    """Issue 6's target on its box city (3x3 blocks, 2 m lattice): at no more rays than the
    uniform 2 m lattice (root cells 2h, leaves h, the uniform budget), the map with exact
    answers in its hard leaves is
    within 1% of E RMS and 5% at worst at street points (E = E_open at the ground), where the
    uniform lattice errs by several times that; so is the default bake. The interpolant alone
    (exact=False) is what the hard leaves fix. The bake's own estimate is within ESTIMATE_BAND
    of the measured RMS. (Measured, 400 points, 2048-direction reference, fractions of E_open:
    uniform 3.7% / 34%; equal cost 0.41% / 1.4% with 66% of the points cast, interpolant alone
    2.8% / 32%; default 0.34% / 1.2% with 19% cast.)"""
    from rain_addon.blender import bake
    c = build_city(scene, seed=0, blocks=3)
    p = api_params(scene)
    umap = _run(bake.bake_iter(scene, p, bounds=c["bounds"]))
    Q = street_points(400, c["bounds"], c["boxes"], seed=8)
    urms, uworst = _measure(scene, umap, p, Q, of="E")
    for budget in ("uniform", "default"):
        # root cells 2h whose 27-point tests are the 2 m lattice's points, no level below
        kw = ({"root": 4.0, "min_cell": 2.0, "budget": "uniform", "screen": False}
              if budget == "uniform" else {})
        amap, p = _bake(scene, c["bounds"], **kw)
        rms, worst = _measure(scene, amap, p, Q, of="E")
        irms, iworst = _measure(scene, _interpolant(amap), p, Q, of="E")
        cast = float(amap.hard(Q).mean())
        print(f"city ({budget}): rms {rms:.4f} max {worst:.4f} ({cast:.0%} cast; interpolant "
              f"alone {irms:.4f} / {iworst:.4f}); estimate {amap.info['error_rms']:.4f} of E_soc;"
              f" rays {amap.info['rays_cast']:,} vs uniform {umap.info['rays_cast']:,} "
              f"({urms:.4f} / {uworst:.4f})")
        assert rms <= 0.01 and worst <= 0.05
        assert urms > 3 * rms and uworst > 5 * worst
        assert irms > 2 * rms  # the hard leaves are where the interpolant fails
        if budget == "uniform":
            assert amap.info["rays_cast"] <= umap.info["rays_cast"]
        else:  # issue 14's bound on the default (test_default_bake_costs_at_most_twice_...)
            assert amap.info["rays_cast"] <= 2 * umap.info["rays_cast"]
        est = amap.info["error_rms"] * p.sky_illuminance / _e_open(p)
        lo, hi = ESTIMATE_BAND
        assert lo * rms <= est <= hi * rms, (est, rms)


def _city_bakes(scene, blocks):
    """The box city at the 2 m lattice over a box above all its roofs (as issue 14's city box):
    its uniform lattice and its default adaptive bake."""
    from rain_addon.blender import bake
    c = build_city(scene, seed=0, blocks=blocks)
    c["bounds"] = (c["bounds"][0], np.r_[c["bounds"][1][:2], c["boxes"][:, 1, 2].max() + 1.0])
    p = api_params(scene)
    umap = _run(bake.bake_iter(scene, p, bounds=c["bounds"]))
    amap, p = _bake(scene, c["bounds"])
    return c, p, umap, amap


def test_default_bake_costs_at_most_twice_the_uniform_lattice(scene):
    """Issue 14: the default adaptive bake (root cells 2h tested at the uniform lattice's own
    points, cut cells refined to h/2 within the budget) casts at most 2x the rays of the
    uniform lattice of the same spacing over the same box. 2 is the issue's bound; what the
    default spends: its tests within BUDGET (1.4x), the pilot's surplus and its error check
    (512 points x 768 directions against the uniform lattice's 1024 x 384). The previous default
    (root h tested at h/2, finest h/4) cast about 8x here: the 27-point test of every root cell
    alone is the h/2 lattice (8x)."""
    c, p, umap, amap = _city_bakes(scene, blocks=2)
    ratio = amap.info["rays_cast"] / umap.info["rays_cast"]
    print(f"2x2-block city: default {amap.info['rays_cast']:,} rays, uniform "
          f"{umap.info['rays_cast']:,} ({ratio:.2f}x)")
    assert ratio <= 2.0


def test_default_bake_meets_the_error_targets_against_a_converged_reference(scene):
    """Issue 14: on the demo street at 640x360 (its camera's near region, the default 0.5 m
    lattice) the default bake is within 0.5% RMS and 2% at worst of E (E_open at the ground)
    at points where drops can be (random points of the near region not inside geometry), hard
    leaves counted with their exact answer (what a drop gets), against 8192 directions (the
    default sampler's own error there ~0.15% RMS, bench/report.md); the uniform lattice of the
    same spacing misses the worst by several times. Measured: 0.37% / 1.1% at 1280x720
    (bench.bench_map --targets)."""
    from rain_addon import api
    from rain_addon.demo.street import build_street_scene
    build_street_scene(scene)
    scene.rain.lattice_spacing = 0.5
    scene.render.resolution_x, scene.render.resolution_y = 640, 360
    amap = api.bake_ambient_map(scene)
    p = api_params(scene)
    from rain_addon.blender.bake_common import near_region
    Q = region_points(2400, amap.bounds, seed=6)
    Q = Q[near_region(scene, p).contains(Q)][:800]  # where the shot's drops fall
    rms, worst = _measure(scene, amap, p, Q, directions=8192, of="E")
    scene.rain.map_mode = "UNIFORM"
    umap = api.bake_ambient_map(scene)
    urms, uworst = _measure(scene, umap, p, Q, directions=8192, of="E")
    print(f"street 640x360: default rms {rms:.4f} max {worst:.4f} ({amap.hard(Q).mean():.0%} "
          f"cast); uniform {urms:.4f} / {uworst:.4f}")
    assert rms <= 0.005 and worst <= 0.02
    assert uworst > 2 * 0.02


class _interpolant:
    """A map's interpolant alone (its exact answers off)."""

    def __init__(self, amap):
        self.amap = amap

    def sample(self, P):
        return self.amap.sample(P, exact=False)


def _e_open(p):
    from rain_addon.physics.sky import open_sky_illuminance
    return float(open_sky_illuminance(p.ground_level, p)[0])


def api_params(scene):
    from rain_addon import api
    return api.params_from_scene(scene)


def test_refines_near_edges_and_stays_coarse_in_the_open(scene):
    """The pure map (Exact Near Walls off): cut cells refine to the finest level."""
    scene.rain.map_exact = False
    scenes.box(scene, "Block", (-3, -3, 0), (3, 3, 6))
    bounds = ((-12, -12, 0.0), (12, 12, 8.0))
    amap, p = _bake(scene, bounds, budget=None, tolerance=0.01, root=4.0, min_cell=0.25)
    size = amap.leaf_sizes()[:, 0]
    edge = amap.locate(np.array([[3.05, 0.0, 5.95], [0.0, -3.05, 5.95]]))[0]
    open_ = amap.locate(np.array([[-11.0, 11.0, 7.5], [11.0, -11.0, 7.5]]))[0]
    assert size[edge].max() <= size.min() * 2
    assert size[open_].min() >= 4 * size[edge].max()
    Q = region_points(600, bounds, seed=4)
    Q = Q[~np.all((Q > (-3, -3, 0)) & (Q < (3, 3, 6)), axis=1)]
    rms, worst = _measure(scene, amap, p, Q)
    # measured 0.26% / 5.1% of E_soc (unlimited budget, 1% tolerance, 0.25 m finest cells)
    assert rms < 0.005 and worst < 0.08, (rms, worst)


def test_canyon_error_estimate_matches_measurement(scene):
    from rain_addon.demo.street import build_canyon
    d = build_canyon(scene, detail=0.5)
    lo, hi = (np.asarray(b, float) for b in d["bounds"])
    bounds = (lo + (0.3, 0, 0), hi - (0.3, 0, 0))  # the street between the facades
    amap, p = _bake(scene, bounds)
    Q = region_points(500, bounds, seed=2)
    rms, worst = _measure(scene, amap, p, Q)
    print(f"canyon: rms {rms:.4f} max {worst:.4f} estimate {amap.info['error_rms']:.4f}")
    assert rms < 0.01
    lo, hi = ESTIMATE_BAND
    assert lo * rms <= amap.info["error_rms"] <= hi * rms, (amap.info["error_rms"], rms)


def test_no_rays_where_the_sky_is_known(scene):
    from rain_addon.physics.sky import open_sky_illuminance
    scenes.box(scene, "Block", (-2, -2, 0), (2, 2, 5))
    # A map entirely above the top of the geometry: every value analytic, no ray cast.
    amap, p = _bake(scene, ((-10, -10, 5.0), (10, 10, 15)))
    assert amap.info["rays_cast"] == 0
    assert len(amap.leaf_level) == int(np.prod(amap.dims))  # never split
    Q = region_points(200, ((-10, -10, 5.0), (10, 10, 15)))
    # exact at the vertices; between them the slight curvature of E_open(z) over 10 m
    np.testing.assert_allclose(amap.sample(Q), open_sky_illuminance(Q[:, 2], p), rtol=1e-5)
    # An empty scene: no ray at all, E_open everywhere.
    for ob in list(scene.objects):
        scene.collection.objects.unlink(ob)
    amap, p = _bake(scene, ((-10, -10, 0.0), (10, 10, 10)))
    assert amap.info["rays_cast"] == 0
    np.testing.assert_allclose(amap.sample(Q - (0, 0, 5)), open_sky_illuminance(Q[:, 2] - 5, p),
                               rtol=1e-5)


def test_inside_points_cost_a_sixteenth_of_the_rays(scene):
    from rain_addon import api
    from rain_addon.blender import bake_adaptive
    from rain_addon.physics.directions import overcast_directions
    scenes.box(scene, "Block", (-5, -5, 0), (5, 5, 10))
    p = api.params_from_scene(scene)
    occ = api.occluder(scene)
    dirs = overcast_directions(p.direction_count, p.seed)
    P = np.array([[0.0, 0.0, 5.0], [1.0, -2.0, 3.0], [0.0, -6.0, 1.0]])
    E, valid, _, _ = bake_adaptive.evaluate(occ, P, dirs, p)
    assert valid.tolist() == [False, False, True] and E[0] == 0.0 and E[1] == 0.0
    from rain_addon.physics.sky import open_sky_illuminance
    Eo = open_sky_illuminance(P[2:, 2], p)[0]
    assert 0.3 * Eo < E[2] < 0.7 * Eo  # beside the wall: about half the sky
    n0 = occ.rays_cast
    bake_adaptive.evaluate(occ, P[:2], dirs, p)
    from rain_addon.blender.bake_common import _SIDE  # and a few sideways rays confirm it
    assert occ.rays_cast - n0 == 2 * (p.direction_count // bake_adaptive.INSIDE_STRIDE + len(_SIDE))
    n0 = occ.rays_cast
    bake_adaptive.evaluate(occ, P[2:], dirs, p)
    assert occ.rays_cast - n0 > 4 * (p.direction_count // bake_adaptive.INSIDE_STRIDE)


def test_api_switch_store_reload_and_status(scene, tmp_path):
    import bpy
    from rain_addon import api
    from rain_addon.physics.adaptive_map import AdaptiveMap
    c = build_city(scene, seed=3, blocks=1)
    scenes.camera(scene, location=(0, -12, 1.6))
    scene.rain.map_mode = "ADAPTIVE"
    amap = api.bake_ambient_map(scene, bounds=c["bounds"])
    assert isinstance(amap, AdaptiveMap)
    for key in ("bake_seconds", "points", "rays_cast", "error_rms", "error_sampling_rms",
                "error_interp_rms", "settings_digest", "geometry_digest"):
        assert key in amap.info, key
    assert amap.info["kind"] == "adaptive"
    assert api.map_status(scene)["state"] == "fresh"
    Q = street_points(300, c["bounds"], c["boxes"])
    path = str(tmp_path / "adaptive.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    back = api.ambient_map(bpy.context.scene)
    assert isinstance(back, AdaptiveMap)
    np.testing.assert_allclose(back.sample(Q), amap.sample(Q), rtol=1e-5)
    assert api.map_status(bpy.context.scene)["state"] == "fresh"
    bpy.context.scene.rain.map_mode = "UNIFORM"  # a map of the other kind is stale
    assert "settings changed" in api.map_status(bpy.context.scene)["reasons"]


def test_cancelled_adaptive_bake_keeps_the_previous_map(scene):
    from rain_addon import api
    c = build_city(scene, seed=1, blocks=1)
    scene.rain.map_mode = "ADAPTIVE"
    first = api.bake_ambient_map(scene, bounds=c["bounds"])
    it = api.bake_iter(scene, bounds=c["bounds"], spacing=1.0)
    next(it)
    next(it)
    it.close()
    kept = api.ambient_map(scene)
    np.testing.assert_array_equal(kept.vkeys, first.vkeys)


def test_bad_tolerance_and_time_limit_refused(scene):
    from rain_addon import api
    from rain_addon.blender import bake_adaptive
    from rain_addon.physics.errors import RainError
    scenes.box(scene, "Block", (-2, -2, 0), (2, 2, 5))
    p = api.params_from_scene(scene)
    with pytest.raises(RainError, match="tolerance"):
        _run(bake_adaptive.bake_iter(scene, p, bounds=((-5, -5, 0), (5, 5, 5)),
                                     tolerance=float("nan")))
    scene.rain.max_bake_minutes = 0.0001
    p = api.params_from_scene(scene)
    with pytest.raises(RainError, match="on this machine, more than Max Bake Time"):
        _run(bake_adaptive.bake_iter(scene, p, bounds=((-50, -50, 0), (50, 50, 5))))


# --- Exact Near Walls: hard leaves answered by direct casts -----------------------------------

def test_hard_leaves_answer_with_the_direct_estimate_and_open_ones_interpolate(scene):
    from rain_addon import api
    scenes.box(scene, "Block", (-3, -3, 0), (3, 3, 6))
    bounds = ((-12, -12, 0.0), (12, 12, 8.0))
    amap = api.bake_ambient_map(scene, bounds=bounds)
    assert amap.info["exact"] and amap.info["hard_leaves"] > 0
    near = np.array([[3.05, 0.0, 5.9], [0.0, -3.02, 5.5], [3.3, 3.3, 2.0], [-3.1, 1.0, 0.4]])
    far = np.array([[-11.0, 11.0, 7.5], [11.0, -11.0, 6.5]])
    assert amap.hard(near).all() and not amap.hard(far).any()
    # near the block: exactly what direct casting with the bake's directions gives
    np.testing.assert_allclose(amap.sample(near), api.sky_illuminance(near, scene),
                               rtol=1e-12)
    np.testing.assert_array_equal(amap.sample(far), amap.sample(far, exact=False))
    # both refine cut cells within the same budget; the pure map also locates the surface on
    # its cut leaf edges (its ghost values), which the exact answers make unnecessary
    scene.rain.map_exact = False
    pure = api.bake_ambient_map(scene, bounds=bounds)
    assert not pure.info["exact"] and api.ambient_map(scene).exact is None
    assert amap.info["rays_cast"] < pure.info["rays_cast"]
    Q = region_points(400, bounds, seed=9)
    Q = Q[~np.all((Q > (-3, -3, 0)) & (Q < (3, 3, 6)), axis=1)]
    p = api.params_from_scene(scene)
    rms_x, worst_x = _measure(scene, amap, p, Q)
    rms_p, worst_p = _measure(scene, pure, p, Q)
    print(f"block: exact near walls rms {rms_x:.4f} max {worst_x:.4f} rays "
          f"{amap.info['rays_cast']:,}; pure map {rms_p:.4f} / {worst_p:.4f} rays "
          f"{pure.info['rays_cast']:,}")
    assert rms_x < rms_p and worst_x < worst_p


def test_stored_map_reads_back_with_its_exact_answers_and_baked_settings(scene, tmp_path):
    import bpy
    from rain_addon import api
    from rain_addon.blender import map_store
    c = build_city(scene, seed=3, blocks=1)
    # a 1 m lattice: in this 5 m box between buildings every 4 m root cell of the 2 m lattice is
    # cut, and the test needs points on both paths
    scene.rain.lattice_spacing = 1.0
    api.bake_ambient_map(scene, bounds=c["bounds"])
    Q = street_points(300, c["bounds"], c["boxes"], seed=4)
    m = api.ambient_map(scene)
    h = m.hard(Q)
    assert 0 < h.sum() < len(Q)
    E = m.sample(Q)
    direct = api.sky_illuminance(Q[h], scene)
    np.testing.assert_allclose(E[h], direct, rtol=1e-12)
    # every point alone gives what it gives in the batch (no dependence on the other drops)
    np.testing.assert_array_equal(np.concatenate([m.sample(Q[i:i + 1]) for i in range(20)]),
                                  E[:20])
    # a changed setting makes the map stale, and the exact answers stay the baked ones
    scene.rain.sky_illuminance *= 2.0
    map_store._LOADED.clear()
    np.testing.assert_allclose(api.ambient_map(scene).sample(Q[h]), direct, rtol=1e-12)
    assert api.map_status(scene)["state"] == "stale"
    scene.rain.sky_illuminance /= 2.0
    path = str(tmp_path / "exact.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    back = api.ambient_map(bpy.context.scene)
    np.testing.assert_allclose(back.sample(Q[h]), direct, rtol=1e-12)
    np.testing.assert_allclose(back.sample(Q), E, rtol=1e-5)  # interpolant stored as float32


def test_streaks_near_walls_take_the_direct_estimate(scene):
    from rain_addon import api
    scenes.camera(scene, location=(0, -8, 1.6))
    scene.render.resolution_x, scene.render.resolution_y = 640, 360
    scene.rain.rain_rate = 50.0
    scene.rain.lattice_spacing = 0.5
    scenes.plane(scene, "Ground", (-40, -40), (40, 40), 0.0)
    scenes.box(scene, "Wall", (-6, -12, 0), (-0.6, 30, 2.2))  # a building beside the street
    api.bake_ambient_map(scene)
    api.build_streaks(scene)
    d = api.streaks_for_frame(scene, 1)
    P = d["positions"]
    m = api.ambient_map(scene)
    h = m.hard(P)
    assert d["light_source"] == "map" and h.sum() >= 5 and (~h).sum() >= 5
    np.testing.assert_allclose(d["E_R"][h], api.sky_illuminance(P[h], scene), rtol=1e-12)
    np.testing.assert_allclose(d["E_R"][~h], m.sample(P[~h], exact=False), rtol=1e-12)


def test_pilot_extrapolates_an_unbudgeted_bake(scene):
    """Without a budget (refinement stops on its tolerance) the estimate is the pilot's sample
    of root cells extrapolated, points shared with neighbours counted by their share: within
    25% of the rays the bake casts here (measured 0.89x: the sample is 64 of 245 cells, the
    rest of the rays, the check and the sample casts, are counted exactly). The default bake
    stops on its budget, which caps the estimate, so this is where the pilot's counting shows
    (tools/mutation_check.py pilot-no-share)."""
    c = build_city(scene, seed=0, blocks=2)
    amap, p = _bake(scene, c["bounds"], budget=None)
    i = amap.info
    print(f"pilot estimate {i['estimated_rays']:,.0f} rays, cast {i['rays_cast']:,}")
    assert 0.8 < i["estimated_rays"] / i["rays_cast"] < 1.25

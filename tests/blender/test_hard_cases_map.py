"""Hard cases of the ambient-light map, uniform and adaptive: points on and inside surfaces,
grazing a wall, degenerate and open meshes, far and tiny scenes, refused sizes and settings."""

import numpy as np
import pytest

from .city import build_city, street_points

from . import scenes

MODES = ("UNIFORM", "ADAPTIVE")


@pytest.fixture(autouse=True)
def _two_metre_lattice(scene):
    """These cases are posed on the issue's 2 m lattice (the default is finer, 0.5 m)."""
    scene.rain.lattice_spacing = 2.0


def _bake(scene, mode, bounds, **kw):
    from rain_addon import api
    scene.rain.map_mode = mode
    return api.bake_ambient_map(scene, bounds=bounds, **kw)


def _open(scene, z):
    from rain_addon import api
    from rain_addon.physics.sky import open_sky_illuminance
    return open_sky_illuminance(np.atleast_1d(z), api.params_from_scene(scene))


@pytest.mark.parametrize("mode", MODES)
def test_points_on_surfaces_and_inside_geometry(scene, mode):
    from rain_addon import api
    scenes.box(scene, "Block", (-4, -4, 0), (4, 4, 8))
    scenes.plane(scene, "Ground", (-30, -30), (30, 30), 0.0)
    amap = _bake(scene, mode, ((-10, -10, 0), (10, 10, 10)))
    on = np.array([
        [29.0, 29.0, 0.0],   # on the ground, far from the block: ~the whole sky
        [0.0, 0.0, 8.0],     # on the roof: the whole sky
        [4.0, 0.0, 3.0],     # on a wall face
        [4.0, 4.0, 8.0],     # on the roof's corner
    ])
    direct = api.sky_illuminance(on, scene)
    np.testing.assert_allclose(direct[1], _open(scene, 8.0), rtol=1e-9)  # nothing above
    np.testing.assert_allclose(direct[0], _open(scene, 0.0), rtol=0.002)  # 8 m block 35 m off
    # Just outside the wall the value is the same as on it (nothing blocks in between).
    out = api.sky_illuminance(on[2:3] + (1e-3, 0, 0), scene)
    np.testing.assert_allclose(direct[2], out, rtol=0.01)
    # On the wall face the block hides exactly the half of the sky behind the face (the CIE
    # sky and tau do not depend on azimuth): E_open(3) / 2. 384 directions measured within
    # 0.89% of E_open of the half sky at worst at 4 mm/h (python -m bench.bench_closed_forms,
    # 'foot of a wall', 256 seeds x 4 orientations): 1.2%. The map holds the same there: the
    # adaptive map casts the point directly (a hard leaf), the uniform lattice has points on the
    # face (x = 4) above and below it, each a half sky.
    Eo = _open(scene, 3.0)[0]
    assert abs(direct[2] - Eo / 2) <= 0.012 * Eo, direct[2] / Eo
    s = amap.sample(on[1:])
    assert np.all(np.isfinite(s)) and np.all(s >= 0)
    assert abs(s[1] - Eo / 2) <= 0.012 * Eo, s[1] / Eo
    # On the roof and its corner nothing is above: E_open(8) exactly (float32 storage).
    np.testing.assert_allclose(s[[0, 2]], _open(scene, 8.0)[0], rtol=1e-6)
    # Inside the closed box: direct casts give exactly 0.
    inside = np.array([[0.0, 0.0, 4.0], [3.9, 3.9, 0.1], [-2.0, 1.0, 7.9]])
    np.testing.assert_array_equal(api.sky_illuminance(inside, scene), 0.0)
    si = amap.sample(inside)
    assert np.all(np.isfinite(si)) and np.all(si >= 0)
    assert np.all(si <= _open(scene, inside[:, 2] + 2.0) * (1 + 1e-9))
    if mode == "UNIFORM":  # all eight corners inside: 0
        assert amap.sample([[0.0, 0.0, 4.0]])[0] == 0.0


@pytest.mark.parametrize("mode", MODES)
def test_grazing_a_long_wall_at_a_tenth_of_a_millimetre(scene, mode):
    from rain_addon import api
    scenes.no_extinction(scene)
    E = scene.rain.sky_illuminance
    scenes.box(scene, "Wall", (-100, -0.5, 0), (100, 0.0, 20))  # face at y = 0
    P = np.array([[0.0, 1e-4, 1.0], [10.0, 1e-4, 5.0]])
    direct = api.sky_illuminance(P, scene)
    # 0.1 mm from the face every ray towards the wall meets it (only |d_y| < 1e-6 would pass
    # its ends or top): exactly half the sky (the CIE sky is azimuthally symmetric). Without
    # extinction the estimate is E times the share of directions on the open side, measured
    # within 0.52% of E of the half at worst (python -m bench.bench_closed_forms, 'foot of a wall'):
    # 0.6%, for the direct casts and for the map, whose lattice plane y = 0 lies on the face
    # (half skies) and whose hard leaves are the direct casts.
    np.testing.assert_allclose(direct, E / 2, atol=0.006 * E)
    np.testing.assert_allclose(direct, api.sky_illuminance(P + (0, 1e-3, 0), scene), rtol=0.005)
    amap = _bake(scene, mode, ((-4, 0.0, 0), (12, 8, 8)))
    np.testing.assert_allclose(amap.sample(P), E / 2, atol=0.006 * E)


@pytest.mark.parametrize("mode", MODES)
def test_degenerate_and_single_triangle_meshes(scene, mode):
    from rain_addon import api
    scenes.no_extinction(scene)
    E = scene.rain.sky_illuminance
    # Zero-area triangles only: nothing occludes, no ray is cast.
    scenes.mesh_object(scene, "Degenerate", [(0, 0, 1), (1, 1, 1), (2, 2, 1), (0, 0, 1)],
                       [(0, 1, 2), (0, 3, 1)])
    amap = _bake(scene, mode, ((-5, -5, 0), (5, 5, 3)))
    assert amap.info["triangles"] == 0 and amap.info["rays_cast"] == 0
    np.testing.assert_allclose(amap.sample([[0.5, 0.5, 0.5], [1, 1, 1]]), E, rtol=1e-9)
    # One huge triangle 1 m overhead: only directions within ~0.01 deg of the horizon escape.
    scenes.mesh_object(scene, "Roof", [(-1e4, -1e4, 1), (1e4, -1e4, 1), (0, 1e4, 1)],
                       [(0, 1, 2)])
    P = np.array([[0.0, 0.0, 0.0], [3.0, -2.0, 0.5]])
    direct = api.sky_illuminance(P, scene)
    assert np.all(direct < 1e-3 * E)
    amap = _bake(scene, mode, ((-5, -5, 0), (5, 5, 3)))
    # Under the lone roof (its normal up: rays from below see its back face) points are in
    # free space, not inside geometry: the map holds their 0, not the open sky above the roof.
    low = P * (1, 1, 0)
    np.testing.assert_allclose(amap.sample(low), 0.0, atol=1e-3 * E)
    # (between the lattice rows at z = 0 and 2 the uniform map blends 0 and E)
    above = amap.sample([[0.0, 0.0, 2.0]])  # above the triangle: the open sky
    np.testing.assert_allclose(above, E, rtol=1e-6)


@pytest.mark.parametrize("mode", MODES)
def test_open_and_non_manifold_meshes(scene, mode):
    from .city import reference
    from rain_addon import api
    scenes.no_extinction(scene)
    E = scene.rain.sky_illuminance
    # An open box (a 6 m well without a lid) and a non-manifold fin: three walls on one edge.
    v = [(x, y, z) for x in (-3, 3) for y in (-3, 3) for z in (0, 6)]
    f = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4)]  # no top
    scenes.mesh_object(scene, "Well", v, f)
    fin_v = [(8, 0, 0), (8, 0, 5), (12, 0, 0), (12, 0, 5), (8, 4, 0), (8, 4, 5), (5, -3, 0),
             (5, -3, 5)]
    fin_f = [(0, 2, 3, 1), (0, 1, 5, 4), (0, 6, 7, 1)]  # three faces share the edge 0-1
    scenes.mesh_object(scene, "Fin", fin_v, fin_f)
    # (thin walls are not resolved between lattice points: the map points keep a spacing off)
    P = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 3.0], [10.0, 2.0, 1.0], [10.0, -2.5, 2.0]])
    p = api.params_from_scene(scene)
    ref = reference(api.occluder(scene), P, p, 4096)
    # On the well's axis the sky is seen through its 6 m square opening: a closed form
    # (tests/closed_forms.py), 0.33 E and 0.64 E at these heights.
    from tests import closed_forms as cf
    sky = cf.Sky(scene.rain)
    ref[:2] = [sky.E(z, *cf.square_opening(3.0, 6.0 - z)) for z in P[:2, 2]]
    direct = api.sky_illuminance(P, scene)
    # 384 directions: within 0.82% of E at worst on the axis of a square shaft without
    # extinction (python -m bench.bench_closed_forms), and 1% of the dense reference at the fin
    np.testing.assert_allclose(direct, ref, atol=0.01 * E)
    assert ref[0] > 0.05 * E  # the well's floor sees the sky through the opening
    amap = _bake(scene, mode, ((-5, -5, 0), (14, 6, 7)))
    # Inside the open well is free space, not "inside geometry". On the axis: the adaptive map
    # answers within its refinement tolerance (2% of E_open: a cell whose coarse-fine
    # difference is larger is split, and the cells at the walls are cast directly; measured
    # within 0.52%, seeds 0-7, python -m bench.bench_error_estimate); the uniform 2 m lattice
    # interpolates the axis from points 1.4 m off it, where the opening shows less sky
    # (measured 1.0-1.8% and 3.8-4.1% below), and
    # at the fin both interpolate between lattice points a spacing off its thin walls: 5%.
    tol = np.array([0.02, 0.02, 0.05, 0.05]) if mode == "ADAPTIVE" else 0.05
    got = amap.sample(P)
    assert np.all(np.abs(got - ref) <= tol * E), (got - ref) / E


@pytest.mark.parametrize("mode", MODES)
def test_far_city_matches_the_city_at_the_origin(scene, mode):
    from rain_addon import api
    offset = np.array([1e5, -1e5, 0.0])
    c = build_city(scene, seed=2, blocks=1)
    near = _bake(scene, mode, c["bounds"])
    Q = street_points(300, c["bounds"], c["boxes"])
    Eq = near.sample(Q)
    Ed = api.sky_illuminance(Q[:40], scene)
    for ob in list(scene.objects):
        scene.collection.objects.unlink(ob)
    far_c = build_city(scene, seed=2, blocks=1, offset=offset)
    far = _bake(scene, mode, far_c["bounds"])
    np.testing.assert_allclose(far.sample(Q + offset), Eq, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(api.sky_illuminance(Q[:40] + offset, scene), Ed, rtol=1e-6)


@pytest.mark.parametrize("mode", MODES)
def test_millimetre_city_matches_the_metre_city(scene, mode):
    from rain_addon import api
    scenes.no_extinction(scene)  # no extinction: E is scale-free
    E = scene.rain.sky_illuminance
    c = build_city(scene, seed=2, blocks=1)
    big = _bake(scene, mode, c["bounds"])
    Q = street_points(300, c["bounds"], c["boxes"])
    Ebig = big.sample(Q)
    for ob in list(scene.objects):
        scene.collection.objects.unlink(ob)
    small = build_city(scene, seed=2, blocks=1, scale=1e-3)
    scene.rain.lattice_spacing = 2e-3
    tiny = _bake(scene, mode, small["bounds"])
    np.testing.assert_allclose(tiny.sample(Q * 1e-3), Ebig, atol=0.005 * E)
    d_small = api.sky_illuminance(Q[:50] * 1e-3, scene)
    np.testing.assert_allclose(d_small, tiny.sample(Q[:50] * 1e-3), atol=0.06 * E)


@pytest.mark.parametrize("mode", MODES)
def test_lattice_too_large_is_refused_and_nothing_stored(scene, mode):
    from rain_addon import api
    from rain_addon.blender import keys
    from rain_addon.physics.errors import RainError
    scenes.box(scene, "Block", (-2, -2, 0), (2, 2, 5))
    first = _bake(scene, mode, ((-5, -5, 0), (5, 5, 5)))
    stored = dict(scene[keys.MAP])["info"].to_dict()["baked_at"]
    scene.rain.lattice_spacing = 0.001  # 1e4 x 1e4 x 5e3 points at 1 mm
    with pytest.raises(RainError, match=r"Max Map Points \(2,000,000\)"):
        _bake(scene, mode, ((-5000, -5000, 0), (5000, 5000, 10)))
    assert dict(scene[keys.MAP])["info"].to_dict()["baked_at"] == stored
    assert type(api.ambient_map(scene)) is type(first)


def test_adaptive_refinement_beyond_the_point_limit_is_refused(scene):
    from rain_addon import api
    from rain_addon.blender import keys
    from rain_addon.physics.errors import RainError
    scenes.box(scene, "Block", (-2, -2, 0), (2, 2, 5))
    scene.rain.map_mode = "ADAPTIVE"
    scene.rain.max_lattice_points = 200  # the 196 root points fit, their test points not
    with pytest.raises(RainError, match="more than 200 points"):
        api.bake_ambient_map(scene, bounds=((-6, -6, 0), (6, 6, 6)))
    assert keys.MAP not in scene


@pytest.mark.parametrize("mode", MODES)
def test_nan_and_negative_settings(scene, mode):
    """What Blender does with typed values, and what the add-on does then: NaN is stored by the
    FloatProperty and refused by validation; a negative value is clamped to the property's
    minimum, the same one validation has (lattice spacing: 1e-4 m, a lattice the size limit
    then refuses)."""
    from rain_addon import api
    from rain_addon.blender import keys
    from rain_addon.physics.errors import RainError
    scenes.box(scene, "Block", (-2, -2, 0), (2, 2, 5))
    scenes.camera(scene, location=(0, -8, 1.6))
    scene.rain.map_mode = mode
    bounds = ((-5, -5, 0), (5, 5, 5))
    for name in ("rain_rate", "sky_illuminance", "lattice_spacing", "aerosol_extinction"):
        setattr(scene.rain, name, float("nan"))
        assert np.isnan(getattr(scene.rain, name))
        with pytest.raises(RainError, match=f"{name} must be a finite number"):
            api.bake_ambient_map(scene, bounds=bounds)
        scene.rain.property_unset(name)
    scene.rain.lattice_spacing = -2.0
    assert scene.rain.lattice_spacing == np.float32(1e-4)   # clamped to the minimum, as float32
    with pytest.raises(RainError, match="more than Max Map Points"):   # 10,000 points a metre
        api.bake_ambient_map(scene, bounds=bounds)
    scene.rain.property_unset("lattice_spacing")
    scene.rain.rain_rate = -3.0
    assert scene.rain.rain_rate == 0.0  # clamped: a valid dry sky
    scene.rain.map_padding = float("nan")  # not a RainParams field: the bounds catch it
    with pytest.raises(RainError, match="finite"):
        api.bake_ambient_map(scene)
    assert keys.MAP not in scene
    scene.rain.property_unset("map_padding")
    with pytest.raises(RainError, match="finite"):
        api.bake_ambient_map(scene, bounds=((-5, float("nan"), 0), (5, 5, 5)))
    assert keys.MAP not in scene

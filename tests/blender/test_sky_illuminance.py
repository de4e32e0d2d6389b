"""E_h by BVHTree ray casts against closed forms (issue 2): open sky, walls, roofs, boxes."""

import numpy as np
import pytest

from rain_addon import api

from .scenes import box, disc, no_extinction, plane

E = 10000.0

#: Tolerance of a direct estimate against a closed form, fraction of E_open, per direction
#: count: above the estimator's worst error measured at the closed-form test points (walls,
#: roof edges, discs, a canyon, a shaft; dry, 4 and 50 mm/h) over 256 seeds (4096: 64) x 4
#: orientations of the occluder, python -m bench.bench_closed_forms: 384 directions RMS 0.35%, 99th
#: percentile 1.0%, worst 2.07% (a wall at 50 mm/h; dry walls 1.62%); 4096 directions RMS 0.053%,
#: worst 0.28%. (The seed-0 sets are no better than the others: +0.72% at the wall x = 4 m.)
TOL = {384: 0.025, 4096: 0.004}


def wall_blocked(x, H, E=E, n=20001):
    """Illuminance blocked by an infinitely long wall of height H at distance x (1-D quadrature):
    for azimuth phi from the wall normal the wall rises to sin(beta) = s, and
    int_0^s L mu dmu = (Lz/3)(s^2/2 + 2 s^3/3) per unit azimuth."""
    Lz = 9 * E / (7 * np.pi)
    phi = (np.arange(n) + 0.5) / n * np.pi - np.pi / 2
    s = H / np.sqrt(H * H + (x / np.cos(phi)) ** 2)
    return Lz / 3 * np.sum(s * s / 2 + 2 * s ** 3 / 3) * np.pi / n


def disc_blocked(a, h, E=E):
    """Blocked by a disc of radius a at height h straight above: cone mu > mu0."""
    Lz = 9 * E / (7 * np.pi)
    mu0 = h / np.hypot(a, h)
    return 2 * np.pi * Lz / 3 * ((1 - mu0 ** 2) / 2 + 2 * (1 - mu0 ** 3) / 3)


def test_empty_scene_and_ground_point_see_the_whole_sky(scene):
    no_extinction(scene)
    scene.rain.sky_illuminance = E
    np.testing.assert_array_equal(api.sky_illuminance([(0, 0, 0), (5, 5, 100)], scene), E)
    plane(scene, "ground", (-50, -50), (50, 50), 0.0)
    got = api.sky_illuminance([(0, 0, 0), (3.3, -7.1, 0.0), (0, 0, 2)], scene)
    np.testing.assert_allclose(got, E, rtol=1e-12)


def test_foot_of_long_wall_is_half_the_sky(scene):
    """Half the sky exactly (the CIE sky is azimuthally symmetric); 384 directions measured
    within 0.52% of it at worst without extinction (python -m bench.bench_closed_forms, 'foot of a
    wall', 256 seeds x 4 orientations): 0.6%."""
    no_extinction(scene)
    box(scene, "wall", (-1000, 0, 0), (1000, 0.5, 30))
    assert wall_blocked(0.0, 30.0) == pytest.approx(E / 2, rel=1e-9)  # reference sanity
    got = api.sky_illuminance([(0, 0, 0), (0, -1e-9, 1.0)], scene)
    np.testing.assert_allclose(got, E / 2, atol=0.006 * E)


@pytest.mark.parametrize("directions", [384, 4096])
@pytest.mark.parametrize("x,h", [(1.0, 10.0), (4.0, 10.0), (10.0, 5.0), (25.0, 30.0)])
def test_point_near_long_wall_matches_quadrature(scene, x, h, directions):
    no_extinction(scene)
    box(scene, "wall", (-2000, 0, 0), (2000, 0.5, h))
    ref = E - wall_blocked(x, h)
    got = api.sky_illuminance([(0.0, -x, 0.0)], scene, directions=directions)[0]
    assert abs(got - ref) <= TOL[directions] * E, (got, ref)


@pytest.mark.parametrize("directions", [384, 4096])
@pytest.mark.parametrize("a,h", [(2.0, 3.0), (10.0, 2.5), (1.0, 4.0)])
def test_under_roof_disc_matches_closed_form(scene, a, h, directions):
    """Without extinction the estimate is E times the share of directions not blocked, and the
    disc blocks exactly those with mu > mu0, a band of the lattice's first coordinate (i + 0.5)
    / n + shift: it holds n (1 - F(mu0)) directions rounded up or down, so the error is below
    E / n (0.26% at 384 directions; measured worst 0.21%)."""
    no_extinction(scene)
    disc(scene, "roof", a, h)
    ref = E - disc_blocked(a, h)
    got = api.sky_illuminance([(0.0, 0.0, 0.0)], scene, directions=directions)[0]
    assert abs(got - ref) <= E / directions, (got, ref)


def test_inside_closed_box_is_dark(scene):
    box(scene, "room", (-2, -2, 0), (2, 2, 3))
    assert api.sky_illuminance([(0, 0, 1.5), (1.9, -1.9, 0.01)], scene).max() == 0.0


def test_far_from_origin_gives_the_same_values(scene):
    no_extinction(scene)
    box(scene, "wall", (-500, 0, 0), (500, 0.5, 10))
    disc(scene, "roof", 3.0, 3.0, center=(20.0, -20.0))
    pts = np.array([(0, -2, 0), (0, -0.01, 0), (20, -20, 0), (20, -22.5, 1.0)], float)
    ref = api.sky_illuminance(pts, scene)
    off = np.array([1e5 + 0.37, -1e5 + 0.11, 0.0])
    for ob in scene.objects:
        ob.location = np.array(ob.location) + off
    got = api.sky_illuminance(pts + off, scene)
    np.testing.assert_allclose(got, ref, atol=1e-3 * E)


def test_rain_dims_open_sky_and_zero_rain_is_pure_sky(scene):
    scene.rain.rain_rate = 0.0
    scene.rain.aerosol_extinction = 0.0
    assert api.sky_illuminance([(0, 0, 0)], scene)[0] == E
    scene.rain.rain_rate = 50.0
    scene.rain.aerosol_extinction = 0.26
    assert api.sky_illuminance([(0, 0, 0)], scene)[0] < 0.9 * E


def test_render_hidden_and_own_objects_do_not_occlude(scene):
    no_extinction(scene)
    r = box(scene, "roof", (-5, -5, 3), (5, 5, 3.2))
    assert api.sky_illuminance([(0, 0, 0)], scene)[0] < 0.2 * E
    r.hide_render = True
    assert api.sky_illuminance([(0, 0, 0)], scene)[0] == E
    r.hide_render = False
    import bpy
    from rain_addon.blender.geometry import RAIN_COLLECTION
    coll = bpy.data.collections.new(RAIN_COLLECTION)
    scene.collection.children.link(coll)
    scene.collection.objects.unlink(r)
    coll.objects.link(r)
    assert api.sky_illuminance([(0, 0, 0)], scene)[0] == E
    coll.objects.unlink(r)
    hidden = bpy.data.collections.new("hidden for render")
    hidden.hide_render = True
    scene.collection.children.link(hidden)
    hidden.objects.link(r)
    assert api.sky_illuminance([(0, 0, 0)], scene)[0] == E


def test_modifiers_and_collection_instances_occlude(scene):
    import bpy
    no_extinction(scene)
    r = box(scene, "roof", (-2, -2, 3), (2, 2, 3.2))
    arr = r.modifiers.new("Array", "ARRAY")
    arr.count = 3
    arr.relative_offset_displace = (1.0, 0, 0)
    # copies above x = 0, 4 and 8: the third shades its point like the first
    E0, E8, E12 = api.sky_illuminance([(0, 0, 0), (8.0, 0, 0), (12.0, 0, 0)], scene)
    assert E0 < 0.8 * E and abs(E8 - E0) < 0.01 * E and E12 > E8 + 0.1 * E
    # a collection instanced by an empty occludes where the instance is
    coll = bpy.data.collections.new("props")
    bpy.data.objects.remove(r)
    slab = box(scene, "slab", (-2, -2, 2), (2, 2, 2.2))
    scene.collection.objects.unlink(slab)
    coll.objects.link(slab)
    inst = bpy.data.objects.new("inst", None)
    inst.instance_type = "COLLECTION"
    inst.instance_collection = coll
    inst.location = (50, 0, 0)
    scene.collection.objects.link(inst)
    box(scene, "direct", (-52, -2, 2), (-48, 2, 2.2))  # the same slab placed directly
    E_inst, E_origin, E_direct = api.sky_illuminance([(50, 0, 0), (0, 0, 0), (-50, 0, 0)], scene)
    assert E_origin == E and E_direct < 0.5 * E
    assert abs(E_inst - E_direct) < 0.01 * E


def test_an_open_pool_gives_the_same_casts_and_closes(scene, monkeypatch):
    """Occluder.pool(): every batch inside the block, large or small, gives exactly the casts and
    ray counts of the plain per-call path, and the workers are gone after it."""
    import multiprocessing

    from rain_addon.blender import geometry
    from rain_addon.physics.directions import overcast_directions
    monkeypatch.setenv("AMBIENT_RAIN_WORKERS", "2")
    box(scene, "Block", (-2, -2, 0), (2, 2, 5))
    occ = api.occluder(scene)
    dirs = overcast_directions(384, 0)
    P = np.random.default_rng(1).uniform((-6, -6, 0), (6, 6, 6), (700, 3))
    n0 = occ.rays_cast
    want = [occ.visibility(P[:n], dirs, workers=1) for n in (700, 4)]
    n_want = occ.rays_cast - n0
    n0 = occ.rays_cast
    with occ.pool() as o:
        assert o is occ and occ._pool is not None
        got = [occ.visibility(P[:n], dirs) for n in (700, 4)]  # pooled, then in-process
        n_got = occ.rays_cast - n0
        with occ.pool():  # nested: the same pool
            got.append(occ.visibility(P, dirs, max_dist=0.5))
    assert occ._pool is None and not multiprocessing.active_children()
    for (b, bk), (gb, gbk) in zip(want, got):
        np.testing.assert_array_equal(gb, b)
        np.testing.assert_array_equal(gbk, bk)
    np.testing.assert_array_equal(got[2][0], occ.visibility(P, dirs, workers=1,
                                                             max_dist=0.5)[0])
    assert n_got == n_want > 0 and 4 * 384 < geometry.POOL_MIN_RAYS < 700 * 384

"""The ambient-light map: bake, interpolation at walls, storage in the .blend, operators, bad
input."""

import bpy
import numpy as np
import pytest

from rain_addon import api
from rain_addon.physics.errors import RainError

from .scenes import box, camera, no_extinction


@pytest.fixture(autouse=True)
def _uniform_lattice(scene):
    """These cases pose the paper's uniform lattice (the add-on's default map is adaptive:
    tests/blender/test_adaptive_bake.py)."""
    scene.rain.map_mode = "UNIFORM"

E = 10000.0


def courtyard(scene):
    no_extinction(scene)
    box(scene, "wall", (-20, 2, 0), (20, 4, 8))        # a thick closed wall
    box(scene, "roof", (-3, -3, 3), (3, 0, 3.3))        # a roof slab


def test_bake_matches_direct_casts_at_lattice_points(scene):
    courtyard(scene)
    amap = api.bake_ambient_map(scene, bounds=((-6, -6, 0.5), (6, 6, 6.5)), spacing=1.5,
                                directions=128)
    assert api.ambient_map(scene) is not None
    P = amap.points()
    direct = api.sky_illuminance(P, scene, directions=128)
    np.testing.assert_allclose(amap.E.ravel(), direct, atol=1e-6 * E)
    # lattice points inside the closed wall (2 < y < 4, z < 8) are invalid, the rest valid
    inside = (P[:, 1] > 2) & (P[:, 1] < 4) & (P[:, 2] < 8) & (np.abs(P[:, 0]) < 20)
    np.testing.assert_array_equal(~amap.valid.ravel(), inside)
    info = amap.info
    assert info["points"] == len(P) and info["bake_seconds"] > 0
    # the sampling part of the estimate is small at 128 directions; the total adds interpolation
    assert 0 < info["error_sampling_rms"] < 0.03
    assert info["error_rms"] >= info["error_interp_rms"] > 0


def test_interpolation_next_to_wall_is_not_darkened_by_buried_corners(scene):
    no_extinction(scene)
    box(scene, "wall", (-50, 0.5, 0), (50, 3.0, 10))
    amap = api.bake_ambient_map(scene, bounds=((-2, -4, 1), (2, 2, 3)), spacing=2.0,
                                directions=256)
    # lattice y = -4, -2, 0, 2: the y = 2 plane is inside the wall
    assert not amap.valid[:, 3, :].any() and amap.valid[:, :3, :].all()
    q = np.array([[0.0, 0.45, 2.0]])  # 5 cm outside the wall face
    got = amap.sample(q)[0]
    # renormalised over the valid y = 0 corners: exactly their value
    assert got == pytest.approx(amap.sample(np.array([[0.0, 0.0, 2.0]]))[0])
    direct = api.sky_illuminance(q, scene, directions=256)[0]
    assert abs(got - direct) < 0.06 * E         # within the lattice's resolution
    naive = 0.775 * got                         # weight 0.225 on the dark corners
    assert got - naive > 0.2 * got              # buried corners would have darkened it


def test_map_survives_save_and_reload(scene, tmp_path):
    courtyard(scene)
    scene.rain.direction_count = 64
    scene.rain.lattice_spacing = 2.0
    amap = api.bake_ambient_map(scene, bounds=((-6, -6, 0.5), (6, 6, 4.5)))
    q = np.random.default_rng(1).random((50, 3)) * 12 - 6
    before = amap.sample(q)
    path = str(tmp_path / "rain.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert api.ambient_map(bpy.context.scene) is None
    bpy.ops.wm.open_mainfile(filepath=path)
    again = api.ambient_map(bpy.context.scene)
    np.testing.assert_allclose(again.sample(q), before, rtol=1e-6)
    assert again.info["points"] == amap.info["points"]
    assert api.map_status(bpy.context.scene)["state"] == "fresh"


def test_map_goes_stale_when_settings_or_geometry_change(scene):
    courtyard(scene)
    api.bake_ambient_map(scene, bounds=((-6, -6, 0.5), (6, 6, 4.5)), spacing=3.0, directions=32)
    scene.rain.direction_count = 32  # what was baked
    scene.rain.lattice_spacing = 3.0
    assert api.map_status(scene)["state"] == "fresh"
    scene.rain.rain_rate = 20.0
    st = api.map_status(scene)
    assert st["state"] == "stale" and "settings changed" in st["reasons"]
    scene.rain.rain_rate = 0.0
    bpy.data.objects["roof"].location.z += 1.0
    st = api.map_status(scene)
    assert st["state"] == "stale" and st["reasons"] == ["geometry changed"]


def test_auto_bounds_cover_the_camera_near_region(scene):
    courtyard(scene)
    camera(scene, location=(0, -5, 1.6))
    scene.render.resolution_x, scene.render.resolution_y = 640, 360
    scene.rain.lattice_spacing = 1.0
    amap = api.bake_ambient_map(scene, directions=16)
    lo, hi = amap.bounds
    from rain_addon.blender.camera import camera_model
    m = camera_model(scene)
    far = m.visible_distance(scene.rain.drop_max_diameter / 1000)
    corners = m.corners(m.clip_start, far)
    assert np.all(corners >= lo - 1e-9) and np.all(corners <= hi + 1e-9)
    assert far == pytest.approx(0.006 / ((36 / 35) / 640), rel=1e-6)  # z = f D / pitch


def test_bad_input_is_refused_and_changes_nothing(scene):
    courtyard(scene)
    good = api.bake_ambient_map(scene, bounds=((-6, -6, 0.5), (6, 6, 4.5)), spacing=3.0,
                                directions=16)
    with pytest.raises(RainError, match="camera"):
        api.bake_ambient_map(scene)  # auto bounds need a camera
    with pytest.raises(RainError, match="empty"):
        api.bake_ambient_map(scene, bounds=((0, 0, 0), (0, 5, 5)))
    with pytest.raises(RainError, match="spacing"):
        api.bake_ambient_map(scene, bounds=((0, 0, 0), (5, 5, 5)), spacing=0.0)
    scene.rain.max_lattice_points = 1000
    with pytest.raises(RainError, match="more than Max Map Points"):
        api.bake_ambient_map(scene, bounds=((0, 0, 0), (100, 100, 10)), spacing=1.0)
    scene.rain.max_lattice_points = 2_000_000
    with pytest.raises(RainError, match="direction"):
        api.bake_ambient_map(scene, bounds=((0, 0, 0), (5, 5, 5)), directions=0)
    kept = api.ambient_map(scene)
    np.testing.assert_array_equal(kept.E, good.E)


def test_cancelled_bake_keeps_the_previous_map(scene):
    courtyard(scene)
    good = api.bake_ambient_map(scene, bounds=((-6, -6, 0.5), (6, 6, 4.5)), spacing=3.0,
                                directions=16)
    it = api.bake_iter(scene, bounds=((-6, -6, 0.5), (6, 6, 4.5)), spacing=0.5, directions=64)
    next(it)
    next(it)
    it.close()  # what Esc does in the modal operator
    np.testing.assert_array_equal(api.ambient_map(scene).E, good.E)


def test_operator_in_background_and_its_errors(scene):
    courtyard(scene)
    s = scene.rain
    s.map_bounds_mode = "CUSTOM"
    s.map_bounds_min, s.map_bounds_max = (-4, -4, 0.5), (4, 4, 3)
    s.lattice_spacing, s.direction_count = 2.0, 16
    assert bpy.ops.rain.bake_map() == {"FINISHED"}
    assert api.ambient_map(scene).shape == (5, 5, 3)
    s.lattice_spacing = 0.0
    # reported as an error, CANCELLED
    with pytest.raises(RuntimeError, match="(?i)lattice spacing"):
        bpy.ops.rain.bake_map()
    assert api.ambient_map(scene).shape == (5, 5, 3)
    s.map_bounds_mode = "AUTO"
    assert not bpy.ops.rain.bake_map.poll()  # no camera: greyed out


def test_nan_setting_is_refused(scene):
    scene.rain.rain_rate = float("nan")
    with pytest.raises(RainError, match="rain_rate"):
        api.params_from_scene(scene)


def test_bake_over_the_time_limit_is_refused(scene):
    courtyard(scene)
    scene.rain.max_bake_minutes = 0.001
    with pytest.raises(RainError, match="min"):
        api.bake_ambient_map(scene, bounds=((-6, -6, 0.5), (6, 6, 4.5)), spacing=0.5,
                             directions=1024)
    assert api.ambient_map(scene) is None


def test_light_does_not_leak_through_a_slab_between_lattice_points(scene):
    """A 0.2 m roof slab between two lattice levels: a point just under it interpolates only
    the corners below (dark), a point just above only those above (open sky)."""
    no_extinction(scene)
    box(scene, "slab", (-20, -20, 2.9), (20, 20, 3.1))
    amap = api.bake_ambient_map(scene, bounds=((-2, -2, 0.5), (2, 2, 5.5)), spacing=1.0,
                                directions=64)
    assert amap.links is not None and not amap.links[:, :, 2, 2].any()  # z 2.5 -> 3.5 cut
    q = np.array([[0.3, -0.2, 2.8], [0.3, -0.2, 3.2]])
    below, above = amap.sample(q)
    direct = api.sky_illuminance(q, scene, directions=64)
    assert below == pytest.approx(direct[0], abs=1e-6 * E) and below < 0.05 * E
    assert above == pytest.approx(direct[1], rel=1e-6) and above == pytest.approx(E)
    # without the links the slab would mix 70% of the sky into the point under it
    from rain_addon.physics.ambient_map import AmbientMap
    leaky = AmbientMap(amap.origin, amap.spacing, amap.E, amap.valid)
    assert leaky.sample(q[:1])[0] > 0.25 * E


def test_ground_corners_do_not_darken_drops_near_the_ground(scene):
    """Lattice points below a single-sided ground plane see only its back face: buried, so a
    point 5 cm above the ground is not pulled towards 0."""
    no_extinction(scene)
    from .scenes import plane
    plane(scene, "ground", (-50, -50), (50, 50), 0.0)
    amap = api.bake_ambient_map(scene, bounds=((-2, -2, -0.5), (2, 2, 1.5)), spacing=1.0,
                                directions=64)
    assert not amap.valid[:, :, 0].any() and amap.valid[:, :, 1:].all()
    assert amap.sample(np.array([[0.2, 0.1, 0.05]]))[0] == pytest.approx(E)


def test_loaded_map_is_reused_until_the_stored_map_changes(scene):
    """The streaks read the map every frame: the same bake gives the same object (an adaptive
    map keeps its lookup lattice), and any store or clear is seen at once."""
    from rain_addon.blender import map_store
    box(scene, "Block", (-1, -1, 0), (1, 1, 2))
    amap = api.bake_ambient_map(scene, bounds=((-3, -3, 0.5), (3, 3, 2.5)), spacing=1.0,
                                directions=32)
    first = api.ambient_map(scene)
    assert api.ambient_map(scene) is first
    amap.E *= 0.5                       # same bake identity, other values: stored -> seen
    map_store.store_map(scene, amap)
    np.testing.assert_allclose(api.ambient_map(scene).E, amap.E, rtol=1e-6)
    api.clear_ambient_map(scene)
    assert api.ambient_map(scene) is None


def test_uniform_error_estimate_matches_measurement(scene):
    """The uniform bake's own estimate (sampling and interpolation in quadrature) against the
    map's RMS error measured at 500 random points of the street canyon (2 m lattice) against
    dense casts (2048 directions, another seed): within the band of
    test_adaptive_bake.ESTIMATE_BAND (measured here 0.97-1.18x over seeds 0-7; the RMS itself
    1.2% of E_soc)."""
    from tests.blender.city import reference, region_points
    from rain_addon.demo.street import build_canyon

    from .test_adaptive_bake import ESTIMATE_BAND
    scene.rain.lattice_spacing = 2.0
    d = build_canyon(scene, detail=0.5)
    lo, hi = (np.asarray(b, float) for b in d["bounds"])
    bounds = (lo + (0.3, 0, 0), hi - (0.3, 0, 0))  # the street between the facades
    amap = api.bake_ambient_map(scene, bounds=bounds)
    p = api.params_from_scene(scene)
    Q = region_points(500, bounds, seed=2)
    Eref, inside = reference(api.occluder(scene), Q, p, 2048, with_inside=True)
    e = (amap.sample(Q) - Eref)[~inside] / p.sky_illuminance
    rms = float(np.sqrt(np.mean(e ** 2)))
    est = amap.info["error_rms"]
    print(f"uniform canyon: rms {rms:.4f} estimate {est:.4f} ({est / rms:.2f}x)")
    assert rms < 0.02
    lo_b, hi_b = ESTIMATE_BAND
    assert lo_b * rms <= est <= hi_b * rms, (est, rms)

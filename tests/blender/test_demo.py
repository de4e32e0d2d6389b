"""The built-in demo scenes and the Fig. 5 demo run end to end (tiny renders)."""

import math

import numpy as np
import pytest


def _cie_fraction_below(alt_rad: float) -> float:
    """Share of the open overcast sky's horizontal illuminance that comes from altitudes below
    ``alt_rad`` (all azimuths): (6/7)·(sin²γ/2 + 2 sin³γ/3), from L = Lz(1 + 2 sin γ)/3,
    Lz = 9E/(7π) integrated with cos θ = sin γ."""
    s = math.sin(alt_rad)
    return 6.0 / 7.0 * (s * s / 2.0 + 2.0 * s ** 3 / 3.0)


def _no_attenuation(scene, directions=2048):
    scene.rain.rain_rate = 0.0
    scene.rain.aerosol_extinction = 0.0
    scene.rain.direction_count = directions


def test_cie_fraction_closed_form():
    assert _cie_fraction_below(math.pi / 2) == pytest.approx(1.0, abs=1e-12)


def test_street_triangles_and_objects(scene):
    from rain_addon.blender.geometry import scene_triangles
    from rain_addon.demo import street
    d = street.build_street_scene(scene)
    _, T = scene_triangles(scene)
    assert len(T) == d["triangles"]
    assert 18_000 <= d["triangles"] <= 22_000
    assert scene.camera is d["camera"]
    assert d["camera"].data.lens == 35.0
    assert (scene.frame_start, scene.frame_end) == (1, 24)
    # The far building stands 200-220 m down the street, the camera at eye height.
    far = d["objects"]["Street Far Building"]
    ys = np.array([v.co.y for v in far.data.vertices])
    assert 195.0 <= ys.min() and ys.max() <= 300.0
    scene.frame_set(1)
    assert d["camera"].matrix_world.translation.z == pytest.approx(1.6)
    y1 = d["camera"].matrix_world.translation.y
    scene.frame_set(24)
    assert d["camera"].matrix_world.translation.y - y1 == pytest.approx(3.0)
    # No lights: the sky is the only light source (assumption 4 of the paper).
    assert not [o for o in scene.objects if o.type == "LIGHT"]


def test_street_is_deterministic(addon):
    import bpy

    from rain_addon.blender.geometry import geometry_digest, scene_triangles
    from rain_addon.demo import street
    digests = []
    for _ in range(2):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        street.build_street_scene(bpy.context.scene)
        digests.append(geometry_digest(*scene_triangles(bpy.context.scene)))
    assert digests[0] == digests[1]


def test_street_probes(scene):
    from rain_addon import api
    from rain_addon.demo import street
    d = street.build_street_scene(scene)
    _no_attenuation(scene)
    names = list(d["probes"])
    E = dict(zip(names, api.sky_illuminance(np.array([d["probes"][n] for n in names]), scene)
                 / scene.rain.sky_illuminance))
    # The covered passage (4 m wide, roof 4 m, 18 m long, probe in its middle at 1.5 m): sky only
    # through the two end openings, each seen below 15.6 deg altitude over +-12.5 deg azimuth.
    bound = 2 * _cie_fraction_below(math.atan(2.5 / 9.0)) * (2 * math.atan(2.0 / 9.0)) / (2 * math.pi)
    assert bound < 0.007
    assert E["in_passage"] <= bound
    # Under the shelter roof the opening's view ends on the facades across the street.
    assert E["under_roof"] < 0.01
    # The arcade ceiling hides the sky above 1.5 m + 2.5 m / 1.5 m = 59 deg toward the street
    # and everything on the other side: well under the open street.
    assert E["under_arcade"] < 0.3 * E["open_street"]
    assert 0.2 < E["open_street"] < E["open_far"] <= 1.0


def test_open_square_and_canyon(addon):
    import bpy

    from rain_addon import api
    from rain_addon.demo import street
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    d = street.build_open_square(sc)
    _no_attenuation(sc)
    E = api.sky_illuminance(np.array([d["probes"]["center"]]), sc)[0] / sc.rain.sky_illuminance
    # The nearest roof edge is 31 m away horizontally and 4.9 m above the probe (9 deg).
    assert E >= 1.0 - _cie_fraction_below(math.atan(4.9 / 31.0))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    d = street.build_canyon(sc)
    _no_attenuation(sc)
    P = np.array([d["probes"][n] for n in ("street_center", "mid_height", "above_roofs")])
    E = api.sky_illuminance(P, sc) / sc.rain.sky_illuminance
    # An 8 m wide canyon of walls >= 38 m: the sky is seen above atan(36.5/4) = 84 deg only
    # across the street, so E at the bottom is far below the open sky; above the roofs it is 1.
    assert E[0] < 0.15
    assert E[0] < E[1] < E[2]
    assert E[2] == pytest.approx(1.0, abs=1e-9)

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


@pytest.mark.parametrize("a, h", [(2.0, 3.0), (10.0, 2.5), (5.0, 5.0)])
def test_cie_fraction_below_is_what_the_casts_see_under_a_roof(scene, a, h):
    """The bound the street tests use, against the add-on's ray casts: a point under a roof disc
    of radius a at height h sees only the sky below atan(h / a). Each of the M directions
    carries E / M and the set is low-discrepancy: the count inside the cone is off by about
    one direction (measured under 0.8 of one at M = 2048), so 2 / M."""
    from rain_addon import api

    from .scenes import disc
    _no_attenuation(scene)
    disc(scene, "roof", a, h)
    got = api.sky_illuminance([(0.0, 0.0, 0.0)], scene)[0] / scene.rain.sky_illuminance
    assert got == pytest.approx(_cie_fraction_below(math.atan(h / a)), abs=2 / 2048)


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
    wedge = 2 * math.atan(2.0 / 9.0) / (2 * math.pi)
    bound = 2 * _cie_fraction_below(math.atan(2.5 / 9.0)) * wedge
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


# --- The contact sheet (5x7 font, PNG writer) ------------------------------------------------

def test_text_mask_and_sheet_layout():
    from rain_addon.demo import sheet
    m = sheet.text_mask("I1", scale=2)
    # Two 5x7 glyphs and one blank column between them, each pixel 2x2.
    assert m.shape == (14, 22)
    ink_i = sheet._GLYPHS["I"].count("#")
    ink_1 = sheet._GLYPHS["1"].count("#")
    assert m.sum() == 4 * (ink_i + ink_1)
    assert sheet.text_mask("a").sum() == sheet.text_mask("A").sum()   # lower case as upper
    ims = [np.full((6, 8, 3), v, np.float32) for v in (0.1, 0.4, 0.7, 1.0)]
    s = sheet.contact_sheet(ims, ["A", "B", "C", "D"], columns=2, scale=1, pad=2)
    # Two rows of (image + one caption line + pad) and two columns, with pads between.
    cap_h = (sheet.GLYPH_H + 3) + 2
    assert s.shape == (2 + 2 * (6 + cap_h + 2), 2 + 2 * (8 + 2), 3)
    np.testing.assert_array_equal(s[2:8, 2:10], ims[0])
    np.testing.assert_array_equal(s[2:8, 12:20], ims[1])
    y = 2 + 6 + cap_h + 2
    np.testing.assert_array_equal(s[y:y + 6, 12:20], ims[3])


def test_draw_segments():
    from rain_addon.demo import sheet
    img = np.zeros((6, 8, 3), np.float32)
    sheet.draw_segments(img, np.array([[1.5, 2.5], [7.5, 0.5], [-3.0, 4.5]]),
                        np.array([[5.5, 2.5], [7.5, 3.5], [2.5, 4.5]]),
                        np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1]]))
    ink = img.any(axis=2)
    assert ink[2, 1:6].all() and (img[2, 1:6] == (1, 0, 0)).all()   # horizontal, 5 pixels
    assert ink[0:4, 7].all() and (img[0:4, 7] == (0, 1, 0)).all()   # vertical, 4 pixels
    assert ink[4, 0:3].all() and (img[4, 0:3] == (0, 0, 1)).all()   # clipped at the left
    assert ink.sum() == 5 + 4 + 3
    np.testing.assert_allclose(sheet.ramp([0.0, 1.0, 2.0])[[0, 2]],
                               [[0.15, 0.35, 1.0], [1.0, 0.9, 0.15]])


def test_streak_visibility_levels():
    from rain_addon.demo import fig5
    without = np.full((4, 6, 3), 20 / 255)
    with_ = without.copy()
    with_[0, 0] += 1 / 255            # left half: one pixel by 1/255, one by 4/255
    with_[1, 1, 2] += 4 / 255
    with_[2, 4, 0] += 7 / 255         # right half: one pixel by 7/255 (one channel)
    v = fig5.streak_visibility(with_, without)
    assert v["all"]["changed_frac"] == pytest.approx(3 / 24)
    assert v["all"]["changed_3_frac"] == pytest.approx(2 / 24)
    assert v["all"]["changed_6_frac"] == pytest.approx(1 / 24)
    assert v["left"]["changed_3_frac"] == pytest.approx(1 / 12)
    assert v["right"]["changed_6_frac"] == pytest.approx(1 / 12)
    assert v["left"]["max_change"] == pytest.approx(4 / 255)
    assert v["right"]["max_change"] == pytest.approx(7 / 255)


def test_png_writer_round_trip(addon, tmp_path):
    from rain_addon.demo import fig5, sheet
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (5, 7, 3)) / 255.0
    p = str(tmp_path / "t.png")
    sheet.write_png(p, img)
    np.testing.assert_allclose(fig5.load_png(p), img, atol=1e-6)


# --- The streaks on the street: rain shadow and dim eaves ----------------------------------

def test_street_streaks_rain_shadow_and_eaves(scene):
    """At 1280x720 the near region reaches ~7 m; (c)'s drops: none under the arcade ceiling or
    the shelter roof (rain falls straight down, the rain-shadow map removes drops with geometry
    above them), E_R from the map matches a direct ray cast, and drops by the arcade's eaves
    see less sky than drops over the open carriageway."""
    from rain_addon import api
    from rain_addon.blender.streaks import exposure
    from rain_addon.demo import fig5, street
    street.build_street_scene(scene)
    scene.rain.sky_illuminance = fig5.SKY_LUX
    scene.rain.lattice_spacing = fig5.LATTICE_SPACING
    fig5._apply(scene, fig5.CASES[2][2])
    fig5._render_settings(scene, fig5.FULL)
    assert fig5.FULL.resolution == (1280, 720)
    # The demo's camera: a 1/1000 s shutter through motion_blur_shutter, Cycles blur off.
    assert not scene.render.use_motion_blur
    assert exposure(scene) == pytest.approx(fig5.SHUTTER_S, rel=1e-6)
    api.bake_ambient_map(scene, progress=lambda f, m: None)
    api.build_streaks(scene)
    d = api.streaks_for_frame(scene, 1)
    P, E = d["positions"], d["E_R"]
    assert len(P) > 500
    assert d["exposure"] == pytest.approx(fig5.SHUTTER_S, rel=1e-6)
    # Time coverage at 1/1000 s: a 2 mm drop at 6.5 m/s covers a pixel D / (v T) = 0.31 of
    # the shutter, so alpha = r 0.31 = 0.15 (resolved drops: D / width = 1); the median over
    # 0.5-6 mm drops within 0.3 of that (it was 0.007 at the default 1/48 s).
    r = scene.rain.drop_reflectance
    assert 0.7 * 0.31 * r < np.median(d["opacity"]) < 1.3 * 0.31 * r
    assert not fig5._under_cover(P).any()
    # The map at 0.5 m against ray casts at the drops (the bake's own RMS target is 0.5% of E;
    # allow 2% of E per drop for interpolation across the eaves).
    Ed = api.sky_illuminance(P[:200], scene)
    E_open = api.sky_illuminance(np.array([[0.0, 30.0, 1.6]]), scene)[0]
    assert np.max(np.abs(E[:200] - Ed)) < 0.02 * scene.rain.sky_illuminance
    eaves = P[:, 0] > street.ARCADE_EDGE_X - 0.5
    open_ = P[:, 0] < street.ARCADE_EDGE_X - 2.5
    assert eaves.sum() > 10 and open_.sum() > 10
    assert np.median(E[eaves]) < 0.9 * np.median(E[open_])
    assert np.median(E[open_]) <= 1.05 * E_open


# --- The demo end to end (tiny) -------------------------------------------------------------

def test_quick_demo_end_to_end(addon, tmp_path):
    import json
    import os

    from rain_addon.demo import fig5
    s = fig5.run(str(tmp_path), quick=True)
    for f in ("fig5_a.png", "fig5_b.png", "fig5_c.png", "fig5_d.png", "fig5_contact_sheet.png",
              "fig5_c_streak_light.png",
              "summary.json", "summary.txt", "animation_c/c_0001.png", "animation_c/c_0002.png",
              "night_e.png", "night_f.png"):
        assert os.path.isfile(tmp_path / f), f
    # The night shot (issue 15): the dusk preset's sky, the lamps in the scene, its own film.
    import bpy

    from rain_addon import api
    from rain_addon.demo import night
    n = s["night"]
    assert n["sky_lux"] == pytest.approx(22.3) and n["exposure_ev"] == night.NIGHT_EXPOSURE_EV
    assert {lt.name for lt in api.scene_lights(bpy.context.scene)} == {
        "Street Lamp 1", "Street Lamp 2", "Street Lamp 3", "Shop Window"}
    with open(tmp_path / "summary.json") as fh:
        assert json.load(fh)["cases"].keys() == {"a", "b", "c", "d"}
    c, d, a, b = (s["cases"][k] for k in "cdab")
    # One film exposure for all four (a photographer's choice for (a)), never per rain rate.
    assert s["exposure_ev"] == fig5.DEMO_EXPOSURE_EV
    # The world is the map's light: E_soc is the dry open ground's light, so the open street
    # (1.6 m up) gets F(x) / F(x_dry) of E: 1.0006 in (a) (no rain), 0.481 in (d) and 0.107
    # in (c), F the CIE sky's share through optical depth x (exponential integrals,
    # scenes.py); the conventional (b) has the full sky E too, plus its bright streaks.
    # rel 1e-6: the scene's settings are float32, the two quadratures agree to 1e-13.
    from .scenes import cie_open_fraction, rain_optical_depth
    dry = cie_open_fraction(rain_optical_depth(0.0))
    o = {k: s["cases"][k]["open_sky_lux"] / fig5.SKY_LUX for k in "acd"}
    np.testing.assert_allclose(
        [o["a"], o["d"], o["c"]],
        [cie_open_fraction(rain_optical_depth(R, z=1.6)) / dry
         for R in (0.0, fig5.MODERATE_RAIN, fig5.HEAVY_RAIN)], rtol=1e-6)
    assert c["mean_luminance"] < d["mean_luminance"] < a["mean_luminance"] <= b["mean_luminance"]
    # Light ratios 0.48 and 0.11 (plus the airlight; the AgX curve bends them). Not tightened:
    # these are means of 8-bit AgX display values, and each pixel's light ratio depends on
    # what its surface sees of the sky (the rain dims low sky most) plus its depth's airlight,
    # so no closed form reaches them; the light itself is checked exactly above (open_sky_lux).
    assert 0.3 < d["mean_luminance"] / a["mean_luminance"] < 0.7
    assert c["mean_luminance"] / a["mean_luminance"] < 0.2
    # The far building (250 m): haze scales its window contrast by e^(-sigma d), 0.32 at 50 mm/h
    # and 0.77 at 4 mm/h (power law + 0.26/km aerosol), and the darker light scales it too;
    # its RMS contrast (std / mean) drops by the haze alone: about T / (T + (1 - T) A / I0),
    # measured 0.38 (c) and 0.90 (d) of (a) here, 0.36 and 0.73 at 640x360.
    assert c["far_window_contrast"] < 0.7 * a["far_window_contrast"]
    assert c["far_window_contrast"] < d["far_window_contrast"]
    assert s["checks"]["far_rms_contrast_c_over_a"] < 0.7
    assert c["far_rms_contrast"] < d["far_rms_contrast"]
    # Under the closed shelter roof and in the covered passage no sky is seen.
    probes = c["probes_lux"]["direct"]
    assert probes["under_roof"] < 1e-3 * fig5.SKY_LUX
    assert probes["in_passage"] < 7e-3 * fig5.SKY_LUX
    assert s["bake"]["error_rms"] < 0.01
    assert s["animation"]["frames"] == [1, 2]
    # One fast shutter for every image, read by the streak layer; Cycles motion blur off.
    assert s["shutter_s"] == pytest.approx(fig5.SHUTTER_S, rel=1e-6)
    assert s["motion_blur_shutter_frames"] == pytest.approx(fig5.SHUTTER_S * 24, rel=1e-6)
    assert not s["use_motion_blur"] and s["checks"]["motion_blur_off"]
    for k in "abcd":
        assert s["cases"][k]["shutter_s"] == pytest.approx(fig5.SHUTTER_S, rel=1e-6)
    for k in "bcd":
        assert s["cases"][k]["drops_frame1"]["exposure_s"] == pytest.approx(fig5.SHUTTER_S,
                                                                            rel=1e-6)
        # At 64x36 no drop is resolved (a drop must cover a pixel: drops_frame1 is 0), so the
        # streak layer must leave the picture exactly as it is without it: its film, passes
        # and alpha-over add nothing by themselves.
        assert s["cases"][k]["drops_frame1"]["drops"] == 0
        assert s["cases"][k]["streak_visibility"]["all"]["max_change"] == 0.0
    text = (tmp_path / "summary.txt").read_text()
    assert "bake" in text and "per frame" in text and "1/1000 s" in text


def test_demo_command_line_refuses_bad_options(capsys):
    from rain_addon.demo.__main__ import main
    for bad in (["--resolution", "3x3"], ["--resolution", "wide"], ["--samples", "0"]):
        with pytest.raises(SystemExit) as e:
            main(bad)
        assert e.value.code == 2
        assert "error: argument" in capsys.readouterr().err

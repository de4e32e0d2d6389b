"""Independent references for the sky light with rain (issue 16): closed forms integrated by
quadrature (tests/closed_forms.py, written from the CIE formula and exp(-sigma s), not from
rain_addon's code) and Cycles' own path-traced light, against the direct ray-cast estimate
(api.sky_illuminance) and the baked maps.

Every cast-against-closed-form test elsewhere runs without extinction, where the rain's tau
drops out; here the rain is on, so an estimator that lost tau (tau = 1) is off by 2-4% of
E_open ('wall 2 m up') and 5-27% (the others) at these points."""

import numpy as np
import pytest

from tests import closed_forms as cf
from tests.blender.city import region_points
from rain_addon import api

from . import scenes
from .test_sky_illuminance import TOL  # fraction of E_open per direction count


def _wall(scene, y0, y1, h, name="Wall"):
    return scenes.box(scene, name, (-2000.0, y0, 0.0), (2000.0, y1, h))


def _open_wall(x, hw):
    b, kinks = cf.wall(x, hw)
    return (lambda mu: 1.0 - b(mu)), kinks


def _shaft(scene, w, top):
    """A closed square shaft |x|, |y| < w from z = 0 to top, open at the top (walls and floor)."""
    v = [(x, y, z) for x in (-w, w) for y in (-w, w) for z in (0.0, top)]
    f = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4)]
    return scenes.mesh_object(scene, "Shaft", v, f)


# name: (build(scene), point, visible(mu) and kinks relative to the point)
CASES = {
    # a roof 3 m up over y > 1.5: the point 1.5 m outside its edge
    "roof edge beside": (lambda s: scenes.plane(s, "Roof", (-1000, 1.5), (1000, 1000), 3.0),
                         (0.0, 0.0, 0.0), cf.half_plane(3.0, 1.5)),
    # the same roof over y > -1: the point 1 m in under it
    "roof edge under": (lambda s: scenes.plane(s, "Roof", (-1000, -1.0), (1000, 1000), 3.0),
                        (0.0, 0.0, 0.0), cf.half_plane(3.0, -1.0)),
    "wall": (lambda s: _wall(s, 0.0, 0.5, 10.0), (0.0, -4.0, 0.0), _open_wall(4.0, 10.0)),
    # 2 m up: tau is that of the shorter path from z = 2 to the cloud base
    "wall 2 m up": (lambda s: _wall(s, 0.0, 0.5, 10.0), (0.0, -1.0, 2.0), _open_wall(1.0, 8.0)),
    "canyon": (lambda s: (_wall(s, 0.0, 0.5, 12.0, "A"), _wall(s, -8.5, -8.0, 8.0, "B")),
               (0.0, -3.0, 0.0), cf.walls((3.0, 12.0), (5.0, 8.0))),
    "roof disc": (lambda s: scenes.disc(s, "Roof", 2.0, 3.0), (0.0, 0.0, 0.0), cf.disc(2.0, 3.0)),
    "shaft": (lambda s: _shaft(s, 3.0, 8.0), (0.0, 0.0, 2.5), cf.square_opening(3.0, 5.5)),
}


def test_quadrature_converges_and_matches_the_dry_closed_forms():
    """The reference itself: converged (64 and 512 nodes per piece agree to 1e-9 of E), and
    without extinction it gives the 1-D closed forms of tests/blender/test_sky_illuminance.py
    (integrated over azimuth there, over the zenith angle here) and the exact half sky."""
    from .test_sky_illuminance import E, disc_blocked, wall_blocked

    class Dry:
        rain_rate = aerosol_extinction = 0.0
        sky_illuminance, sky_reference, ground_level = E, "GROUND", 0.0
        extinction_model, extinction_a, extinction_b, extinction_linear = "POWER", .3, .7, .1
        cloud_base_model, cloud_base_height = "POWER", 1000.0

    wet = type("Wet", (Dry,), {"rain_rate": 50.0, "aerosol_extinction": 0.26})
    for name, (_, P, (v, k)) in CASES.items():
        a, b = cf.Sky(wet, n=64).E(P[2], v, k), cf.Sky(wet, n=512).E(P[2], v, k)
        assert abs(a - b) < 1e-9 * E, name
    sky = cf.Sky(Dry)
    assert sky.E_open(0.0) == pytest.approx(E, rel=1e-12)
    for x, h in [(1.0, 10.0), (4.0, 10.0), (25.0, 30.0)]:
        assert sky.E(0.0, *_open_wall(x, h)) == pytest.approx(E - wall_blocked(x, h), abs=1e-4)
    for a, h in [(2.0, 3.0), (10.0, 2.5)]:
        assert sky.E(0.0, *cf.disc(a, h)) == pytest.approx(E - disc_blocked(a, h), rel=1e-9)
    assert sky.E(0.0, *cf.half_plane(3.0, 0.0)) == pytest.approx(E / 2, rel=1e-12)
    assert sky.E(0.0, *cf.square_opening(1e6, 1.0)) == pytest.approx(E, rel=1e-9)


@pytest.mark.parametrize("model", ["POWER", "LINEAR", "FIXED", "CLOUD_BASE"])
@pytest.mark.parametrize("rate", [0.0, 4.0, 50.0])
def test_open_sky_matches_the_quadrature(scene, rate, model):
    """E_open(z), the exact open-sky value the estimator scales by, against the quadrature of
    the attenuated sky (both converged: 1e-9)."""
    from rain_addon.physics.sky import open_sky_illuminance
    s = scene.rain
    s.rain_rate = rate
    if model == "LINEAR":
        s.extinction_model = "LINEAR"
    elif model == "FIXED":
        s.cloud_base_model, s.cloud_base_height = "FIXED", 700.0
    elif model == "CLOUD_BASE":
        s.sky_reference = "CLOUD_BASE"
    s.ground_level = 12.0
    sky = cf.Sky(s)
    z = np.array([12.0, 20.0, 300.0, 2500.0])
    np.testing.assert_allclose(open_sky_illuminance(z, api.params_from_scene(scene)),
                               [sky.E_open(v) for v in z], rtol=1e-9)


@pytest.mark.parametrize("directions", [384, 4096])
@pytest.mark.parametrize("rate", [4.0, 50.0])
@pytest.mark.parametrize("case", list(CASES))
def test_direct_estimate_in_rain_matches_the_closed_form(scene, case, rate, directions):
    """api.sky_illuminance by BVHTree casts against the quadrature, rain on (default aerosol):
    within the estimator's measured worst error at that direction count (TOL)."""
    build, P, (v, kinks) = CASES[case]
    scene.rain.rain_rate = rate
    build(scene)
    sky = cf.Sky(scene.rain)
    ref = sky.E(P[2], v, kinks)
    got = api.sky_illuminance([P], scene, directions=directions)[0]
    err = (got - ref) / sky.E_open(P[2])
    assert abs(err) <= TOL[directions], (got, ref, f"{err:+.3%}")


def test_cycles_probe_under_a_roof_edge_in_rain_matches_the_estimate(scene, tmp_path):
    """Cycles' own path tracing of the add-on's world (api.setup_sky_world) on a white
    Lambertian probe at ground level, under a black roof whose edge crosses the probe's view,
    at 50 mm/h: only direct sky light reaches the probe (the roof reflects nothing), and a
    white Lambertian surface has radiance E / (110 pi) (photometry.py), so each EXR pixel
    (linear) gives the irradiance at the probe point under it, with the roof and the rain
    layer's tau as Cycles integrates them. api.sky_illuminance (4096 directions) must agree, row
    by row of the probe (the roof edge runs along the rows: E falls from 0.88 to 0.37 E_open
    across them).

    Noise: 8 x 8 pixels x 256 samples. Measured over Cycles seeds 0-7, a pixel scatters by
    0.56-0.72% of E_open around the estimate, a row mean (8 pixels) by 0.14-0.32% (worst row
    0.72% off), the probe mean by 0.07-0.09% (-0.15% to +0.07% off; their mean -0.03%: no bias
    between the two); the estimate's own error at 4096 directions is below 0.28% (TOL). So the
    rows must agree within 1.2% (4 x 0.32% + 0.28%), the mean within 0.6% (4 x 0.09% +
    0.28%), and the scatter must stay below 1% a pixel for those bounds to hold. Losing the
    rain's tau in the estimate moves the rows by -11% to +4.5% of E_open, the mean by -4.6%."""
    from rain_addon.physics import photometry
    scene.rain.rain_rate = 50.0
    h, edge, n, half = 0.5, 0.1, 8, 0.2
    probe = scenes.plane(scene, "Probe", (-1, -1), (1, 1), 0.0)
    probe.data.materials.append(scenes.diffuse_material("White", 1.0))
    roof = scenes.plane(scene, "Roof", (-100, edge), (100, 100), h)  # over y > 0.1, 0.5 m up
    roof.data.materials.append(scenes.diffuse_material("Black", 0.0))
    api.setup_sky_world(scene)
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device, c.samples, c.seed = "CPU", 256, 0
    c.use_denoising = c.use_adaptive_sampling = False
    c.filter_width = 0.01  # each pixel sees the probe point under its centre
    r = scene.render
    r.resolution_x = r.resolution_y = n
    r.resolution_percentage = 100
    r.image_settings.file_format, r.image_settings.color_depth = "OPEN_EXR", "32"
    cam = scenes.camera(scene, location=(0.0, 0.0, 0.25), rotation=(0.0, 0.0, 0.0))  # down
    cam.data.type, cam.data.ortho_scale = "ORTHO", 2 * half  # under the roof: sees the probe
    px = scenes.render_exr(scene, tmp_path / "probe.exr")[..., :3].astype(np.float64)
    E_cycles = px.mean(axis=2) * photometry.LUMINOUS_EFFICACY * np.pi  # rows: y up
    t = (np.arange(n) + 0.5) / n * 2 * half - half
    X, Y = np.meshgrid(t, t)
    P = np.stack([X.ravel(), Y.ravel(), np.zeros(n * n)], axis=-1)
    E_est = api.sky_illuminance(P, scene, directions=4096).reshape(n, n)
    sky = cf.Sky(scene.rain)
    Eo = sky.E_open(0.0)
    d = (E_cycles - E_est) / Eo
    assert d.std(ddof=1) < 0.01, d.std(ddof=1)
    np.testing.assert_allclose(E_cycles.mean(axis=1), E_est.mean(axis=1), atol=0.012 * Eo)
    assert abs(d.mean()) < 0.006, d.mean()
    # and the closed form (roof edge at edge - y from each row) agrees with both
    ref = np.array([sky.E(0.0, *cf.half_plane(h, edge - y)) for y in t])
    np.testing.assert_allclose(E_est.mean(axis=1), ref, atol=TOL[4096] * Eo)
    np.testing.assert_allclose(E_cycles.mean(axis=1), ref, atol=0.01 * Eo)


@pytest.mark.parametrize("rate", [4.0, 50.0])
@pytest.mark.parametrize("mode", ["UNIFORM", "ADAPTIVE"])
def test_map_by_a_wall_in_rain_matches_the_closed_form(scene, mode, rate):
    """A map baked in front of a long 10 m wall (2 m lattice, the add-on's other defaults, rain
    on), sampled at 400 random points of its region, against the quadrature at each point: an
    independent reference for the map (bench/city.py's dense reference is the same estimator
    with more directions, blind to a bias of that estimator), and for the bake's own estimate.

    Measured over seeds 0-7 (python -m bench.bench_error_estimate, fractions of E_open at the
    ground):
    adaptive RMS 0.17-0.34%, worst 0.8-1.5%, mean -0.04 to -0.15%; uniform RMS 1.0-1.4%, worst
    8.5-12% (in the cells next to the wall, whose lattice points on the face see half the sky,
    and E climbs steeply from there), mean -0.4 to -0.65% (the trilinear chords sag under the
    concave E(y)). Bounds: RMS and |mean| below 1.5x the largest measured. The estimate over
    the error against the closed form read 1.08-1.41x, inside test_adaptive_bake.ESTIMATE_BAND
    (0.8-1.7x, which an estimate off by x2 or x0.55 leaves). Losing the rain's tau shifts the
    mean by -4.6% (4 mm/h) to -7% (50 mm/h)."""
    from .test_adaptive_bake import ESTIMATE_BAND
    s = scene.rain
    s.rain_rate, s.map_mode, s.lattice_spacing = rate, mode, 2.0
    H = 10.0
    _wall(scene, 0.0, 0.5, H)
    bounds = ((-6.0, -12.0, 0.5), (6.0, -0.2, 8.0))
    amap = api.bake_ambient_map(scene, bounds=bounds)
    Q = region_points(400, bounds, seed=5)
    sky = cf.Sky(s)
    ref = np.array([sky.E(q[2], *_open_wall(-q[1], H - q[2])) for q in Q])
    Eo = sky.E_open(0.0)
    e = (amap.sample(Q) - ref) / Eo
    rms, mean = float(np.sqrt(np.mean(e ** 2))), float(e.mean())
    est = amap.info["error_rms"] * s.sky_illuminance / Eo
    print(f"{mode} {rate} mm/h: rms {rms:.3%} max {np.abs(e).max():.3%} mean {mean:+.3%} "
          f"estimate {est:.3%} ({est / rms:.2f}x)")
    rms_max, mean_max = {"UNIFORM": (0.021, 0.0097), "ADAPTIVE": (0.0051, 0.0023)}[mode]
    assert rms <= rms_max and abs(mean) <= mean_max, (rms, mean)
    lo, hi = ESTIMATE_BAND
    assert lo * rms <= est <= hi * rms, (est, rms)

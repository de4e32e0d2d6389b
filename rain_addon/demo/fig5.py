"""The paper's Fig. 5 on the built-in street: four renders, contact sheet, animation, summary.

(a) the overcast street without rain (the background), (b) the conventional method (constant
white light on every streak, r = 0.5, no haze), (c) the proposed method in heavy rain, (d) the
proposed method at the paper's 4 mm/h. Everything goes through rain_addon.api and Scene.rain;
this module only sets the scene up and runs the cases; render.py renders with Cycles on the
CPU, measure.py measures, summary.py writes the summary.

Light and exposure: the world is the same light as the map (blender/world.py). E_soc is what
the open ground gets on a dry day (sky_reference 'GROUND'), so the open street of (a) (no rain)
is lit by E, (d) (4 mm/h) by 0.48 E, (c) (50 mm/h) by 0.11 E, and (b), the paper's earlier
method with no rain model, by E too. All four images share ONE film exposure, DEMO_EXPOSURE_EV,
the add-on's fixed exposure: never per image or rain rate, so heavier rain really renders
darker.

Camera: every still and the animation of (c) are photographed with one fast shutter,
SHUTTER_S = 1/1000 s, as a rain photographer would (set through
scene.render.motion_blur_shutter, which the streak layer reads as its exposure T; Cycles
motion blur stays off, so it sets the streaks only). A streak's per-pixel time coverage is
D / (v T): 0.31 for a 2 mm drop at 1/1000 s, against 0.015 at Blender's default half-frame
shutter (1/48 s at 24 fps), too faint to see in an 8-bit picture.
At 1280x720 (FULL) the near region, where drops are resolved, reaches the arcade's eaves. The
streaks keep alpha = r D / (v T) and I_R = k E_R: no gain.

Why (c)'s streaks stay subtle even so (its figures are in summary.txt): (c) is lit by 0.11 E
and shown at (a)'s exposure; a streak changes a pixel by alpha (k E_R - background), so by the
arcade, where E_R is lower, the streaks are dimmer in their own light yet change the picture
more over the arcade's dark interior than over the brighter asphalt. No drop falls under the
arcade ceiling or the shelter roof (the rain-shadow map); the shelter is outside the view.

Then the night shot (night.py): the same street at dusk with three lamps and a shop window,
night_e.png (streaks lit by the sky alone) and night_f.png (by the lamps too).

Written to out_dir: fig5_a..d.png, night_e/f.png, fig5_contact_sheet.png (3x2 with captions),
fig5_c_streak_light.png (a diagnostic: every streak of (c)'s frame 1 as a line coloured by its
E_R over (a)'s darkened picture of the same frame), animation_c/c_0001.png... (frames of (c)),
summary.json and summary.txt (bake time and error estimate per bake, drops per frame with the
streaks' width, length and alpha, per-frame wall and CPU seconds of background, haze and
streaks, and the measured checks: mean luminance, the far building's window and RMS contrast
and the sky above it, E_R by the arcade and in the open, and what the streak layer changes in
(b), (c) and (d): the share of pixels changed by >= 1, 3, 6 /255 and, at each drop's pixel,
the change, background and streak light by the arcade and in the open).

Order of work: (a) first, with neither haze node nor streak layer (the background's cost);
then (c)'s map, haze, one haze-only render for the timing, the streak layer, (c) and its
animation; then (b) and (d) (its own bake). (b), (c) and (d) are each also rendered once with
the streak layer emptied (the reference for what the streaks change); bench/report.md gives
the run's time.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np

from . import night, sheet, street
from .measure import (  # noqa: F401 - fig5's names from before the split into modules
    CHANGE_LEVELS, _drop_stats, _field, _in_open, _near_arcade, _under_cover, far_building_box,
    image_stats, load_png, luminance, sky_box, streak_contrast, streak_light_figure,
    streak_visibility,
)
from .render import (  # noqa: F401
    _animation, _FrameTimer, _render, _render_without_streaks,
)
from .summary import _write_summary, checks, format_summary  # noqa: F401


@dataclass(frozen=True)
class Quality:
    resolution: tuple[int, int]
    samples: int
    denoise: bool
    anim_frames: int
    timing_renders: bool


#: 1280x720: the near region (drops resolved at >= 1 pixel) reaches 6.5 m and the arcade's
#: eaves (~1,650 drops per frame at 50 mm/h; 640x360 had 225, ending 3 m away). 8 samples with
#: OIDN keep the run to minutes on two cores (the overcast light is smooth).
FULL = Quality(resolution=(1280, 720), samples=8, denoise=True, anim_frames=6,
               timing_renders=True)
QUICK = Quality(resolution=(64, 36), samples=2, denoise=False, anim_frames=2,
                timing_renders=True)

#: Rain rate (mm/h) of the heavy rain of (b) and (c), and the paper's moderate rain of (d).
HEAVY_RAIN = 50.0
MODERATE_RAIN = 4.0
#: Unobstructed overcast sky (lux): the AIJ "normal overcast day".
SKY_LUX = 15000.0
#: The demo's one film exposure (view exposure, stops) for all four images: the add-on's fixed
#: photometry.EXPOSURE_EV = -5 that api.setup_sky_world sets. (a)'s open street gets 15 klx, a
#: white plane 15000 / (110 pi) = 43 W m^-2 sr^-1, 1.36 after -5 EV, so under AgX the plaster
#: (albedo 0.55) is a light tone and the asphalt (0.10) a dark one.
DEMO_EXPOSURE_EV = -5.0
#: The demo camera's shutter (s) for all four stills and the animation of (c), set through
#: scene.render.motion_blur_shutter (frames = SHUTTER_S * fps), which the streak layer reads as
#: its exposure T (blender/streaks.py exposure()); Cycles motion blur stays off, so the shutter
#: sets the streaks only. A rain photographer's fast shutter: a streak's per-pixel time
#: coverage is D / (v T) (Garg & Nayar), 0.31 for a 2 mm drop (6.5 m/s) at 1/1000 s against
#: 0.015 at the default half-frame 1/48 s, while its vT + D = 8.5 mm still draws a short streak
#: (median 5.5 px at 1280x720, drops 0.5-6.5 m away) rather than a frozen dot. Tried at
#: 1280x720: 1/250 and 1/500 s change (c)'s PNG by up to 6/255 and 11/255 (0.00% and 0.07% of
#: its pixels by >= 6/255), 1/1000 s by up to 15/255 (0.57%); at 1/2000 s the 2 mm drop's
#: streak would be only vT + D = 2.6 D long, a dot. (b)'s streaks stay bright (alpha 0.5),
#: shorter.
SHUTTER_S = 1.0 / 1000.0
#: Map lattice spacing (m). The streaks' near region is only a few metres deep at these
#: resolutions (a 6 mm drop covers one pixel out to 6.5 m at 1280 px), so a fine lattice is cheap
#: and resolves the eaves of the arcade.
LATTICE_SPACING = 0.5

#: (key, caption, Scene.rain settings)
CASES = (
    ("a", "(a) Overcast sky, no rain",
     {"rain_rate": 0.0, "method": "PHYSICAL", "use_haze": False, "use_streaks": False}),
    ("b", f"(b) Conventional: constant white light, r=0.5, no haze, {HEAVY_RAIN:g} mm/h",
     {"rain_rate": HEAVY_RAIN, "method": "CONVENTIONAL", "use_haze": True, "use_streaks": True}),
    ("c", f"(c) Proposed, heavy rain {HEAVY_RAIN:g} mm/h",
     {"rain_rate": HEAVY_RAIN, "method": "PHYSICAL", "use_haze": True, "use_streaks": True}),
    ("d", f"(d) Proposed, moderate rain {MODERATE_RAIN:g} mm/h",
     {"rain_rate": MODERATE_RAIN, "method": "PHYSICAL", "use_haze": True, "use_streaks": True}),
)


def _log(msg: str) -> None:
    print(f"Ambient Rain demo: {msg}", file=sys.stderr, flush=True)


# --- Set-up ---------------------------------------------------------------------------------

def ensure_addon():
    """Register the add-on in this process (isolated user folders if none are set)."""
    if "BLENDER_USER_RESOURCES" not in os.environ:
        import tempfile
        os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="rain_demo_user_")
    import bpy
    if not hasattr(bpy.types.Scene, "rain"):
        import importlib
        importlib.import_module(__package__.rpartition(".")[0]).register()
    return bpy


def _render_settings(scene, q: Quality) -> None:
    r = scene.render
    r.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = q.samples
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.seed = 0
    scene.cycles.use_denoising = q.denoise
    if q.denoise:
        scene.cycles.denoiser = "OPENIMAGEDENOISE"
        scene.cycles.denoising_input_passes = "RGB_ALBEDO_NORMAL"
        scene.cycles.denoising_prefilter = "FAST"
    scene.cycles.max_bounces = 4
    r.resolution_x, r.resolution_y = q.resolution
    r.resolution_percentage = 100
    r.threads_mode = "AUTO"
    # The streaks already are each drop's motion over the shutter; the camera's 3 m walk blurs
    # less than a pixel. So no motion blur (it costs render time with an animated camera), and
    # the shutter below sets only the streaks' exposure T.
    r.use_motion_blur = False
    r.motion_blur_shutter = SHUTTER_S * float(r.fps) / float(r.fps_base)
    s = r.image_settings
    s.media_type = "IMAGE"
    s.file_format = "PNG"
    s.color_mode = "RGB"
    s.color_depth = "8"


def _apply(scene, settings: dict) -> None:
    for k, v in settings.items():
        setattr(scene.rain, k, v)


# --- The demo ----------------------------------------------------------------------------------

def run(out_dir: str, quick: bool = False, quality: Quality | None = None) -> dict:
    """Build the street, render Fig. 5 (a)-(d), the contact sheet and an animation of (c) into
    out_dir, and write summary.json / summary.txt. Returns the summary dict."""
    bpy = ensure_addon()
    q = quality or (QUICK if quick else FULL)
    out_dir = os.path.abspath(out_dir)
    os.makedirs(os.path.join(out_dir, "animation_c"), exist_ok=True)
    t_all = time.perf_counter()

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    info, t_build = _build_scene(scene, q)
    box = far_building_box(scene, info["camera"])
    _log(f"street: {info['triangles']} triangles, built in {t_build:.2f} s; "
         f"{q.resolution[0]}x{q.resolution[1]} px, {q.samples} samples")

    summary = _summary_head(scene, q, info, t_build, box)
    demo = _Demo(scene, q, out_dir, info, box)
    _render_cases(demo, summary)
    shots = night.run(demo, summary, HEAVY_RAIN)      # last: (a)-(d) are as they were

    keys = [k for k, _, _ in CASES]
    sheet_path = os.path.join(out_dir, "fig5_contact_sheet.png")
    sheet.write_png(sheet_path, sheet.contact_sheet(
        [demo.images[k] for k in keys] + [im for im, _ in shots],
        [demo.cases[k]["caption"] for k in keys] + [c for _, c in shots], columns=2,
        scale=1 if q.resolution[0] < 320 else 2))
    summary["cases"] = {k: demo.cases[k] for k in keys}
    summary["checks"] = checks(summary)
    summary["total_s"] = time.perf_counter() - t_all
    summary["files"] = sorted(os.path.relpath(os.path.join(d, f), out_dir)
                              for d, _, fs in os.walk(out_dir) for f in fs
                              if f.endswith(".png"))
    _write_summary(out_dir, summary)
    return summary


def _build_scene(scene, q: Quality) -> tuple[dict, float]:
    """The street, the render settings, the sky world and the demo's exposure, at frame 1;
    (the builder's dict, seconds to build the street)."""
    from .. import api
    t = time.perf_counter()
    info = street.build_street_scene(scene)
    t_build = time.perf_counter() - t
    _render_settings(scene, q)
    scene.rain.sky_illuminance = SKY_LUX
    scene.rain.lattice_spacing = LATTICE_SPACING
    api.setup_sky_world(scene)
    scene.view_settings.exposure = DEMO_EXPOSURE_EV  # one exposure for all four (see above)
    # The overcast sky is smooth and fills half the view: BSDF sampling alone finds it with
    # less noise and time than the world's importance map (measured: 3.0 s against 21.5 s at
    # 640x360, 16 samples). An unbiased choice of sampling only; the world is the add-on's.
    scene.world.cycles.sampling_method = "NONE"
    scene.frame_set(1)
    return info, t_build


def _summary_head(scene, q: Quality, info: dict, t_build: float, box) -> dict:
    """The summary's settings of the run, before any case is rendered."""
    return {"quality": asdict(q), "sky_illuminance_lux": SKY_LUX,
            "lattice_spacing_m": LATTICE_SPACING, "triangles": info["triangles"],
            "build_s": t_build, "cases": {}, "far_building_box": box,
            "exposure_ev": DEMO_EXPOSURE_EV,
            "shutter_s": _shutter_s(scene),
            "motion_blur_shutter_frames": float(scene.render.motion_blur_shutter),
            "use_motion_blur": bool(scene.render.use_motion_blur),
            "view_transform": scene.view_settings.view_transform,
            "sky_box": sky_box(box)}


def _render_cases(demo: _Demo, summary: dict) -> None:
    """(a), then (c) with its map, haze and streaks, its streak-light figure and animation,
    then (b) and (d) (its own bake), in the order of the module's docstring."""
    from .. import api
    scene, q, out_dir, cases = demo.scene, demo.q, demo.out_dir, demo.cases
    # (a) is the background alone: no haze node, no streak layer yet.
    demo.render_case("a")
    _apply(scene, cases["c"]["settings"])
    summary["bake"] = cases["c"]["bake"] = _bake(scene)
    api.build_haze(scene)
    t_haze = None
    if q.timing_renders:     # (c)'s haze without the streak layer, for the per-frame costs
        scene.frame_set(1)
        hp = os.path.join(out_dir, "timing_haze_only.png")
        t_haze = _render(scene, hp)
        os.remove(hp)
    api.build_streaks(scene)
    # (c)'s reference for what the streaks change is rendered after build_streaks, like (b)'s
    # and (d)'s (build_streaks raises the transparent bounces, which moves the 1/255 noise).
    demo.render_case("c")
    summary["streak_light_figure"] = streak_light_figure(
        scene, demo.images["a"], os.path.join(out_dir, "fig5_c_streak_light.png"))
    summary["frame_costs"] = _frame_costs(scene, cases, t_haze)
    summary["animation"] = _animation(scene, out_dir, q)
    demo.render_case("b")                 # conventional: no map needed
    _apply(scene, cases["d"]["settings"])
    cases["d"]["bake"] = _bake(scene)
    demo.render_case("d")


class _Demo:
    """One run: the scene, quality, output folder, the street's dict, the far building's box,
    and per case its results (``cases``) and picture (``images``)."""

    def __init__(self, scene, q: Quality, out_dir: str, info: dict, box):
        self.scene, self.q, self.out_dir, self.info, self.box = scene, q, out_dir, info, box
        self.cases = {key: {"caption": cap, "settings": dict(st)} for key, cap, st in CASES}
        self.images = {}

    def render_case(self, key: str, without=None) -> None:
        """Render a case; with streaks, also measure what they change against ``without``
        (the same picture without the streak layer; rendered here if not given and the
        quality asks for the extra renders)."""
        scene, out_dir, case = self.scene, self.out_dir, self.cases[key]
        _apply(scene, case["settings"])
        scene.frame_set(1)
        case["use_motion_blur"] = bool(scene.render.use_motion_blur)
        case["shutter_s"] = _shutter_s(scene)
        if case["settings"]["use_streaks"]:
            case["drops_frame1"] = _drop_stats(scene, 1)
        path = os.path.join(out_dir, f"fig5_{key}.png")
        case["render_s"], case["render_cpu_s"] = _render(scene, path)
        self.images[key] = img = load_png(path)
        case.update(image_stats(img, self.box))
        if case["settings"]["use_streaks"] and without is None and self.q.timing_renders:
            without = _render_without_streaks(
                scene, os.path.join(out_dir, f"_no_streaks_{key}.png"))
        if case["settings"]["use_streaks"] and without is not None:
            case["streak_visibility"] = streak_visibility(img, without)
            case["streak_contrast"] = streak_contrast(scene, img, without)
        case["probes_lux"] = _probe_lux(scene, self.info["probes"])
        case["open_sky_lux"] = _open_sky_lux(scene)
        _log(f"{case['caption']}: {case['render_s']:.1f} s, mean luminance "
             f"{case['mean_luminance']:.4f}, far building {case.get('far_mean', 0):.4f}, "
             f"sky {case.get('sky_mean', 0):.4f}")


def _shutter_s(scene) -> float:
    """The shutter time (s) the streak layer reads from the scene (blender/streaks.py)."""
    from ..blender.camera import exposure
    return exposure(scene)


def _bake(scene) -> dict:
    from .. import api
    t = time.perf_counter()
    amap = api.bake_ambient_map(scene)
    dt = time.perf_counter() - t
    out = {"time_s": dt, "lattice": [int(n) for n in amap.shape],
           "spacing_m": [float(v) for v in amap.spacing]}
    for k, v in amap.info.items():
        if isinstance(v, (int, float, str, bool)) or v is None:
            out[k] = v
        elif k.startswith("bounds"):
            out[k] = [float(x) for x in v]
    return out


def _probe_lux(scene, probes: dict) -> dict:
    """Sky illuminance (lux) at the street's probe points: the stored map where they are
    inside it, and the direct ray cast."""
    from .. import api
    names = list(probes)
    P = np.array([probes[n] for n in names], np.float64)
    out = {"direct": dict(zip(names, map(float, api.sky_illuminance(P, scene))))}
    amap = api.ambient_map(scene)
    if amap is not None:
        out["map"] = dict(zip(names, map(float, amap.sample(P))))
    return out


def _open_sky_lux(scene, z: float = 1.6) -> float:
    """E_h (lux) of the open, unobstructed sky at height z with the scene's rain and aerosol:
    what the map, the streaks and (for the PHYSICAL method) the world take as the open sky;
    the CONVENTIONAL world lights Cycles with the full sky_illuminance."""
    from .. import api
    from ..physics.sky import open_sky_illuminance
    return float(open_sky_illuminance(np.array([z]), api.params_from_scene(scene))[0])


def _frame_costs(scene, cases: dict, t_haze: tuple[float, float] | None) -> dict:
    """Per-frame costs at frame 1, wall and CPU seconds: the background render is (a)'s (no
    haze node, no streak layer), haze is (c) without the streak layer minus that, streaks is
    (c) minus that; the drop generation (api.streaks_for_frame) is timed on its own."""
    gen = _drop_stats(scene, 1)
    a, c = cases["a"], cases["c"]
    out = {"background_s": a["render_s"], "background_cpu_s": a["render_cpu_s"],
           "render_all_s": c["render_s"], "render_all_cpu_s": c["render_cpu_s"],
           "streak_generation_s": gen["time_s"]}
    if t_haze is not None:
        out["haze_s"] = t_haze[0] - a["render_s"]
        out["haze_cpu_s"] = t_haze[1] - a["render_cpu_s"]
        out["streaks_s"] = c["render_s"] - t_haze[0]
        out["streaks_cpu_s"] = c["render_cpu_s"] - t_haze[1]
    return out

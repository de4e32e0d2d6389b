"""The paper's Fig. 5 on the built-in street: four renders, contact sheet, animation, summary.

(a) the overcast street without rain (the background), (b) the conventional method (constant
white light on every streak, r = 0.5, no haze), (c) the proposed method in heavy rain, (d) the
proposed method at the paper's 4 mm/h. Everything goes through rain_addon.api and Scene.rain;
this module only sets the scene up, renders with Cycles on the CPU, and measures.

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
shutter (1/48 s at 24 fps), which left the streaks of (c) and (d) at most 3/255 in the PNG.
At 1280x720 (FULL) the near region, where drops are resolved (a 6 mm drop covers a pixel out
to 6.5 m), reaches the arcade's eaves; at 640x360 it ended 3 m from the camera with ~14 of its
225 drops within 1 m of the arcade. Both are the demo's camera choices, no gain: the streaks
keep alpha = r D / (v T) and I_R = k E_R.

Why (c)'s streaks stay subtle even so (numbers in summary.txt): (c) is lit by 0.11 E and
shown at (a)'s exposure (mean luminance ~0.011); a streak adds alpha (k E_R - background) with
k E_R ~ 0.13 x 930 lux ~ 120 cd/m^2 and alpha ~ 0.15, a few /255 over the asphalt and the
arcade's shadow. By the arcade E_R is ~0.8 of the open street's, so the streaks there are
dimmer in their own light (alpha k E_R ~0.7 of the open's), yet over the arcade's dark
interior they change the picture more than over the brighter asphalt (~6/255 against ~4/255
at the drop's pixel): the change is alpha (k E_R - background). No drop falls under the
arcade ceiling or the shelter roof (the rain-shadow map); the shelter is outside the view.

Written to out_dir: fig5_a..d.png, fig5_contact_sheet.png (2x2 with captions),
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
the streak layer emptied (the reference for what the streaks change). ~5 min at 1280x720 with
8 samples on a shared 2-core machine.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np

from . import sheet, street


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


# --- Rendering and measuring -----------------------------------------------------------------

def _render(scene, path: str) -> tuple[float, float]:
    """Render a still to ``path``; (wall seconds, CPU seconds of this process). The CPU time
    counts every render thread and is steadier than the wall time on a shared machine."""
    import bpy
    scene.render.filepath = path
    t, c = time.perf_counter(), time.process_time()
    bpy.ops.render.render(write_still=True)
    return time.perf_counter() - t, time.process_time() - c


def load_png(path: str) -> np.ndarray:
    """(h, w, 3) display values 0..1, row 0 at the top (Blender's pixels of an 8-bit PNG are the
    stored values, no colour conversion)."""
    import bpy
    im = bpy.data.images.load(path, check_existing=False)
    try:
        w, h = im.size
        a = np.empty(w * h * 4, np.float32)
        im.pixels.foreach_get(a)
    finally:
        bpy.data.images.remove(im)
    return a.reshape(h, w, 4)[::-1, :, :3].copy()


def luminance(img: np.ndarray) -> np.ndarray:
    """Rec. 709 luminance of display values decoded from sRGB (a relative, linear measure)."""
    c = np.asarray(img, np.float64)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return lin @ np.array([0.2126, 0.7152, 0.0722])


def far_building_box(scene, cam, shrink: float = 0.15) -> tuple[int, int, int, int]:
    """Pixel box (x0, x1, y0, y1; row 0 at the top) inside the far building's facade at the
    current frame, shrunk by ``shrink`` of its size on each side."""
    bx0, bx1, by0, by1 = _far_facade_px(scene, cam)
    w, h = scene.render.resolution_x, scene.render.resolution_y
    dx, dy = (bx1 - bx0) * shrink, (by1 - by0) * shrink
    return (max(0, int(bx0 + dx)), min(w, int(math.ceil(bx1 - dx))),
            max(0, int(by0 + dy)), min(h, int(math.ceil(by1 - dy))))


def _far_facade_px(scene, cam) -> tuple[float, float, float, float]:
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector
    w, h = scene.render.resolution_x, scene.render.resolution_y
    pts = [world_to_camera_view(scene, cam, Vector((x, street.FAR_Y, z)))
           for x in (-street.FAR_HALF_WIDTH, street.FAR_HALF_WIDTH)
           for z in (0.0, street.FAR_HEIGHT)]
    xs = [p.x * w for p in pts]
    ys = [(1.0 - p.y) * h for p in pts]
    return min(xs), max(xs), min(ys), max(ys)


def sky_box(box) -> tuple[int, int, int, int]:
    """A patch of sky right above the far building: its inner width, from 0.6 of the facade
    box's height above it down to a little above its top (the box is the shrunk facade)."""
    x0, x1, y0, y1 = box
    hb = (y1 - y0) / 0.7                 # the facade's full height in pixels (shrink 0.15)
    top = y0 - 0.15 * hb                 # the facade's top row
    return (x0, x1, max(0, int(top - 0.6 * hb)), max(0, int(top - 0.1 * hb)))


def image_stats(img: np.ndarray, box) -> dict:
    """Mean luminance of the picture; of the far building: mean, window contrast (standard
    deviation of luminance over the facade, absolute: haze scales it by e^(-sigma d)) and
    RMS contrast (std / mean); mean of the sky above it."""
    Y = luminance(img)
    x0, x1, y0, y1 = box
    fac = Y[y0:y1, x0:x1]
    out = {"mean_luminance": float(Y.mean())}
    if fac.size:
        out["far_mean"] = float(fac.mean())
        out["far_window_contrast"] = float(fac.std())
        out["far_rms_contrast"] = float(fac.std() / max(fac.mean(), 1e-9))
    sx0, sx1, sy0, sy1 = sky_box(box)
    sky = Y[sy0:sy1, sx0:sx1]
    if sky.size:
        out["sky_mean"] = float(sky.mean())
    return out


def _drop_stats(scene, frame: int) -> dict:
    """Drops of a frame, from api.streaks_for_frame: count, time, the exposure T, the streaks'
    median width and length (vT + D) in pixels and alpha, and E_R in the open / by the arcade."""
    from .. import api
    from ..blender.camera import camera_model
    t = time.perf_counter()
    drops = api.streaks_for_frame(scene, frame)
    dt = time.perf_counter() - t
    P = np.asarray(_field(drops, "positions"), np.float64).reshape(-1, 3)
    E = np.asarray(_field(drops, "E_R"), np.float64).reshape(-1)
    out = {"frame": frame, "drops": len(P), "time_s": dt,
           "exposure_s": float(_field(drops, "exposure") or 0.0)}
    if len(P):
        A = np.asarray(_field(drops, "opacity"), np.float64).reshape(-1)
        if len(A) == len(P):
            out["alpha_median"] = float(np.median(A))
            out["alpha_max"] = float(A.max())
        W = np.asarray(_field(drops, "widths"), np.float64).reshape(-1)
        z = np.asarray(_field(drops, "depth"), np.float64).reshape(-1)
        V = np.asarray(_field(drops, "velocities"), np.float64).reshape(-1, 3)
        D = np.asarray(_field(drops, "diameters"), np.float64).reshape(-1)
        if len(W) == len(z) == len(V) == len(D) == len(P):
            if scene.frame_current != frame:
                scene.frame_set(frame)
            pa = camera_model(scene).pixel_angle
            length = np.linalg.norm(V, axis=1) * out["exposure_s"] + D
            out["width_px_median"] = float(np.median(W / (pa * z)))
            out["length_px_median"] = float(np.median(length / (pa * z)))
            out["depth_max_m"] = float(z.max())
    if len(P) and len(E) == len(P):
        under = _under_cover(P)
        out["drops_under_cover"] = int(under.sum())
        arcade, open_ = _near_arcade(P), _in_open(P)
        out["drops_near_arcade"], out["drops_open"] = int(arcade.sum()), int(open_.sum())
        if arcade.any():
            out["E_R_near_arcade_lux"] = float(np.median(E[arcade]))
        if open_.any():
            out["E_R_open_lux"] = float(np.median(E[open_]))
    return out


def _near_arcade(P: np.ndarray) -> np.ndarray:
    """Drops within 1 m of the arcade's street face (x > 4.5 m), by its eaves (none are under
    its ceiling: the rain-shadow map removes them)."""
    return (P[:, 0] > street.ARCADE_EDGE_X - 1.0) & ~_under_cover(P)


def _in_open(P: np.ndarray) -> np.ndarray:
    """Drops 2.5 m or more from the arcade's face, over the carriageway (x < 3 m)."""
    return P[:, 0] < street.ARCADE_EDGE_X - 2.5


def _field(drops, name):
    if isinstance(drops, dict):
        return drops.get(name, ())
    return getattr(drops, name, ())


def _under_cover(P: np.ndarray) -> np.ndarray:
    """Points below the arcade ceiling or the shelter roof (where no rain can fall)."""
    a0, a1 = street.ARCADE_Y
    arc = ((P[:, 0] > street.ARCADE_EDGE_X) & (P[:, 1] > a0) & (P[:, 1] < a1)
           & (P[:, 2] < street.ARCADE_H))
    (sx0, sy0), (sx1, sy1), sh = street.SHELTER
    sh_ = ((P[:, 0] > sx0) & (P[:, 0] < sx1) & (P[:, 1] > sy0) & (P[:, 1] < sy1)
           & (P[:, 2] < sh))
    return arc | sh_


#: Changes of 8-bit display value the summary counts: any (1/255), faint (3/255) and plain to
#: see on a dark background (6/255).
CHANGE_LEVELS = (1, 3, 6)


def streak_visibility(with_streaks: np.ndarray, without: np.ndarray) -> dict:
    """How much the streak layer changes a picture: the share of pixels whose 8-bit value
    changes by at least 1, 3 and 6 /255 (in any channel), and the mean and largest change of
    display value, for the left (open street) and right (arcade side) halves and the whole."""
    dv = np.abs(np.asarray(with_streaks, np.float64) - np.asarray(without, np.float64)).max(axis=2)
    w = dv.shape[1]
    out = {}
    for name, part in (("all", dv), ("left", dv[:, : w // 2]), ("right", dv[:, w // 2:])):
        out[name] = {"changed_frac": float((part >= 0.5 / 255).mean()),
                     "mean_change": float(part.mean()), "max_change": float(part.max())}
        for n in CHANGE_LEVELS[1:]:
            out[name][f"changed_{n}_frac"] = float((part >= (n - 0.5) / 255).mean())
    return out


def streak_contrast(scene, with_streaks: np.ndarray, without: np.ndarray, frame: int = 1) -> dict:
    """What each streak of a frame does to the picture, by the arcade and in the open: at the
    pixel of each drop's centre, the 8-bit change of display value (largest channel) and the
    background there (the picture without streaks, Rec. 709 luma of the display values, 0-255),
    with the drops' E_R, alpha and streak light alpha k E_R (cd/m^2, what the streak adds over
    a black background); medians per region and the share of drops changing their pixel by
    >= 3/255. The change is alpha (k E_R - background radiance): a dimmer streak can still show
    more over a darker background."""
    from .. import api
    from ..blender.camera import camera_model
    scene.frame_set(frame)
    cam = camera_model(scene)
    d = api.streaks_for_frame(scene, frame)
    P = np.asarray(d["positions"], np.float64).reshape(-1, 3)
    out = {}
    if not len(P):
        return out
    E = np.asarray(d["E_R"], np.float64)
    A = np.asarray(d["opacity"], np.float64)
    light = A * np.asarray(d["emission"], np.float64)
    h, w = without.shape[:2]
    px, _ = cam.project(P)
    col = np.clip(np.floor(px[:, 0]).astype(int), 0, w - 1)
    row = np.clip(np.floor(h - px[:, 1]).astype(int), 0, h - 1)
    dv = 255.0 * np.abs(np.asarray(with_streaks, np.float64)
                        - np.asarray(without, np.float64)).max(axis=2)[row, col]
    bg = 255.0 * (np.asarray(without, np.float64)[row, col] @ np.array([0.2126, 0.7152, 0.0722]))
    for name, m in (("arcade", _near_arcade(P)), ("open", _in_open(P)),
                    ("all", np.ones(len(P), bool))):
        if m.any():
            out[name] = {"drops": int(m.sum()), "E_R_lux": float(np.median(E[m])),
                         "alpha": float(np.median(A[m])),
                         "streak_light_cd_m2": float(np.median(light[m])),
                         "background_255": float(np.median(bg[m])),
                         "change_255": float(np.median(dv[m])),
                         "change_max_255": float(dv[m].max()),
                         "visible_3_frac": float((dv[m] >= 2.5).mean())}
    return out


def streak_light_figure(scene, base: np.ndarray, path: str, frame: int = 1) -> dict:
    """A diagnostic picture of what the streaks are lit by: a darkened picture of the frame
    (the demo passes (a), same camera and frame, as (c) itself is dark), each streak of the
    frame drawn as a 1-pixel line from its start to its end over the shutter, coloured by its
    E_R from blue (the frame's dimmest streak) to yellow (its brightest): where the streaks
    are dim or bright, which the dark composite of (c) shows only faintly."""
    from .. import api
    from ..blender.camera import camera_model
    scene.frame_set(frame)
    cam = camera_model(scene)
    d = api.streaks_for_frame(scene, frame)
    P = np.asarray(d["positions"], np.float64).reshape(-1, 3)
    V = np.asarray(d["velocities"], np.float64).reshape(-1, 3)
    E = np.asarray(d["E_R"], np.float64).reshape(-1)
    T = float(d.get("exposure", 0.0))
    img = (np.asarray(base, np.float32) * 0.35).copy()
    h = img.shape[0]
    out = {"drops": len(P)}
    if len(P):
        lo, hi = float(E.min()), float(E.max())
        v = (E - lo) / (hi - lo) if hi > lo else np.ones_like(E)
        pa, _ = cam.project(P - 0.5 * T * V)
        pb, _ = cam.project(P + 0.5 * T * V)
        # Pixel coordinates from the bottom-left corner -> rows from the top.
        pa[:, 1] = h - pa[:, 1]
        pb[:, 1] = h - pb[:, 1]
        sheet.draw_segments(img, pa, pb, sheet.ramp(v))
        out.update(E_R_min_lux=lo, E_R_max_lux=hi)
        label = f"(c) streak light E_R: blue {lo:.0f} to yellow {hi:.0f} lux"
    else:
        label = "(c) no streaks in this frame"
    sheet.draw_text(img, label, 4, 4, (1.0, 1.0, 1.0), scale=1 if img.shape[1] < 320 else 2)
    sheet.write_png(path, img)
    return out


class _FrameTimer:
    """render_pre/render_post wall times per frame of an animation render."""

    def __init__(self):
        import bpy
        self.times, self._t = {}, None
        self._h = bpy.app.handlers
        self._h.render_pre.append(self._pre)
        self._h.render_post.append(self._post)

    def _pre(self, scene, *_):
        self._t = (scene.frame_current, time.perf_counter())

    def _post(self, scene, *_):
        if self._t is not None:
            self.times[self._t[0]] = time.perf_counter() - self._t[1]

    def close(self):
        for lst, fn in ((self._h.render_pre, self._pre), (self._h.render_post, self._post)):
            if fn in lst:
                lst.remove(fn)


# --- The demo ----------------------------------------------------------------------------------

def run(out_dir: str, quick: bool = False, quality: Quality | None = None) -> dict:
    """Build the street, render Fig. 5 (a)-(d), the contact sheet and an animation of (c) into
    out_dir, and write summary.json / summary.txt. Returns the summary dict."""
    bpy = ensure_addon()
    from .. import api
    q = quality or (QUICK if quick else FULL)
    out_dir = os.path.abspath(out_dir)
    os.makedirs(os.path.join(out_dir, "animation_c"), exist_ok=True)
    t_all = time.perf_counter()

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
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
    cam = info["camera"]
    scene.frame_set(1)
    box = far_building_box(scene, cam)
    _log(f"street: {info['triangles']} triangles, built in {t_build:.2f} s; "
         f"{q.resolution[0]}x{q.resolution[1]} px, {q.samples} samples")

    summary = {"quality": asdict(q), "sky_illuminance_lux": SKY_LUX,
               "lattice_spacing_m": LATTICE_SPACING, "triangles": info["triangles"],
               "build_s": t_build, "cases": {}, "far_building_box": box,
               "exposure_ev": DEMO_EXPOSURE_EV,
               "shutter_s": _shutter_s(scene),
               "motion_blur_shutter_frames": float(scene.render.motion_blur_shutter),
               "use_motion_blur": bool(scene.render.use_motion_blur),
               "view_transform": scene.view_settings.view_transform,
               "sky_box": sky_box(box)}
    cases = {key: {"caption": cap, "settings": dict(st)} for key, cap, st in CASES}
    images = {}

    def render_case(key: str, without=None) -> None:
        """Render a case; with streaks, also measure what they change against ``without``
        (the same picture without the streak layer; rendered here if not given and the
        quality asks for the extra renders)."""
        case = cases[key]
        _apply(scene, case["settings"])
        scene.frame_set(1)
        case["use_motion_blur"] = bool(scene.render.use_motion_blur)
        case["shutter_s"] = _shutter_s(scene)
        if case["settings"]["use_streaks"]:
            case["drops_frame1"] = _drop_stats(scene, 1)
        path = os.path.join(out_dir, f"fig5_{key}.png")
        case["render_s"], case["render_cpu_s"] = _render(scene, path)
        images[key] = img = load_png(path)
        case.update(image_stats(img, box))
        if case["settings"]["use_streaks"] and without is None and q.timing_renders:
            without = _render_without_streaks(
                scene, os.path.join(out_dir, f"_no_streaks_{key}.png"))
        if case["settings"]["use_streaks"] and without is not None:
            case["streak_visibility"] = streak_visibility(img, without)
            case["streak_contrast"] = streak_contrast(scene, img, without)
        case["probes_lux"] = _probe_lux(scene, info["probes"])
        case["open_sky_lux"] = _open_sky_lux(scene)
        _log(f"{case['caption']}: {case['render_s']:.1f} s, mean luminance "
             f"{case['mean_luminance']:.4f}, far building {case.get('far_mean', 0):.4f}, "
             f"sky {case.get('sky_mean', 0):.4f}")

    # (a) is the background alone: no haze node, no streak layer yet.
    render_case("a")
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
    _streak_layer_quality(scene)
    # (c)'s reference for what the streaks change is rendered after build_streaks, like (b)'s
    # and (d)'s (build_streaks raises the transparent bounces, which moves the 1/255 noise).
    render_case("c")
    summary["streak_light_figure"] = streak_light_figure(
        scene, images["a"], os.path.join(out_dir, "fig5_c_streak_light.png"))
    summary["frame_costs"] = _frame_costs(scene, cases, t_haze)
    summary["animation"] = _animation(scene, out_dir, q)
    render_case("b")                      # conventional: no map needed
    _apply(scene, cases["d"]["settings"])
    cases["d"]["bake"] = _bake(scene)
    render_case("d")

    keys = [k for k, _, _ in CASES]
    sheet_path = os.path.join(out_dir, "fig5_contact_sheet.png")
    sheet.write_png(sheet_path, sheet.contact_sheet(
        [images[k] for k in keys], [cases[k]["caption"] for k in keys], columns=2,
        scale=1 if q.resolution[0] < 320 else 2))
    summary["cases"] = {k: cases[k] for k in keys}
    summary["checks"] = checks(summary)
    summary["total_s"] = time.perf_counter() - t_all
    summary["files"] = sorted(os.path.relpath(os.path.join(d, f), out_dir)
                              for d, _, fs in os.walk(out_dir) for f in fs
                              if f.endswith(".png"))
    _write_summary(out_dir, summary)
    return summary


def _shutter_s(scene) -> float:
    """The shutter time (s) the streak layer reads from the scene (blender/streaks.py)."""
    from ..blender import streaks as streaks_mod
    return streaks_mod.exposure(scene)


def _render_without_streaks(scene, path: str) -> np.ndarray:
    """The current case rendered with the streak layer emptied (use_streaks off), the
    reference for what the streaks change; the file is removed, the pixels returned."""
    from ..blender import streaks as streaks_mod
    scene.rain.use_streaks = False
    try:
        streaks_mod.update(scene)
        _render(scene, path)
        img = load_png(path)
        os.remove(path)
    finally:
        scene.rain.use_streaks = True
        streaks_mod.update(scene)
    return img


def _streak_layer_quality(scene) -> None:
    """No denoiser on the streak layer: OIDN would smooth away one-pixel streaks (the layer
    is emission over holdout and has no path-tracing noise to remove)."""
    from ..blender import streaks as streaks_mod
    vl = scene.view_layers.get(streaks_mod.VIEW_LAYER)
    if vl is not None and hasattr(vl, "cycles"):
        vl.cycles.use_denoising = False


def checks(s: dict) -> dict:
    """What Fig. 5 should show, as numbers from this run."""
    c, d, a = s["cases"]["c"], s["cases"]["d"], s["cases"]["a"]
    out = {"c_darker_than_d": c["mean_luminance"] < d["mean_luminance"]}
    if "far_window_contrast" in a:
        out["far_window_contrast_c_over_a"] = c["far_window_contrast"] / max(
            a["far_window_contrast"], 1e-12)
        out["far_window_contrast_d_over_a"] = d["far_window_contrast"] / max(
            a["far_window_contrast"], 1e-12)
        # RMS contrast (std / mean): the fading by the haze alone, not the darker light
        out["far_rms_contrast_c_over_a"] = c["far_rms_contrast"] / max(
            a["far_rms_contrast"], 1e-12)
        out["far_rms_contrast_d_over_a"] = d["far_rms_contrast"] / max(
            a["far_rms_contrast"], 1e-12)
    for k in "bcd":
        out[f"mean_luminance_{k}_over_a"] = s["cases"][k]["mean_luminance"] / max(
            a["mean_luminance"], 1e-12)
    dc = c.get("drops_frame1", {})
    out["drops_under_cover_c"] = dc.get("drops_under_cover")
    if "E_R_near_arcade_lux" in dc and "E_R_open_lux" in dc:
        out["E_R_arcade_over_open_c"] = dc["E_R_near_arcade_lux"] / dc["E_R_open_lux"]
    out["motion_blur_off"] = not any(s["cases"][k].get("use_motion_blur", False) for k in "abcd")
    for k in "bcd":
        sv = s["cases"][k].get("streak_visibility")
        if sv:
            out[f"streaks_{k}_changed_3_frac"] = sv["all"]["changed_3_frac"]
    sc = c.get("streak_contrast", {})
    if "arcade" in sc and "open" in sc:
        out["streak_light_arcade_over_open_c"] = (sc["arcade"]["streak_light_cd_m2"]
                                                  / max(sc["open"]["streak_light_cd_m2"], 1e-12))
    return out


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


def _animation(scene, out_dir: str, q: Quality) -> dict:
    import bpy
    f0 = scene.frame_start
    f1 = f0 + q.anim_frames - 1
    keep = (scene.frame_start, scene.frame_end, scene.render.filepath)
    drops = [_drop_stats(scene, f) for f in range(f0, f1 + 1)]
    scene.frame_start, scene.frame_end = f0, f1
    scene.render.filepath = os.path.join(out_dir, "animation_c", "c_####")
    timer = _FrameTimer()
    t = time.perf_counter()
    try:
        bpy.ops.render.render(animation=True)
    finally:
        timer.close()
        scene.frame_start, scene.frame_end, scene.render.filepath = keep
    total = time.perf_counter() - t
    return {"frames": [f0, f1], "total_s": total,
            "frame_s": {str(k): v for k, v in sorted(timer.times.items())},
            "drops": drops}


def _write_summary(out_dir: str, s: dict) -> None:
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(s, f, indent=2, default=float)
    text = format_summary(s)
    with open(os.path.join(out_dir, "summary.txt"), "w") as f:
        f.write(text)
    print(text, flush=True)


def format_summary(s: dict) -> str:
    """The summary as text (also printed)."""
    nan = float("nan")
    L = []
    q = s["quality"]
    L.append(f"Ambient Rain - Fig. 5 demo ({q['resolution'][0]}x{q['resolution'][1]} px, "
             f"{q['samples']} samples{', OIDN' if q['denoise'] else ''}, Cycles CPU)")
    L.append(f"street: {s['triangles']} triangles; sky {s['sky_illuminance_lux']:g} lux; "
             f"total {s.get('total_s', nan):.1f} s")
    for key, c in s["cases"].items():
        b = c.get("bake")
        if b:
            if b.get("kind") == "adaptive":
                grid = (f"adaptive map, cells {b.get('root_cell', nan):.2f} down to "
                        f"{b.get('min_cell', nan):.2f} m")
            else:
                grid = (f"lattice {'x'.join(map(str, b['lattice']))} at "
                        f"{b['spacing_m'][0]:g} m")
            L.append(f"bake for ({key}): {b['time_s']:.2f} s, {grid} "
                     f"({b.get('points')} points x {b.get('directions')} directions), error "
                     f"estimate {100 * b.get('error_rms', nan):.2f}% of E RMS"
                     + (f"; exact near walls: {b.get('hard_leaves')} cells, "
                        f"{100 * b.get('hard_fraction', nan):.0f}% of the region's points cast "
                        "directly" if b.get("exact") else ""))
    L.append("images (mean luminance of the picture; far building: mean, window contrast; "
             "sky above it):")
    for key, c in s["cases"].items():
        L.append(f"  {c['caption']}")
        L.append(f"     render {c['render_s']:.1f} s ({c.get('render_cpu_s', nan):.1f} s CPU), "
                 f"mean {c['mean_luminance']:.4f}; far building {c.get('far_mean', nan):.4f}, "
                 f"{c.get('far_window_contrast', nan):.4f}; sky {c.get('sky_mean', nan):.4f}")
        d = c.get("drops_frame1")
        if d:
            extra = ""
            if "E_R_near_arcade_lux" in d and "E_R_open_lux" in d:
                extra = (f"; median E_R by the arcade {d['E_R_near_arcade_lux']:.0f} lux, "
                         f"open street {d['E_R_open_lux']:.0f} lux")
            L.append(f"     drops at frame 1: {d['drops']} ({d.get('drops_under_cover', 0)} "
                     f"under a roof){extra}")
            if "alpha_median" in d:
                L.append(f"     streaks: T = 1/{1.0 / max(d['exposure_s'], 1e-12):.0f} s, "
                         f"median width {d.get('width_px_median', nan):.2f} px, length "
                         f"{d.get('length_px_median', nan):.1f} px, alpha "
                         f"{d['alpha_median']:.3f} (max {d['alpha_max']:.3f}), drops up to "
                         f"{d.get('depth_max_m', nan):.1f} m away")
    fc = s.get("frame_costs")
    if fc and "haze_s" in fc:
        L.append(f"per frame (wall / CPU s): background {fc['background_s']:.2f} / "
                 f"{fc['background_cpu_s']:.2f}, haze {fc['haze_s']:+.2f} / "
                 f"{fc['haze_cpu_s']:+.2f}, streaks {fc['streaks_s']:+.2f} / "
                 f"{fc['streaks_cpu_s']:+.2f}; drop generation "
                 f"{fc['streak_generation_s'] * 1000:.1f} ms")
    a = s.get("animation")
    if a:
        n = [d["drops"] for d in a["drops"]]
        ft = list(a["frame_s"].values())
        L.append(f"animation of (c): frames {a['frames'][0]}-{a['frames'][1]}, "
                 f"{np.mean(ft) if ft else nan:.2f} s per frame, drops per frame "
                 f"{min(n) if n else 0}-{max(n) if n else 0}")
    L.append(f"one film exposure for all four: {s.get('exposure_ev', nan):+g} EV "
             f"({s.get('view_transform', '?')})")
    L.append(f"shutter {s.get('shutter_s', nan) * 1000:.2f} ms = 1/"
             f"{1.0 / max(s.get('shutter_s', nan), 1e-12):.0f} s "
             f"(motion_blur_shutter {s.get('motion_blur_shutter_frames', nan):.3f} frames; "
             f"Cycles motion blur {'on' if s.get('use_motion_blur') else 'off'}: the shutter "
             "sets only the streaks' exposure)")
    for key, c in s["cases"].items():
        sv = c.get("streak_visibility")
        if not sv:
            continue
        lv = "/".join(str(n) for n in CHANGE_LEVELS)
        L.append(f"streak layer in ({key}): pixels of the 8-bit PNG it changes by >= {lv}/255: "
                 + "; ".join(
                     f"{k} " + "/".join(f"{100 * sv[k][f]:.2f}" for f in
                                        ("changed_frac", "changed_3_frac", "changed_6_frac"))
                     + f"% (max {255 * sv[k]['max_change']:.0f})"
                     for k in ("all", "left", "right")))
        sc = c.get("streak_contrast", {})
        parts = []
        for reg, label in (("arcade", "by the arcade"), ("open", "open street")):
            r = sc.get(reg)
            if r:
                parts.append(f"{label}: {r['drops']} drops, E_R {r['E_R_lux']:.0f} lux, alpha "
                             f"{r['alpha']:.3f}, streak light {r['streak_light_cd_m2']:.1f} "
                             f"cd/m2, background {r['background_255']:.0f}/255, change "
                             f"{r['change_255']:.1f}/255 (max {r['change_max_255']:.0f}, "
                             f"{100 * r['visible_3_frac']:.0f}% >= 3)")
        if parts:
            L.append("     at each drop's pixel, medians: " + "; ".join(parts))
    L.append("open-sky E_h at 1.6 m (world of PHYSICAL, map, streaks) / sky_illuminance: "
             + ", ".join(f"({k}) {c['open_sky_lux'] / s['sky_illuminance_lux']:.3f}"
                         for k, c in s["cases"].items() if "open_sky_lux" in c))
    ch = s.get("checks", {})
    if ch:
        L.append("checks: " + ", ".join(f"{k} = {v:.3f}" if isinstance(v, float) else f"{k} = {v}"
                                        for k, v in ch.items()))
    return "\n".join(L) + "\n"

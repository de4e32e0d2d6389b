"""What the Fig. 5 demo measures: the rendered pictures (luminance, the far building's
contrast, the sky above it, what the streak layer changes) and the drops of a frame (counts,
streak sizes, E_R by the arcade and in the open), plus the diagnostic streak-light figure."""

from __future__ import annotations

import math
import time

import numpy as np

from ..physics.lights import LUMA
from . import sheet, street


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
    with the drops' E_R, alpha and streak light alpha Y(emission) (alpha k E_R by day; cd/m^2,
    what the streak adds over a black background); medians per region and the share of drops
    changing their pixel by >= 3/255. The change is alpha (k E_R - background radiance): a
    dimmer streak can still show more over a darker background."""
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
    light = A * (np.asarray(d["emission"], np.float64).reshape(-1, 3) @ LUMA)   # RGB: luminance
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

"""The Fig. 5 demo's summary: the checks of what the figure should show, and summary.json /
summary.txt."""

from __future__ import annotations

import json
import os

import numpy as np

from .measure import CHANGE_LEVELS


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
    L += _bake_lines(s)
    L += _image_lines(s)
    L += _cost_lines(s)
    L += _streak_lines(s)
    L += _night_lines(s)
    L.append("open-sky E_h at 1.6 m (world of PHYSICAL, map, streaks) / sky_illuminance: "
             + ", ".join(f"({k}) {c['open_sky_lux'] / s['sky_illuminance_lux']:.3f}"
                         for k, c in s["cases"].items() if "open_sky_lux" in c))
    ch = s.get("checks", {})
    if ch:
        L.append("checks: " + ", ".join(f"{k} = {v:.3f}" if isinstance(v, float) else f"{k} = {v}"
                                        for k, v in ch.items()))
    return "\n".join(L) + "\n"


def _night_lines(s: dict) -> list[str]:
    """The night shot (night.py): drops in the lamps' cones and between them."""
    n = s.get("night")
    if not n:
        return []
    return [f"night shot: sky {n['sky_lux']:g} lux, {n['rain_rate']:g} mm/h, film "
            f"{n['exposure_ev']:+g} EV; {n['drops']} drops, {n['light_pairs']} drop-light pairs "
            f"lit; {n['drops_in_cones']} in a lamp's cone scatter a median "
            f"{n['median_I_lights_in_cones']:.3g} cd/m^2 toward the camera, "
            f"{n['drops_between_cones']} between the cones {n['median_I_lights_between_cones']:.3g}"
            f" (the sky's k E_R {n['median_sky_light']:.3g}); mean luminance (e) "
            f"{n['e_mean_luminance']:.4f}, (f) {n['f_mean_luminance']:.4f}"]


def _bake_lines(s: dict) -> list[str]:
    """One line per bake: time, lattice or adaptive cells, points, directions, error estimate."""
    nan = float("nan")
    L = []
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
    return L


def _image_lines(s: dict) -> list[str]:
    """Per case: render time, mean luminance, the far building and the sky; drops of frame 1."""
    nan = float("nan")
    L = ["images (mean luminance of the picture; far building: mean, window contrast; "
         "sky above it):"]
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
    return L


def _cost_lines(s: dict) -> list[str]:
    """Per-frame costs, the animation, the film exposure and the shutter."""
    nan = float("nan")
    L = []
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
    return L


def _streak_lines(s: dict) -> list[str]:
    """Per case with streaks: the share of pixels they change, and at each drop's pixel the
    medians by the arcade and in the open."""
    L = []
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
    return L

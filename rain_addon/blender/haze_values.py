"""The haze node's values: sigma, the airlight from the sky illuminance at the camera (the
stored map inside its box, else direct casts), the background depth, and for an animated camera
their per-frame keyframes (compositor.py says why keyframes, not a frame handler)."""

from __future__ import annotations

import bpy
import numpy as np

from ..physics import haze as hz
from ..physics.errors import RainError
from . import camera, map_store
from .settings import params_from_scene
from .sky_light import illuminance_at


def camera_illuminance(scene, positions) -> np.ndarray:
    """E_hv (lux) at world positions (N, 3): the stored map inside its box, else cast directly
    (one occluder for all the positions)."""
    P = np.asarray(positions, np.float64).reshape(-1, 3)
    E = np.empty(len(P))
    rest = np.ones(len(P), bool)
    amap = map_store.load_map(scene)
    if amap is not None:
        lo, hi = amap.bounds
        tol = 1e-6 * float(np.max(amap.spacing))
        inside = np.all((P >= lo - tol) & (P <= hi + tol), axis=1)
        if inside.any():
            E[inside] = amap.sample(P[inside])
        rest = ~inside
    if rest.any():
        E[rest] = illuminance_at(scene, P[rest])
    return E


def haze_values(scene, track: bool = True) -> dict:
    """The haze node's values: 'sigma' (per scene unit: sigma per metre times
    unit_settings.scale_length), 'airlight', 'background_depth' and 'E_hv' at the current frame,
    and for an animated camera (with track=True) 'frames' with per-frame 'airlight_track' and
    'background_track'. Raises RainError for invalid settings or a missing camera."""
    p = params_from_scene(scene)
    cam = scene.camera
    if cam is None or cam.type != "CAMERA":
        raise RainError("the haze needs a scene camera (its position sets the airlight)")
    scale = float(scene.unit_settings.scale_length) or 1.0
    sigma = hz.haze_extinction(p) * scale if scene.rain.use_haze else 0.0
    tr = camera.camera_track(scene) if track else None
    P = camera.camera_position(scene).reshape(1, 3)
    if tr is not None:
        P = np.concatenate([P, tr[1]])
    E = camera_illuminance(scene, P)
    v = {"sigma": sigma, "airlight": float(hz.airlight(E[0])),
         "background_depth": hz.background_threshold(cam.data.clip_end), "E_hv": float(E[0])}
    if tr is not None:
        v.update(frames=tr[0], airlight_track=hz.airlight(E[1:]), E_track=E[1:],
                 background_track=hz.background_threshold(1.0) * tr[2])
    return v


# Per-frame values are keyframes on the node's inputs, not values set by a frame handler: in an
# animation render (bpy 5.0.1) the compositor of frame N used the node values from before
# render_pre of frame N, so values set in render_pre, frame_change_pre or frame_change_post
# lagged one frame; F-curves are evaluated with the frame itself.
ANIMATED_INPUTS = (("Airlight", "airlight_track"), ("Background Depth", "background_track"))


def channelbag(tree):
    from bpy_extras import anim_utils
    ad = tree.animation_data
    if ad is None or ad.action is None:
        return None
    return anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)


def write_track(tree, node, frames, values) -> None:
    sock = node.inputs[values[0]]
    path = sock.path_from_id("default_value")
    if tree.animation_data is None or tree.animation_data.action is None:
        node["created_action"] = True
    cb = channelbag(tree)
    fc = cb.fcurves.find(path) if cb is not None else None
    if fc is None:
        sock.keyframe_insert("default_value", frame=float(frames[0]))
        fc = channelbag(tree).fcurves.find(path)
    kp = fc.keyframe_points
    kp.clear()
    kp.add(len(frames))
    kp.foreach_set("co", np.column_stack([frames, values[1]]).astype(np.float32).ravel())
    kp.foreach_set("interpolation", np.ones(len(frames), np.int32))  # LINEAR (subframes)
    fc.update()


def clear_track(tree, node) -> None:
    cb = channelbag(tree)
    if cb is None:
        return
    for name, _ in ANIMATED_INPUTS:
        fc = cb.fcurves.find(node.inputs[name].path_from_id("default_value"))
        if fc is not None:
            cb.fcurves.remove(fc)
    if node.get("created_action") and len(cb.fcurves) == 0:
        action = tree.animation_data.action
        tree.animation_data_clear()
        if action.users == 0:
            bpy.data.actions.remove(action)
        node["created_action"] = False


def set_values(node, v: dict) -> None:
    tree = node.id_data
    node.inputs["Sigma"].default_value = v["sigma"]
    node["E_hv"] = v["E_hv"]
    if "frames" in v:
        for name, key in ANIMATED_INPUTS:
            write_track(tree, node, v["frames"], (name, v[key]))
        node["E_hv_track"] = [float(e) for e in v["E_track"]]
        node["track_frames"] = [int(f) for f in v["frames"]]
    elif "track" not in v:
        clear_track(tree, node)
        for key in ("E_hv_track", "track_frames"):
            if key in node:
                del node[key]
    node.inputs["Airlight"].default_value = v["airlight"]
    node.inputs["Background Depth"].default_value = v["background_depth"]

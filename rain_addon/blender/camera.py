"""Reads the scene camera into a plain CameraModel, at the current frame or over a range."""

from __future__ import annotations

import contextlib

import numpy as np

from ..physics.camera import CameraModel
from ..physics.errors import RainError

#: True while the add-on steps through frames itself; frame handlers skip their work then.
SAMPLING_FRAMES = False


def render_resolution(scene) -> tuple[int, int]:
    r = scene.render
    return (max(1, int(r.resolution_x * r.resolution_percentage / 100)),
            max(1, int(r.resolution_y * r.resolution_percentage / 100)))


def camera_model(scene, camera=None) -> CameraModel:
    """The scene camera (or ``camera``) as a CameraModel at the current frame."""
    cam = camera or scene.camera
    if cam is None:
        raise RainError("the scene has no camera: add one and make it the scene camera")
    if cam.type != "CAMERA":
        raise RainError(f"'{cam.name}' is not a camera")
    if cam.data.type != "PERSP":
        raise RainError(f"camera '{cam.name}' must be perspective for rain streaks and the map")
    corners = [tuple(v) for v in cam.data.view_frame(scene=scene)]
    c = np.array(corners)
    zc = -c[:, 2]
    sx, sy = c[:, 0] / zc, c[:, 1] / zc
    res = render_resolution(scene)
    import bpy
    # The evaluated camera: a freshly moved object has no up-to-date matrix_world otherwise.
    dg = bpy.context.evaluated_depsgraph_get()
    M = np.array(cam.evaluated_get(dg).matrix_world, dtype=np.float64)
    return CameraModel(matrix=M, frame=(float(sx.min()), float(sx.max()), float(sy.min()),
                                        float(sy.max())),
                       resolution=res, clip_start=float(cam.data.clip_start),
                       clip_end=float(cam.data.clip_end))


@contextlib.contextmanager
def frames_sampled(scene):
    """Step through frames without the add-on's frame handlers reacting, then restore."""
    global SAMPLING_FRAMES
    f0, sub0 = scene.frame_current, scene.frame_subframe
    SAMPLING_FRAMES = True
    try:
        yield
    finally:
        scene.frame_set(f0, subframe=sub0)
        SAMPLING_FRAMES = False


def camera_models_over_frames(scene, max_samples: int = 48) -> list[CameraModel]:
    """Camera models over the scene's frame range (at most max_samples frames, ends included)."""
    f0, f1 = scene.frame_start, scene.frame_end
    cam = scene.camera
    animated = cam is not None and _is_animated(cam)
    if not animated or f1 <= f0:
        return [camera_model(scene)]
    frames = np.unique(np.round(np.linspace(f0, f1, min(max_samples, f1 - f0 + 1))).astype(int))
    out = []
    with frames_sampled(scene):
        for f in frames:
            scene.frame_set(int(f))
            out.append(camera_model(scene))
    return out


def _is_animated(ob) -> bool:
    while ob is not None:
        if ob.animation_data is not None or ob.constraints:
            return True
        ob = ob.parent
    return False

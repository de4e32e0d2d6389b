"""Reads the scene camera into a plain CameraModel, at the current frame or over a range."""

from __future__ import annotations

import contextlib

import numpy as np

from ..physics.camera import CameraModel
from ..physics.errors import RainError
from . import units
from .geometry import scene_depsgraph

#: True while the add-on steps through frames itself; frame handlers skip their work then.
SAMPLING_FRAMES = False


def render_resolution(scene) -> tuple[int, int]:
    r = scene.render
    return (max(1, int(r.resolution_x * r.resolution_percentage / 100)),
            max(1, int(r.resolution_y * r.resolution_percentage / 100)))


def camera_model(scene, camera=None, depsgraph=None) -> CameraModel:
    """The scene camera (or ``camera``) as a CameraModel at the current frame, in metres
    (position and clip distances times the unit scale), evaluated in ``depsgraph`` (default:
    the scene's own, geometry.scene_depsgraph; a freshly moved object has no up-to-date
    matrix_world otherwise, and in render_pre the original still holds the previous frame)."""
    cam = camera or scene.camera
    if cam is None:
        raise RainError("the scene has no camera: add one and make it the scene camera")
    if cam.type != "CAMERA":
        raise RainError(f"'{cam.name}' is not a camera")
    if cam.data.type != "PERSP":
        raise RainError(f"camera '{cam.name}' must be perspective for rain streaks and the map")
    ev = cam.evaluated_get(depsgraph or scene_depsgraph(scene))
    c = np.array([tuple(v) for v in ev.data.view_frame(scene=scene)])
    zc = -c[:, 2]
    sx, sy = c[:, 0] / zc, c[:, 1] / zc
    M = np.array(ev.matrix_world, dtype=np.float64)
    M[:3, 3] = units.to_m(scene, M[:3, 3])
    return CameraModel(matrix=M, frame=(float(sx.min()), float(sx.max()), float(sy.min()),
                                        float(sy.max())),
                       resolution=render_resolution(scene),
                       clip_start=units.to_m(scene, float(ev.data.clip_start)),
                       clip_end=units.to_m(scene, float(ev.data.clip_end)))


def camera_position(scene) -> np.ndarray:
    """The scene camera's world position (m) at the scene's current frame (evaluated: in
    render_pre of an animation render the original camera still holds the previous frame's
    transform)."""
    cam = scene.camera.evaluated_get(scene_depsgraph(scene))
    return units.to_m(scene, np.array(cam.matrix_world.translation, np.float64))


def is_animated(cam) -> bool:
    """Whether the camera can move or change over frames: animation or constraints on it or a
    parent, or animated camera data (lens, clipping)."""
    if cam is None:
        return False
    if cam.data is not None and getattr(cam.data, "animation_data", None) is not None:
        return True
    ob = cam
    while ob is not None:
        if ob.animation_data is not None or ob.constraints:
            return True
        ob = ob.parent
    return False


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


#: The most frames camera_models_over_frames reads (evenly spaced, ends included, when the
#: range is longer); reading a frame costs about 0.1 ms on the demo street.
MAX_FRAME_SAMPLES = 1000


def _sampled_frames(scene, max_samples: int):
    """At most max_samples frames of the scene's range, ends included; None for a still camera
    (or a one-frame range)."""
    f0, f1 = scene.frame_start, scene.frame_end
    if not is_animated(scene.camera) or f1 <= f0:
        return None
    return np.unique(np.round(np.linspace(f0, f1, min(max_samples, f1 - f0 + 1))).astype(int))


def camera_models_over_frames(scene, max_samples: int = MAX_FRAME_SAMPLES
                              ) -> list[CameraModel]:
    """Camera models over the scene's frame range: every frame, or max_samples evenly spaced
    frames (ends included) of a longer range."""
    frames = _sampled_frames(scene, max_samples)
    if frames is None:
        return [camera_model(scene)]
    out = []
    with frames_sampled(scene):
        for f in frames:
            scene.frame_set(int(f))
            out.append(camera_model(scene))
    return out


def positions_over_frames(scene, max_samples: int = 48) -> np.ndarray:
    """(F, 3) world positions (m) of the scene camera over the frame range, at the frames of
    camera_models_over_frames (one row for a still camera); any camera type."""
    frames = _sampled_frames(scene, max_samples)
    if frames is None:
        return camera_position(scene).reshape(1, 3)
    out = []
    with frames_sampled(scene):
        for f in frames:
            scene.frame_set(int(f))
            out.append(camera_position(scene))
    return np.array(out)


def camera_track(scene):
    """(frames, positions (F, 3) in metres, clip_end (F,) in scene units, as the depth pass) of
    an animated camera over the frame range, or None for a still camera (or a one-frame
    range)."""
    cam = scene.camera
    if not is_animated(cam) or scene.frame_end <= scene.frame_start:
        return None
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    P = np.empty((len(frames), 3))
    clip = np.empty(len(frames))
    with frames_sampled(scene):
        for i, f in enumerate(frames):
            scene.frame_set(int(f))
            ev = cam.evaluated_get(scene_depsgraph(scene))
            P[i] = ev.matrix_world.translation
            clip[i] = ev.data.clip_end
    return frames, units.to_m(scene, P), clip


def frame_time(scene, frame) -> float:
    """Seconds of a frame: frame / (fps / fps_base)."""
    r = scene.render
    return float(frame) * float(r.fps_base) / float(r.fps)


def exposure(scene) -> float:
    """Shutter time T (s) = motion_blur_shutter (frames) / fps; 0 is allowed."""
    r = scene.render
    return max(0.0, float(r.motion_blur_shutter)) * float(r.fps_base) / float(r.fps)

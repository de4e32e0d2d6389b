"""The ground the sky model measures heights from: Ground Level as typed, or detected.

With Ground on Detect (Scene.rain.ground_mode 'AUTO') the ground is the first surface straight
below the camera (for an animated camera, the median over its positions through the frame
range), found in the geometry a bake or a direct query casts against. A bake records the ground
it used in its map's info, and storing the map (map_store.store_map) sets Ground Level to it,
so that the world, the haze, the streaks and the panel then use the same ground, and the value
is saved with the file (a render farm's worker reads it; it detects nothing). With nothing below
the camera, Ground Level stays as it is.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..physics import settings_table as table
from ..physics.params import RainParams
from . import camera as cam_mod
from . import units

_SETTING = table.get("ground_level")


def detect(scene, occ) -> float | None:
    """World z (m) of the ground under the scene camera in the occluder ``occ`` (the median
    over an animated camera's sampled frames), or None: no camera, or nothing below it."""
    cam = scene.camera
    if cam is None or cam.type != "CAMERA" or occ.bvh is None:
        return None
    z = occ.first_hits_below(cam_mod.positions_over_frames(scene))
    z = z[np.isfinite(z)]
    return float(np.median(z)) if len(z) else None


def as_stored(scene, z_m: float) -> float:
    """z (m) as Ground Level will give it back once stored (float32 in scene units), so that a
    bake's settings digest matches the scene's settings after the map is stored."""
    v = table.stored(_SETTING, units.setting_from_physics(scene, _SETTING, z_m))
    return units.setting_to_physics(scene, _SETTING, v)


def params_on_ground(scene, p: RainParams, occ) -> tuple[RainParams, bool]:
    """``p`` on the ground in effect, and whether that ground was detected: with Ground on
    Detect and a surface below the camera, the ground detected in ``occ``; else ``p`` as it is
    (Ground Level as set)."""
    if p.ground_mode != "AUTO":
        return p, False
    z = detect(scene, occ)
    if z is None:
        return p, False
    return dataclasses.replace(p, ground_level=as_stored(scene, z)), True


def record(p: RainParams, detected: bool) -> dict:
    """What a bake stores in its map's info about its ground: the level used (m) and whether it
    was detected ('detected') or Ground Level as set ('set')."""
    return {"ground_level": float(p.ground_level),
            "ground_source": "detected" if detected else "set"}


def adopt(scene, info: dict) -> None:
    """With Ground on Detect, set Ground Level to the ground a map was baked on (when the bake
    detected one), in scene units."""
    if scene.rain.ground_mode != "AUTO" or info.get("ground_source") != "detected":
        return
    value = units.setting_from_physics(scene, _SETTING, float(info["ground_level"]))
    if table.stored(_SETTING, value) != table.stored(_SETTING, scene.rain.ground_level):
        scene.rain.ground_level = value

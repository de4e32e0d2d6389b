"""Scene units and metres: the one place lengths cross between Blender and the physics.

The physics works in metres. Blender coordinates (vertices, object and camera positions, clip
distances) and the settings declared with ``bl_unit="LENGTH"`` in physics/settings_table.py
(ground level, cloud base height, lattice spacing, map padding, the custom map box) are in
scene units: x scene units are x * unit_settings.scale_length metres. Each crossing converts
once, with these functions: what enters the physics goes through ``to_m``, what is written back
into the scene (the streak mesh, the map preview) through ``from_m``.
"""

from __future__ import annotations

import math

import numpy as np

from ..physics import settings_table as table


def scale(scene) -> float:
    """Metres per scene unit: Scene.unit_settings.scale_length (1 where unset, zero or not
    finite)."""
    s = float(getattr(getattr(scene, "unit_settings", None), "scale_length", 1.0) or 1.0)
    return s if math.isfinite(s) and s > 0.0 else 1.0


def to_m(scene, x):
    """Scene-unit lengths or coordinates (a number or an array) in metres."""
    s = scale(scene)
    return x * s if np.isscalar(x) else np.asarray(x, np.float64) * s


def from_m(scene, x):
    """Metres in scene units (a number or an array)."""
    s = scale(scene)
    return x / s if np.isscalar(x) else np.asarray(x, np.float64) / s


def is_length(setting: table.Setting) -> bool:
    """Whether a setting's Blender property holds a length in scene units."""
    return setting.bl_unit == "LENGTH"


def setting_to_physics(scene, setting: table.Setting, value):
    """A setting's property value in the physics' unit (metres for a length)."""
    if not is_length(setting):
        return value
    s = scale(scene)
    if setting.kind == "vector":
        return tuple(float(v) * s for v in value)
    return float(value) * s


def setting_from_physics(scene, setting: table.Setting, value):
    """A physics value of a setting (metres for a length) as its property holds it."""
    if not is_length(setting):
        return value
    s = scale(scene)
    if setting.kind == "vector":
        return tuple(float(v) / s for v in value)
    return float(value) / s


def length_property_callbacks(setting: table.Setting) -> dict:
    """get_transform / set_transform of a length setting's property. Its default and limits are
    metres (the table's), so on a scene of unit scale s the property reads default / s scene
    units until it is set, and a value set is clamped to [min / s, max / s]: the property has
    no hard limits of its own (they depend on the scene)."""
    vector = setting.kind == "vector"

    def get_transform(self, value, is_set):
        if is_set:
            return value
        s = scale(self.id_data)
        return tuple(v / s for v in setting.default) if vector else setting.default / s

    def clamp(v, s):
        if setting.min is not None:
            v = max(v, setting.min / s)
        if setting.max is not None:
            v = min(v, setting.max / s)
        return v

    def set_transform(self, value, _stored, _is_set):
        s = scale(self.id_data)
        return tuple(clamp(float(v), s) for v in value) if vector else clamp(float(value), s)

    return {"get_transform": get_transform, "set_transform": set_transform}

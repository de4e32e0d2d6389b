"""Checks of the public API's arguments, run before any work: a wrong type, a count that is not a
whole number, a value outside its setting's limits (settings_table) or a box that is not two
3-vectors is refused with RainError naming the argument, and nothing is estimated, cast or
changed."""

from __future__ import annotations

import math

import numpy as np

from ..physics import settings_table as table
from ..physics.errors import RainError


def _number(arg: str, v) -> float:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer,
                                                               np.floating)):
        raise RainError(f"{arg} must be a number, got {type(v).__name__} {_short(v)}")
    try:
        x = float(v)
    except OverflowError:
        x = math.inf
    return x


def _short(v) -> str:
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def _limits_text(s: table.Setting) -> str:
    lo, hi = table.limits(s)
    unit = f" {s.unit}" if s.unit else ""
    return f"[{lo:g}, {hi:g}]{unit}"


def scene(v):
    """A bpy Scene (None is resolved by the caller)."""
    import bpy
    if not isinstance(v, bpy.types.Scene):
        raise RainError(f"scene must be a bpy.types.Scene, got {type(v).__name__} {_short(v)}")
    return v


def count(arg: str, v, setting: str) -> int:
    """A whole number within the limits of ``setting`` (e.g. directions: direction_count)."""
    s = table.get(setting)
    x = _number(arg, v)
    if not math.isfinite(x) or x != math.floor(x):
        raise RainError(f"{arg} must be a whole number in {_limits_text(s)}, got {_short(v)}")
    n = int(v) if isinstance(v, (int, np.integer)) else int(x)
    if not table.in_range(s, n):
        raise RainError(f"{arg} = {n:,} is out of range {_limits_text(s)}")
    return n


def length(arg: str, v, setting: str, scale: float = 1.0) -> float:
    """A finite positive length within the limits of ``setting`` (e.g. spacing:
    lattice_spacing, in m), given in units of ``scale`` metres (the scene's unit scale)."""
    s = table.get(setting)
    x = _number(arg, v) * scale
    if not (math.isfinite(x) and x > 0 and table.in_range(s, x)):
        raise RainError(f"{arg} must be a finite length in {_limits_text(s)}, got {_short(v)}")
    return x


def bounds(v):
    """None, or two finite 3-vectors (lo, hi) with lo < hi on every axis, as float64 arrays."""
    if v is None:
        return None
    try:
        a = np.asarray(v, np.float64)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (2, 3):
        got = f"shape {a.shape}" if a is not None else _short(v)
        raise RainError(f"bounds must be two 3-vectors (min, max), got {got}")
    if not np.all(np.isfinite(a)):
        raise RainError("bounds must be finite (no NaN or infinity)")
    if not np.all(a[0] < a[1]):
        raise RainError(f"bounds are empty: min {tuple(a[0])} must be below max "
                        f"{tuple(a[1])} on every axis")
    return a[0], a[1]


def callback(arg: str, v):
    """None or a callable."""
    if v is not None and not callable(v):
        raise RainError(f"{arg} must be a function or None, got {type(v).__name__}")
    return v


def occluder(v):
    """None or a geometry.Occluder (api.occluder)."""
    from .geometry import Occluder
    if v is not None and not isinstance(v, Occluder):
        raise RainError(f"occluder_ must be an Occluder (api.occluder) or None, got "
                        f"{type(v).__name__}")
    return v


def flag(arg: str, v) -> bool:
    if not isinstance(v, (bool, np.bool_)):
        raise RainError(f"{arg} must be True or False, got {_short(v)}")
    return bool(v)


def frame(arg: str, v) -> int:
    """A whole frame number within Blender's frame range."""
    x = _number(arg, v)
    if not math.isfinite(x) or x != math.floor(x) or not FRAME_MIN <= x <= FRAME_MAX:
        raise RainError(f"{arg} must be a whole frame number in [{FRAME_MIN:,}, "
                        f"{FRAME_MAX:,}], got {_short(v)}")
    return int(x)


#: Blender's frame range (MINAFRAME, MAXFRAME): Scene.frame_set clamps anything beyond it.
FRAME_MIN, FRAME_MAX = -1048574, 1048574

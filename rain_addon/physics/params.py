"""A plain, validated snapshot of every parameter of the method (no bpy).

The fields, their defaults, limits and choices are declared once, in settings_table.TABLE;
RainParams and its validation are generated from it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

from . import settings_table as table
from .errors import RainError


def _post_init(self) -> None:
    validate(self)


def _digest(self, fields: tuple[str, ...] | None = None) -> str:
    """A stable hash of the named fields (all when None), for staleness checks."""
    d = dataclasses.asdict(self)
    if fields is not None:
        d = {k: d[k] for k in fields}
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


RainParams = dataclasses.make_dataclass(
    "RainParams",
    [(s.name, s.python_type, dataclasses.field(default=s.default)) for s in table.PARAMS],
    frozen=True,
    namespace={"__post_init__": _post_init, "digest": _digest},
)
RainParams.__module__ = __name__
RainParams.__doc__ = """All settings the physics needs, in SI units unless a name says otherwise.

Fields, defaults and units: settings_table.TABLE (the settings with param=True). Built from
``Scene.rain`` by ``blender.settings.params_from_scene``; tests build it directly."""

#: The fields an ambient-light map depends on (its staleness digest).
MAP_FIELDS: tuple[str, ...] = table.depending_on("map")


def validate(p) -> None:
    """Raise RainError naming the first bad field: NaN, infinite, out of range or unknown choice
    (limits and choices from settings_table, float limits compared in float32), then the
    checks across fields."""
    for s in table.PARAMS:
        why = table.check(s, getattr(p, s.name))
        if why is not None:
            raise RainError(why)
    if p.drop_min_diameter >= p.drop_max_diameter:
        raise RainError("drop_min_diameter must be smaller than drop_max_diameter")

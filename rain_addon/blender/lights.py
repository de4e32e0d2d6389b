"""The scene's lights that light the rain: gathered from the evaluated scene as physics Lights.

Which lights count: with Scene.rain.use_lights on, every light that renders (or, with
lights_from = 'COLLECTION', those in lights_collection and its children), except those whose
data has the "Lights Rain" switch off (the custom property keys.LIGHTS_RAIN set to False; no
property means on). Lights in collection instances count like the instance's object. Each is
read with its world transform (scale included), colour (times its blackbody colour when it uses
a temperature), power times 2^exposure and shape (physics/lights.py has the units). A light's
node tree, its diffuse/specular/volume factors and its custom distance are not read: the rain
sees the light as Cycles' plain emitter (so a light whose factors are all 0 lights only the
rain: the way to make an emissive mesh such as a lit shop window count, see docs/model.md).
"""

from __future__ import annotations

import functools
import hashlib
import math

import numpy as np

from ..physics.errors import RainError
from ..physics.lights import Light, blackbody_rgb, in_metres
from . import keys, units
from .geometry import _render_hidden_objects, scene_depsgraph


def lights_rain(data) -> bool:
    """The light data's "Lights Rain" switch (on unless set to False)."""
    return bool(data.get(keys.LIGHTS_RAIN, True))


def set_lights_rain(data, on: bool) -> None:
    data[keys.LIGHTS_RAIN] = bool(on)


def _allowed(scene):
    """Names of the objects whose lights may count (None: all)."""
    s = scene.rain
    if s.lights_from != "COLLECTION":
        return None
    coll = s.lights_collection
    return set() if coll is None else {o.name for o in coll.all_objects}


def light_from_blender(name: str, data, matrix) -> Light:
    """A physics Light from a Blender light datablock and its world matrix (4x4), in scene
    units."""
    kind = data.type
    temperature = (float(data.temperature) if getattr(data, "use_temperature", False)
                   else None)
    if kind in ("POINT", "SPOT"):
        shape = (("radius", float(data.shadow_soft_size)),
                 ("soft_falloff", bool(getattr(data, "use_soft_falloff", True))))
        if kind == "SPOT":
            shape += (("spot_size", float(data.spot_size)),
                      ("spot_blend", float(data.spot_blend)))
    elif kind == "AREA":
        shape = (("shape", data.shape), ("size", float(data.size)),
                 ("size_y", float(data.size_y)), ("spread", float(data.spread)))
    elif kind == "SUN":
        shape = (("angle", float(data.angle)),)
    else:
        raise RainError(f"light '{name}': unknown light type {kind!r}")
    return _light((name, kind, tuple(np.asarray(matrix, np.float64).ravel().tolist()),
                   tuple(float(c) for c in data.color), temperature, float(data.energy),
                   float(getattr(data, "exposure", 0.0)), bool(getattr(data, "normalize", True)),
                   bool(data.use_shadow), shape))


@functools.lru_cache(maxsize=4096)
def _light(raw: tuple) -> Light:
    """The Light of light_from_blender's values, its shape as (field, value) pairs (kept: a
    frame reads the last frame's lights again; a light refused is refused again, as errors are
    not kept)."""
    name, kind, m, color, temperature, energy, exposure, normalize, shadow, shape = raw
    M = np.asarray(m).reshape(4, 4)
    color = np.asarray(color, np.float64)
    if temperature is not None:
        color = color * blackbody_rgb(temperature)
    kw = dict(name=name, kind=kind, position=tuple(M[:3, 3]), axes=tuple(M[:3, :3].ravel()),
              color=tuple(float(c) for c in color), power=energy * 2.0 ** exposure,
              normalize=normalize, cast_shadow=shadow)
    kw.update(shape)
    return Light(**kw)


def scene_lights(scene, depsgraph=None) -> list[Light]:
    """The lights that light the rain in the evaluated scene, in metres (lights.in_metres: as
    Cycles renders them at the scene's unit scale), sorted by name (RainError naming the light
    when one has a NaN or negative power, colour or size)."""
    if not scene.rain.use_lights:
        return []
    if depsgraph is None:
        depsgraph = scene_depsgraph(scene)     # this scene's, not the context's
    hidden = _render_hidden_objects(scene)
    s = units.scale(scene)
    allowed = _allowed(scene)
    out = []
    for inst in depsgraph.object_instances:
        ob = inst.object
        if ob.type != "LIGHT" or ob.data is None:
            continue
        orig = ob.original
        src = inst.parent.original if inst.is_instance and inst.parent else orig
        if orig.hide_render or src.hide_render or src.name in hidden:
            continue
        if allowed is not None and src.name not in allowed and orig.name not in allowed:
            continue
        if not lights_rain(ob.data.original):
            continue
        name = orig.name if not inst.is_instance else f"{src.name}/{orig.name}"
        out.append(in_metres(light_from_blender(name, ob.data, inst.matrix_world), s))
    out.sort(key=lambda lt: (lt.name, lt.position))
    return out


@functools.lru_cache(maxsize=1024)
def light_digest(light: Light) -> str:
    """A hash of everything about a light that its visibility depends on (kept per light: a
    frame's lights equal the last frame's)."""
    vals = (light.kind, light.position, light.axes, light.radius, light.shape, light.size,
            light.size_y, light.spread, light.angle, light.cast_shadow)
    return hashlib.sha1(repr(tuple(round(v, 9) if isinstance(v, float) else v
                                   for v in _flat(vals))).encode()).hexdigest()[:16]


def _flat(vals):
    for v in vals:
        if isinstance(v, tuple):
            yield from (float(x) for x in v)
        elif isinstance(v, float) and not math.isfinite(v):
            yield repr(v)
        else:
            yield v

"""The add-on's settings: one PropertyGroup at ``Scene.rain``, generated from the settings table.

Every property comes from physics/settings_table.TABLE (name, kind, default, limits, unit,
label, tooltip, choices). Its update callback runs only the hooks of what depends on that
setting: ``HOOKS[dep]`` for each ``dep`` in ``Setting.depends`` ("map", "haze", "world",
"streaks"), each hook once; a setting nothing depends on (max_bake_minutes) runs none.
"""

from __future__ import annotations

import contextlib

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, PointerProperty)

from ..physics import settings_table as table
from ..physics.errors import RainError
from ..physics.params import RainParams
from . import handlers, units

#: Functions ``f(scene)`` called after a setting that ``dep`` depends on changes, by ``dep``.
#: Modules add themselves in their own register() and remove themselves in unregister().
HOOKS: dict[str, list] = {dep: [] for dep in table.DEPENDENCIES}
#: Open batched_updates blocks: the (scene, dependencies) of the changes made inside each.
_BATCHES: list[list] = []


def add_hook(dep: str, fn) -> None:
    """Call ``fn(scene)`` after a change of any setting ``dep`` depends on (once per change,
    however many of its dependencies hold ``fn``)."""
    handlers.add_handler(HOOKS[dep], fn)


def remove_hook(dep: str, fn) -> None:
    handlers.remove_handler(HOOKS[dep], fn)


def hooks_for(deps) -> list:
    """The hooks of the dependencies ``deps``, in DEPENDENCIES order, each once."""
    out = []
    for dep in table.DEPENDENCIES:
        if dep in deps:
            out += [h for h in HOOKS[dep] if h not in out]
    return out


def run_hooks(scene, deps) -> None:
    """Call the hooks of ``deps`` on ``scene``; inside batched_updates, only note them."""
    if _BATCHES:
        _BATCHES[-1].append((scene, frozenset(deps)))
        return
    for hook in hooks_for(deps):
        hook(scene)


@contextlib.contextmanager
def batched_updates():
    """Settings set inside the block run their hooks once, after it: each hook the changed
    settings need, once per scene (a preset sets many values, the haze is updated once).
    When the block raises, no hook runs."""
    _BATCHES.append([])
    try:
        yield
    except BaseException:
        _BATCHES.pop()
        raise
    pending = {}
    for scene, deps in _BATCHES.pop():
        pending.setdefault(scene.as_pointer(), [scene, set()])[1] |= deps
    for scene, deps in pending.values():
        run_hooks(scene, deps)


def _updater(s: table.Setting):
    deps = s.depends

    def update(self, context) -> None:
        run_hooks(self.id_data, deps)
    update.__qualname__ = f"update_{s.name}"
    return update


def _prop(s: table.Setting):
    """The bpy property of a setting of the table."""
    kw = {"name": s.label, "description": s.description}
    if s.depends:
        kw["update"] = _updater(s)
    limits = ("min", "max", "soft_min", "soft_max")
    if units.is_length(s):  # limits in metres, applied at the scene's unit scale
        kw.update(units.length_property_callbacks(s))
        limits = ("soft_min", "soft_max")
    if s.kind in ("float", "int", "vector"):
        kw.update({k: getattr(s, k) for k in limits if getattr(s, k) is not None})
    if s.kind == "float":
        kw.update({k: getattr(s, k) for k in ("precision", "step") if getattr(s, k) is not None})
        return FloatProperty(default=s.default, unit=s.bl_unit, subtype=s.bl_subtype, **kw)
    if s.kind == "vector":
        return FloatVectorProperty(default=s.default, size=s.size, unit=s.bl_unit,
                                   subtype=s.bl_subtype, **kw)
    if s.kind == "int":
        return IntProperty(default=s.default, **kw)
    if s.kind == "bool":
        return BoolProperty(default=s.default, **kw)
    if s.kind == "collection":
        return PointerProperty(type=bpy.types.Collection, **kw)
    if s.kind == "enum":
        return EnumProperty(items=[(c.id, c.label, c.description) for c in s.choices],
                            default=s.default, **kw)
    raise ValueError(f"{s.name}: unknown kind {s.kind!r}")


def _annotations() -> dict:
    ann = {s.name: _prop(s) for s in table.TABLE}
    # State kept so that removal restores what the user had (not settings: not shown in the UI)
    ann["previous_world"] = PointerProperty(type=bpy.types.World, options={"HIDDEN"})
    ann["previous_compositor"] = PointerProperty(type=bpy.types.NodeTree, options={"HIDDEN"})
    return ann


RainSettings = type("RainSettings", (bpy.types.PropertyGroup,), {
    "__doc__": "Every parameter of the method, with units and limits (settings_table.TABLE)",
    "__module__": __name__,
    "__annotations__": _annotations(),
})


def _plain(s: table.Setting, v):
    if s.kind == "vector":
        return tuple(float(x) for x in v)
    if s.kind == "bool":
        return bool(v)
    return v


def params_from_scene(scene=None) -> RainParams:
    """Scene.rain as a validated RainParams (raises RainError on NaN or out-of-range values),
    in the physics' units: the length settings (scene units) in metres (blender/units.py)."""
    if scene is None:
        scene = bpy.context.scene
    if scene is None:
        raise RainError("no scene")
    s = scene.rain
    return RainParams(**{t.name: units.setting_to_physics(scene, t, _plain(t, getattr(s, t.name)))
                         for t in table.PARAMS})


CLASSES = (RainSettings,)


def register() -> None:
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.rain = PointerProperty(type=RainSettings)


def unregister() -> None:
    del bpy.types.Scene.rain
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)

"""Ambient Rain: rain whose haze and streak brightness follow the overcast sky each drop sees."""

# bpy-dependent modules are imported in register() so that physics/ stays importable without
# Blender (the pure tests) and `python -m rain_addon` can parse its options first.

#: Modules with register()/unregister(), in registration order: the bpy layer, then the UI.
MODULES = ("blender.settings", "blender.map_store", "blender.compositor", "blender.world",
           "blender.streaks", "blender.map_preview", "ui.ops", "ui.presets", "ui.preview",
           "ui.panels")


def _modules():
    import importlib
    return [importlib.import_module(f".{name}", __name__) for name in MODULES]


def register() -> None:
    import bpy

    from .log import console
    console(bpy.app.background)
    for m in _modules():
        m.register()


def unregister() -> None:
    for m in reversed(_modules()):
        m.unregister()

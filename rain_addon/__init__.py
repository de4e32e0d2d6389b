"""Ambient Rain: rain whose haze and streak brightness follow the overcast sky each drop sees."""

# bpy-dependent modules are imported in register() so that physics/ stays importable without
# Blender (the pure tests) and `python -m rain_addon` can parse its options first.

#: Modules under blender/ with register()/unregister(), in registration order.
MODULES = ("settings", "handlers", "compositor", "world", "streaks", "ops", "presets_ui",
           "map_preview", "ui")


def _modules():
    import importlib
    return [importlib.import_module(f".blender.{name}", __name__) for name in MODULES]


def register() -> None:
    for m in _modules():
        if hasattr(m, "register"):
            m.register()


def unregister() -> None:
    for m in reversed(_modules()):
        if hasattr(m, "unregister"):
            m.unregister()

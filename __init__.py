"""Extension entry point: Blender loads this file; everything lives in rain_addon/."""

if __package__:   # Blender imports it as a package; pytest, in a checkout whose folder name is
    # not a Python identifier (ambient-rain, tmp.XXXX), imports it as a top-level module
    from .rain_addon import register, unregister  # noqa: F401

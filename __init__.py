"""Extension entry point: Blender loads this file; everything lives in rain_addon/."""

from .rain_addon import register, unregister  # noqa: F401

"""Which render engines the rain set-up works with: Cycles and EEVEE.

The set-up needs what both draw and Workbench does not: the sky World's shader, the streaks'
emission and transparency read from mesh attributes, and the Environment pass the haze puts
the background back from (the compositor's Render Layers node has no such output under
Workbench). Other engines (add-ons) promise none of these.
"""

from __future__ import annotations

from ..physics.errors import RainError

SUPPORTED = frozenset({"CYCLES", "BLENDER_EEVEE"})


def problem(scene) -> str | None:
    """Why the scene's render engine cannot render the rain (one line), or None for Cycles and
    EEVEE."""
    engine = scene.render.engine
    if engine in SUPPORTED:
        return None
    if engine == "BLENDER_WORKBENCH":
        why = "Workbench draws no world shader, emission or transparency"
    else:
        why = f"the render engine is '{engine}'"
    return (f"rain renders with Cycles or EEVEE only: {why} (set the render engine to Cycles "
            "or EEVEE)")


def checked(scene):
    """The scene, if it renders with Cycles or EEVEE; else RainError (one line). The set-up
    entry points (api.setup_rain, build_haze, build_streaks) call it before changing anything,
    the batch CLI before rendering a file's set-up."""
    why = problem(scene)
    if why is None:
        return scene
    raise RainError(why)

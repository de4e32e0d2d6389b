"""The public Python API: the operators, the batch entry and the tests all go through here.

Every function takes ``scene=None`` for the context scene, and works on that scene's own
geometry and camera. Errors in the input raise ``RainError`` with a message for the user;
nothing is changed in the scene then. This module only delegates: the work is done in blender/
(bpy) and physics/ (numpy), which never call back.

Lengths: what the API is given (``points``, ``bounds``, ``spacing``) is in scene units, as in
Blender's fields; what it returns from the physics (the map, RainParams, the streak arrays) is
in metres (scene units times Scene.unit_settings.scale_length; blender/units.py).
"""

from __future__ import annotations

import dataclasses
import time

import bpy
import numpy as np

from .blender import (args, bake, bake_adaptive, compositor, engine, keys, lights,
                      map_preview, map_store, settings, sky_light, streaks, units, world)
from .log import LOG
from .physics.ambient_map import AmbientMap
from .physics.errors import RainError
from .physics.params import RainParams

__all__ = [
    "RainError", "RainParams", "AmbientMap", "params_from_scene", "sky_illuminance",
    "bake_ambient_map", "ambient_map", "map_status", "clear_ambient_map",
]


def _scene(scene):
    if scene is None:
        import bpy
        scene = bpy.context.scene
        if scene is None:
            raise RainError("no scene")
    return args.scene(scene)


def params_from_scene(scene=None) -> RainParams:
    """Scene.rain as a validated RainParams (raises RainError on NaN or out-of-range values)."""
    return settings.params_from_scene(_scene(scene))


def occluder(scene=None):
    """A BVHTree occluder of the scene's evaluated, rendered geometry."""
    return sky_light.occluder(_scene(scene))


def sky_illuminance(points, scene=None, directions=None, occluder_=None) -> np.ndarray:
    """E_h (lux) at world points (N, 3) in scene units by direct ray casting with the scene's
    settings (with Ground on Detect, on the ground detected under the camera now)."""
    scene = _scene(scene)
    if directions is not None:
        directions = args.count("directions", directions, "direction_count")
    return sky_light.sky_illuminance(scene, points, directions, args.occluder(occluder_))


# --- The ambient-light map (blender/bake*.py, blender/map_store.py) ------------------------

def bake_iter(scene=None, bounds=None, spacing=None, directions=None):
    """Generator form of bake_ambient_map: yields (fraction, message); stores at the end.
    ``bounds`` (two corners) and ``spacing`` are in scene units. The arguments and settings are
    checked when it is called (RainError), before any work."""
    scene, bounds = _scene(scene), args.bounds(bounds)
    p = params_from_scene(scene)
    if spacing is not None:
        p = dataclasses.replace(p, lattice_spacing=args.length(
            "spacing", spacing, "lattice_spacing", scale=units.scale(scene)))
    if directions is not None:
        p = dataclasses.replace(p, direction_count=args.count("directions", directions,
                                                              "direction_count"))
    return _bake(scene, p, bounds)


def _bake(scene, p: RainParams, bounds):
    if p.map_mode == "ADAPTIVE":
        amap = yield from bake_adaptive.bake_iter(scene, p, bounds)
    else:
        amap = yield from bake.bake_iter(scene, p, bounds)
    map_store.store_map(scene, amap)
    return amap


def bake_ambient_map(scene=None, bounds=None, spacing=None, directions=None,
                     progress=None) -> AmbientMap:
    """Bake the ambient-light map and store it in the scene (saved with the .blend):
    ``bounds`` two corners and ``spacing`` the lattice spacing, in scene units (None: the
    camera's near region, Scene.rain.lattice_spacing).

    ``progress(fraction, message)`` is called as the bake goes; by default progress is logged
    (printed in background mode). Raises RainError on bad input, leaving any previous map in
    place.
    """
    progress = args.callback("progress", progress)
    return run_to_end(bake_iter(_scene(scene), bounds, spacing, directions),
                      progress or _log_progress())


def run_to_end(it, progress=None):
    """Run a (fraction, message) progress generator such as bake_iter to its end, passing each
    step to ``progress(fraction, message)``; return the generator's result."""
    try:
        while True:
            frac, msg = next(it)
            if progress is not None:
                progress(frac, msg)
    except StopIteration as stop:
        return stop.value


def _log_progress():
    t0 = time.perf_counter()
    last = [-1.0]

    def report(frac, msg):
        if frac - last[0] < 0.1 and frac < 1.0:
            return
        last[0] = frac
        el = time.perf_counter() - t0
        left = el * (1 - frac) / frac if frac > 0 else float("nan")
        LOG.info(f"bake {frac * 100:5.1f}%  {msg}  ({el:.1f} s elapsed, {left:.1f} s left)")
    return report


def ambient_map(scene=None) -> AmbientMap | None:
    """The map stored in the scene, or None: an AmbientMap (uniform lattice) or, for the default
    map type, an AdaptiveMap; both have .sample(points), .bounds, .points() and .info, in metres
    (.sample(points, return_outside=True) also says which points lay outside its box). A stored
    map that is corrupt or foreign raises RainError saying why (map_status: 'corrupt')."""
    return map_store.load_map(_scene(scene))


def clear_ambient_map(scene=None) -> None:
    """Delete the stored map (the haze, preview and streaks are told, as after a bake)."""
    map_store.clear_map(_scene(scene))


def map_status(scene=None, check_geometry: bool = True) -> dict:
    """{'state': 'missing'|'corrupt'|'fresh'|'stale', 'reasons': [...], **info} of the stored
    map ('corrupt': it cannot be used, the reason says why; it has no info then)."""
    return map_store.map_status(_scene(scene), args.flag("check_geometry", check_geometry))


def map_bounds(scene=None):
    """The bake region Scene.rain asks for: the custom box (scene units), or None for the camera
    near region."""
    s = _scene(scene).rain
    if s.map_bounds_mode == "CUSTOM":
        return tuple(s.map_bounds_min), tuple(s.map_bounds_max)
    return None


# --- Haze and world (blender/compositor.py, blender/world.py) -------------------------------

def build_haze(scene=None):
    """Add (or update) the add-on's haze node group in the scene's compositor tree; idempotent.
    The user's own compositor nodes stay and stay connected around it."""
    return compositor.build_haze(engine.checked(_scene(scene)))


def remove_haze(scene=None) -> None:
    """Remove the haze group and restore the user's compositor tree as it was."""
    compositor.remove_haze(_scene(scene))


def setup_sky_world(scene=None):
    """Set the world to the CIE overcast sky scaled from sky_illuminance (the user's world is kept
    and can be restored with restore_world)."""
    return world.setup_sky_world(_scene(scene))


def restore_world(scene=None) -> None:
    world.restore_world(_scene(scene))


# --- Streaks (blender/streaks.py) ------------------------------------------------------------

def build_streaks(scene=None):
    """Create the streak layer (collection, view layer, material, frame handler)."""
    return streaks.build_streaks(engine.checked(_scene(scene)))


def remove_streaks(scene=None) -> None:
    streaks.remove_streaks(_scene(scene))


def streaks_for_frame(scene, frame):
    """The drops of a frame as numpy arrays (SI units: m, m/s, lux): positions, velocities,
    diameters, E_R with its sky and light parts E_R_sky and E_R_lights, opacity, RGB
    emission."""
    return streaks.streaks_for_frame(_scene(scene), args.frame("frame", frame))


# --- The scene's lights (blender/lights.py) ---------------------------------------------------

def scene_lights(scene=None) -> list:
    """The lights that light the rain now, as physics.lights.Light (world space in metres, as
    Cycles renders them at the scene's unit scale; RainError naming a light with a NaN or
    negative power)."""
    return lights.scene_lights(_scene(scene))


def set_lights_rain(light, on: bool, scene=None) -> None:
    """Switch a light's "Lights Rain" on or off (an Object of type LIGHT or its Light data;
    the switch is on the data, shared by its instances), then redraw the streaks."""
    data = getattr(light, "data", light)
    if not isinstance(data, bpy.types.Light):
        raise RainError(f"{getattr(light, 'name', light)!r} is not a light")
    lights.set_lights_rain(data, on)
    settings.run_hooks(_scene(scene), {"streaks"})


# --- The whole chain (the panel's Set up / Remove buttons and the batch entry) ---------------

def rain_parts(scene=None) -> list[str]:
    """Which parts of the rain set-up the scene holds now: 'sky world', 'map', 'haze',
    'streaks', 'map preview' (for the panel and Remove's poll). A part counts while anything
    it changed is still to be put back (its node or world deleted by hand included)."""
    scene = _scene(scene)
    parts = []
    if world.sky_set_up(scene):
        parts.append("sky world")
    if map_store.has_map(scene):
        parts.append("map")
    if compositor.haze_set_up(scene):
        parts.append("haze")
    if keys.STREAKS_OBJECT in scene or keys.STREAKS_STATE in scene:
        parts.append("streaks")
    if map_preview.preview_object(scene) is not None:
        parts.append("map preview")
    return parts


def _put_back_map(scene, old: AmbientMap | None) -> None:
    if old is None:
        map_store.clear_map(scene)
    else:
        map_store.store_map(scene, old)


def setup_rain(scene=None, bake: bool = True) -> None:
    """Set up everything on the scene, in the method's order: the overcast-sky world, the
    ambient-light map bake (``bake=False`` keeps the map stored in the scene), the haze in the
    compositor (if Scene.rain.use_haze) and the streak layer (if use_streaks).

    All or nothing, whatever stops it: when a step fails or is interrupted (KeyboardInterrupt
    included), the steps already done are undone (the user's world and compositor restored,
    the previous map put back; a part that was set up before the call is left set up). An
    Exception becomes a RainError; KeyboardInterrupt and the like are raised again as they are,
    after the undo.
    """
    scene = engine.checked(_scene(scene))
    p = params_from_scene(scene)
    old_map = ambient_map(scene)
    had_sky = scene.world is not None and bool(scene.world.get(keys.SKY_WORLD))
    had_haze = compositor.haze_node(scene) is not None
    had_streaks = "streaks" in rain_parts(scene)
    undo = []
    try:
        if not had_sky:                  # each undo is registered before its step begins
            undo.append(("sky world", restore_world))
        setup_sky_world(scene)
        if bake:
            undo.append(("map", lambda sc: _put_back_map(sc, old_map)))
            bake_ambient_map(scene, bounds=map_bounds(scene))
        elif old_map is None and p.method == "PHYSICAL":
            raise RainError("the scene has no baked ambient-light map: bake it first (or set up "
                            "with baking)")
        if scene.rain.use_haze:
            if not had_haze:
                undo.append(("haze", remove_haze))
            build_haze(scene)
        if scene.rain.use_streaks:
            if not had_streaks:
                undo.append(("streaks", remove_streaks))
            build_streaks(scene)
    except BaseException as e:
        failed = _undo(scene, undo)
        if not isinstance(e, Exception):     # KeyboardInterrupt, SystemExit: not ours to hide
            raise
        if isinstance(e, RainError) and not failed:
            raise
        msg = str(e) if isinstance(e, RainError) else \
            f"setting up rain failed: {type(e).__name__}: {e}"
        if failed:
            msg += "; undoing it failed too: " + "; ".join(failed)
        raise RainError(msg) from e


def _undo(scene, undo) -> list[str]:
    """Run the undo steps last first, each whatever the others do; what failed, one line each."""
    failed = []
    for name, step in reversed(undo):
        try:
            step(scene)
        except Exception as e:
            failed.append(f"{name}: {_said(e)}")
    for line in failed:
        LOG.warning(f"while undoing a failed set-up: {line}")
    return failed


def _said(e: Exception) -> str:
    return str(e) if isinstance(e, RainError) else f"{type(e).__name__}: {e}"


def remove_rain(scene=None) -> None:
    """Remove everything the add-on added to the scene: streak layer, haze, sky world (the
    user's world and compositor restored), the baked map and its viewport preview.

    Every part is attempted, whatever the user edited since set-up. What could not be put back,
    and any part still set up afterwards, is named in one RainError line: Remove never reports
    success while something it added is left.
    """
    scene = _scene(scene)
    errors, failed = [], set()
    for name, step in (("streaks", streaks.remove_streaks), ("haze", compositor.remove_haze),
                       ("sky world", world.restore_world), ("map", map_store.clear_map),
                       ("map preview", map_preview.remove_preview)):
        try:
            step(scene)
        except Exception as e:
            errors.append(f"{name}: {_said(e)}")
            failed.add(name)
    left = [part for part in rain_parts(scene) if part not in failed]
    if left:
        errors.append("still set up: " + ", ".join(left))
    if errors:
        raise RainError("removing rain did not finish: " + "; ".join(errors))

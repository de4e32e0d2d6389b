"""Operators: thin wrappers over api.py that report errors and progress."""

from __future__ import annotations

import time

import bpy

from .. import api
from ..blender.lights import lights_rain
from . import reports_errors


#: The modal bake works this long per timer tick (the bake yields every ~0.1-0.3 s), then lets
#: Blender redraw and read Esc; ticks come every TICK_SECONDS.
TICK_WORK_SECONDS = 0.2
TICK_SECONDS = 0.02


class RAIN_OT_bake_map(bpy.types.Operator):
    """Bake the ambient-light map: sky illuminance with occlusion on a lattice (Esc cancels)"""

    bl_idname = "rain.bake_map"
    bl_label = "Bake Ambient Map"
    bl_options = {"REGISTER"}

    _it = None
    _timer = None

    @classmethod
    def poll(cls, context) -> bool:
        scene = context.scene
        if scene is None:
            return False
        if scene.camera is None and scene.rain.map_bounds_mode == "AUTO":
            cls.poll_message_set("The scene needs a camera (or a custom map region)")
            return False
        return True

    @reports_errors
    def execute(self, context) -> set[str]:
        t0 = time.perf_counter()
        amap = api.bake_ambient_map(context.scene, bounds=api.map_bounds(context.scene))
        self._report_done(amap, time.perf_counter() - t0)
        return {"FINISHED"}

    @reports_errors
    def invoke(self, context, event) -> set[str]:
        if bpy.app.background:
            return self.execute(context)
        self._it = api.bake_iter(context.scene, bounds=api.map_bounds(context.scene))
        next(self._it)
        self._t0 = time.perf_counter()
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(TICK_SECONDS, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    @reports_errors
    def modal(self, context, event) -> set[str]:
        wm = context.window_manager
        if event.type == "ESC":
            self._finish(context)
            self.report({"WARNING"}, "Bake cancelled; the previous map is kept")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            end = time.perf_counter() + TICK_WORK_SECONDS
            frac, msg = next(self._it)
            while time.perf_counter() < end:
                frac, msg = next(self._it)
            wm.progress_update(int(frac * 100))
            context.workspace.status_text_set(f"Baking ambient map: {frac * 100:.0f}% ({msg}), "
                                              "Esc to cancel")
        except StopIteration as stop:
            self._finish(context, close=False)
            self._report_done(stop.value, time.perf_counter() - self._t0)
            return {"FINISHED"}
        return {"RUNNING_MODAL"}

    def _cancel(self, context) -> None:
        if self._it is not None:
            self._finish(context)

    def _finish(self, context, close: bool = True) -> None:
        if close and self._it is not None:
            self._it.close()
        self._it = None
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        for area in context.screen.areas if context.screen else ():
            area.tag_redraw()

    def _report_done(self, amap, seconds: float) -> None:
        i = amap.info
        self.report({"INFO"}, f"Ambient map baked: {i['points']:,} points in {seconds:.1f} s, "
                              f"error ~{i['error_rms'] * 100:.2f}% of E (RMS)")


class RAIN_OT_clear_map(bpy.types.Operator):
    """Delete the baked ambient-light map from the scene"""

    bl_idname = "rain.clear_map"
    bl_label = "Clear Ambient Map"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context) -> bool:
        if context.scene is None or "map" not in api.rain_parts(context.scene):
            cls.poll_message_set("No map is baked")
            return False
        return True

    @reports_errors
    def execute(self, context) -> set[str]:
        api.clear_ambient_map(context.scene)
        return {"FINISHED"}


CLASSES = (RAIN_OT_bake_map, RAIN_OT_clear_map)
register, unregister = bpy.utils.register_classes_factory(CLASSES)


# --- Haze and sky world ---------------------------------------------------------------------

class _ApiOperator(bpy.types.Operator):
    """Runs one api function on the context scene, reporting RainError."""

    bl_options = {"REGISTER", "UNDO"}
    _call = None

    @reports_errors
    def execute(self, context) -> set[str]:
        type(self)._call(context.scene)
        return {"FINISHED"}


class RAIN_OT_build_haze(_ApiOperator):
    """Add the rain haze to the compositor (your own nodes stay connected around it)"""

    bl_idname = "rain.build_haze"
    bl_label = "Add Rain Haze"
    _call = staticmethod(api.build_haze)

    @classmethod
    def poll(cls, context) -> bool:
        if context.scene is None or context.scene.camera is None:
            cls.poll_message_set("The scene needs a camera: its position sets the airlight")
            return False
        return True


class RAIN_OT_remove_haze(_ApiOperator):
    """Remove the rain haze and restore the compositor as it was"""

    bl_idname = "rain.remove_haze"
    bl_label = "Remove Rain Haze"
    _call = staticmethod(api.remove_haze)


class RAIN_OT_setup_sky_world(_ApiOperator):
    """Light the scene with the CIE overcast sky at the set illuminance (your world is kept)"""

    bl_idname = "rain.setup_sky_world"
    bl_label = "Use Overcast Sky"
    _call = staticmethod(api.setup_sky_world)


class RAIN_OT_restore_world(_ApiOperator):
    """Put back the world and exposure the scene had before the overcast sky"""

    bl_idname = "rain.restore_world"
    bl_label = "Restore World"
    _call = staticmethod(api.restore_world)


CLASSES = CLASSES + (RAIN_OT_build_haze, RAIN_OT_remove_haze, RAIN_OT_setup_sky_world,
                     RAIN_OT_restore_world)
register, unregister = bpy.utils.register_classes_factory(CLASSES)


class RAIN_OT_setup(bpy.types.Operator):
    """Set up rain on this scene: overcast-sky world, ambient-map bake, haze in the compositor
    and the streak layer (all or nothing: a failure undoes the steps already done)"""

    bl_idname = "rain.setup"
    bl_label = "Set Up Rain"
    bl_options = {"REGISTER", "UNDO"}

    bake: bpy.props.BoolProperty(name="Bake Map", default=True,
                                 description="Bake the ambient map (off: keep the stored map)")

    @classmethod
    def poll(cls, context) -> bool:
        scene = context.scene
        if scene is None:
            return False
        if scene.camera is None:
            cls.poll_message_set("The scene needs a camera")
            return False
        return True

    @reports_errors
    def execute(self, context) -> set[str]:
        t0 = time.perf_counter()
        api.setup_rain(context.scene, bake=self.bake)
        self.report({"INFO"}, f"Rain set up in {time.perf_counter() - t0:.1f} s")
        return {"FINISHED"}


class RAIN_OT_remove(bpy.types.Operator):
    """Remove all the add-on added: streaks, haze, sky world, map and preview (your world and
    compositor nodes are restored)"""

    bl_idname = "rain.remove"
    bl_label = "Remove Rain"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context) -> bool:
        if context.scene is None:
            return False
        if not api.rain_parts(context.scene):
            cls.poll_message_set("Nothing to remove: rain is not set up on this scene")
            return False
        return True

    @reports_errors
    def execute(self, context) -> set[str]:
        api.remove_rain(context.scene)
        self.report({"INFO"}, "Rain removed")
        return {"FINISHED"}


CLASSES = CLASSES + (RAIN_OT_setup, RAIN_OT_remove)
register, unregister = bpy.utils.register_classes_factory(CLASSES)


# --- Streak layer ----------------------------------------------------------------------------

class RAIN_OT_build_streaks(_ApiOperator):
    """Add (or refresh) the raindrop streak layer: its view layer with the scene as holdout,
    the rain-shadow map (re-baked: run again after moving roofs or walls) and the frame handler"""

    bl_idname = "rain.build_streaks"
    bl_label = "Build Streaks"
    _call = staticmethod(api.build_streaks)

    @classmethod
    def poll(cls, context) -> bool:
        scene = context.scene
        if scene is None or scene.camera is None:
            cls.poll_message_set("The scene needs a camera: streaks are drawn near it")
            return False
        return True


class RAIN_OT_remove_streaks(_ApiOperator):
    """Remove the streak layer and restore the view layers and render settings it changed"""

    bl_idname = "rain.remove_streaks"
    bl_label = "Remove Streaks"
    _call = staticmethod(api.remove_streaks)


CLASSES = CLASSES + (RAIN_OT_build_streaks, RAIN_OT_remove_streaks)
register, unregister = bpy.utils.register_classes_factory(CLASSES)


class RAIN_OT_toggle_lights_rain(bpy.types.Operator):
    """Switch whether this light lights the rain (its "Lights Rain" switch, on the light data)"""

    bl_idname = "rain.toggle_lights_rain"
    bl_label = "Lights Rain"
    bl_options = {"REGISTER", "UNDO"}

    light: bpy.props.StringProperty(name="Light", description="The light object's name")

    @reports_errors
    def execute(self, context) -> set[str]:
        ob = context.scene.objects.get(self.light)
        if ob is None or ob.type != "LIGHT":
            self.report({"ERROR"}, f"no light '{self.light}' in the scene")
            return {"CANCELLED"}
        api.set_lights_rain(ob, not lights_rain(ob.data), context.scene)
        return {"FINISHED"}


CLASSES = CLASSES + (RAIN_OT_toggle_lights_rain,)
register, unregister = bpy.utils.register_classes_factory(CLASSES)

"""The preset menus and operators of the N-panel (applying and saving: blender/presets.py)."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, StringProperty

from ..blender.presets import (apply_preset, delete_preset, folders, get_preset, is_user_preset,
                               list_presets, save_preset)
from ..physics import presets as pr
from ..physics.errors import RainError
from . import reports_errors

def _draw_presets(layout, kind=None, operator="rain.apply_preset", icon="NONE"):
    shown = list_presets(kind)
    last = None
    for p in shown:
        if kind is None and last is not None and p.kind != last:
            layout.separator()
        last = p.kind
        op = layout.operator(operator, text=p.name, icon=icon)
        op.preset = p.path
    if not shown:
        layout.label(text="No presets")
    return shown


class RAIN_MT_presets(bpy.types.Menu):
    """Apply a rain, sky or full preset to the scene's rain settings"""

    bl_idname = "RAIN_MT_presets"
    bl_label = "Rain Presets"
    kind = None

    def draw(self, context) -> None:
        layout = self.layout
        _draw_presets(layout, self.kind)
        layout.separator()
        layout.operator("rain.save_preset", icon="ADD")
        layout.menu("RAIN_MT_delete_preset", icon="REMOVE")
        for err in pr.discover_errors(folders()):
            layout.label(text=err, icon="ERROR")


class RAIN_MT_rain_presets(RAIN_MT_presets):
    bl_idname = "RAIN_MT_rain_presets"
    bl_label = "Rain Intensity Presets"
    kind = "rain"


class RAIN_MT_sky_presets(RAIN_MT_presets):
    bl_idname = "RAIN_MT_sky_presets"
    bl_label = "Overcast Sky Presets"
    kind = "sky"


class RAIN_MT_delete_preset(bpy.types.Menu):
    """Delete one of your own presets"""

    bl_idname = "RAIN_MT_delete_preset"
    bl_label = "Delete User Preset"

    def draw(self, context) -> None:
        layout = self.layout
        own = [p for p in list_presets() if is_user_preset(p.path)]
        for p in own:
            layout.operator("rain.delete_preset", text=p.name, icon="TRASH").preset = p.path
        if not own:
            layout.label(text="No user presets")


class RAIN_OT_apply_preset(bpy.types.Operator):
    """Set the rain settings from a preset (checked first: a bad preset changes nothing)"""

    bl_idname = "rain.apply_preset"
    bl_label = "Apply Rain Preset"
    bl_options = {"REGISTER", "UNDO", "INTERNAL"}

    preset: StringProperty(name="Preset", description="Preset file path, file id or name")

    @classmethod
    def description(cls, context, props) -> str:
        try:
            p = get_preset(props.preset)
        except RainError:
            return cls.__doc__
        vals = ", ".join(f"{k} = {v}" for k, v in p.settings.items())
        return f"{p.description}\n{vals}".strip()

    @reports_errors
    def execute(self, context) -> set[str]:
        p = apply_preset(context.scene, self.preset)
        self.report({"INFO"}, f"Applied preset '{p.name}'")
        return {"FINISHED"}


class RAIN_OT_save_preset(bpy.types.Operator):
    """Save the current rain settings as a preset in your user folder"""

    bl_idname = "rain.save_preset"
    bl_label = "Save Rain Preset..."
    bl_options = {"REGISTER"}

    name: StringProperty(name="Name", default="My Rain")
    description: StringProperty(name="Description", default="")
    kind: EnumProperty(
        name="Contents", default="full",
        items=[("full", "All Settings", "Every rain, sky, map and streak setting"),
               ("rain", "Rain Only", "Rain rate, extinction, cloud base and wind"),
               ("sky", "Sky Only", "Sky illuminance and ground albedo")])
    overwrite: bpy.props.BoolProperty(name="Overwrite", default=False,
                                      description="Replace a user preset of the same name")

    def invoke(self, context, event) -> set[str]:
        return context.window_manager.invoke_props_dialog(self)

    @reports_errors
    def execute(self, context) -> set[str]:
        path = save_preset(context.scene, self.name, self.kind, self.description,
                           self.overwrite)
        self.report({"INFO"}, f"Saved preset to {path}")
        return {"FINISHED"}


class RAIN_OT_delete_preset(bpy.types.Operator):
    """Delete one of your own presets (shipped presets cannot be deleted)"""

    bl_idname = "rain.delete_preset"
    bl_label = "Delete Rain Preset"
    bl_options = {"REGISTER", "INTERNAL"}

    preset: StringProperty(name="Preset", description="Preset file path, file id or name")

    def invoke(self, context, event) -> set[str]:
        return context.window_manager.invoke_confirm(self, event)

    @reports_errors
    def execute(self, context) -> set[str]:
        path = delete_preset(self.preset)
        self.report({"INFO"}, f"Deleted {path}")
        return {"FINISHED"}


CLASSES = (RAIN_MT_presets, RAIN_MT_rain_presets, RAIN_MT_sky_presets, RAIN_MT_delete_preset,
           RAIN_OT_apply_preset, RAIN_OT_save_preset, RAIN_OT_delete_preset)
register, unregister = bpy.utils.register_classes_factory(CLASSES)

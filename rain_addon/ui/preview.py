"""The operators that show the ambient-light map in the viewport and check it."""

from __future__ import annotations

import bpy

from ..blender import keys, map_preview, map_store
from . import reports_errors


class RAIN_OT_map_preview(bpy.types.Operator):
    """Show or hide the ambient-light map in the viewport: a marker per lattice point, dark
    blue where the sky is blocked, yellow under open sky (Solid shading: Color > Attribute)"""

    bl_idname = "rain.map_preview"
    bl_label = "Toggle Map Preview"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context) -> bool:
        scene = context.scene
        if scene is None:
            return False
        if map_preview.preview_object(scene) is None and not map_store.has_map(scene):
            cls.poll_message_set("Bake the ambient map first")
            return False
        return True

    @reports_errors
    def execute(self, context) -> set[str]:
        scene = context.scene
        if map_preview.preview_object(scene) is not None:
            map_preview.remove_preview(scene)
            return {"FINISHED"}
        ob = map_preview.build_preview(scene)
        self.report({"INFO"}, f"Map preview: {len(ob.data.vertices) // 6:,} markers")
        return {"FINISHED"}


class RAIN_OT_check_map(bpy.types.Operator):
    """Compare the scene's geometry and settings with those the map was baked from"""

    bl_idname = "rain.check_map"
    bl_label = "Check Map"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context) -> bool:
        if context.scene is None or keys.MAP not in context.scene:
            cls.poll_message_set("No map is baked")
            return False
        return True

    @reports_errors
    def execute(self, context) -> set[str]:
        st = map_store.check_geometry(context.scene)
        if st["state"] == "fresh":
            self.report({"INFO"}, "The map is up to date")
        else:
            self.report({"WARNING"}, f"The map is {st['state']}: " + "; ".join(st["reasons"]))
        return {"FINISHED"}


CLASSES = (RAIN_OT_map_preview, RAIN_OT_check_map)
register, unregister = bpy.utils.register_classes_factory(CLASSES)

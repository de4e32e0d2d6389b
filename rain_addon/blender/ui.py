"""The N-panel: View3D > Sidebar > Rain."""

from __future__ import annotations

import bpy

from .bake import MAP_KEY


class RAIN_PT_main(bpy.types.Panel):
    bl_label = "Ambient Rain"
    bl_idname = "RAIN_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Rain"

    def draw(self, context) -> None:
        layout = self.layout
        s = context.scene.rain
        col = layout.column()
        col.prop(s, "sky_illuminance")
        col.prop(s, "rain_rate")
        col.prop(s, "aerosol_extinction")
        col.separator()
        col.prop(s, "lattice_spacing")
        col.prop(s, "direction_count")
        col.operator("rain.bake_map", icon="LIGHT_SUN")
        d = context.scene.get(MAP_KEY)
        if d is not None:
            info = d.get("info", {})
            col.label(text=f"Map: {int(info.get('points', 0)):,} points, "
                           f"{float(info.get('bake_seconds', 0)):.1f} s, "
                           f"~{float(info.get('error_rms', 0)) * 100:.2f}% error")
        col.operator("rain.clear_map", icon="TRASH")


CLASSES = (RAIN_PT_main,)
register, unregister = bpy.utils.register_classes_factory(CLASSES)

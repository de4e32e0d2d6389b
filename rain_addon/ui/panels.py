"""The N-panel: View3D > Sidebar > Rain, with sections that follow the method."""

from __future__ import annotations

import bpy

from .. import api
from ..physics import settings_table as table
from ..physics.errors import RainError
from ..physics.sky import cloud_base_height, extinction_per_m, open_sky_illuminance
from ..blender import engine, map_preview, map_store, units
from ..blender.lights import lights_rain

#: Koschmieder: visibility (2% contrast) = 3.912 / sigma.
_KOSCHMIEDER = 3.912
map_state = map_store.cached_status


def status_lines(st: dict) -> list[tuple[str, str]]:
    """(icon, text) lines describing a map state, for the panel."""
    if st["state"] == "missing":
        return [("ERROR", "No map baked: streaks have no sky light")]
    if st["state"] == "corrupt":   # nothing of it is shown: its info is not to be trusted
        return [("ERROR", "Map corrupt: " + "; ".join(st["reasons"])),
                ("INFO", "Bake it again or clear it")]
    lines = [("CHECKMARK", "Map fresh")] if st["state"] == "fresh" else \
            [("ERROR", "Map stale: " + "; ".join(st["reasons"]))]
    if st.get("kind") == "adaptive":
        shape = (f"octree, cells {float(st.get('root_cell', 0.0)):g} to "
                 f"{float(st.get('min_cell', 0.0)):g} m")
    else:
        shape = "x".join(str(int(n)) for n in st.get("shape", ())) or "?"
    lines += [
        ("TIME", f"Baked {str(st.get('baked_at', '?')).replace('T', ' ')} "
                 f"in {float(st.get('bake_seconds', 0.0)):.1f} s"),
        ("LIGHTPROBE_VOLUME", f"{int(st.get('points', 0)):,} points ({shape}), "
                              f"{int(st.get('directions', 0))} rays each"),
    ] + error_lines(st)
    if st.get("kind") == "adaptive" and st.get("exact") and int(st.get("hard_leaves", 0)):
        lines.append(("MOD_PHYSICS", f"Exact near walls: {int(st['hard_leaves']):,} cells, "
                                     f"~{float(st.get('hard_fraction', 0.0)) * 100:.0f}% of "
                                     "drops cast their own rays"))
    return lines


def error_lines(st: dict) -> list[tuple[str, str]]:
    """The bake's error figures, each said for what it is (fractions of E_soc, in %).

    Adaptive: error_rms is measured, the map against direct casts with other directions at
    check_points random points; error_sampling_rms is the ray-noise estimate of the map's own
    points (the spread of four ray subsets: it overstates a low-discrepancy set's error, and
    interpolation between points averages noise down), so it can exceed the measured error and
    is shown apart, never as a part of it. Uniform: error_rms combines the interpolation error
    measured at check_points points with that noise estimate in quadrature (both parts shown;
    neither exceeds it)."""
    total, noise, interp = (float(st.get(k, 0.0)) * 100 for k in (
        "error_rms", "error_sampling_rms", "error_interp_rms"))
    n = int(st.get("check_points", 0))
    at = f" at {n:,} points" if n else ""
    if st.get("kind") == "adaptive":
        return [("INFO", f"Error ~{total:.2f}% of E (RMS, measured against direct casts{at})"),
                ("INFO", f"Ray-noise estimate per map point {noise:.2f}% (an upper bound)")]
    return [("INFO", f"Error ~{total:.2f}% of E (RMS of interpolation {interp:.2f}% measured"
                     f"{at} and ray noise {noise:.2f}% estimated)")]


def open_sky_label(p) -> str:
    """'Open sky at ground (z = Z m): N lux': sky.open_sky_illuminance at the ground in effect
    (RainParams p's ground_level, m)."""
    E = float(open_sky_illuminance(p.ground_level, p)[0])
    return f"Open sky at ground (z = {p.ground_level:,.2f} m): {E:,.0f} lux"


def ground_lines(scene, p, st: dict) -> list[tuple[str, str]]:
    """Where the ground in effect comes from (Detect: the last bake's finding), and a warning
    when the camera is below it or above the cloud base."""
    if p.ground_mode == "MANUAL":
        lines = []
    elif st.get("ground_source") == "detected":
        lines = [("INFO", "Ground detected under the camera by the bake")]
    elif st.get("ground_source") == "set":
        lines = [("ERROR", "Nothing under the camera at the bake: Ground Level as set")]
    else:
        lines = [("INFO", "Ground is detected when the map is baked")]
    cam = scene.camera
    if cam is not None:
        z = float(cam.matrix_world.translation.z) * units.scale(scene)
        if z < p.ground_level:
            lines.append(("ERROR", f"Camera {p.ground_level - z:,.2f} m below Ground Level"))
        elif z > p.ground_level + cloud_base_height(p):
            lines.append(("ERROR", "Camera above the cloud base: check Ground Level"))
    return lines


def _shown(s, cond) -> bool:
    return cond is None or getattr(s, cond[0]) in cond[1]


def draw_settings(layout, s, section: str, **kw) -> None:
    """The rows of a panel section, from the settings table: each setting placed there, in its
    order, drawn only when its visible_if holds and greyed out unless its active_if holds."""
    for st, place in table.section(section):
        if not _shown(s, st.visible_if):
            continue
        if place.separator:
            layout.separator()
        row = layout
        if st.active_if is not None:
            row = layout.column()
            row.active = _shown(s, st.active_if)
        row.prop(s, st.name, **kw)


class _RainPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Rain"

    @classmethod
    def poll(cls, context) -> bool:
        return context.scene is not None and hasattr(context.scene, "rain")


class RAIN_PT_main(_RainPanel, bpy.types.Panel):
    bl_label = "Ambient Rain"
    bl_idname = "RAIN_PT_main"

    def draw(self, context) -> None:
        layout = self.layout
        s = context.scene.rain
        row = layout.row(align=True)
        row.menu("RAIN_MT_presets", text="Presets", icon="PRESET")
        row.operator("rain.save_preset", text="", icon="ADD")
        row.menu("RAIN_MT_delete_preset", text="", icon="REMOVE")
        draw_settings(layout.column(align=True), s, "main")
        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("rain.setup", icon="OUTLINER_OB_FORCE_FIELD")
        row.operator("rain.remove", icon="X")
        parts = api.rain_parts(context.scene)
        layout.label(text="Set up: " + ", ".join(parts) if parts else "Rain is not set up",
                     icon="CHECKMARK" if parts else "INFO")
        why = engine.problem(context.scene)
        if why is not None and parts:       # an engine switched after set-up
            layout.label(text=why, icon="ERROR")
        st = map_state(context.scene)
        icon, text = status_lines(st)[0]
        layout.label(text=text, icon=icon)


class RAIN_PT_sky(_RainPanel, bpy.types.Panel):
    bl_label = "Sky"
    bl_idname = "RAIN_PT_sky"
    bl_parent_id = "RAIN_PT_main"

    def draw(self, context) -> None:
        layout = self.layout
        layout.use_property_split = True
        s = context.scene.rain
        layout.menu("RAIN_MT_sky_presets", text="Overcast Sky Presets", icon="PRESET")
        col = layout.column()
        draw_settings(col, s, "sky")
        try:
            p = api.params_from_scene(context.scene)
            H = cloud_base_height(p)
            col.label(text=f"Cloud base {H:,.0f} m above ground", icon="OUTLINER_OB_VOLUME")
            # What the rain layer leaves of E_soc in the open at street level: the light the
            # world, the map, the haze's airlight and the streaks all use (world.py).
            col.label(text=open_sky_label(p), icon="LIGHT_SUN")
            for icon, text in ground_lines(context.scene, p, map_state(context.scene)):
                col.label(text=text, icon=icon)
            if p.method == "CONVENTIONAL":
                col.label(text="Conventional method: the world keeps the full sky", icon="INFO")
        except RainError as e:
            col.label(text=str(e), icon="ERROR")


class RAIN_PT_rain(_RainPanel, bpy.types.Panel):
    bl_label = "Rain"
    bl_idname = "RAIN_PT_rain"
    bl_parent_id = "RAIN_PT_main"

    def draw(self, context) -> None:
        layout = self.layout
        layout.use_property_split = True
        s = context.scene.rain
        layout.menu("RAIN_MT_rain_presets", text="Rain Intensity Presets", icon="PRESET")
        col = layout.column()
        draw_settings(col, s, "rain")
        try:
            sigma = extinction_per_m(api.params_from_scene(context.scene)) * 1000.0
            vis = f"{_KOSCHMIEDER / sigma:,.1f} km" if sigma > 0 else "unlimited"
            col.label(text=f"Extinction {sigma:.3f} /km, visibility {vis}", icon="INFO")
        except RainError as e:
            col.label(text=str(e), icon="ERROR")


class RAIN_PT_haze(_RainPanel, bpy.types.Panel):
    bl_label = "Haze"
    bl_idname = "RAIN_PT_haze"
    bl_parent_id = "RAIN_PT_main"

    def draw_header(self, context) -> None:
        draw_settings(self.layout, context.scene.rain, "haze.header", text="")

    def draw(self, context) -> None:
        layout = self.layout
        layout.use_property_split = True
        s = context.scene.rain
        layout.active = s.use_haze
        col = layout.column()
        draw_settings(col, s, "haze")
        if s.method == "CONVENTIONAL":
            col.label(text="The conventional method adds no haze (Fig. 5b)", icon="INFO")
        else:
            col.label(text="Haze thickens with distance, rain rate and extinction",
                      icon="INFO")


class RAIN_PT_streaks(_RainPanel, bpy.types.Panel):
    bl_label = "Streaks"
    bl_idname = "RAIN_PT_streaks"
    bl_parent_id = "RAIN_PT_main"

    def draw_header(self, context) -> None:
        draw_settings(self.layout, context.scene.rain, "streaks.header", text="")

    def draw(self, context) -> None:
        layout = self.layout
        layout.use_property_split = True
        s = context.scene.rain
        layout.active = s.use_streaks
        draw_settings(layout.column(), s, "streaks")


class RAIN_PT_lights(_RainPanel, bpy.types.Panel):
    bl_label = "Scene Lights"
    bl_idname = "RAIN_PT_lights"
    bl_parent_id = "RAIN_PT_streaks"

    def draw_header(self, context) -> None:
        draw_settings(self.layout, context.scene.rain, "lights.header", text="")

    def draw(self, context) -> None:
        layout = self.layout
        layout.use_property_split = True
        s = context.scene.rain
        layout.active = s.use_lights
        draw_settings(layout.column(), s, "lights")
        obs = sorted((o for o in context.scene.objects if o.type == "LIGHT"),
                     key=lambda o: o.name)
        col = layout.column(align=True)
        for ob in obs:
            on = lights_rain(ob.data)
            op = col.operator("rain.toggle_lights_rain", text=ob.name, depress=on,
                              icon=f"LIGHT_{ob.data.type}")
            op.light = ob.name
        try:
            n = len(api.scene_lights(context.scene)) if s.use_lights else 0
            text = (f"{n} light{'s' if n != 1 else ''} light the rain" if obs
                    else "No lights in the scene: the sky alone lights the rain")
            layout.label(text=text, icon="LIGHT" if n else "INFO")
        except RainError as e:
            layout.label(text=str(e), icon="ERROR")


class RAIN_PT_map(_RainPanel, bpy.types.Panel):
    bl_label = "Ambient Map"
    bl_idname = "RAIN_PT_map"
    bl_parent_id = "RAIN_PT_main"

    def draw(self, context) -> None:
        layout = self.layout
        scene = context.scene
        s = scene.rain
        st = map_state(scene)
        box = layout.box()
        for icon, text in status_lines(st):
            box.label(text=text, icon=icon)
        row = layout.row(align=True)
        row.scale_y = 1.2
        row.operator("rain.bake_map", icon="LIGHT_SUN")
        row.operator("rain.check_map", text="", icon="FILE_REFRESH")
        row.operator("rain.clear_map", text="", icon="TRASH")
        shown = map_preview.preview_object(scene) is not None
        layout.operator("rain.map_preview", icon="HIDE_OFF" if shown else "HIDE_ON",
                        text="Hide Map Preview" if shown else "Show Map Preview",
                        depress=shown)
        col = layout.column()
        col.use_property_split = True
        draw_settings(col, s, "map")


CLASSES = (RAIN_PT_main, RAIN_PT_sky, RAIN_PT_rain, RAIN_PT_haze, RAIN_PT_streaks, RAIN_PT_lights,
           RAIN_PT_map)
register, unregister = bpy.utils.register_classes_factory(CLASSES)

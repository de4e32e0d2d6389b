"""Presets in Blender: where they live, applying them to Scene.rain, and the menu and operators."""

from __future__ import annotations

import os

import bpy
from bpy.props import EnumProperty, StringProperty

from ..physics import presets as pr
from ..physics.errors import RainError

#: Shipped presets: presets/ beside rain_addon/ in the extension (read-only at run time).
BUILTIN_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "presets")
_FALLBACK_SUBDIR = os.path.join("ambient_rain", "presets")


def extension_package(module_name: str) -> str | None:
    """``bl_ext.<repo>.<id>`` for a module inside an installed extension, else None."""
    parts = module_name.split(".")
    if len(parts) >= 3 and parts[0] == "bl_ext":
        return ".".join(parts[:3])
    return None


def user_dir(create: bool = True) -> str:
    """The folder for the user's own presets: the extension's user folder when installed as an
    extension; for the plain ``rain_addon`` package (tests, ``python -m``) a folder in Blender's
    user config. Never the add-on's own folder, which an upgrade replaces."""
    ext = extension_package(__package__ or "")
    if ext is not None:
        return bpy.utils.extension_path_user(ext, path="presets", create=create)
    return bpy.utils.user_resource("CONFIG", path=_FALLBACK_SUBDIR, create=create)


def folders() -> list[str]:
    return [BUILTIN_DIR, user_dir(create=False)]


def is_user_preset(path: str) -> bool:
    d = os.path.realpath(user_dir(create=False))
    return os.path.dirname(os.path.realpath(path)) == d


def list_presets(kind: str | None = None) -> list[pr.Preset]:
    return [p for p in pr.discover(folders()) if kind is None or p.kind == kind]


def get_preset(ref) -> pr.Preset:
    """A preset from a Preset, a file path, a file id or a display name."""
    if isinstance(ref, pr.Preset):
        return ref
    return pr.find_preset(str(ref), folders())


def current_settings(scene) -> dict:
    """Scene.rain as plain values of every preset key (no validation)."""
    s = scene.rain
    out = {}
    for k in pr.setting_keys():
        v = getattr(s, k)
        out[k] = tuple(float(x) for x in v) if k == "wind" else v
    return out


def apply_preset(scene, ref) -> pr.Preset:
    """Validate the preset against the scene's other settings, then set Scene.rain in one go.

    On any error (unknown key, out of range, inconsistent with the rest) RainError is raised
    and nothing changes.
    """
    from ..physics.params import RainParams
    p = get_preset(ref)
    where = os.path.basename(p.path) or p.name
    try:
        base = RainParams(**current_settings(scene))
    except RainError as e:
        raise RainError(f"{where} not applied: the scene's current settings are invalid: {e}"
                        ) from None
    merged = pr.merged_params(base, p)
    from . import settings as st
    s = scene.rain
    with st.batched_updates():  # one update of haze/streaks after all values, not one per value
        for k in p.settings:
            setattr(s, k, getattr(merged, k))
    return p


def save_preset(scene, name: str, kind: str = "full", description: str = "",
                overwrite: bool = False) -> str:
    """Write Scene.rain's keys of ``kind`` to a new user preset; returns its path."""
    if not name.strip():
        raise RainError("give the preset a name")
    if kind not in pr.KINDS:
        raise RainError(f"preset kind must be one of {', '.join(pr.KINDS)}")
    fid = "user_" + pr.safe_file_id(name)
    cur = current_settings(scene)
    text = pr.dump_preset(name.strip(), kind, {k: cur[k] for k in pr.KIND_KEYS[kind]},
                          description=description)
    path = os.path.join(user_dir(create=True), fid + ".toml")
    if os.path.exists(path) and not overwrite:
        raise RainError(f"a user preset '{fid}' exists already (delete it first, or overwrite)")
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, path)
    return path


def delete_preset(ref) -> str:
    """Delete a user preset file; shipped presets are refused."""
    p = get_preset(ref)
    if not is_user_preset(p.path):
        raise RainError(f"'{p.name}' is a shipped preset and cannot be deleted")
    os.remove(p.path)
    return p.path


# --- Menus and operators -------------------------------------------------------------------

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

    def execute(self, context) -> set[str]:
        try:
            p = apply_preset(context.scene, self.preset)
        except RainError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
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

    def execute(self, context) -> set[str]:
        try:
            path = save_preset(context.scene, self.name, self.kind, self.description,
                               self.overwrite)
        except (RainError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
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

    def execute(self, context) -> set[str]:
        try:
            path = delete_preset(self.preset)
        except (RainError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Deleted {path}")
        return {"FINISHED"}


CLASSES = (RAIN_MT_presets, RAIN_MT_rain_presets, RAIN_MT_sky_presets, RAIN_MT_delete_preset,
           RAIN_OT_apply_preset, RAIN_OT_save_preset, RAIN_OT_delete_preset)
register, unregister = bpy.utils.register_classes_factory(CLASSES)

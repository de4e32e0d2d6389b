"""Presets in Blender: where they live, and applying them to Scene.rain (the menus are in ui/)."""

from __future__ import annotations

import os

import bpy

from ..physics import presets as pr
from ..physics import settings_table as table
from ..physics.errors import RainError
from . import units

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
    """Scene.rain as plain values of every preset key (no validation), in the physics' units as
    presets hold them (lengths in metres, not scene units)."""
    s = scene.rain
    out = {}
    for k in pr.setting_keys():
        v = getattr(s, k)
        v = tuple(float(x) for x in v) if k == "wind" else v
        out[k] = units.setting_to_physics(scene, table.get(k), v)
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
            setattr(s, k, units.setting_from_physics(scene, table.get(k), getattr(merged, k)))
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

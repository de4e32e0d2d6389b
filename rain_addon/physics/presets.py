"""Preset files (TOML): loading, validation against RainParams, and writing (no bpy).

A preset file looks like::

    [preset]
    name = "JMA heavy rain (強い雨)"
    description = "JMA 強い雨: 20-30 mm/h"
    kind = "rain"                 # "rain", "sky" or "full"
    source = "JMA forecast terms"   # optional

    [settings]
    rain_rate = 25.0              # keys are Scene.rain / RainParams field names

Every key and value is checked against the schema in ``settings_table`` (the RainParams
fields: kind, limits in float32 as the properties store them, choices); a bad file raises
RainError naming the file and the key, and a caller applies nothing then.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import reprlib
import stat
import tomllib

from . import settings_table as st
from .errors import RainError
from .params import RainParams

KINDS = ("rain", "sky", "full")
_HEADER_KEYS = {"name": True, "description": False, "kind": True, "source": False}
#: The keys a [settings] table may hold: the RainParams fields, from the settings table.
_FIELDS = {s.name: s for s in st.PARAMS}
_NUMBER_WORDS = {2: "two", 3: "three"}
#: A preset is a few hundred bytes; a larger file is not one (and is not read whole).
MAX_BYTES = 1 << 20
#: Values in messages: short, and never deeper than a few levels (a hostile file can nest
#: tables thousands deep, which plain repr cannot print).
_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother, _REPR.maxlong = 3, 60, 60, 40
_r = _REPR.repr

#: The keys a saved preset of each kind holds (a "full" preset holds every field).
KIND_KEYS = {
    "sky": ("sky_illuminance", "ground_albedo"),
    "rain": ("rain_rate", "aerosol_extinction", "extinction_model", "extinction_a",
             "extinction_b", "extinction_linear", "cloud_base_model", "cloud_base_height", "wind"),
    "full": tuple(_FIELDS),
}


@dataclasses.dataclass(frozen=True)
class Preset:
    """One validated preset file."""

    name: str
    kind: str
    settings: dict
    description: str = ""
    source: str = ""
    path: str = ""

    @property
    def id(self) -> str:
        """The file name without .toml: what --preset and the menu refer to."""
        return os.path.splitext(os.path.basename(self.path))[0]


def setting_keys() -> tuple[str, ...]:
    """Every key a [settings] table may hold."""
    return tuple(_FIELDS)


def validate_settings(settings: dict, where: str = "preset") -> dict:
    """Check each key and value; return a normalised copy (floats as float, wind as a tuple).

    ``where`` (usually the file name) starts every error message.
    """
    if not isinstance(settings, dict):
        raise RainError(f"{where}: [settings] must be a table")
    out = {}
    for key, value in settings.items():
        out[key] = _check_value(key, value, where)
    return out


def _check_value(key: str, v, where: str):
    s = _FIELDS.get(key)
    if s is None:
        raise RainError(f"{where}: unknown setting '{key}' (known: {', '.join(sorted(_FIELDS))})")
    lo, hi = st.limits(s)
    if s.kind == "vector":
        if (not isinstance(v, (list, tuple)) or len(v) != s.size
                or not all(_is_number(w) for w in v)):
            raise RainError(f"{where}: '{key}' must be a list of "
                            f"{_NUMBER_WORDS.get(s.size, s.size)} numbers{_in(s.unit)}, "
                            f"got {_r(v)}")
        if not all(_finite(x) and st.in_range(s, float(x)) for x in v):
            raise RainError(f"{where}: '{key}' = {_r(list(v))}{_unit(s.unit)} must be within "
                            f"[{lo}, {hi}]")
        return tuple(float(x) for x in v)
    if s.kind == "bool":
        if not isinstance(v, bool):
            raise RainError(f"{where}: '{key}' must be true or false, got {_r(v)}")
        return v
    if s.kind == "enum":
        if v not in s.choice_ids:
            raise RainError(f"{where}: '{key}' must be one of {', '.join(s.choice_ids)}, "
                            f"got {_r(v)}")
        return v
    if s.kind == "int":
        if not isinstance(v, int) or isinstance(v, bool):
            raise RainError(f"{where}: '{key}' must be an integer, got {_r(v)}")
    elif not _is_number(v):
        raise RainError(f"{where}: '{key}' must be a number{_unit(s.unit)}, got {_r(v)}")
    if not _finite(v) or not st.in_range(s, v):
        raise RainError(f"{where}: '{key}' = {_r(v)}{_unit(s.unit)} is out of range "
                        f"[{lo}, {hi}]")
    return int(v) if s.kind == "int" else float(v)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(v) -> bool:
    """A finite number that a float (and so a property) can hold: 10**400 is not."""
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _unit(unit: str) -> str:
    return f" {unit}" if unit else ""


def _in(unit: str) -> str:
    return f" in {unit}" if unit else ""


def parse_preset(text: str, where: str = "preset", path: str = "") -> Preset:
    """A Preset from TOML text; RainError (naming ``where`` and the key) on any problem."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise RainError(f"{where}: not valid TOML: {e}") from None
    except RecursionError:
        raise RainError(f"{where}: not a preset: nested too deeply") from None
    except ValueError as e:   # e.g. an integer of more than 4300 digits
        raise RainError(f"{where}: not valid TOML: {e}") from None
    for table in data:
        if table not in ("preset", "settings"):
            raise RainError(f"{where}: unknown table [{table}] (expected [preset] and [settings])")
    head = data.get("preset")
    if not isinstance(head, dict):
        raise RainError(f"{where}: missing [preset] table")
    for key in head:
        if key not in _HEADER_KEYS:
            raise RainError(f"{where}: unknown key 'preset.{key}' "
                            f"(known: {', '.join(_HEADER_KEYS)})")
    for key, required in _HEADER_KEYS.items():
        if required and key not in head:
            raise RainError(f"{where}: missing 'preset.{key}'")
        if key in head and not isinstance(head[key], str):
            raise RainError(f"{where}: 'preset.{key}' must be a string")
    if not head["name"].strip():
        raise RainError(f"{where}: 'preset.name' is empty")
    if head["kind"] not in KINDS:
        raise RainError(f"{where}: 'preset.kind' must be one of {', '.join(KINDS)}, "
                        f"got {_r(head['kind'])}")
    settings = validate_settings(data.get("settings", {}), where)
    if not settings:
        raise RainError(f"{where}: [settings] is empty: a preset must set something")
    return Preset(name=head["name"], kind=head["kind"], settings=settings,
                  description=head.get("description", ""), source=head.get("source", ""),
                  path=path)


def load_preset(path: str) -> Preset:
    """Read and validate one .toml preset file: a regular file of at most MAX_BYTES (a FIFO,
    device or folder named *.toml is refused without waiting on it)."""
    where = os.path.basename(path)
    try:
        raw = _read_regular(path)
    except OSError as e:
        raise RainError(f"{where}: cannot read preset: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise RainError(f"{where}: not UTF-8 text") from None
    return parse_preset(text, where, os.path.abspath(path))


def _read_regular(path: str) -> bytes:
    """The bytes of a regular file of at most MAX_BYTES; OSError otherwise. Opened without
    blocking and checked on the open descriptor, so a FIFO never hangs the caller."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError("not a regular file")
        with os.fdopen(fd, "rb") as f:
            fd = None
            raw = f.read(MAX_BYTES + 1)
    finally:
        if fd is not None:
            os.close(fd)
    if len(raw) > MAX_BYTES:
        raise OSError(f"larger than {MAX_BYTES // 1024} KiB, not a preset")
    return raw


def merged_params(base: RainParams, preset: Preset) -> RainParams:
    """``base`` with the preset's settings, validated as a whole (e.g. drop sizes in order),
    also as Scene.rain will hold it (float32: two drop sizes one float32 apart become equal)."""
    try:
        merged = dataclasses.replace(base, **preset.settings)
        RainParams(**{s.name: st.stored(s, getattr(merged, s.name)) for s in st.PARAMS})
        return merged
    except RainError as e:
        raise RainError(f"{os.path.basename(preset.path) or preset.name}: {e}") from None


def discover(folders) -> list[Preset]:
    """Every valid preset in the folders, sorted by kind, then its main value, then name.

    A file that fails to load (bad TOML or settings, nested too deeply, too large, not a
    regular file) is skipped here; ``discover_errors`` lists them, each naming its file, for
    the menu and the batch's warnings.
    """
    return sorted(_scan(folders)[0], key=_sort_key)


def discover_errors(folders) -> list[str]:
    return _scan(folders)[1]


def _scan(folders):
    found, errors = [], []
    for folder in folders:
        if not folder or not os.path.isdir(folder):
            continue
        try:
            names = sorted(os.listdir(folder))
        except OSError as e:
            errors.append(f"{folder}: cannot list presets: {e.strerror or e}")
            continue
        for fn in names:
            if fn.endswith(".toml"):
                try:
                    found.append(load_preset(os.path.join(folder, fn)))
                except RainError as e:
                    errors.append(str(e))
    return found, errors


def _sort_key(p: Preset):
    main = {"rain": "rain_rate", "sky": "sky_illuminance"}.get(p.kind)
    return (KINDS.index(p.kind), p.settings.get(main, math.inf) if main else 0.0, p.name)


def find_preset(ref: str, folders) -> Preset:
    """A preset by file path, file id (name without .toml) or display name."""
    if ref.endswith(".toml") or os.sep in ref:
        if not os.path.lexists(ref):
            raise RainError(f"preset file not found: {ref}")
        return load_preset(ref)
    presets, errors = _scan(folders)
    for p in presets:
        if ref in (p.id, p.name):
            return p
    for e in errors:  # a broken file of that name: say why rather than "not found"
        if e.startswith(f"{ref}.toml:"):
            raise RainError(e)
    ids = ", ".join(sorted(p.id for p in presets))
    raise RainError(f"no preset named '{ref}' (available: {ids})")


def safe_file_id(name: str) -> str:
    """An ASCII file id for a display name ("My rain 2" -> "my_rain_2")."""
    s = re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")
    return s or "preset"


def dump_preset(name: str, kind: str, settings: dict, description: str = "",
                source: str = "") -> str:
    """TOML text of a preset; validated first, and parsed back to make sure it round-trips."""
    if kind not in KINDS:
        raise RainError(f"preset kind must be one of {', '.join(KINDS)}, got {kind!r}")
    clean = validate_settings(dict(settings), f"preset '{name}'")
    lines = ["[preset]", f"name = {_toml_str(name)}"]
    if description:
        lines.append(f"description = {_toml_str(description)}")
    lines.append(f"kind = {_toml_str(kind)}")
    if source:
        lines.append(f"source = {_toml_str(source)}")
    lines += ["", "[settings]"]
    for k, v in clean.items():
        lines.append(f"{k} = {_toml_value(v)}")
    text = "\n".join(lines) + "\n"
    parse_preset(text, f"preset '{name}'")
    return text


def _toml_str(s: str) -> str:
    out = s.replace("\\", "\\\\").replace('"', '\\"')
    out = out.replace("\n", "\\n").replace("\t", "\\t").replace("\r", "\\r")
    return f'"{out}"'


def _toml_value(v) -> str:
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(v)
    return str(int(v))

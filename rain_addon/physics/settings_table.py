"""Every setting of the add-on, declared once (no bpy).

Each ``Setting`` holds what the rest of the add-on needs to know about one setting: its kind,
default, hard and soft limits, units (the physics unit for messages, the Blender unit and
subtype for the property), label, tooltip, enum choices, what depends on it, and where the panel
draws it. Generated from this table:

- ``params.RainParams`` (the fields with ``param=True``, in table order) and its validation,
- ``params.MAP_FIELDS`` (the fields whose ``depends`` holds "map"),
- the preset schema (``presets.validate_settings``),
- the Blender properties of ``Scene.rain`` (``blender/settings.py``), whose update callback runs
  only the hooks of the setting's ``depends``,
- the panel's setting rows (``blender/ui.py``).

Limits are compared in float32 for float settings (``in_range``): a FloatProperty stores
float32, so its hard limit 0.01 is stored as 0.0099999998; every value the property can store
is accepted, and nothing beyond what it can store.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

#: What may depend on a setting, in the order their hooks run: the baked map's staleness
#: digest, the compositor haze, the world, the streak layer.
DEPENDENCIES = ("map", "haze", "world", "streaks")
#: "collection": a Blender Collection (a pointer; only for settings with param=False).
KINDS = ("float", "int", "bool", "enum", "vector", "collection")
#: Panel sections (blender/ui.py); "<section>.header" is the section's header row.
SECTIONS = ("main", "sky", "rain", "haze", "haze.header", "streaks", "streaks.header", "map",
            "lights", "lights.header")
#: The range of an IntProperty (int32) where a setting gives no limit.
INT32 = (-2**31, 2**31 - 1)


@dataclasses.dataclass(frozen=True)
class Choice:
    """One item of an enum setting."""

    id: str
    label: str
    description: str


@dataclasses.dataclass(frozen=True)
class Place:
    """Where the panel draws a setting: a section, its position there (ascending), and
    whether a gap separates it from the row above."""

    section: str
    order: int
    separator: bool = False


@dataclasses.dataclass(frozen=True)
class Setting:
    """One setting. ``min``/``max`` are hard limits (None: unbounded); ``unit`` the physics unit
    in messages; ``bl_unit``/``bl_subtype`` the Blender property's; ``param`` False for a
    setting of the add-on only (not a RainParams field). ``visible_if``/``active_if`` are
    (setting, values): the panel draws the row only / greys it out unless that setting's
    value is one of the values."""

    name: str
    kind: str
    default: object
    label: str
    description: str
    min: float | int | None = None
    max: float | int | None = None
    soft_min: float | int | None = None
    soft_max: float | int | None = None
    unit: str = ""
    bl_unit: str = "NONE"
    bl_subtype: str = "NONE"
    precision: int | None = None
    step: int | None = None
    choices: tuple[Choice, ...] = ()
    depends: frozenset = frozenset()
    panel: tuple[Place, ...] = ()
    visible_if: tuple[str, tuple[str, ...]] | None = None
    active_if: tuple[str, tuple[str, ...]] | None = None
    param: bool = True

    @property
    def size(self) -> int:
        """Number of components of a vector setting (0 otherwise)."""
        return len(self.default) if self.kind == "vector" else 0

    @property
    def choice_ids(self) -> tuple[str, ...]:
        return tuple(c.id for c in self.choices)

    @property
    def python_type(self):
        return {"float": float, "int": int, "bool": bool, "enum": str,
                "vector": tuple[(float,) * max(self.size, 1)], "collection": object}[self.kind]


ALL = frozenset(DEPENDENCIES)
#: The sky model: every part of the picture follows it.
_SKY = ALL


def _choices(*items) -> tuple[Choice, ...]:
    return tuple(Choice(*c) for c in items)


# Declaration order = RainParams field order (for the params) and the order of preset keys.
# The comments give the physics meaning; ``description`` is the tooltip.
TABLE: tuple[Setting, ...] = (
    # R, mm/h
    Setting("rain_rate", "float", 4.0, "Rain Rate (mm/h)",
            "Rain intensity R in mm/h. Heavier rain thickens the haze, dims the sky light and "
            "brings more and larger drops. 4 mm/h is the paper's moderate rain",
            min=0.0, max=500.0, soft_max=200.0, precision=1, unit="mm/h", depends=_SKY,
            panel=(Place("main", 10), Place("rain", 10))),
    # E_soc, lux: the unobstructed overcast sky
    Setting("sky_illuminance", "float", 10000.0, "Sky Illuminance (lux)",
            "E_soc: horizontal illuminance of the unobstructed overcast sky, in lux. Sets the "
            "brightness of the whole picture: 2000 very dark, 5000 dark, 15000 normal overcast day",
            min=0.0, max=200000.0, soft_min=500.0, soft_max=30000.0, step=10000, precision=0,
            unit="lux", depends=_SKY, panel=(Place("main", 20), Place("sky", 10))),
    # E_soc measured at the dry ground ('GROUND') or at the cloud base
    Setting("sky_reference", "enum", "GROUND", "Measured At",
            "Where the sky illuminance is measured",
            choices=_choices(
                ("GROUND", "Dry Ground", "What open ground receives on a dry overcast day (a lux "
                 "meter, the presets); rain then dims it"),
                ("CLOUD_BASE", "Cloud Base", "The sky on the cloud/rain boundary (the paper read "
                 "literally): even a dry day's ground gets less, through the aerosol")),
            depends=_SKY, panel=(Place("sky", 20),)),
    # sigma_par, 1/km (0.26: 15 km Koschmieder visibility)
    Setting("aerosol_extinction", "float", 0.26, "Aerosol Extinction (1/km)",
            "sigma_par: extinction by air and aerosol without rain, in 1/km. 0.26 is about 15 km "
            "visibility; larger values add haze even in light rain",
            min=0.0, max=1000.0, soft_max=5.0, precision=3, unit="1/km", depends=_SKY,
            panel=(Place("rain", 20), Place("haze", 10))),
    # 'POWER': a R^b (Weber 2015); 'LINEAR': k R (the paper)
    Setting("extinction_model", "enum", "POWER", "Rain Extinction",
            "How rain rate becomes extinction sigma_rain",
            choices=_choices(
                ("POWER", "Power Law", "sigma_rain = a R^b (Weber et al. 2015: 0.312 R^0.67 1/km)"),
                ("LINEAR", "Linear (paper)", "sigma_rain = k R, the paper's linear form")),
            depends=_SKY, panel=(Place("rain", 30),)),
    Setting("extinction_a", "float", 0.312, "Power-law a (1/km)",
            "Coefficient a of sigma_rain = a R^b in 1/km (Weber 2015: 0.312). Larger values make "
            "the same rain hazier",
            min=0.0, max=100.0, precision=3, unit="1/km", depends=_SKY,
            panel=(Place("rain", 40),), visible_if=("extinction_model", ("POWER",))),
    Setting("extinction_b", "float", 0.67, "Power-law b",
            "Exponent b of sigma_rain = a R^b (Weber 2015: 0.67): how fast the haze thickens as "
            "the rain gets heavier",
            min=0.0, max=3.0, precision=3, depends=_SKY,
            panel=(Place("rain", 50),), visible_if=("extinction_model", ("POWER",))),
    Setting("extinction_linear", "float", 0.096, "Linear k (1/km per mm/h)",
            "k of the paper's sigma_rain = k R, in 1/km per mm/h: haze added per mm/h of rain",
            min=0.0, max=100.0, precision=3, unit="1/km per mm/h", depends=_SKY,
            panel=(Place("rain", 60),), visible_if=("extinction_model", ("LINEAR",))),
    # 'POWER': 1500 R^-0.28 m clamped 300..2000; 'FIXED': cloud_base_height
    Setting("cloud_base_model", "enum", "POWER", "Cloud Base",
            "Height of the cloud/rain boundary the sky sits on",
            choices=_choices(
                ("POWER", "From Rain Rate", "H = 1500 R^-0.28 m, clamped to 300..2000 m "
                 "(heuristic)"),
                ("FIXED", "Fixed Height", "A fixed cloud-base height")),
            depends=_SKY, panel=(Place("sky", 40, separator=True),)),
    # m above ground_level, used by 'FIXED'
    Setting("cloud_base_height", "float", 1000.0, "Cloud Base Height",
            "Cloud-base height above the ground (Fixed model). A lower base means a shorter, "
            "less dimmed path for the sky light",
            min=1.0, max=20000.0, unit="m", bl_unit="LENGTH", depends=_SKY,
            panel=(Place("sky", 50),), active_if=("cloud_base_model", ("FIXED",))),
    # how ground_level is found: 'AUTO' detected from the geometry (blender/ground.py) at each
    # bake, 'MANUAL' as typed. Not used by the physics; in the map's digest, so that switching
    # it marks the map stale and the next bake finds the ground again.
    Setting("ground_mode", "enum", "AUTO", "Ground",
            "How Ground Level is found",
            choices=_choices(
                ("AUTO", "Detect", "The first surface straight below the camera (the median over "
                 "an animated camera's frames), found when the map is baked: Ground Level is then "
                 "set to it. With nothing below the camera, Ground Level stays as it is"),
                ("MANUAL", "Manual", "Ground Level as typed")),
            depends=frozenset({"map"}), panel=(Place("sky", 55),)),
    # m, world z of the ground the cloud base is measured from
    Setting("ground_level", "float", 0.0, "Ground Level",
            "World Z of the ground the cloud base is measured from (your street level). Set by "
            "the bake when Ground is on Detect",
            min=-1e7, max=1e7, unit="m", bl_unit="LENGTH", depends=_SKY,
            panel=(Place("sky", 60),), active_if=("ground_mode", ("MANUAL",))),
    # the world below the horizon (blender/world.py)
    Setting("ground_albedo", "float", 0.2, "Ground Albedo",
            "Reflectance of the ground the world shows below the horizon: a brighter ground "
            "brightens what the scene reflects from below",
            min=0.0, max=1.0, bl_subtype="FACTOR", depends=frozenset({"world"}),
            panel=(Place("sky", 30),)),
    # m/s, horizontal wind (the paper's assumption 1)
    Setting("wind", "vector", (0.0, 0.0), "Wind (m/s)",
            "Horizontal wind velocity; drops fall slanted with it",
            min=-100.0, max=100.0, unit="m/s", depends=frozenset({"streaks"}),
            panel=(Place("rain", 70),)),
    # The bake region (not part of the map's staleness digest: the map covers what it covers)
    Setting("map_bounds_mode", "enum", "AUTO", "Map Region",
            "Where the ambient-light map is baked",
            choices=_choices(
                ("AUTO", "Camera Near Region", "Where streaks can appear over the frame range"),
                ("CUSTOM", "Custom Box", "The box given by Min and Max")),
            panel=(Place("map", 10),), param=False),
    Setting("map_bounds_min", "vector", (-10.0, -10.0, 0.0), "Min",
            "Lower corner of the custom map box: streaks outside the box are lit by direct "
            "sky rays, each frame (slower)",
            unit="m", bl_unit="LENGTH", bl_subtype="XYZ", panel=(Place("map", 20),),
            visible_if=("map_bounds_mode", ("CUSTOM",)), param=False),
    Setting("map_bounds_max", "vector", (10.0, 10.0, 10.0), "Max",
            "Upper corner of the custom map box: streaks outside the box are lit by direct "
            "sky rays, each frame (slower)",
            unit="m", bl_unit="LENGTH", bl_subtype="XYZ", panel=(Place("map", 30),),
            visible_if=("map_bounds_mode", ("CUSTOM",)), param=False),
    Setting("map_padding", "float", 1.0, "Padding",
            "Margin added around the automatic map region, so drops just outside the camera's "
            "near region still read the map",
            min=0.0, max=1000.0, unit="m", bl_unit="LENGTH", panel=(Place("map", 40),),
            visible_if=("map_bounds_mode", ("AUTO",)), param=False),
    # m (the near region is only metres deep)
    Setting("lattice_spacing", "float", 0.5, "Lattice Spacing",
            "Distance between map points. Smaller follows walls and eaves more closely but bakes "
            "longer",
            min=1e-4, max=1e4, soft_min=0.1, unit="m", bl_unit="LENGTH",
            depends=frozenset({"map"}), panel=(Place("map", 70),)),
    # 'ADAPTIVE' octree (blender/bake_adaptive.py) or 'UNIFORM' lattice
    Setting("map_mode", "enum", "ADAPTIVE", "Map Type",
            "How the ambient-light map places its points",
            choices=_choices(
                ("ADAPTIVE", "Adaptive", "A lattice of twice the lattice spacing, refined down "
                 "to half of it where the light varies (walls, eaves, overhangs): several times "
                 "more accurate there, for at most about twice the rays"),
                ("UNIFORM", "Uniform Lattice", "A regular lattice at the lattice spacing (the "
                 "paper's map): fastest, coarse at eaves and walls")),
            depends=frozenset({"map"}), panel=(Place("map", 50),)),
    # adaptive: cast directly in the leaves it cannot resolve
    Setting("map_exact", "bool", True, "Exact Near Walls",
            "Adaptive map: drops in the cells the map cannot resolve (cut by a wall or roof, or "
            "still varying when refinement stopped) take their light from direct sky rays "
            "instead of the interpolated map. Those cells are then not refined, so the bake is "
            "faster, and each such drop casts the map's directions per frame",
            depends=frozenset({"map"}), panel=(Place("map", 60),),
            visible_if=("map_mode", ("ADAPTIVE",))),
    # rays per point; the haze casts them too where the camera is outside the map
    Setting("direction_count", "int", 384, "Directions",
            "Sky rays per map point. More rays, less noise near walls",
            min=1, max=65536, soft_min=16, soft_max=4096, unit="rays",
            depends=frozenset({"map", "haze"}), panel=(Place("map", 80),)),
    # seed of the direction set (map, haze) and of the rain field (streaks)
    Setting("seed", "int", 0, "Seed",
            "Seed of the direction set and of the rain field: another seed gives other drops "
            "and other map noise",
            min=0, max=INT32[1], depends=frozenset({"map", "haze", "streaks"}),
            panel=(Place("map", 90),)),
    Setting("max_lattice_points", "int", 2_000_000, "Max Map Points",
            "A bake with more lattice points than this is refused",
            min=1, max=100_000_000, unit="points", panel=(Place("map", 100),)),
    Setting("max_bake_minutes", "float", 30.0, "Max Bake Time (min)",
            "A bake estimated to take longer than this is refused",
            min=0.0, max=10000.0, unit="min", panel=(Place("map", 110),)),
    # r in I_v = r k E_R + (1-r) I_T
    Setting("drop_reflectance", "float", 0.5, "Drop Reflectance r",
            "r in I = r k E + (1-r) I_T: the part of a drop's light that comes from the sky",
            min=0.0, max=1.0, bl_subtype="FACTOR", depends=frozenset({"streaks"}),
            panel=(Place("streaks", 30),)),
    # k, 1/sr (Monte-Carlo drop radiance / E_h, rain-physics.md)
    Setting("drop_k", "float", 0.13, "Drop k (1/sr)",
            "k in I_R = k E_R: drop radiance per lux of sky illuminance",
            min=0.0, max=10.0, precision=3, unit="1/sr", depends=frozenset({"streaks"}),
            panel=(Place("streaks", 40),)),
    # mm
    Setting("drop_min_diameter", "float", 0.5, "Min Drop (mm)",
            "Smallest drop drawn as a streak, in mm: smaller drops only add to the haze",
            min=0.01, max=10.0, precision=2, unit="mm", depends=frozenset({"streaks"}),
            panel=(Place("streaks", 50),)),
    # mm
    Setting("drop_max_diameter", "float", 6.0, "Max Drop (mm)",
            "Largest drop, in mm: it also sets how far from the camera streaks are drawn",
            min=0.01, max=10.0, precision=2, unit="mm", depends=frozenset({"streaks"}),
            panel=(Place("streaks", 60),)),
    Setting("drop_budget", "int", 100_000, "Drop Budget",
            "Most streaks per frame; above it opacity is scaled so the rain looks as dense",
            min=0, max=10_000_000, unit="drops", depends=frozenset({"streaks"}),
            panel=(Place("streaks", 70),)),
    # 'PER_DROP' or 'CENTER' (the paper's single value)
    Setting("streak_light", "enum", "PER_DROP", "Streak Light",
            "Where each streak's sky illuminance is read",
            choices=_choices(
                ("PER_DROP", "Per Drop", "Interpolate the map at each drop"),
                ("CENTER", "Region Centre", "One value at the near region's centre (the paper)")),
            depends=frozenset({"streaks"}), panel=(Place("streaks", 20),)),
    # 'PHYSICAL' or 'CONVENTIONAL' (paper Fig. 5b); the map is the same for both
    Setting("method", "enum", "PHYSICAL", "Method",
            "How the rain is lit: by the sky each drop sees, with haze (the paper's method), or "
            "the conventional constant light without haze",
            choices=_choices(
                ("PHYSICAL", "Ambient Light", "Each streak as bright as the sky it sees, with "
                 "haze"),
                ("CONVENTIONAL", "Conventional", "Constant white light, r = 0.5, no haze "
                 "(paper Fig. 5b)")),
            depends=frozenset({"haze", "world", "streaks"}),
            panel=(Place("main", 30), Place("haze", 20), Place("streaks", 10))),
    # The scene's own lights (physics/lights.py, drop_lighting.py, light_shadow.py)
    Setting("use_lights", "bool", True, "Scene Lights",
            "Light the streaks with the scene's lights too (street lamps, shop windows, "
            "headlights): each drop by the lights it sees, in their colour",
            depends=frozenset({"streaks"}), panel=(Place("lights.header", 10),), param=False),
    Setting("lights_from", "enum", "ALL", "Lights",
            "Which lights light the rain (each also has its own Lights Rain switch, below)",
            choices=_choices(("ALL", "All Lights", "Every light that renders"),
                             ("COLLECTION", "Collection", "The lights of the chosen collection "
                              "and its children")),
            depends=frozenset({"streaks"}), panel=(Place("lights", 10),), param=False),
    Setting("lights_collection", "collection", None, "Collection",
            "The collection whose lights light the rain (none chosen: no light does)",
            depends=frozenset({"streaks"}), panel=(Place("lights", 20),),
            visible_if=("lights_from", ("COLLECTION",)), param=False),
    # the share of a drop's E_R the skipped lights may add up to
    Setting("light_threshold", "float", 0.01, "Skip Threshold",
            "At each drop the faintest lights are left out (no shadow rays) while together "
            "they stay below this fraction of its light E_R: the error they can make",
            min=0.0, max=1.0, soft_max=0.2, precision=3, bl_subtype="FACTOR",
            depends=frozenset({"streaks"}), panel=(Place("lights", 30),)),
    Setting("light_exact", "bool", False, "Exact Shadow Edges",
            "Where a shadow's edge or a penumbra cuts a cell of the lights' visibility lattice, "
            "drops cast their own shadow rays (exact; rays every frame) instead of reading the "
            "lattice's finer nodes there (a hard edge blurred over 1/16 of the spacing)",
            depends=frozenset({"streaks"}), panel=(Place("lights", 40),)),
    Setting("use_haze", "bool", True, "Haze",
            "Add rain haze in the compositor: distant things fade into the sky light",
            depends=frozenset({"haze"}), panel=(Place("haze.header", 10),), param=False),
    Setting("use_streaks", "bool", True, "Streaks",
            "Draw the raindrop streaks near the camera, each as bright as the sky it sees",
            depends=frozenset({"streaks"}), panel=(Place("streaks.header", 10),), param=False),
)

BY_NAME: dict[str, Setting] = {s.name: s for s in TABLE}
#: The RainParams fields, in field order.
PARAMS: tuple[Setting, ...] = tuple(s for s in TABLE if s.param)


def get(name: str) -> Setting:
    return BY_NAME[name]


def depending_on(dep: str, params_only: bool = True) -> tuple[str, ...]:
    """Names of the settings ``dep`` depends on, in table order."""
    return tuple(s.name for s in (PARAMS if params_only else TABLE) if dep in s.depends)


def section(name: str) -> list[tuple[Setting, Place]]:
    """The settings a panel section draws, in their order there."""
    rows = [(s, pl) for s in TABLE for pl in s.panel if pl.section == name]
    return sorted(rows, key=lambda r: r[1].order)


def limits(s: Setting) -> tuple:
    """(min, max) hard limits, None where unbounded (an int is bounded by int32 anyway)."""
    if s.kind == "int":
        return (INT32[0] if s.min is None else s.min, INT32[1] if s.max is None else s.max)
    return s.min, s.max


def _f32(x) -> np.float32:
    with np.errstate(over="ignore"):
        return np.float32(x)


def in_range(s: Setting, v) -> bool:
    """True when the finite number v lies within the setting's hard limits.

    Float and vector settings compare in float32, as their Blender property stores them: the
    float32 rounding of a limit is inside, the next float32 beyond it is not (the property
    clamps to the limit's float32, so it never holds that). Ints compare exactly."""
    lo, hi = limits(s)
    if s.kind in ("float", "vector"):
        x = _f32(v)
        return (lo is None or x >= _f32(lo)) and (hi is None or x <= _f32(hi))
    return (lo is None or v >= lo) and (hi is None or v <= hi)


def stored(s: Setting, v):
    """v as the setting's Blender property holds it: float32 for float and vector settings."""
    if s.kind == "float":
        return float(_f32(v))
    if s.kind == "vector":
        return tuple(float(_f32(x)) for x in v)
    return v


def is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def check(s: Setting, v) -> str | None:
    """Why v is not a valid value of s (a message naming the field), or None when it is.

    Ints are not required to be integers here (RainParams takes 64.0 for 64, as before);
    the preset schema is stricter."""
    lo, hi = limits(s)
    if s.kind == "collection":
        if v is not None and not hasattr(v, "all_objects"):
            return f"{s.name} must be a collection or None, got {v!r}"
    elif s.kind == "enum":
        if v not in s.choice_ids:
            return f"{s.name} must be one of {s.choice_ids}, got {v!r}"
    elif s.kind == "bool":
        if not isinstance(v, bool):
            return f"{s.name} must be True or False, got {v!r}"
    elif s.kind == "vector":
        if not isinstance(v, (tuple, list)) or len(v) != s.size:
            return f"{s.name} must be {s.size} numbers, got {v!r}"
        for i, w in enumerate(v):
            if not is_number(w) or not math.isfinite(w) or not in_range(s, w):
                return (f"{s.name}[{i}] = {w}{_unit(s.unit)} must be finite and within "
                        f"[{lo}, {hi}]")
    else:
        if not is_number(v) or not math.isfinite(v):
            return f"{s.name} must be a finite number, got {v!r}"
        if not in_range(s, v):
            return f"{s.name} = {v}{_unit(s.unit)} is out of range [{lo}, {hi}]"
    return None


def _unit(unit: str) -> str:
    return f" {unit}" if unit else ""

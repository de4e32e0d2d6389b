"""A plain, validated snapshot of every parameter of the method (no bpy)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

from .errors import RainError


@dataclasses.dataclass(frozen=True)
class RainParams:
    """All settings the physics needs, in SI units unless a name says otherwise.

    Built from ``Scene.rain`` by ``api.params_from_scene``; tests build it directly.
    """

    rain_rate: float = 4.0                 # R, mm/h
    sky_illuminance: float = 10000.0       # E_soc, lux, unobstructed overcast sky
    sky_reference: str = "GROUND"          # E_soc at the dry ground ('GROUND') or the cloud base
    aerosol_extinction: float = 0.26       # sigma_par, 1/km (15 km Koschmieder visibility)
    extinction_model: str = "POWER"        # 'POWER': a*R^b (Weber 2015); 'LINEAR': sigma_rain*R (paper)
    extinction_a: float = 0.312            # 1/km
    extinction_b: float = 0.67
    extinction_linear: float = 0.096       # 1/km per mm/h
    cloud_base_model: str = "POWER"        # 'POWER': 1500*R^-0.28 m clamped 300..2000; 'FIXED'
    cloud_base_height: float = 1000.0      # m above ground_level, used by 'FIXED'
    ground_level: float = 0.0              # m, world z of the ground the cloud base is measured from
    ground_albedo: float = 0.2             # world below the horizon (see blender/world.py)
    wind: tuple[float, float] = (0.0, 0.0)  # m/s, horizontal wind (paper's assumption 1)
    lattice_spacing: float = 0.5           # m (the near region is only metres deep)
    map_mode: str = "ADAPTIVE"             # 'ADAPTIVE' octree (bake_adaptive) or 'UNIFORM' lattice
    map_exact: bool = True                 # adaptive: cast directly in the leaves it cannot resolve
    direction_count: int = 384             # rays per point: <= ~0.6% of E worst case at walls
    seed: int = 0
    max_lattice_points: int = 2_000_000
    max_bake_minutes: float = 30.0
    drop_reflectance: float = 0.5          # r in I_v = r k E_R + (1-r) I_T
    drop_k: float = 0.13                   # k, 1/sr (Monte-Carlo drop radiance / E_h, rain-physics.md)
    drop_min_diameter: float = 0.5         # mm
    drop_max_diameter: float = 6.0         # mm
    drop_budget: int = 100_000
    streak_light: str = "PER_DROP"         # 'PER_DROP' or 'CENTER' (the paper's single value)
    method: str = "PHYSICAL"               # 'PHYSICAL' or 'CONVENTIONAL' (paper Fig. 5b)

    def __post_init__(self) -> None:
        validate(self)

    def digest(self, fields: tuple[str, ...] | None = None) -> str:
        """A stable hash of the named fields (all when None), for staleness checks."""
        d = dataclasses.asdict(self)
        if fields is not None:
            d = {k: d[k] for k in fields}
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


#: The fields an ambient-light map depends on.
MAP_FIELDS = (
    "rain_rate", "sky_illuminance", "sky_reference", "aerosol_extinction", "extinction_model",
    "extinction_a", "extinction_b", "extinction_linear", "cloud_base_model", "cloud_base_height", "ground_level",
    "lattice_spacing", "direction_count", "seed", "map_mode", "map_exact",
)

_LIMITS = {
    # name: (min, max, unit)
    "rain_rate": (0.0, 500.0, "mm/h"),
    "sky_illuminance": (0.0, 200_000.0, "lux"),
    "aerosol_extinction": (0.0, 1000.0, "1/km"),
    "extinction_a": (0.0, 100.0, "1/km"),
    "extinction_b": (0.0, 3.0, ""),
    "extinction_linear": (0.0, 100.0, "1/km per mm/h"),
    "cloud_base_height": (1.0, 20_000.0, "m"),
    "ground_level": (-1e7, 1e7, "m"),
    "ground_albedo": (0.0, 1.0, ""),
    "lattice_spacing": (1e-4, 1e4, "m"),
    "direction_count": (1, 65536, "rays"),
    "max_lattice_points": (1, 100_000_000, "points"),
    "max_bake_minutes": (0.0, 10000.0, "min"),
    "drop_reflectance": (0.0, 1.0, ""),
    "drop_k": (0.0, 10.0, "1/sr"),
    "drop_min_diameter": (0.01, 10.0, "mm"),
    "drop_max_diameter": (0.01, 10.0, "mm"),
    "drop_budget": (0, 10_000_000, "drops"),
}

_CHOICES = {
    "sky_reference": ("GROUND", "CLOUD_BASE"),
    "extinction_model": ("POWER", "LINEAR"),
    "cloud_base_model": ("POWER", "FIXED"),
    "streak_light": ("PER_DROP", "CENTER"),
    "method": ("PHYSICAL", "CONVENTIONAL"),
    "map_mode": ("UNIFORM", "ADAPTIVE"),
}


def validate(p: RainParams) -> None:
    """Raise RainError naming the first bad field: NaN, infinite, out of range or unknown choice."""
    for name, (lo, hi, unit) in _LIMITS.items():
        v = getattr(p, name)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise RainError(f"{name} must be a finite number, got {v!r}")
        if not lo <= v <= hi:
            raise RainError(f"{name} = {v} {unit} is out of range [{lo}, {hi}]")
    for name, choices in _CHOICES.items():
        if getattr(p, name) not in choices:
            raise RainError(f"{name} must be one of {choices}, got {getattr(p, name)!r}")
    if not isinstance(p.map_exact, bool):
        raise RainError(f"map_exact must be True or False, got {p.map_exact!r}")
    for i, w in enumerate(p.wind):
        if not math.isfinite(w) or abs(w) > 100:
            raise RainError(f"wind[{i}] = {w} m/s must be finite and within ±100 m/s")
    if p.drop_min_diameter >= p.drop_max_diameter:
        raise RainError("drop_min_diameter must be smaller than drop_max_diameter")

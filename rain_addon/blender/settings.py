"""The add-on's settings: one PropertyGroup at ``Scene.rain``."""

from __future__ import annotations

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, PointerProperty)

from ..physics.params import RainParams

#: Functions ``f(scene)`` called after any setting changes (haze nodes, streaks, staleness).
#: Modules append to it in their own register() and remove themselves in unregister().
UPDATE_HOOKS: list = []


def _changed(self, context) -> None:
    scene = self.id_data
    for hook in list(UPDATE_HOOKS):
        hook(scene)


def _f(name, desc, default, unit="NONE", subtype="NONE", **kw):
    return FloatProperty(name=name, description=desc, default=default, unit=unit,
                         subtype=subtype, update=_changed, **kw)


class RainSettings(bpy.types.PropertyGroup):
    """Every parameter of the method, with units and limits."""

    # Sky
    sky_illuminance: _f(
        "Sky Illuminance (lux)",
        "E_soc: horizontal illuminance of the unobstructed overcast sky, in lux. Sets the "
        "brightness of the whole picture: 2000 very dark, 5000 dark, 15000 normal overcast day",
        10000.0, min=0.0, max=200000.0, soft_min=500.0, soft_max=30000.0, step=10000, precision=0)
    sky_reference: EnumProperty(
        name="Measured At", description="Where the sky illuminance is measured",
        items=[("GROUND", "Dry Ground", "What open ground receives on a dry overcast day (a lux "
                "meter, the presets); rain then dims it"),
               ("CLOUD_BASE", "Cloud Base", "The sky on the cloud/rain boundary (the paper read "
                "literally): even a dry day's ground gets less, through the aerosol")],
        default="GROUND", update=_changed)
    ground_albedo: _f(
        "Ground Albedo", "Reflectance of the ground the world shows below the horizon: a brighter "
        "ground brightens what the scene reflects from below",
        0.2, min=0.0, max=1.0, subtype="FACTOR")
    # Rain
    rain_rate: _f(
        "Rain Rate (mm/h)",
        "Rain intensity R in mm/h. Heavier rain thickens the haze, dims the sky light and "
        "brings more and larger drops. 4 mm/h is the paper's moderate rain",
        4.0, min=0.0, max=500.0, soft_max=200.0, precision=1)
    aerosol_extinction: _f(
        "Aerosol Extinction (1/km)",
        "sigma_par: extinction by air and aerosol without rain, in 1/km. 0.26 is about 15 km "
        "visibility; larger values add haze even in light rain",
        0.26, min=0.0, max=1000.0, soft_max=5.0, precision=3)
    extinction_model: EnumProperty(
        name="Rain Extinction", description="How rain rate becomes extinction sigma_rain",
        items=[("POWER", "Power Law", "sigma_rain = a R^b (Weber et al. 2015: 0.312 R^0.67 1/km)"),
               ("LINEAR", "Linear (paper)", "sigma_rain = k R, the paper's linear form")],
        default="POWER", update=_changed)
    extinction_a: _f("Power-law a (1/km)", "Coefficient a of sigma_rain = a R^b in 1/km "
                     "(Weber 2015: 0.312). Larger values make the same rain hazier", 0.312,
                     min=0.0, max=100.0, precision=3)
    extinction_b: _f("Power-law b", "Exponent b of sigma_rain = a R^b (Weber 2015: 0.67): "
                     "how fast the haze thickens as the rain gets heavier", 0.67,
                     min=0.0, max=3.0, precision=3)
    extinction_linear: _f("Linear k (1/km per mm/h)", "k of the paper's sigma_rain = k R, "
                          "in 1/km per mm/h: haze added per mm/h of rain", 0.096,
                          min=0.0, max=100.0, precision=3)
    cloud_base_model: EnumProperty(
        name="Cloud Base", description="Height of the cloud/rain boundary the sky sits on",
        items=[("POWER", "From Rain Rate", "H = 1500 R^-0.28 m, clamped to 300..2000 m (heuristic)"),
               ("FIXED", "Fixed Height", "A fixed cloud-base height")],
        default="POWER", update=_changed)
    cloud_base_height: _f("Cloud Base Height", "Cloud-base height above the ground (Fixed model). "
                          "A lower base means a shorter, less dimmed path for the sky light",
                          1000.0, unit="LENGTH", min=1.0, max=20000.0)
    ground_level: _f("Ground Level", "World Z of the ground the cloud base is measured "
                     "from (set it to your street level)",
                     0.0, unit="LENGTH", min=-1e7, max=1e7)
    wind: FloatVectorProperty(
        name="Wind (m/s)", description="Horizontal wind velocity; drops fall slanted with it",
        size=2, default=(0.0, 0.0), min=-100.0, max=100.0, update=_changed)
    # Ambient map
    map_bounds_mode: EnumProperty(
        name="Map Region", description="Where the ambient-light map is baked",
        items=[("AUTO", "Camera Near Region", "Where streaks can appear over the frame range"),
               ("CUSTOM", "Custom Box", "The box given by Min and Max")],
        default="AUTO", update=_changed)
    map_bounds_min: FloatVectorProperty(name="Min", subtype="XYZ", unit="LENGTH", size=3,
                                        description="Lower corner of the custom map box: "
                                        "streaks outside the box take the nearest map value",
                                        default=(-10.0, -10.0, 0.0), update=_changed)
    map_bounds_max: FloatVectorProperty(name="Max", subtype="XYZ", unit="LENGTH", size=3,
                                        description="Upper corner of the custom map box: "
                                        "streaks outside the box take the nearest map value",
                                        default=(10.0, 10.0, 10.0), update=_changed)
    map_padding: _f("Padding", "Margin added around the automatic map region, so drops "
                    "just outside the camera's near region still read the map", 1.0,
                    unit="LENGTH", min=0.0, max=1000.0)
    lattice_spacing: _f(
        "Lattice Spacing", "Distance between map points. Smaller follows walls and eaves more "
        "closely but bakes longer", 0.5, unit="LENGTH", min=0.0, max=10000.0, soft_min=0.1)
    map_mode: EnumProperty(
        name="Map Type", description="How the ambient-light map places its points",
        items=[("ADAPTIVE", "Adaptive", "A lattice at the lattice spacing, refined down to a "
                "quarter of it where the light varies (walls, eaves, overhangs): several times "
                "more accurate there, for several times the rays"),
               ("UNIFORM", "Uniform Lattice", "A regular lattice at the lattice spacing (the "
                "paper's map): fastest, coarse at eaves and walls")],
        default="ADAPTIVE", update=_changed)
    map_exact: BoolProperty(
        name="Exact Near Walls", description="Adaptive map: drops in the cells the map cannot "
        "resolve (cut by a wall or roof, or still varying when refinement stopped) take their "
        "light from direct sky rays instead of the interpolated map. Those cells are then not "
        "refined, so the bake is faster, and each such drop casts the map's directions per frame",
        default=True, update=_changed)
    direction_count: IntProperty(
        name="Directions", description="Sky rays per map point. More rays, less noise near walls",
        default=384, min=0, max=65536, soft_min=16, soft_max=4096, update=_changed)
    seed: IntProperty(name="Seed", description="Seed of the direction set and of the rain field: "
                   "another seed gives other drops and other map noise",
                      default=0, min=0, update=_changed)
    max_lattice_points: IntProperty(
        name="Max Map Points", description="A bake with more lattice points than this is refused",
        default=2_000_000, min=1, update=_changed)
    max_bake_minutes: _f(
        "Max Bake Time (min)", "A bake estimated to take longer than this is refused",
        30.0, min=0.0, max=10000.0)
    # Streaks
    method: EnumProperty(
        name="Method", description="How the rain is lit: by the sky each drop sees, with "
        "haze (the paper's method), or the conventional constant light without haze",
        items=[("PHYSICAL", "Ambient Light", "Each streak as bright as the sky it sees, with haze"),
               ("CONVENTIONAL", "Conventional", "Constant white light, r = 0.5, no haze (paper Fig. 5b)")],
        default="PHYSICAL", update=_changed)
    streak_light: EnumProperty(
        name="Streak Light", description="Where each streak's sky illuminance is read",
        items=[("PER_DROP", "Per Drop", "Interpolate the map at each drop"),
               ("CENTER", "Region Centre", "One value at the near region's centre (the paper)")],
        default="PER_DROP", update=_changed)
    drop_reflectance: _f("Drop Reflectance r", "r in I = r k E + (1-r) I_T: the part of a drop's "
                         "light that comes from the sky", 0.5, min=0.0, max=1.0, subtype="FACTOR")
    drop_k: _f("Drop k (1/sr)", "k in I_R = k E_R: drop radiance per lux of sky illuminance",
               0.13, min=0.0, max=10.0, precision=3)
    drop_min_diameter: _f("Min Drop (mm)", "Smallest drop drawn as a streak, in mm: "
                          "smaller drops only add to the haze", 0.5,
                          min=0.01, max=10.0, precision=2)
    drop_max_diameter: _f("Max Drop (mm)", "Largest drop, in mm: it also sets how far "
                          "from the camera streaks are drawn", 6.0, min=0.01, max=10.0, precision=2)
    drop_budget: IntProperty(
        name="Drop Budget", description="Most streaks per frame; above it opacity is scaled so "
        "the rain looks as dense", default=100_000, min=0, max=10_000_000, update=_changed)
    use_haze: BoolProperty(name="Haze", description="Add rain haze in the compositor: "
                           "distant things fade into the sky light",
                           default=True, update=_changed)
    use_streaks: BoolProperty(name="Streaks", description="Draw the raindrop streaks near "
                              "the camera, each as bright as the sky it sees",
                              default=True, update=_changed)
    # State kept so that removal restores what the user had (not shown in the UI)
    previous_world: PointerProperty(type=bpy.types.World, options={"HIDDEN"})
    previous_compositor: PointerProperty(type=bpy.types.NodeTree, options={"HIDDEN"})


def params_from_scene(scene) -> RainParams:
    """Scene.rain as a validated RainParams (raises RainError on NaN or out-of-range values)."""
    s = scene.rain
    return RainParams(
        rain_rate=s.rain_rate, sky_illuminance=s.sky_illuminance, sky_reference=s.sky_reference,
        aerosol_extinction=s.aerosol_extinction, extinction_model=s.extinction_model,
        extinction_a=s.extinction_a, extinction_b=s.extinction_b,
        extinction_linear=s.extinction_linear, cloud_base_model=s.cloud_base_model,
        cloud_base_height=s.cloud_base_height, ground_level=s.ground_level,
        ground_albedo=s.ground_albedo, wind=tuple(float(w) for w in s.wind),
        lattice_spacing=s.lattice_spacing, direction_count=s.direction_count, seed=s.seed,
        map_mode=s.map_mode, map_exact=bool(s.map_exact),
        max_lattice_points=s.max_lattice_points, max_bake_minutes=s.max_bake_minutes,
        drop_reflectance=s.drop_reflectance,
        drop_k=s.drop_k, drop_min_diameter=s.drop_min_diameter,
        drop_max_diameter=s.drop_max_diameter, drop_budget=s.drop_budget,
        streak_light=s.streak_light, method=s.method,
    )


CLASSES = (RainSettings,)


def register() -> None:
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.rain = PointerProperty(type=RainSettings)


def unregister() -> None:
    del bpy.types.Scene.rain
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)

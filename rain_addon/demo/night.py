"""The demo's night shot (issue 15): the street at dusk in heavy rain, lit by three street lamps
and a shop window, rendered with the streaks lit by the sky alone and by the lamps too.

After Fig. 5 (whose pictures stay as they were: this runs last), on the same street and camera:
the sky preset "Dusk street" (the sun 3 degrees below the horizon, 22 lux), HEAVY_RAIN, the
lamps (sodium-orange spots on 4 m posts, one just ahead of the camera so that part of the near
region is in its cone and part is not) and a warm shop window under the arcade (an area light
in front of the glass, as docs/model.md tells users to light an emissive window). The film is
exposed for the lamps, NIGHT_EXPOSURE_EV, the same for both pictures. Both render the lamps'
light on the street in Cycles; only the streaks differ: (e) use_lights off (the sky's k E_R
alone, near black at 22 lux), (f) on. summary.json gets the drops in a lamp's cone and between
the cones, with the median light they scatter toward the camera.
"""

from __future__ import annotations

import math
import os

import numpy as np

#: Film exposure (stops) of the night shot: a white plane under 30 lux of lamp light is
#: 30 / (110 pi) = 0.087 in Blender radiance, 0.7 after +3 EV.
NIGHT_EXPOSURE_EV = 3.0
#: The sky at dusk: presets/sky_dusk_street.toml.
NIGHT_PRESET = "sky_dusk_street"
#: Street lamps: (x, y) of the head (m), at LAMP_HEIGHT: the first over the street 4.5 m ahead
#: of the camera, so the drops in its cone nearer the camera are lit from beyond them (forward
#: scattering: they glow), the second far along by the arcade, the third across the street;
#: spot cone and blend; power (W, Blender units: 100 W is 11,000 lm on the add-on's 110 lm/W
#: scale, a sodium street lamp) and colour temperature (high-pressure sodium, 2,100 K).
LAMPS = ((2.5, 0.5), (5.0, 14.0), (-2.5, 5.0))
LAMP_HEIGHT = 4.2
LAMP_CONE_DEG, LAMP_BLEND, LAMP_RADIUS = 100.0, 0.25, 0.08
LAMP_POWER_W, LAMP_KELVIN = 100.0, 2100.0
#: The shop window's light, under the arcade 16 m ahead: centre, width x height (m), facing the
#: street (-x), 6 W (radiance 6 / (pi 4.5 m^2) = 0.42 W m^-2 sr^-1, 47 cd/m^2), 3,200 K.
WINDOW = ((7.95, 12.0, 1.4), (2.5, 1.8), 6.0, 3200.0)

CASES = (("e", "(e) Dusk, {rain:g} mm/h, three street lamps and a shop window: streaks lit by "
                "the sky alone"),
         ("f", "(f) The same, streaks lit by the lamps too (scene lights, issue 15)"))


def add_lights(scene, coll) -> list:
    """The lamps (with their posts) and the shop window's light, in ``coll``."""
    import bpy
    obs = []
    for k, (x, y) in enumerate(LAMPS):
        ld = bpy.data.lights.new(f"Street Lamp {k + 1}", "SPOT")
        ld.energy, ld.spot_size, ld.spot_blend = LAMP_POWER_W, math.radians(LAMP_CONE_DEG), \
            LAMP_BLEND
        ld.shadow_soft_size, ld.use_temperature, ld.temperature = LAMP_RADIUS, True, LAMP_KELVIN
        ob = bpy.data.objects.new(ld.name, ld)
        ob.location = (x, y, LAMP_HEIGHT)
        coll.objects.link(ob)
        obs.append(ob)
        obs.append(_post(coll, f"Street Lamp Post {k + 1}", x + math.copysign(0.5, x), y))
    (cx, cy, cz), (w, h), power, kelvin = WINDOW
    ld = bpy.data.lights.new("Shop Window", "AREA")
    # Turned 90 degrees about y: its -z faces the street (-x), its x is vertical (the size is
    # the window's height), its y runs along the street (size_y its width).
    ld.shape, ld.size, ld.size_y, ld.energy = "RECTANGLE", h, w, power
    ld.use_temperature, ld.temperature = True, kelvin
    ob = bpy.data.objects.new(ld.name, ld)
    ob.location = (cx, cy, cz)
    ob.rotation_euler = (0.0, math.radians(90.0), 0.0)
    coll.objects.link(ob)
    return obs + [ob]


def _post(coll, name: str, x: float, y: float):
    """A 10 cm square post from the pavement to just under the lamp head."""
    import bpy
    h, z1 = 0.05, LAMP_HEIGHT - 0.1
    v = [(x + a, y + b, z) for z in (0.0, z1) for a, b in ((-h, -h), (h, -h), (h, h), (-h, h))]
    f = [(0, 1, 2, 3), (4, 7, 6, 5), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0)]
    me = bpy.data.meshes.new(name)
    me.from_pydata(v, [], f)
    ob = bpy.data.objects.new(name, me)
    coll.objects.link(ob)
    return ob


def run(demo, summary: dict, heavy_rain: float) -> list[tuple[np.ndarray, str]]:
    """Render (e) and (f) into demo.out_dir; their figures go to summary['night']. Returns
    (image, caption) per picture, for the contact sheet."""
    from .. import api
    from ..physics import presets
    from .measure import image_stats, load_png
    from .render import _render
    from .street import COLLECTION
    import bpy
    scene, out_dir = demo.scene, demo.out_dir
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    sky = presets.load_preset(os.path.join(root, "presets", NIGHT_PRESET + ".toml"))
    add_lights(scene, bpy.data.collections[COLLECTION])
    scene.rain.rain_rate = heavy_rain
    scene.rain.sky_illuminance = sky.settings["sky_illuminance"]
    scene.rain.method, scene.rain.use_haze, scene.rain.use_streaks = "PHYSICAL", True, True
    scene.view_settings.exposure = NIGHT_EXPOSURE_EV
    api.bake_ambient_map(scene)
    api.build_streaks(scene)
    out, night = [], {"sky_lux": sky.settings["sky_illuminance"],
                      "exposure_ev": NIGHT_EXPOSURE_EV, "rain_rate": heavy_rain}
    for key, caption in CASES:
        scene.rain.use_lights = key == "f"
        scene.frame_set(1)
        path = os.path.join(out_dir, f"night_{key}.png")
        night[f"{key}_render_s"] = _render(scene, path)[0]
        img = load_png(path)
        night[f"{key}_mean_luminance"] = image_stats(img, demo.box)["mean_luminance"]
        out.append((img, caption.format(rain=heavy_rain)))
    night.update(cone_stats(api.streaks_for_frame(scene, 1), api.scene_lights(scene),
                            float(scene.rain.drop_k)))
    summary["night"] = night
    return out


def cone_stats(d: dict, lights, k: float) -> dict:
    """Drops in a lamp's cone (attenuation >= 0.5) and outside every cone, with the median
    luminance (cd/m^2) of the light they scatter toward the camera (I_lights) and of their
    sky part (k E_R_sky)."""
    from ..physics.lights import LUMA, spot_attenuation
    P = np.asarray(d["positions"], np.float64)
    spots = [lt for lt in lights if lt.kind == "SPOT"]
    att = np.zeros(len(P))
    for lt in spots:
        att = np.maximum(att, spot_attenuation(lt, P - lt.centre))
    Y = np.asarray(d["I_lights"], np.float64) @ LUMA
    inside, outside = att >= 0.5, att == 0.0

    def med(x):
        return float(np.median(x)) if len(x) else 0.0
    return {"drops": int(len(P)), "light_pairs": int(d["light_pairs"]),
            "drops_in_cones": int(inside.sum()), "drops_between_cones": int(outside.sum()),
            "median_I_lights_in_cones": med(Y[inside]),
            "median_I_lights_between_cones": med(Y[outside]),
            "median_sky_light": med(k * np.asarray(d["E_R_sky"], np.float64))}

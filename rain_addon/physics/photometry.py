"""The add-on's one photometric scale: lux and cd/m^2 to Blender's radiometric units (pure numpy).

Blender lights a scene in radiometric units (W/m^2, W/(m^2 sr)); the paper's sky is given in
photometric ones (lux, cd/m^2). We use one fixed conversion everywhere, radiance = luminance /
LUMINOUS_EFFICACY with LUMINOUS_EFFICACY = 110 lm/W, the luminous efficacy of overcast diffuse
daylight (Littlefair 1985, 1988). So 10 klx of sky is 90.9 W/m^2 and a white
Lambertian plane under it has radiance 10000 / 110 / pi = 28.9.

The picture is exposed once, with the fixed EXPOSURE_EV (the scene's colour-management exposure,
set by world.setup_sky_world and restored by world.restore_world): 28.9 * 2^-5 = 0.90, so a white
plane under 10 klx of open-sky light is near white on screen. The world is attenuated by the rain
layer like the map (world.py, sky.sky_transmittance): with the 'PHYSICAL' method the plane is lit
by sky.open_sky_illuminance(ground_level), e.g. 0.46 E without rain, 0.22 E at 4 mm/h. The
exposure never follows the rain rate or the sky illuminance, so a darker sky or heavier rain
really renders darker (a scene may pick its own fixed exposure once, as the demo does).

Colour-management exposure does not change the linear pixels of an OPEN_EXR render (checked in
tests/blender/test_world.py), so measured EXR values are radiances in these units.
"""

from __future__ import annotations

import numpy as np

#: lm/W, overcast diffuse daylight (Littlefair). Blender radiance = luminance / this.
LUMINOUS_EFFICACY = 110.0

#: Stops of the scene's view exposure set with the sky world (a white plane at 10 klx -> 0.90).
EXPOSURE_EV = -5.0


def radiance(luminance):
    """Blender radiance (W m^-2 sr^-1) of a luminance in cd/m^2."""
    return np.asarray(luminance, dtype=np.float64) / LUMINOUS_EFFICACY


def irradiance(illuminance):
    """Blender irradiance (W/m^2) of an illuminance in lux."""
    return np.asarray(illuminance, dtype=np.float64) / LUMINOUS_EFFICACY


def lambertian_radiance(illuminance, albedo: float = 1.0):
    """Radiance albedo * E / (pi * 110) of a Lambertian surface under illuminance E (lux)."""
    return albedo * irradiance(illuminance) / np.pi


def display_value(radiance_value):
    """A linear radiance after the fixed exposure (what the view transform receives)."""
    return np.asarray(radiance_value, dtype=np.float64) * 2.0 ** EXPOSURE_EV

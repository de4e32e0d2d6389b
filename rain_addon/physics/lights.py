"""The scene's own lights at a drop: Blender's point, spot, area and sun lights (pure numpy).

Units. Lengths are metres (``in_metres`` reads a light of a scene in other units). A light's
``power`` is Blender's: watts for point, spot and area lights, W/m^2 for a sun, already times
2^exposure; ``color`` is linear Rec.709 (times the blackbody colour when
the light uses a temperature). ``illuminance`` gives Blender irradiance in W/m^2; times
photometry.LUMINOUS_EFFICACY (110 lm/W, the one scale of the world and the map) it is lux.

What "the illuminance at a drop" is here: the irradiance on a small plane at the drop turned
to face the light (for an area light, the magnitude of the vector irradiance, whose direction
is the mean direction the light arrives from). For a point-like light it is the light's
intensity over d^2; it is what a small diffuse probe facing the light measures, which the
benchmark compares with Cycles.

The models follow Cycles (measured against its renders in bench/bench_lights.py):

- point, spot: a point of radiant intensity I = P / (4 pi) W/sr (Normalize off and radius
  r > 0: I = P r^2). With a radius and Soft Falloff (the default) the light acts as a disk of
  radius r facing the drop, E = I / (d^2 + r^2) (finite at d = 0); without Soft Falloff as a
  Lambertian sphere, E = I / max(d, r)^2. A radius-0 light is kept MIN_DISTANCE away.
- spot: times smoothstep((cos phi - cos(size/2)) / ((1 - cos(size/2)) blend)), phi measured in
  the light's own (scaled) frame, a step when blend = 0; a 0-degree cone lights nothing.
- area: a one-sided Lambertian emitter of radiance L = P / (pi A) (Normalize off: P / pi) over
  its world-space shape (size times the object's scale); square and rectangle exactly
  (Lambert's formula in closed form), disk and ellipse as an area-preserving POLYGON_EDGES-gon,
  and beyond FAR_FIELD half-diagonals as a point of intensity L A cos. Spread s < 180 degrees:
  Cycles' soft-box grid, L(a) = L max(0, tan(s/2) - tan a) / (tan(s/2) - s/2) at angle a from
  the normal (the same total power), integrated by Gauss-Legendre quadrature near the light;
  spread 0 is a beam of P / A along the normal.
- sun: E = strength, from the direction of the light's +Z axis; ``angle`` only widens the
  directions its shadow rays sample.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from .area_lights import (FAR_FIELD, POLYGON_EDGES, SPREAD_NODES,  # noqa: F401 - the models'
                          _area_rows, area_frame, outline,              # one namespace
                          polygon_vector_irradiance, spread_factor, sunflower, surface_samples)
from .errors import RainError

KINDS = ("POINT", "SPOT", "AREA", "SUN")
SHAPES = ("SQUARE", "RECTANGLE", "DISK", "ELLIPSE")
#: m: a drop is never nearer a radius-0 point or spot light than this (about a drop's radius).
MIN_DISTANCE = 1e-3
#: Rec.709 luminance weights of linear RGB: the lux of a coloured light is Y of its colour.
LUMA = np.array([0.2126, 0.7152, 0.0722])


@dataclasses.dataclass(frozen=True)
class Light:
    """One light in world space. ``axes``: the 3x3 matrix whose columns are the light object's
    local x, y, z axes in world space, with its scale (a light shines along -z)."""

    name: str
    kind: str
    position: tuple
    axes: tuple
    color: tuple = (1.0, 1.0, 1.0)
    power: float = 1000.0           # W (point, spot, area) or W/m^2 (sun), after exposure
    radius: float = 0.0             # m, point and spot (shadow_soft_size)
    soft_falloff: bool = True
    spot_size: float = math.pi / 4  # rad, the whole cone
    spot_blend: float = 0.15
    shape: str = "SQUARE"
    size: float = 1.0               # m, before the object's scale
    size_y: float = 1.0
    spread: float = math.pi         # rad
    angle: float = 0.0              # rad, the sun's angular diameter
    normalize: bool = True
    cast_shadow: bool = True

    def __post_init__(self) -> None:
        validate(self)

    @property
    def centre(self) -> np.ndarray:
        return np.asarray(self.position, np.float64)

    @property
    def matrix(self) -> np.ndarray:
        return np.asarray(self.axes, np.float64).reshape(3, 3)

    @property
    def emits(self) -> bool:
        """False when it cannot light anything (zero power or colour, a 0-degree cone)."""
        if self.power == 0.0 or not any(self.color):
            return False
        return not (self.kind == "SPOT" and self.spot_size <= 0.0)


def validate(light: Light) -> None:
    """RainError naming the light and the field: an unknown kind or shape, a power, colour or
    size that is not a finite number >= 0, or a singular transform."""
    who = f"light '{light.name}'"
    if light.kind not in KINDS:
        raise RainError(f"{who}: unknown light type {light.kind!r} (known: {', '.join(KINDS)})")
    if light.shape not in SHAPES:
        raise RainError(f"{who}: unknown area shape {light.shape!r}")
    for field in ("power", "radius", "spot_size", "spot_blend", "size", "size_y", "spread",
                  "angle"):
        v = getattr(light, field)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
            raise RainError(f"{who}: {field} = {v!r} must be a finite number >= 0")
    if len(light.color) != 3 or not all(math.isfinite(c) and c >= 0.0 for c in light.color):
        raise RainError(f"{who}: colour {tuple(light.color)!r} must be three finite numbers >= 0")
    # In plain Python (a frame reads every light: numpy's per-call cost would dominate).
    a = [float(x) for x in light.axes]
    if len(a) != 9 or not all(math.isfinite(x) for x in a + [float(x) for x in light.position]):
        raise RainError(f"{who}: its transform is not finite")
    det = (a[0] * (a[4] * a[8] - a[5] * a[7]) - a[1] * (a[3] * a[8] - a[5] * a[6])
           + a[2] * (a[3] * a[7] - a[4] * a[6]))
    if light.kind in ("SPOT", "SUN") and not abs(det) > 1e-300:
        raise RainError(f"{who}: its transform is singular (a zero scale)")


# --- Scene units ------------------------------------------------------------------------------

def in_metres(light: Light, s: float) -> Light:
    """A light read in scene units of ``s`` metres each, in metres, lighting as Cycles renders
    it in that scene.

    Cycles computes in scene units: a point light of P W lights a surface d units away with
    P / (4 pi d^2) W/m^2 whatever a unit is, and a sun's strength and the world's radiance do
    not depend on the unit. So its position, radius and sizes are s times theirs in metres
    (the axes, the object's rotation and scale, stay), and where a model's illuminance is a
    power over an area (point and spot lights but those with Normalize off and a radius, area
    lights with Normalize on or no size) the power is s^2 times Blender's: E = s^2 P /
    (4 pi (s d)^2) is what Cycles gives. Where it is not (a sun; Normalize off: E = P r^2 /
    (d^2 + r^2), an area's radiance P / pi: ratios of lengths) the power stays. A pixel of a
    lit surface and a drop next to it then keep one scale, the picture's, in a scene of any unit."""
    if s == 1.0:
        return light
    power = light.power * s * s if _power_per_area(light) else light.power
    return dataclasses.replace(light, position=tuple(float(x) * s for x in light.position),
                               radius=light.radius * s, size=light.size * s,
                               size_y=light.size_y * s, power=power)


def _power_per_area(light: Light) -> bool:
    """Whether the light's illuminance is its power over an area (it scales as 1 / length^2)."""
    if light.kind == "SUN":
        return False
    if light.kind == "AREA":
        return light.normalize or area_frame(light)[6] == 0.0
    return light.normalize or light.radius == 0.0


# --- Unoccluded illuminance -------------------------------------------------------------------

def illuminance(light: Light, points) -> tuple[np.ndarray, np.ndarray]:
    """(E, w): the unoccluded irradiance E (N,) W/m^2 at world points (N, 3) on a plane facing
    the light, and w (N, 3), the unit direction from each point toward the light (the vector
    irradiance's direction for an area light; any unit vector where E = 0)."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    E, W = illuminance_rows(light, np.ascontiguousarray(P.T))
    return E, W.T


def illuminance_rows(light: Light, PT: np.ndarray, origin=None) -> tuple[np.ndarray, np.ndarray]:
    """``illuminance`` with points and directions as rows of components, PT (3, N) and W
    (3, N) (numpy is slow over 3-wide rows: the per-drop sums use this). The work runs in PT's
    dtype (float32 for the frames' drops); ``origin`` (3,) is the point the PT are taken from
    (None: the world's origin), so float32 holds offsets of metres, not world coordinates."""
    n = PT.shape[1]
    dt = PT.dtype
    if not light.emits or n == 0:
        return np.zeros(n, dt), _default_dirs(light, n).T.astype(dt)
    if light.kind in ("POINT", "SPOT"):
        return _point_rows(light, PT, origin)
    if light.kind == "SUN":
        z = light.matrix[:, 2]
        return (np.full(n, float(light.power), dt),
                np.repeat((z / np.linalg.norm(z)).astype(dt)[:, None], n, 1))
    return _area_rows(light, PT, origin)


def _centre(light: Light, origin, dtype) -> np.ndarray:
    """The light's centre from ``origin`` (None: the world's), in float64, then in dtype."""
    c = light.centre if origin is None else light.centre - np.asarray(origin, np.float64)
    return c.astype(dtype)


def misses(light: Light, centres, radii, origin=None) -> np.ndarray:
    """(K,) True where the light lights no point within radii (K,) m of centres (3, K) (taken
    from ``origin``, None: the world's): its illuminance there is exactly 0, as it does not
    emit, the ball lies behind an area light's emitting side or outside a spot's cone (a
    rotation times a uniform scale; 1e-9 margins)."""
    return misses_many([light], centres, radii, origin)[0]


def misses_many(lights, centres, radii, origin=None) -> np.ndarray:
    """``misses`` of each of the lights, (L, K); the spots' cones tested together."""
    C = np.asarray(centres, np.float64).reshape(3, -1)
    R = np.asarray(radii, np.float64).reshape(-1)
    out = np.zeros((len(lights), len(R)), bool)
    cones = []
    for i, light in enumerate(lights):
        if not light.emits:
            out[i] = True
        elif light.kind == "AREA":
            q = C - _centre(light, origin, np.float64)[:, None]
            dist = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
            n = area_frame(light)[3]
            out[i] = n[0] * q[0] + n[1] * q[1] + n[2] * q[2] + R < -1e-9 * (1.0 + dist + R)
        elif light.kind == "SPOT" and _uniform_axis(tuple(light.axes)) is not None:
            cones.append(i)
    if cones:
        out[cones] = _cone_misses([lights[i] for i in cones], C, R, origin)
    return out


def _cone_misses(spots, C: np.ndarray, R: np.ndarray, origin) -> np.ndarray:
    """(S, K): balls (centres C (3, K), radii R) wholly outside each spot's cone."""
    S = np.array([_centre(lt, origin, np.float64) for lt in spots])[:, :, None]   # (S, 3, 1)
    A = np.array([_uniform_axis(tuple(lt.axes)) for lt in spots])[:, :, None]
    half = np.array([min(0.5 * float(lt.spot_size), math.pi / 2) for lt in spots])[:, None]
    q = C[None] - S                                                            # (S, 3, K)
    dist = np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + q[:, 2] * q[:, 2])
    slack = 1e-9 * (1.0 + dist + R)
    apart = dist > R + slack                      # the apex outside the ball
    d = np.where(apart, dist, 1.0)
    beta = np.arccos(np.clip((A[:, 0] * q[:, 0] + A[:, 1] * q[:, 1] + A[:, 2] * q[:, 2]) / d,
                             -1.0, 1.0))
    spread = np.arcsin(np.clip(R / d, 0.0, 1.0))
    return apart & (beta - spread > half + 1e-9)


def _default_dirs(light: Light, n: int) -> np.ndarray:
    out = np.zeros((n, 3))
    out[:, 2] = 1.0
    return out


def _intensity(light: Light) -> float:
    """W/sr of a point or spot light."""
    if not light.normalize and light.radius > 0.0:
        return float(light.power) * light.radius ** 2
    return float(light.power) / (4.0 * math.pi)


def _point(light: Light, P: np.ndarray):
    E, v = _point_rows(light, np.ascontiguousarray(np.asarray(P, np.float64).T))
    return E, v.T


def _point_rows(light: Light, PT: np.ndarray, origin=None):
    dt = PT.dtype
    v = _centre(light, origin, dt)[:, None] - PT       # (3, N): toward the light
    d2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    d = np.sqrt(d2)
    r = float(light.radius)
    if r > 0.0 and light.soft_falloff:
        E = _intensity(light) / (d2 + r * r)
    else:
        E = _intensity(light) / np.maximum(d2, max(r, MIN_DISTANCE) ** 2)
    if len(d) and d.min() < 1e-12:   # at the light's centre: the direction it points, reversed
        near = d < 1e-12
        v /= np.where(near, 1.0, d)
        v[:, near] = (_default_dirs(light, 1)[0] if light.kind == "POINT"
                      else -_axis(light))[:, None]
    else:
        v /= d
    if light.kind == "SPOT":
        E *= _spot_rows(light, -v, unit=True)
    return E, v


def _axis(light: Light) -> np.ndarray:
    z = light.matrix[:, 2]
    return -z / np.linalg.norm(z)


def smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@functools.lru_cache(maxsize=256)
def _uniform_axis(axes: tuple):
    """The unit direction a spot shines (-z) when its axes are a rotation times one scale
    (their Gram matrix a multiple of the identity), else None."""
    M = np.asarray(axes, np.float64).reshape(3, 3)
    G = M.T @ M
    if not np.allclose(G, G[0, 0] * np.eye(3), rtol=0.0, atol=1e-12 * G[0, 0]):
        return None
    z = M[:, 2]
    return -z / np.linalg.norm(z)


@functools.lru_cache(maxsize=256)
def _inverse_axes(axes: tuple) -> np.ndarray:
    return np.linalg.inv(np.asarray(axes, np.float64).reshape(3, 3))


def spot_attenuation(light: Light, rays: np.ndarray) -> np.ndarray:
    """The spot's cone and blend (N,) for rays (N, 3) from the light toward the points: the
    angle phi from the axis is measured in the light's own frame (a non-uniform scale widens
    the cone along the scaled axis, as in Cycles)."""
    return _spot_rows(light, np.asarray(rays, np.float64).reshape(-1, 3).T)


def _spot_rows(light: Light, rays: np.ndarray, unit: bool = False) -> np.ndarray:
    """spot_attenuation of rays as rows of components (3, N) (``unit``: unit vectors)."""
    half = 0.5 * float(light.spot_size)
    if half <= 0.0:
        return np.zeros(rays.shape[1], rays.dtype)
    axis = _uniform_axis(tuple(light.axes))
    if axis is not None:        # a rotation times a uniform scale: the angle in world space,
        zero = None             # as 1 - cos(phi) = |u - axis|^2 / 2 of the ray's direction u
        if unit:
            u = rays
        else:
            n = np.sqrt(rays[0] * rays[0] + rays[1] * rays[1] + rays[2] * rays[2])
            zero = n == 0.0
            u = rays / np.where(zero, 1.0, n)
        qx, qy, qz = u[0] - float(axis[0]), u[1] - float(axis[1]), u[2] - float(axis[2])
        q = 0.5 * (qx * qx + qy * qy + qz * qz)
        if zero is not None and zero.any():
            q[zero] = 1.0       # no direction: cos(phi) = 0
        return _cone_q(light, q)
    else:
        local = (_inverse_axes(tuple(light.axes)) @ rays).astype(rays.dtype)     # (3, N)
        n = np.sqrt(local[0] * local[0] + local[1] * local[1] + local[2] * local[2])
        cos_phi = -local[2] / np.where(n > 0, n, 1.0)
    return _cone(light, cos_phi)


def _cone_q(light: Light, q: np.ndarray) -> np.ndarray:
    """``_cone`` at q = 1 - cos(phi) (full precision near the axis and at a narrow cone's edge,
    where 1 - cos(phi) in float32 would keep one digit)."""
    half = min(0.5 * float(light.spot_size), math.pi / 2)
    q_half = 2.0 * math.sin(0.5 * half) ** 2                 # 1 - cos(half), to the last bit
    width = q_half * float(light.spot_blend)
    if width <= 0.0:
        return (q < q_half).astype(q.dtype)
    return smoothstep((q_half - q) / width)


def _cone(light: Light, cos_phi: np.ndarray) -> np.ndarray:
    """The spot's cone and blend at cosines cos_phi of the angle from its axis."""
    return _cone_q(light, 1.0 - cos_phi)


# --- Colour temperature -----------------------------------------------------------------------

#: Wyman, Sloan & Shirley (2013), "Simple analytic approximations to the CIE XYZ colour matching
#: functions" (JCGT 2(2)), multi-lobe fit: (weight, mean nm, sigma below, sigma above) per lobe.
_CMF = {"x": ((1.056, 599.8, 37.9, 31.0), (0.362, 442.0, 16.0, 26.7), (-0.065, 501.1, 20.4, 26.2)),
        "y": ((0.821, 568.8, 46.9, 40.5), (0.286, 530.9, 16.3, 31.1)),
        "z": ((1.217, 437.0, 11.8, 36.0), (0.681, 459.0, 26.0, 13.8))}
#: CIE XYZ to linear Rec.709 (D65), IEC 61966-2-1.
_XYZ_TO_709 = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415],
                        [0.0557, -0.2040, 1.0570]])


@functools.lru_cache(maxsize=64)
def blackbody_rgb(kelvin: float) -> np.ndarray:
    """Linear Rec.709 colour of a black body at ``kelvin`` with luminance Y = 1 (Planck's law
    through the CIE 1931 observer, 360-830 nm in 1 nm steps); negative channels of very red or
    very blue bodies, outside the Rec.709 gamut, are clipped to 0."""
    lam = np.arange(360.0, 831.0)
    x = 1e-9 * lam
    # Planck: spectral radiance up to a constant, c2 = hc/k = 1.4388e-2 m K.
    B = 1.0 / (x ** 5 * np.expm1(1.4388e-2 / (x * float(kelvin))))
    xyz = np.array([sum(w * np.exp(-0.5 * ((lam - mu) / np.where(lam < mu, s1, s2)) ** 2)
                        for w, mu, s1, s2 in _CMF[c]) @ B for c in "xyz"])
    rgb = np.maximum(_XYZ_TO_709 @ (xyz / xyz[1]), 0.0)
    rgb /= float(LUMA @ rgb)
    rgb.flags.writeable = False          # kept per temperature: the frames read it again
    return rgb

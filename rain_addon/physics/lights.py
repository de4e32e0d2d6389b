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
  (Lambert's polygon formula), disk and ellipse as an area-preserving POLYGON_EDGES-gon, and
  beyond FAR_FIELD half-diagonals as a point of intensity L A cos. Spread s < 180 degrees:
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

from .errors import RainError

KINDS = ("POINT", "SPOT", "AREA", "SUN")
SHAPES = ("SQUARE", "RECTANGLE", "DISK", "ELLIPSE")
#: m: a drop is never nearer a radius-0 point or spot light than this (about a drop's radius).
MIN_DISTANCE = 1e-3
#: Beyond this many half-diagonals an area light is a point (relative error below (1/20)^2).
FAR_FIELD = 20.0
#: Edges of the polygon that stands in for a disk or ellipse light (area-preserving).
POLYGON_EDGES = 48
#: Gauss-Legendre nodes per axis for an area light with spread < 180 degrees near it.
SPREAD_NODES = 12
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
    M = np.asarray(light.axes, np.float64).reshape(3, 3)
    if not (np.all(np.isfinite(M)) and np.all(np.isfinite(light.position))):
        raise RainError(f"{who}: its transform is not finite")
    if light.kind in ("SPOT", "SUN") and not abs(np.linalg.det(M)) > 1e-300:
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
    lights with Normalize on or no size) the power is s^2 times Blender's: E = s^2 P / (4 pi (s d)^2) is what Cycles gives.
    Where it is not (a sun; Normalize off: E = P r^2 / (d^2 + r^2), an area's radiance P / pi,
    ratios of lengths) the power stays. A pixel of a lit surface and a drop next to it then
    keep one scale, the picture's, in a scene of any unit."""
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
    if not light.emits or len(P) == 0:
        return np.zeros(len(P)), _default_dirs(light, len(P))
    if light.kind in ("POINT", "SPOT"):
        return _point(light, P)
    if light.kind == "SUN":
        z = light.matrix[:, 2]
        return np.full(len(P), float(light.power)), np.tile(z / np.linalg.norm(z), (len(P), 1))
    return _area(light, P)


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
    # Per component on contiguous rows (numpy is slow over 3-wide rows): v = centre - P.
    v = light.centre[:, None] - P.T
    d2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    d = np.sqrt(d2)
    r = float(light.radius)
    if r > 0.0 and light.soft_falloff:
        E = _intensity(light) / (d2 + r * r)
    else:
        E = _intensity(light) / np.maximum(d2, max(r, MIN_DISTANCE) ** 2)
    near = d < 1e-12
    v /= np.where(near, 1.0, d)
    w = v.T
    if near.any():   # at the light's centre: the direction the light points, reversed
        w[near] = _default_dirs(light, 1)[0] if light.kind == "POINT" else -_axis(light)
    if light.kind == "SPOT":
        E *= spot_attenuation(light, -w)
    return E, w


def _axis(light: Light) -> np.ndarray:
    z = light.matrix[:, 2]
    return -z / np.linalg.norm(z)


def smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@functools.lru_cache(maxsize=256)
def _inverse_axes(axes: tuple) -> np.ndarray:
    return np.linalg.inv(np.asarray(axes, np.float64).reshape(3, 3))


def spot_attenuation(light: Light, rays: np.ndarray) -> np.ndarray:
    """The spot's cone and blend (N,) for rays (N, 3) from the light toward the points: the
    angle phi from the axis is measured in the light's own frame (a non-uniform scale widens
    the cone along the scaled axis, as in Cycles)."""
    half = 0.5 * float(light.spot_size)
    if half <= 0.0:
        return np.zeros(len(rays))
    local = _inverse_axes(tuple(light.axes)) @ np.asarray(rays, np.float64).T   # (3, N)
    n = np.sqrt(local[0] * local[0] + local[1] * local[1] + local[2] * local[2])
    cos_phi = -local[2] / np.where(n > 0, n, 1.0)
    cos_half = math.cos(min(half, math.pi / 2))
    width = (1.0 - cos_half) * float(light.spot_blend)
    if width <= 0.0:
        return (cos_phi > cos_half).astype(np.float64)
    return smoothstep((cos_phi - cos_half) / width)


# --- Area lights ------------------------------------------------------------------------------

def area_frame(light: Light):
    """(centre, unit u, unit v, emission normal n, len_u, len_v, area, radiance scale) of an
    area light in world space; the radiance is power x scale."""
    M = light.matrix
    nu, nv = np.linalg.norm(M[:, 0]), np.linalg.norm(M[:, 1])
    sy = light.size if light.shape in ("SQUARE", "DISK") else light.size_y
    len_u, len_v = light.size * nu, sy * nv
    round_ = light.shape in ("DISK", "ELLIPSE")
    A = len_u * len_v * (math.pi / 4.0 if round_ else 1.0)
    u = M[:, 0] / (nu if nu > 0 else 1.0)
    v = M[:, 1] / (nv if nv > 0 else 1.0)
    n = np.cross(u, v)
    n = n / np.linalg.norm(n) if np.linalg.norm(n) > 0 else -M[:, 2] / np.linalg.norm(M[:, 2])
    if np.dot(n, M[:, 2]) > 0:
        n = -n                    # it emits along -z
    scale = 1.0 / (math.pi * A) if light.normalize and A > 0 else 1.0 / math.pi
    return light.centre, u, v, n, len_u, len_v, A, scale


def outline(light: Light) -> np.ndarray:
    """World vertices (K, 3) of the area light's outline, counter-clockwise about its normal;
    a disk or ellipse as the area-preserving POLYGON_EDGES-gon."""
    c, u, v, n, lu, lv, _, _ = area_frame(light)
    if light.shape in ("DISK", "ELLIPSE"):
        K = POLYGON_EDGES
        t = 2.0 * math.pi * np.arange(K) / K
        s = math.sqrt(2.0 * math.pi / (K * math.sin(2.0 * math.pi / K)))
        uv = 0.5 * s * np.c_[lu * np.cos(t), lv * np.sin(t)]
    else:
        uv = 0.5 * np.array([[-lu, -lv], [lu, -lv], [lu, lv], [-lu, lv]])
    V = c + uv[:, :1] * u + uv[:, 1:] * v
    if np.dot(np.cross(u, v), n) < 0:
        V = V[::-1]
    return V


def polygon_vector_irradiance(vertices: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Lambert's formula: the vector irradiance J (N, 3) at points P (N, 3) of a planar polygon
    of unit radiance, J = 1/2 sum_k theta_k n_k over its edges (theta_k the angle the edge
    subtends, n_k the unit normal of the plane through the point and the edge). Exact."""
    # float32 past the subtraction (a hot path; 1e-6 relative is far inside any tolerance).
    V = np.asarray(vertices, np.float64)
    PT = np.asarray(P, np.float64).T
    units = []
    for v in V:                                  # unit vectors to the vertices, (3, N) each
        r = (v[:, None] - PT).astype(np.float32)
        r /= np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
        units.append(r)
    J = np.zeros(PT.shape, np.float32)
    for k, a in enumerate(units):
        b = units[(k + 1) % len(units)]
        c = np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                      a[0] * b[1] - a[1] * b[0]])
        sin_t = np.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
        theta = np.arctan2(sin_t, a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
        c *= 0.5 * theta / np.where(sin_t > 0, sin_t, 1.0)
        J += c
    return J.T.astype(np.float64)


def _area(light: Light, P: np.ndarray):
    c, u, v, n, lu, lv, A, scale = area_frame(light)
    L = float(light.power) * scale
    rel = P - c
    h = rel @ n                                     # height above the emitting side
    if light.spread <= 0.0:
        return _beam(light, P, rel, h, u, v, n, lu, lv, A)
    d = np.sqrt(np.einsum("ij,ij->i", rel, rel))
    front = h > 0
    near = front & (d <= FAR_FIELD * 0.5 * math.hypot(lu, lv)) & (A > 0.0)
    # The far field everywhere (a point of intensity L A cos(a) f(a); a zero-size light keeps
    # its power P / pi), then the near field where it holds.
    LA = L * A if A > 0 else float(light.power) / math.pi
    dd = np.where(d > 0, d, 1.0)
    cos_e = np.where(front, h / dd, 0.0)
    E = LA * cos_e * spread_factor(light, cos_e) / (dd * dd)
    w = -rel / dd[:, None]
    w[~front] = -n
    idx = np.nonzero(near)[0]
    if len(idx):
        Q = P if len(idx) == len(P) else P[idx]
        if light.spread >= math.pi:
            J = L * polygon_vector_irradiance(outline(light), Q)
            J *= -np.sign(J @ n)[:, None]         # toward the light, against its emission
        else:
            J = L * _spread_quadrature(light, Q)
        m = np.sqrt(np.einsum("ij,ij->i", J, J))
        E[idx] = m
        w[idx] = np.where(m[:, None] > 0, J / np.where(m > 0, m, 1.0)[:, None], -n)
    return E, w


def spread_factor(light: Light, cos_a) -> np.ndarray:
    """Cycles' spread attenuation of radiance at cos(angle from the normal), 1 at 180 deg."""
    cos_a = np.asarray(cos_a, np.float64)
    if light.spread >= math.pi:
        return np.where(cos_a > 0, 1.0, 0.0)
    h = 0.5 * float(light.spread)
    tan_h = math.tan(h)
    norm = 1.0 / (tan_h - h) if h > 0.05 else 3.0 / h ** 3
    c = np.clip(cos_a, 1e-12, 1.0)
    tan_a = np.sqrt(np.maximum(1.0 - c * c, 0.0)) / c
    return np.where(cos_a > 0, np.maximum((tan_h - tan_a) * norm, 0.0), 0.0)


def surface_samples(light: Light, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n points (n, 3) spread evenly over the area light's world shape (a Fibonacci lattice on a
    rectangle, a sunflower on a disk or ellipse: no row lines up with an edge), with their
    area weights (n,) summing to A."""
    c, u, v, _, lu, lv, A, _ = area_frame(light)
    if light.shape in ("DISK", "ELLIPSE"):
        xy = 0.5 * sunflower(n)
    else:
        k = np.arange(n)
        xy = np.c_[(k + 0.5) / n, np.mod(0.5 + k * (math.sqrt(5.0) - 1.0) / 2.0, 1.0)] - 0.5
    pts = c + (xy[:, :1] * lu) * u + (xy[:, 1:] * lv) * v
    return pts, np.full(len(pts), A / len(pts))


def _spread_quadrature(light: Light, P: np.ndarray) -> np.ndarray:
    """Vector irradiance (N, 3) per unit radiance of an area light with spread < 180 degrees,
    by SPREAD_NODES^2 Gauss-Legendre nodes over its shape (polar for a disk or ellipse)."""
    c, u, v, n, lu, lv, _, _ = area_frame(light)
    g, gw = np.polynomial.legendre.leggauss(SPREAD_NODES)
    if light.shape in ("DISK", "ELLIPSE"):
        s = 0.5 * (g + 1.0)                                  # r^2 in [0, 1]
        t = 2.0 * math.pi * (np.arange(2 * SPREAD_NODES) + 0.5) / (2 * SPREAD_NODES)
        rr, tt = np.meshgrid(np.sqrt(s), t)
        xy = 0.5 * np.c_[(rr * np.cos(tt)).ravel(), (rr * np.sin(tt)).ravel()]
        wts = np.tile(gw * 0.5, len(t)) * (math.pi / 4.0) / len(t) * 2.0
    else:
        gx, gy = np.meshgrid(0.5 * g, 0.5 * g)
        xy = np.c_[gx.ravel(), gy.ravel()]
        wts = np.outer(gw, gw).ravel() * 0.25
    Y = c + (xy[:, :1] * lu) * u + (xy[:, 1:] * lv) * v          # (Q, 3)
    dA = wts * lu * lv
    R = Y[None, :, :] - P[:, None, :]                            # (N, Q, 3) point -> surface
    rho = np.linalg.norm(R, axis=2)
    cos_e = -(R @ n) / rho                                       # emission angle at the surface
    k = spread_factor(light, cos_e) * cos_e * dA[None, :] / rho ** 3
    return np.einsum("nq,nqj->nj", k, R)


def _beam(light: Light, P, rel, h, u, v, n, lu, lv, A):
    """Spread 0: the power leaves along the normal only, a beam of P / A over the shape."""
    x, y = (rel @ u) / (0.5 * lu if lu > 0 else 1.0), (rel @ v) / (0.5 * lv if lv > 0 else 1.0)
    if light.shape in ("DISK", "ELLIPSE"):
        inside = x * x + y * y <= 1.0
    else:
        inside = (np.abs(x) <= 1.0) & (np.abs(y) <= 1.0)
    flux = float(light.power) / A if light.normalize and A > 0 else float(light.power)
    E = np.where(inside & (h > 0), flux, 0.0)
    return E, np.tile(-n, (len(P), 1))


def sunflower(n: int) -> np.ndarray:
    """n points (n, 2) evenly over the unit disk (Vogel's sunflower, golden angle)."""
    k = np.arange(n) + 0.5
    r = np.sqrt(k / n)
    a = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.c_[r * np.cos(a), r * np.sin(a)]


# --- Colour temperature -----------------------------------------------------------------------

#: Wyman, Sloan & Shirley (2013), "Simple analytic approximations to the CIE XYZ colour matching
#: functions" (JCGT 2(2)), multi-lobe fit: (weight, mean nm, sigma below, sigma above) per lobe.
_CMF = {"x": ((1.056, 599.8, 37.9, 31.0), (0.362, 442.0, 16.0, 26.7), (-0.065, 501.1, 20.4, 26.2)),
        "y": ((0.821, 568.8, 46.9, 40.5), (0.286, 530.9, 16.3, 31.1)),
        "z": ((1.217, 437.0, 11.8, 36.0), (0.681, 459.0, 26.0, 13.8))}
#: CIE XYZ to linear Rec.709 (D65), IEC 61966-2-1.
_XYZ_TO_709 = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415],
                        [0.0557, -0.2040, 1.0570]])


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
    return rgb / float(LUMA @ rgb)

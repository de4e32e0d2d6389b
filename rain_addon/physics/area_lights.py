"""Area lights at a drop (pure numpy): the part of physics/lights.py (which has the units and
the models' summary) for Blender's square, rectangle, disk and ellipse lights with spread.

A one-sided Lambertian emitter of radiance L = P / (pi A) (Normalize off: P / pi) over its
world shape; Lambert's polygon formula near it (in closed form for a rectangle), a point beyond
FAR_FIELD half-diagonals, Cycles' soft-box spread by Gauss-Legendre quadrature, spread 0 a beam.
``light`` is a lights.Light.
"""

from __future__ import annotations

import functools
import math

import numpy as np

#: Beyond this many half-diagonals an area light is a point (relative error below (1/20)^2).
FAR_FIELD = 20.0
#: Edges of the polygon that stands in for a disk or ellipse light (area-preserving).
POLYGON_EDGES = 48
#: In float32, a rectangle light's closed form is taken in float64 at points nearer its plane
#: than this fraction of its shorter side (float32 there: 1e-3 of E; beyond it 1e-5).
NEAR_PLANE = 0.01
#: Gauss-Legendre nodes per axis for an area light with spread < 180 degrees near it.
SPREAD_NODES = 12


# --- Area lights ------------------------------------------------------------------------------

@functools.lru_cache(maxsize=256)
def area_frame(light):
    """(centre, unit u, unit v, emission normal n, len_u, len_v, area, radiance scale) of an
    area light in world space; the radiance is power x scale (kept per light: do not change
    the arrays)."""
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


@functools.lru_cache(maxsize=256)
def outline(light) -> np.ndarray:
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
    PT = np.ascontiguousarray(np.asarray(P, np.float64).reshape(-1, 3).T)
    return _polygon_rows(vertices, PT).T.astype(np.float64)


def _polygon_rows(vertices: np.ndarray, PT: np.ndarray) -> np.ndarray:
    """polygon_vector_irradiance at points as rows of components PT (3, N): J (3, N) float32
    (past the subtraction: a hot path; 1e-6 relative is far inside any tolerance)."""
    V = np.asarray(vertices, np.float64)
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
    return J


def _area(light, P: np.ndarray):
    E, W = _area_rows(light, np.ascontiguousarray(np.asarray(P, np.float64).T))
    return E, W.T


def _area_rows(light, PT: np.ndarray, origin=None):
    """(E (N,), W (3, N)) of an area light at points as rows of components PT (3, N), taken
    from ``origin`` (None: the world's origin), in PT's dtype."""
    c, u, v, n, lu, lv, A, scale = area_frame(light)
    dt = PT.dtype
    o = np.zeros(3) if origin is None else np.asarray(origin, np.float64)
    L = float(light.power) * scale
    rel = PT - (c - o).astype(dt)[:, None]
    nx, ny, nz = (float(x) for x in n)
    h = nx * rel[0] + ny * rel[1] + nz * rel[2]          # height above the emitting side
    if light.spread <= 0.0:
        E, w = _beam(light, rel.T.astype(np.float64), h, u, v, n, lu, lv, A)
        return E.astype(dt), np.ascontiguousarray(w.T, dt)
    d = np.sqrt(rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2])
    front = h > 0
    near = front & (d <= FAR_FIELD * 0.5 * math.hypot(lu, lv)) & (A > 0.0)
    # The far field where the near field does not hold (a point of intensity L A cos(a) f(a);
    # a zero-size light keeps its power P / pi), then the near field.
    LA = L * A if A > 0 else float(light.power) / math.pi
    idx = np.nonzero(near)[0]
    if len(idx) == len(h):
        return _near_rows(light, PT, rel, h, L, o)
    if 2 * len(idx) > len(h):     # mostly near: every point's near rows (no gathers), then
        E, W = _near_rows(light, PT, rel, np.where(front, h, 1.0).astype(dt), L, o)
        E[~near] = 0.0            # the others' (any height stands in behind the light)
        W[:, ~near] = -n.astype(dt)[:, None]
        idx = idx[:0]
    else:
        E = np.zeros(len(h), dt)
        W = np.repeat(-n.astype(dt)[:, None], len(h), axis=1)
    far = np.nonzero(front & ~near)[0]
    if len(far):
        dd = np.where(d[far] > 0, d[far], 1.0)
        cos_e = h[far] / dd
        E[far] = LA * cos_e * spread_factor(light, cos_e) / (dd * dd)
        W[:, far] = -rel[:, far] / dd
    if len(idx):
        E[idx], W[:, idx] = _near_rows(light, PT[:, idx], rel[:, idx], h[idx], L, o)
    return E, W


def _near_rows(light, PT: np.ndarray, rel: np.ndarray, h: np.ndarray, L: float, o):
    """(E, W) at points in front of the area light of radiance L, near it: PT (3, n) taken
    from o (3,), their offsets from its centre rel (3, n) and heights h (n,)."""
    n = area_frame(light)[3]
    dt = PT.dtype
    if light.spread >= math.pi and _is_rectangle(light):
        m, w = _rectangle_rows(light, rel, h)
        return L * m, w
    if light.spread >= math.pi:
        # The outline runs counter-clockwise about n: the formula's J points away from the
        # light at every point in front (n.J > 0; its sign is not read per point, where n.J
        # is lost in rounding beside the light's plane).
        J = -L * _polygon_rows(outline(light) - o, PT).astype(dt)
    else:
        J = L * _spread_quadrature(light, PT.T.astype(np.float64) + o).T.astype(dt)
    m = np.sqrt(J[0] * J[0] + J[1] * J[1] + J[2] * J[2])
    return m, np.where(m > 0, J / np.where(m > 0, m, 1.0), -n.astype(dt)[:, None])


def _is_rectangle(light) -> bool:
    """A square or rectangle light whose sides are at right angles (no shear)."""
    _, u, v, _, _, _, _, _ = area_frame(light)
    return light.shape in ("SQUARE", "RECTANGLE") and abs(float(u @ v)) < 1e-12


def _rectangle_rows(light, rel: np.ndarray, h: np.ndarray):
    """Lambert's formula for a rectangle of unit radiance in closed form, in its own frame
    (u, v, n): (|J| (n,), J / |J| (3, n) toward the light) at points rel (3, n) from its
    centre at heights h > 0 (n,) in front of it. An edge at distance rho from the point whose
    ends lie at g1 < g0 along it subtends theta = atan2((g0 - g1) rho, rho^2 + g0 g1), and the
    plane through it and the point has the unit normal (h, 0, g) / rho for the edge along v at
    u-offset g from the point (likewise along u). In rel's dtype; in float32, points nearer
    the plane than NEAR_PLANE of the shorter side are redone in float64 (there the edges'
    terms cancel: 1e-3 of E in float32)."""
    _, u, v, n, lu, lv, _, _ = area_frame(light)
    a, b = 0.5 * lu, 0.5 * lv
    ux, uy, uz = (float(c) for c in u)
    vx, vy, vz = (float(c) for c in v)
    x = ux * rel[0] + uy * rel[1] + uz * rel[2]
    y = vx * rel[0] + vy * rel[1] + vz * rel[2]
    h2 = h * h
    gx, gy = (a - x, -a - x), (b - y, -b - y)     # offsets of the edges u = +-a, v = +-b
    Gx, Gy = gx[0] * gx[1], gy[0] * gy[1]
    t = []
    for g, G, span in ((gx, Gy, lv), (gy, Gx, lu)):
        for k in (0, 1):               # the edge at offset g[k], spanning the other axis
            r2 = h2 + g[k] * g[k]
            rho = np.sqrt(r2)
            r2 += G
            t.append(np.arctan2(span * rho, r2) / rho)
    tx0, tx1, ty0, ty1 = t
    Jx = h * (tx0 - tx1)
    Jy = h * (ty0 - ty1)
    Jz = tx0 * gx[0] - tx1 * gx[1] + ty0 * gy[0] - ty1 * gy[1]
    m = np.sqrt(Jx * Jx + Jy * Jy + Jz * Jz)      # > 0: the point is in front
    # J is away from the light here (Jz > 0); toward it: -J / |J|, in world axes.
    s = -1.0 / m
    Jx *= s
    Jy *= s
    Jz *= s
    w = np.empty((3, len(h)), h.dtype)
    for i in range(3):
        np.multiply(Jx, float(u[i]), out=w[i])
        w[i] += Jy * float(v[i])
        w[i] += Jz * float(n[i])
    m *= 0.5
    if h.dtype != np.float64:
        low = np.flatnonzero(h < NEAR_PLANE * min(lu, lv))
        if len(low):
            m[low], w[:, low] = _rectangle_rows(light, rel[:, low].astype(np.float64),
                                                h[low].astype(np.float64))
    return m, w


def spread_factor(light, cos_a) -> np.ndarray:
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


def surface_samples(light, n: int) -> tuple[np.ndarray, np.ndarray]:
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


def _spread_quadrature(light, P: np.ndarray) -> np.ndarray:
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


def _beam(light, rel, h, u, v, n, lu, lv, A):
    """Spread 0: the power leaves along the normal only, a beam of P / A over the shape."""
    x, y = (rel @ u) / (0.5 * lu if lu > 0 else 1.0), (rel @ v) / (0.5 * lv if lv > 0 else 1.0)
    if light.shape in ("DISK", "ELLIPSE"):
        inside = x * x + y * y <= 1.0
    else:
        inside = (np.abs(x) <= 1.0) & (np.abs(y) <= 1.0)
    flux = float(light.power) / A if light.normalize and A > 0 else float(light.power)
    E = np.where(inside & (h > 0), flux, 0.0)
    return E, np.tile(-n, (len(rel), 1))


def sunflower(n: int) -> np.ndarray:
    """n points (n, 2) evenly over the unit disk (Vogel's sunflower, golden angle)."""
    k = np.arange(n) + 0.5
    r = np.sqrt(k / n)
    a = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.c_[r * np.cos(a), r * np.sin(a)]

"""Culling the rain field against the camera: the hash cells near the frustum, the drops a
camera can resolve, and the expected count of those (see drops).

Pure numpy. Units: positions in world metres, diameters in metres (mm for the bin edges),
speeds in m/s, times in s.
"""

from __future__ import annotations

import numpy as np

from .camera import CameraModel
from .drop_physics import N0
from .rain_field import FieldBins

def _inv3(R: np.ndarray) -> np.ndarray:
    """Inverse of a 3x3 matrix by its adjugate (np.linalg.inv goes through LAPACK, whose
    thread start-up costs milliseconds on a busy machine)."""
    a, b, c = R[0]
    d, e, f = R[1]
    g, h, i = R[2]
    adj = np.array([[e * i - f * h, c * h - b * i, b * f - c * e],
                    [f * g - d * i, a * i - c * g, c * d - a * f],
                    [d * h - e * g, b * g - a * h, a * e - b * d]])
    return adj / (a * adj[0, 0] + b * adj[1, 0] + c * adj[2, 0])


def _camera_frame(cam: CameraModel):
    M = np.asarray(cam.matrix, np.float64)
    return M[:3, 3], _inv3(M[:3, :3])


def _apply(P: np.ndarray, t: np.ndarray, RT: np.ndarray) -> np.ndarray:
    """(P - t) @ RT without BLAS (a 3-wide matmul is cheaper as column operations)."""
    return _apply_rows(np.ascontiguousarray(np.asarray(P).T), t, RT).T


def _apply_rows(X: np.ndarray, t: np.ndarray, RT: np.ndarray) -> np.ndarray:
    """The same on points stored as rows (3, N): returns (3, N) camera coordinates."""
    x = X[0] - t[0]
    y = X[1] - t[1]
    z = X[2] - t[2]
    out = np.empty_like(X)
    for j in range(3):
        np.multiply(x, RT[0, j], out=out[j])
        out[j] += y * RT[1, j]
        out[j] += z * RT[2, j]
    return out


def _far_limit(cam: CameraModel, d_m) -> np.ndarray:
    return np.minimum(cam.visible_distance(d_m), cam.clip_end)


def _cells_near(cam: CameraModel, cell, shift, near: float, far, pad, cam_t: np.ndarray,
                RinvT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cells that may hold points of the frustum [near, far_b] grown by pad_b metres, for
    several lattices b at once (edge cell[b], displaced by shift[b]): integer cells (N, 3) and
    the lattice index (N,) of each."""
    cell, far, pad = (np.atleast_1d(np.asarray(a, np.float64)) for a in (cell, far, pad))
    shift = np.asarray(shift, np.float64).reshape(-1, 3)
    x0, x1, y0, y1 = cam.frame
    R = np.asarray(cam.matrix, np.float64)[:3, :3]
    rays = np.array([[x, y, -1.0] for x in (x0, x1) for y in (y0, y1)]) @ R.T  # unit depth
    ends = np.concatenate([np.broadcast_to(near * rays, (len(far), 4, 3)),
                           far[:, None, None] * rays[None]], axis=1) + cam_t    # (B, 8, 3)
    lo = np.floor((ends.min(axis=1) - pad[:, None] - shift) / cell[:, None]).astype(np.int64)
    hi = np.floor((ends.max(axis=1) + pad[:, None] - shift) / cell[:, None]).astype(np.int64)
    n = hi - lo + 1
    if np.prod(n.astype(np.float64), axis=1).sum() > 5e7:
        raise MemoryError("rain field query too large")
    # The candidate cells as rows (3, M): per-axis arithmetic on contiguous arrays.
    grids = [np.indices(tuple(int(v) for v in n[b])).reshape(3, -1) + lo[b][:, None]
             for b in range(len(far))]
    which = np.repeat(np.arange(len(far)), [g.shape[1] for g in grids])
    G = np.concatenate(grids, axis=1)
    sc = cell[which]
    X = np.empty(G.shape)
    for j in range(3):                     # (g + 0.5) * cell + shift, cell centres
        np.add(G[j], 0.5, out=X[j])
        X[j] *= sc
        X[j] += np.take(shift[:, j], which)
    c = _apply_rows(X, cam_t, RinvT)
    depth = -c[2]
    r = 0.5 * np.sqrt(3.0) * sc + pad[which]
    ok = (depth >= near - r) & (depth <= far[which] + r)
    ok &= (c[0] - x1 * depth) <= r * np.hypot(1.0, x1)
    ok &= (x0 * depth - c[0]) <= r * np.hypot(1.0, x0)
    ok &= (c[1] - y1 * depth) <= r * np.hypot(1.0, y1)
    ok &= (y0 * depth - c[1]) <= r * np.hypot(1.0, y0)
    sel = np.nonzero(ok)[0]
    return np.ascontiguousarray(np.take(G, sel, axis=1).T), np.take(which, sel)

def in_view(cam: CameraModel, X: np.ndarray, D: np.ndarray, half: np.ndarray,
            cam_t: np.ndarray, RinvT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which drops (positions X as rows (3, N), diameters D (N,) m) the camera resolves: in
    front of it between clip_start and min(clip_end, visible_distance(D)), and inside the image
    grown by ``half`` (N,) m (the streak's half length) and a pixel. Returns their indices and
    every drop's depth (N,) m."""
    near = float(cam.clip_start)
    c = _apply_rows(X, cam_t, RinvT)
    depth = c[2]
    np.negative(depth, out=depth)
    x0, x1, y0, y1 = cam.frame
    pa = cam.pixel_angle
    # depth <= visible_distance(D) = D / pixel angle, and clip_end.
    ok = depth >= near
    ok &= depth * pa <= D
    ok &= depth <= cam.clip_end
    # Inside the image rectangle grown by the streak's half length (0.5 v T + D) and a
    # pixel: |x - xc z| <= xh z + half + pa z, written without a division.
    for col, lo_, hi_ in ((0, x0, x1), (1, y0, y1)):
        w = (0.5 * (hi_ - lo_) + pa) * depth
        w += half
        xc = (0.5 * (lo_ + hi_)) * depth
        np.subtract(c[col], xc, out=xc)
        np.abs(xc, out=xc)
        ok &= xc <= w
    return np.nonzero(ok)[0], depth


def expected_count(bins: FieldBins, cam: CameraModel, exposure: float = 0.0,
                   n: int = 17) -> float:
    """Expected number of drops field_drops finds without a rain shadow: the sum over bins of
    int N(D) V(D) dD (Simpson's rule), V the volume between clip_start and z_far(D) =
    min(clip_end, D / pixel angle) of the image rectangle (slopes W x H, grown by a pixel)
    widened by the streak's half length h = v_b T / 2 + D on each side:
    V = W H (f^3 - n^3) / 3 + h (W + H) (f^2 - n^2) + 4 h^2 (f - n)."""
    if not np.any(bins.density > 0):
        return 0.0
    x0, x1, y0, y1 = cam.frame
    pa = cam.pixel_angle
    W, H = x1 - x0 + 2 * pa, y1 - y0 + 2 * pa
    near = float(cam.clip_start)
    u = np.linspace(0.0, 1.0, n)
    w = np.ones(n)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    w /= 3.0 * (n - 1)
    width = np.diff(bins.edges)
    d = bins.edges[:-1, None] + u[None, :] * width[:, None]                    # (B, n) mm
    f = np.maximum(np.minimum(cam.clip_end, d / 1000.0 / pa), near)
    speed = np.linalg.norm(bins.velocity, axis=1)[:, None]
    h = 0.5 * speed * exposure + d / 1000.0
    vol = (W * H * (f ** 3 - near ** 3) / 3 + h * (W + H) * (f ** 2 - near ** 2)
           + 4 * h ** 2 * (f - near))
    per_mm = N0 * np.exp(-bins.lam * d) * vol                 # N(D) x volume, per mm
    return float(((per_mm * w).sum(axis=1) * width).sum())



def cells_in_view(bins: FieldBins, cam: CameraModel, t: float, exposure: float,
                  cam_t: np.ndarray, RinvT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The hash cells (N, 3) and their bins (N,) that may hold drops the camera resolves at
    time t (s): the frustum up to each bin's far limit, grown by its streak's half length."""
    near = float(cam.clip_start)
    speeds = np.linalg.norm(bins.velocity, axis=1)
    far_all = _far_limit(cam, bins.edges[1:] / 1000.0)
    active = np.nonzero((bins.density > 0) & (far_all > near))[0]
    if not len(active):
        return np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    pad = 0.5 * speeds[active] * exposure + bins.edges[active + 1] / 1000.0
    cells, which = _cells_near(cam, bins.cell[active], bins.velocity[active] * t, near,
                               far_all[active], pad, cam_t, RinvT)
    return cells, active[which]

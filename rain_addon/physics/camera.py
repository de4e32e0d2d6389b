"""A plain camera model: frustum, projection and the distance where a drop shrinks to a pixel."""

from __future__ import annotations

import dataclasses

import numpy as np

from .errors import RainError


@dataclasses.dataclass(frozen=True)
class CameraModel:
    """Perspective camera. ``matrix`` is camera-to-world (4, 4); the camera looks down -Z.

    ``frame`` = (x_min, x_max, y_min, y_max) of the image rectangle at unit depth (slopes).
    """

    matrix: np.ndarray
    frame: tuple[float, float, float, float]
    resolution: tuple[int, int]
    clip_start: float
    clip_end: float

    @property
    def position(self) -> np.ndarray:
        return np.asarray(self.matrix, np.float64)[:3, 3]

    @property
    def pixel_angle(self) -> float:
        """Size of one pixel at unit depth (rad, small-angle): width / horizontal pixels."""
        x0, x1, y0, y1 = self.frame
        return max((x1 - x0) / self.resolution[0], (y1 - y0) / self.resolution[1])

    def visible_distance(self, diameter_m) -> np.ndarray:
        """Depth (m) at which a drop of this diameter covers one pixel: z = f D / pixel pitch."""
        return np.asarray(diameter_m, np.float64) / self.pixel_angle

    def corners(self, near: float, far: float) -> np.ndarray:
        """(8, 3) world corners of the frustum between two depths."""
        x0, x1, y0, y1 = self.frame
        pts = []
        for z in (near, far):
            for x in (x0, x1):
                for y in (y0, y1):
                    pts.append((x * z, y * z, -z, 1.0))
        return (np.asarray(pts) @ np.asarray(self.matrix, np.float64).T)[:, :3]

    def to_camera(self, points) -> np.ndarray:
        """World points (N, 3) in camera space (x right, y up, -z forward)."""
        M = np.asarray(self.matrix, np.float64)
        R, t = M[:3, :3], M[:3, 3]
        # Camera matrices may carry scale; invert the affine part properly.
        return (np.asarray(points, np.float64) - t) @ np.linalg.inv(R).T

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2), origin bottom-left, and depth (N,) of world points."""
        c = self.to_camera(points)
        depth = -c[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = c[:, 0] / depth
            sy = c[:, 1] / depth
        x0, x1, y0, y1 = self.frame
        px = (sx - x0) / (x1 - x0) * self.resolution[0]
        py = (sy - y0) / (y1 - y0) * self.resolution[1]
        return np.stack([px, py], axis=1), depth

    def in_frustum(self, points, near: float, far, margin_px: float = 0.0) -> np.ndarray:
        """Mask of points inside the frustum between depth near and far (scalar or per point)."""
        px, depth = self.project(points)
        w, h = self.resolution
        m = margin_px
        return ((depth >= near) & (depth <= far) & (px[:, 0] >= -m) & (px[:, 0] <= w + m)
                & (px[:, 1] >= -m) & (px[:, 1] <= h + m))


def frustum_planes(cam: CameraModel, far: float, pad: float = 0.0, inv=None) -> np.ndarray:
    """(6, 4) planes (unit normal n, offset d: inside where n . x <= d, world m) of the camera's
    pyramid from its centre (depth 0) to depth ``far``, each pushed out by ``pad`` (m): a
    convex region holding every point within ``pad`` of the pyramid. ``inv``: the inverse of
    the matrix's 3x3 part, when known."""
    x0, x1, y0, y1 = cam.frame
    # Camera-space normals (the camera looks down -z): left, right, bottom, top, back, front.
    n = np.array([[-1.0, 0.0, -x0], [1.0, 0.0, x1], [0.0, -1.0, -y0], [0.0, 1.0, y1],
                  [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    d = np.array([0.0, 0.0, 0.0, 0.0, 0.0, float(far)])
    M = np.asarray(cam.matrix, np.float64)
    A, t = M[:3, :3], M[:3, 3]
    # x_cam = A^-1 (x - t): n . x_cam <= d  <=>  (A^-T n) . x <= d + (A^-T n) . t
    nw = n @ (np.linalg.inv(A) if inv is None else inv)
    dw = d + nw @ t
    s = np.linalg.norm(nw, axis=1)
    return np.concatenate([nw / s[:, None], (dw / s + pad)[:, None]], axis=1)


@dataclasses.dataclass(frozen=True)
class FrustumUnion:
    """The union of convex regions given by their planes (F, 6, 4) (see frustum_planes) and
    their boxes lo, hi (F, 3): the near regions of a camera over the frames of a shot."""

    planes: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.lo.min(axis=0), self.hi.max(axis=0)

    def contains(self, points) -> np.ndarray:
        """(N,) bool: which world points (N, 3) lie in at least one of the regions."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        out = np.zeros(len(P), bool)
        for pl in self.planes:
            out |= np.all(P @ pl[:, :3].T <= pl[:, 3], axis=1)
        return out

    def cells(self, origin, size, dims, max_cells: float = np.inf, advice: str = "") -> np.ndarray:
        """Sorted flat indices (x slowest) of the cells of a grid (min corner ``origin``, cell
        ``size`` (3,) m, ``dims`` (3,) cells per axis) that may meet the union: every cell that
        meets a region is listed, and a few near its edges (a cell is dropped only when it lies
        wholly outside one of a region's planes). Work and memory go with the regions' own
        cells, not with the grid: each region is tested over the part of the grid its box
        covers. RainError (ending in ``advice``) when one region's box spans more than
        ``max_cells`` cells."""
        origin = np.asarray(origin, np.float64)
        size = np.asarray(size, np.float64)
        dims = np.asarray(dims, np.int64)
        reach_h = 0.5 * size
        acc, pending, n_pending = np.zeros(0, np.int64), [], 0
        for pl, a, b in zip(self.planes, self.lo, self.hi):
            i0 = np.clip(np.floor((a - origin) / size).astype(np.int64), 0, dims)
            i1 = np.clip(np.ceil((b - origin) / size).astype(np.int64), 0, dims)
            if np.any(i1 <= i0):
                continue
            if float(np.prod((i1 - i0).astype(np.float64))) > max_cells:
                raise RainError(f"one frame's near region alone spans more than "
                                f"{max_cells:,.0f} map cells{advice}")
            ax = [np.arange(i0[k], i1[k]) for k in range(3)]
            ijk = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
            c = origin + (ijk + 0.5) * size
            # A box lies wholly outside a plane when even its corner nearest to it does.
            keep = np.all(c @ pl[:, :3].T - np.abs(pl[:, :3]) @ reach_h <= pl[:, 3], axis=1)
            ijk = ijk[keep]
            pending.append((ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2])
            n_pending += len(ijk)
            if n_pending > max(len(acc), 1 << 20):  # merge: memory stays near the result's
                acc, pending, n_pending = np.unique(np.concatenate([acc] + pending)), [], 0
        return np.unique(np.concatenate([acc] + pending))


def frustum_union(cams, far, pad: float = 0.0) -> FrustumUnion:
    """The union of the cameras' pyramids (frustum_planes) to depth far (scalar or one per
    camera), each padded by ``pad`` (scalar or one per camera, m)."""
    cams = list(cams)
    far = np.broadcast_to(np.asarray(far, np.float64), (len(cams),))
    pad = np.broadcast_to(np.asarray(pad, np.float64), (len(cams),))
    # One batched inverse (a LAPACK call per camera costs milliseconds on a busy machine).
    inv = np.linalg.inv(np.stack([np.asarray(c.matrix, np.float64)[:3, :3] for c in cams]))
    planes = np.stack([frustum_planes(c, f, q, i) for c, f, q, i in zip(cams, far, pad, inv)])
    lo, hi = [], []
    for c, f, q in zip(cams, far, pad):
        k = c.corners(0.0, float(f))
        lo.append(k.min(axis=0) - q)
        hi.append(k.max(axis=0) + q)
    return FrustumUnion(planes=planes, lo=np.array(lo), hi=np.array(hi))

"""A plain camera model: frustum, projection and the distance where a drop shrinks to a pixel."""

from __future__ import annotations

import dataclasses

import numpy as np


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

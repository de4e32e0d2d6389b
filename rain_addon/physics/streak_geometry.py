"""What each streak looks like: its width, time coverage and opacity, and its quad.

Pure numpy. Units: positions and lengths in world metres, speeds in m/s, times in s.
"""

from __future__ import annotations

import numpy as np

from .camera import CameraModel

#: Smallest on-screen streak width, in pixels (thinner drops are widened and made fainter).
MIN_WIDTH_PX = 1.0


def streak_width(cam: CameraModel, positions, diameters, min_px: float = MIN_WIDTH_PX,
                 depth=None):
    """World width (m) of each streak: D, but at least min_px pixels at the drop's depth."""
    if depth is None:
        depth = -cam.to_camera(positions)[:, 2]
    return np.maximum(np.asarray(diameters, np.float64), (min_px * cam.pixel_angle) * depth)


def time_coverage(diameters, speeds, exposure: float) -> np.ndarray:
    """Garg & Nayar's per-pixel time coverage min(1, D / (v T)); 1 for a zero exposure."""
    D = np.asarray(diameters, np.float64)
    vT = np.asarray(speeds, np.float64) * float(exposure)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(vT > 0, D / np.where(vT > 0, vT, 1.0), 1.0)
    return np.minimum(1.0, a)


def streak_opacity(diameters, speeds, widths, exposure: float, reflectance: float,
                   budget_scale: float = 1.0, coverage: bool = True) -> np.ndarray:
    """Material alpha of each streak: min(1, a * r * (D / width) * budget_scale).

    Per covered pixel and moment a drop shows I_v = r I_R + (1 - r) I_T; over the exposure a
    pixel is covered for a fraction a, so pixel = a r I_R + (1 - a r) I_T: an alpha-over with
    alpha = a r of the emission I_R. A streak widened to one pixel is made fainter by D/width
    and a thinned-out layer (drop budget) brighter by N/kept, so the mean is kept (the clip at
    1 only binds for streaks that are already opaque).

    ``coverage`` True (the 'PHYSICAL' method): a = time_coverage = min(1, D / (v T)), Garg &
    Nayar. False (the 'CONVENTIONAL' method, the paper's earlier rendering of Fig. 5b): a = 1,
    each streak a line blended at reflectance r over its whole length, with no motion-blur
    dilution, so alpha = min(1, r (D / width) budget_scale) -- about 1 / 0.015 times brighter
    than the physical streak of a 2 mm drop at 1/48 s (D / (v T) = 0.0147).
    """
    wf = np.asarray(diameters, np.float64) / np.asarray(widths, np.float64)
    if coverage:
        a = time_coverage(diameters, speeds, exposure)
    else:
        a = np.ones_like(wf)
    return np.minimum(1.0, a * reflectance * wf * budget_scale)


def streak_quads(cam: CameraModel, positions, velocities, diameters, widths,
                 exposure: float, origin=(0.0, 0.0, 0.0), out=None) -> np.ndarray:
    """(N, 4, 3) float32 corners of camera-facing quads from the drop's place at shutter open
    (t - T/2) to shutter close (t + T/2), each end grown by D/2: length v T + D, width
    ``widths``. Coordinates relative to ``origin`` (the mesh object's location).

    The quad's side is fall x view (normalised), so it faces the camera around the streak's
    axis; looking straight along the fall line the camera's x axis is used instead.
    ``out``, a float32 (M >= N, 4, 3) array, receives the corners in its first N rows."""
    # Computed per axis on contiguous (3, N) float32 rows (the same float32 operations, in
    # the same order, as on (N, 3) arrays: numpy loops over 3-wide rows are slow).
    o = np.asarray(origin, np.float64)
    Pin = np.asarray(positions, np.float64).reshape(-1, 3)
    Vin = np.asarray(velocities)
    N = len(Pin)
    P = np.empty((3, N), np.float32)
    V = np.empty((3, N), np.float32)
    for j in range(3):
        np.subtract(Pin[:, j], o[j], out=P[j], casting="unsafe")   # float64, then rounded
        V[j] = Vin[:, j]
    D = np.asarray(diameters, np.float32)
    speed = V[0] * V[0]
    speed += V[1] * V[1]
    speed += V[2] * V[2]
    np.sqrt(speed, out=speed)
    moving = speed > 0
    fall = V / np.where(moving, speed, 1.0)
    if not moving.all():
        fall[:, ~moving] = np.array([[0.0], [0.0], [-1.0]], np.float32)
    side = _quad_side(cam, P, fall, o, widths)
    fall *= 0.5 * float(exposure) * speed + 0.5 * D
    Q = np.empty((N, 4, 3), np.float32) if out is None else out[:N]
    QT = Q.transpose(1, 2, 0)                 # (corner, axis, N) view of the output
    for j in range(3):
        a = P[j] - fall[j]
        b = P[j] + fall[j]
        np.subtract(a, side[j], out=QT[0, j])
        np.add(a, side[j], out=QT[1, j])
        np.add(b, side[j], out=QT[2, j])
        np.subtract(b, side[j], out=QT[3, j])
    return Q


def _quad_side(cam: CameraModel, P: np.ndarray, fall: np.ndarray, o: np.ndarray,
               widths) -> np.ndarray:
    """Half the quads' side vectors (3, N) float32: fall x view, normalised, times width / 2
    (the camera's x axis where the drop falls along the view ray). P: positions relative to
    the origin o, fall: unit fall directions, both float32 rows (3, N)."""
    c = (np.asarray(cam.position, np.float64) - o).astype(np.float32)
    view = P - c[:, None]
    side = np.empty_like(P)
    np.subtract(fall[1] * view[2], fall[2] * view[1], out=side[0])
    np.subtract(fall[2] * view[0], fall[0] * view[2], out=side[1])
    np.subtract(fall[0] * view[1], fall[1] * view[0], out=side[2])
    n = side[0] * side[0]
    n += side[1] * side[1]
    n += side[2] * side[2]
    np.sqrt(n, out=n)
    bad = n < 1e-12
    if bad.any():
        cam_x = np.asarray(cam.matrix, np.float64)[:3, 0]
        side[:, bad] = (cam_x / np.linalg.norm(cam_x)).astype(np.float32)[:, None]
        n[bad] = 1.0
    side *= 0.5 * np.asarray(widths, np.float32) / n
    return side

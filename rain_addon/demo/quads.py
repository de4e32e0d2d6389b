"""The street builders' pure geometry: axis-aligned boxes and recessed-window facades as
quads (k, 4, 3) with a material index per quad, in numpy (no bpy)."""

from __future__ import annotations

import math

import numpy as np

# Material slots shared by all meshes: (name, base colour).
_MATERIALS = (
    ("Street Asphalt", (0.10, 0.10, 0.11)),
    ("Street Pavement", (0.32, 0.31, 0.30)),
    ("Street Plaster Warm", (0.55, 0.47, 0.38)),
    ("Street Plaster Grey", (0.45, 0.45, 0.46)),
    ("Street Brick", (0.38, 0.20, 0.15)),
    ("Street Concrete", (0.60, 0.60, 0.58)),
    ("Street Glass", (0.05, 0.06, 0.07)),
    ("Street Roof", (0.20, 0.21, 0.23)),
    ("Street Clear Glass", (0.85, 0.90, 0.90)),
)
ASPHALT, PAVEMENT, WARM, GREY, BRICK, CONCRETE, GLASS, ROOF, CLEAR = range(len(_MATERIALS))
_WALLS = (WARM, GREY, BRICK, CONCRETE)


# --- Pure geometry: quads as (k, 4, 3) corner arrays plus a material index per quad ----------

class _Quads:
    """Collects quads (k, 4, 3) with material indices; counter-clockwise seen from outside."""

    def __init__(self):
        self.corners: list[np.ndarray] = []
        self.mats: list[np.ndarray] = []

    def rects(self, P0, A, B, la, lb, mat) -> None:
        """Rectangles P0, P0+la·A, P0+la·A+lb·B, P0+lb·B (normal A×B); P0 (k, 3), la, lb (k,)."""
        P0 = np.atleast_2d(np.asarray(P0, np.float64))
        A = np.asarray(A, np.float64)
        B = np.asarray(B, np.float64)
        la = np.broadcast_to(np.asarray(la, np.float64), (len(P0),))[:, None]
        lb = np.broadcast_to(np.asarray(lb, np.float64), (len(P0),))[:, None]
        c = np.stack([P0, P0 + la * A, P0 + la * A + lb * B, P0 + lb * B], axis=1)
        self.corners.append(c)
        self.mats.append(np.broadcast_to(np.asarray(mat, np.int32), (len(P0),)).copy())

    def box(self, lo, hi, mat, skip=(), top_mat=None) -> None:
        """Closed axis-aligned box; ``skip`` names faces to leave out ('-x', '+x', ..., '+z')."""
        x0, y0, z0 = lo
        x1, y1, z1 = hi
        dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
        ex, ey, ez = np.eye(3)
        faces = {
            "-x": ((x0, y1, z0), -ey, ez, dy, dz),
            "+x": ((x1, y0, z0), ey, ez, dy, dz),
            "-y": ((x0, y0, z0), ex, ez, dx, dz),
            "+y": ((x1, y1, z0), -ex, ez, dx, dz),
            "-z": ((x0, y0, z0), ey, ex, dy, dx),
            "+z": ((x0, y0, z1), ex, ey, dx, dy),
        }
        for key, (p, a, b, la, lb) in faces.items():
            if key in skip:
                continue
            m = top_mat if (key == "+z" and top_mat is not None) else mat
            self.rects([p], a, b, la, lb, m)

    def facade(self, origin, normal, width, height, mat, detail=1.0, cell=(2.2, 3.2),
               window=(1.3, 1.7), sill=0.9, depth=0.25) -> None:
        """A wall of recessed windows: ``origin`` is its bottom-left corner seen from outside,
        ``normal`` its outward unit normal (horizontal). Each window cell is 9 quads: 4 wall
        strips around the opening, a glass pane ``depth`` behind it and 4 reveals."""
        n = np.asarray(normal, np.float64)
        v = np.array([0.0, 0.0, 1.0])
        u = np.cross(v, n)
        o = np.asarray(origin, np.float64)
        s = math.sqrt(max(detail, 1e-6))
        nx = max(1, round(width / (cell[0] / s)))
        nz = max(1, int(height // cell[1]))
        cw, ch = width / nx, height / nz
        ww = min(window[0] / s, 0.8 * cw)
        wh = min(window[1], 0.8 * ch)
        sl = min(sill, ch - wh) * 0.999
        i, j = np.meshgrid(np.arange(nx), np.arange(nz), indexing="ij")
        i, j = i.ravel().astype(float), j.ravel().astype(float)
        x0 = i * cw
        x1 = x0 + (cw - ww) / 2
        x2 = x1 + ww
        z0 = j * ch
        z1 = z0 + sl
        z2 = z1 + wh

        def pt(a, b, d=0.0):
            return o + a[:, None] * u + b[:, None] * v + d * n

        wall = mat
        self.rects(pt(x0, z0), u, v, cw, sl, wall)                     # below the window
        self.rects(pt(x0, z2), u, v, cw, ch - sl - wh, wall)           # above it
        self.rects(pt(x0, z1), u, v, x1 - x0, wh, wall)                # left of it
        self.rects(pt(x2, z1), u, v, cw - (x2 - x0), wh, wall)         # right of it
        self.rects(pt(x1, z1, -depth), u, v, ww, wh, GLASS)            # the pane
        self.rects(pt(x1, z1, -depth), v, n, wh, depth, wall)          # left reveal (faces +u)
        self.rects(pt(x2, z1, -depth), n, v, depth, wh, wall)          # right reveal (faces -u)
        self.rects(pt(x1, z1, -depth), n, u, depth, ww, wall)          # sill (faces +v)
        self.rects(pt(x1, z2, -depth), u, n, ww, depth, wall)          # head (faces -v)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.corners:
            return np.zeros((0, 4, 3)), np.zeros(0, np.int32)
        return np.concatenate(self.corners), np.concatenate(self.mats)


def building(q: _Quads, lo, hi, street_side: str, mat, detail=1.0) -> None:
    """A box building with a recessed-window facade on ``street_side`` ('-x', '+x', '-y', '+y')."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    q.box(lo, hi, mat, skip=(street_side,), top_mat=ROOF)
    h = z1 - z0
    if street_side == "+x":
        q.facade((x1, y0, z0), (1, 0, 0), y1 - y0, h, mat, detail)
    elif street_side == "-x":
        q.facade((x0, y1, z0), (-1, 0, 0), y1 - y0, h, mat, detail)
    elif street_side == "-y":
        q.facade((x0, y0, z0), (0, -1, 0), x1 - x0, h, mat, detail)
    elif street_side == "+y":
        q.facade((x1, y1, z0), (0, 1, 0), x1 - x0, h, mat, detail)
    else:
        raise ValueError(street_side)


def _row(q: _Quads, rng, side: int, y_from: float, y_to: float, face_x: float, depth: float,
         heights: tuple[float, float], detail: float) -> None:
    """A row of adjoining buildings of random widths and heights along y, facing the street."""
    y = y_from
    while y < y_to - 1.0:
        w = float(min(rng.uniform(9.0, 20.0), y_to - y))
        h = float(np.round(rng.uniform(*heights) / 3.2) * 3.2)
        mat = _WALLS[int(rng.integers(len(_WALLS)))]
        if side > 0:
            building(q, (face_x, y, 0.0), (face_x + depth, y + w, h), "-x", mat, detail)
        else:
            building(q, (face_x - depth, y, 0.0), (face_x, y + w, h), "+x", mat, detail)
        y += w

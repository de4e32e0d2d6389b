"""A seeded random city of box buildings, street sample points and a dense reference (tests, bench).

Blocks on a grid separated by streets; each block holds 1-4 axis-aligned box buildings of random
footprint and height (some lower than the 10 m sample slab, so roof edges fall inside it).
"""

from __future__ import annotations

import numpy as np


def city_boxes(seed: int = 0, blocks: int = 3, block: float = 14.0, street: float = 8.0,
               hmin: float = 4.0, hmax: float = 22.0) -> np.ndarray:
    """(B, 2, 3) lo/hi corners of the buildings, centred on the origin."""
    rng = np.random.default_rng([0xC17, seed])
    pitch = block + street
    x0 = -blocks * pitch / 2 + street / 2
    out = []
    for i in range(blocks):
        for j in range(blocks):
            bx, by = x0 + i * pitch, x0 + j * pitch
            split = rng.integers(1, 3, size=2)  # 1 or 2 buildings along each axis
            cuts = [rng.uniform(0.35, 0.65, k - 1) * block for k in split]
            xs = np.sort(np.concatenate([[0, block], cuts[0]]))
            ys = np.sort(np.concatenate([[0, block], cuts[1]]))
            for a in range(len(xs) - 1):
                for b in range(len(ys) - 1):
                    if rng.random() < 0.15:
                        continue  # an empty lot
                    inset = rng.uniform(0.0, 1.5, 4)
                    lo = (bx + xs[a] + inset[0], by + ys[b] + inset[1], 0.0)
                    hi = (bx + xs[a + 1] - inset[2], by + ys[b + 1] - inset[3],
                          rng.uniform(hmin, hmax))
                    out.append((lo, hi))
    return np.asarray(out, np.float64)


def box_mesh(boxes: np.ndarray):
    """Vertices (8B, 3) and quads (6B, 4) of closed boxes with outward normals."""
    V, F = [], []
    f = np.array([(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4),
                  (1, 5, 7, 3)])
    for n, (lo, hi) in enumerate(boxes):
        V.append([(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                  for z in (lo[2], hi[2])])
        F.append(f + 8 * n)
    return np.asarray(V, float).reshape(-1, 3), np.concatenate(F)


def build_city(scene, seed: int = 0, offset=(0.0, 0.0, 0.0), scale: float = 1.0, **kw) -> dict:
    """Add the city (one mesh of boxes and a ground plane) to scene; returns boxes and bounds."""
    import bpy
    boxes = city_boxes(seed, **kw)
    V, F = box_mesh(boxes)
    ext = np.abs(boxes[:, :, :2]).max() + 10.0
    G = np.array([(-ext, -ext, 0), (ext, -ext, 0), (ext, ext, 0), (-ext, ext, 0)], float)
    V = np.concatenate([V, G])
    F = np.concatenate([F, [np.arange(4) + len(V) - 4]])
    off = np.asarray(offset, float)
    V = V * scale + off
    me = bpy.data.meshes.new("City")
    me.from_pydata(V.tolist(), [], F.tolist())
    me.update()
    ob = bpy.data.objects.new("City", me)
    scene.collection.objects.link(ob)
    half = boxes.shape and (np.abs(boxes[:, :, :2]).max() - 4.0)
    lo = np.array([-half, -half, 0.0]) * scale + off
    hi = np.array([half, half, 10.0]) * scale + off
    return {"object": ob, "boxes": boxes * scale + np.array([off, off]), "bounds": (lo, hi)}


def inside_boxes(P: np.ndarray, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Points strictly inside any box (grown by margin)."""
    P = np.asarray(P, float)
    m = np.zeros(len(P), bool)
    for lo, hi in boxes:
        m |= np.all((P > lo - margin) & (P < hi + margin), axis=1)
    return m


def street_points(n: int, bounds, boxes: np.ndarray, seed: int = 1) -> np.ndarray:
    """n random points of the bounds outside every building (uniform in the street volume)."""
    rng = np.random.default_rng([0x57, seed])
    lo, hi = (np.asarray(b, float) for b in bounds)
    out = []
    for _ in range(50):
        Q = lo + rng.random((2 * n, 3)) * (hi - lo)
        out.append(Q[~inside_boxes(Q, boxes)])
        if sum(len(o) for o in out) >= n:
            break
    else:
        raise ValueError("the bounds are (almost) all inside buildings")
    return np.concatenate(out)[:n]


def reference(occ, P, p, directions: int = 4096, seed: int = 12345, with_inside=False):
    """Dense direct ray-cast E (lux) at points P: the reference the maps are measured against.
    with_inside: also return which points are inside closed geometry (every ray blocked, most
    from behind), for scenes without a box list."""
    from rain_addon.physics.directions import overcast_directions
    from rain_addon.physics.illuminance import illuminance
    dirs = overcast_directions(directions, seed)
    blocked, back = occ.visibility(P, dirs)
    E, _ = illuminance(P[:, 2], dirs, blocked, p)
    if with_inside:
        return E, blocked.all(axis=1) & (back.sum(axis=1) > 0.5 * directions)
    return E


def region_points(n: int, bounds, seed: int = 1) -> np.ndarray:
    """n uniform random points in a box."""
    rng = np.random.default_rng([0x57, seed])
    lo, hi = (np.asarray(b, float) for b in bounds)
    return lo + rng.random((n, 3)) * (hi - lo)

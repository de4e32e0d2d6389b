"""Built-in test scenes: the demo street (Fig. 5), an open square and a street canyon.

Every scene is built from axis-aligned boxes and recessed-window facades generated with numpy
(no randomness except a fixed-seed generator), so the same call gives the same triangles in any
process. Units are metres; z is up, the street runs along +y, the camera looks down +y.

Each builder returns a dict:
    objects    {name: bpy object}
    camera     the scene camera object
    probes     {name: (x, y, z)} world points of known character (open street, under the arcade,
               under the shelter roof, inside the covered passage, ...)
    triangles  total triangle count of the built meshes
    bounds     (lo, hi) a box over the street around the camera, usable as map bounds
    collection the collection holding the objects (COLLECTION)
"""

from __future__ import annotations

import math

import numpy as np

from .quads import (  # noqa: F401 - the material indices are part of the builders' names
    _MATERIALS, ASPHALT, BRICK, CLEAR, CONCRETE, GLASS, GREY, PAVEMENT, ROOF, WARM, _Quads,
    _row, building,
)

#: Name of the collection the builders put their objects in.
COLLECTION = "Demo Street"


# --- Street layout (metres) -------------------------------------------------------------------
STREET_HALF = 5.0            # carriageway |x| < 5
FACADE_X = 8.0               # building fronts at |x| = 8; pavements between
ARCADE_Y = (-30.0, 60.0)     # arcade along the right side; the camera walks beside it
ARCADE_H = 4.0               # arcade ceiling height
SHELTER = ((-8.0, 12.0), (-5.6, 16.0), 2.5)   # bus shelter roof (x, y) lo/hi and height
PASSAGE_Y = (40.0, 44.0)     # covered passage through the left row
PASSAGE_H = 4.0
ARCADE_EDGE_X = STREET_HALF + 0.5   # street face of the arcade columns / upper floors
FAR_Y = 250.0                # front of the far building
FAR_HALF_WIDTH = 20.0
FAR_HEIGHT = 48.0
CAMERA_START = (3.6, -4.0, 1.6)
CAMERA_END = (3.6, -1.0, 1.6)
CAMERA_YAW = -12.0           # degrees, toward the arcade (negative: to the right)


def _street_quads(detail: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The street's meshes as {object name: (quads (k, 4, 3), material indices (k,))}."""
    rng = np.random.default_rng(5)
    pav, q, shelter, far = _Quads(), _Quads(), _Quads(), _Quads()
    # Pavements (kerbs 12 cm), both sides, from behind the camera to the end of the rows.
    for sgn in (-1, 1):
        x0, x1 = sorted((sgn * STREET_HALF, sgn * FACADE_X))
        pav.box((x0, -60.0, 0.0), (x1, 140.0, 0.12), PAVEMENT, skip=("-z",))

    # Right side: houses behind the camera, the arcade block, houses beyond.
    _row(q, rng, +1, -60.0, ARCADE_Y[0], FACADE_X, 16.0, (9.0, 22.0), detail)
    a0, a1 = ARCADE_Y
    top = 16.0
    xf, xb = ARCADE_EDGE_X, FACADE_X + 12.0     # upper floors overhang the pavement
    q.box((xf, a0, ARCADE_H), (xb, a1, top), WARM, skip=("-x", "-z"), top_mat=ROOF)
    q.facade((xf, a1, ARCADE_H), (-1, 0, 0), a1 - a0, top - ARCADE_H, WARM, detail)
    q.rects([(xf, a0, ARCADE_H)], (0, 1, 0), (1, 0, 0), a1 - a0, FACADE_X - xf, WARM)  # ceiling
    q.box((FACADE_X, a0, 0.0), (xb, a1, ARCADE_H), GREY, skip=("+z",))                  # shops
    ys = np.arange(a0 + 0.1, a1 - 0.3, 4.0)
    for y in ys:                                                    # columns along the kerb
        q.box((xf, y, 0.0), (xf + 0.4, y + 0.4, ARCADE_H), CONCRETE, skip=("-z", "+z"))
    _row(q, rng, +1, a1, 130.0, FACADE_X, 16.0, (9.0, 28.0), detail)

    # Left side: houses, the bus shelter, the block with the covered passage, more houses.
    _row(q, rng, -1, -60.0, 30.0, -FACADE_X, 18.0, (9.0, 25.0), detail)
    p0, p1 = PASSAGE_Y
    xl = -FACADE_X - 18.0
    hp = 12.8
    building(q, (xl, 30.0, 0.0), (-FACADE_X, p0, hp), "+x", BRICK, detail)
    building(q, (xl, p1, 0.0), (-FACADE_X, 54.0, hp), "+x", BRICK, detail)
    q.box((xl, p0, PASSAGE_H), (-FACADE_X, p1, hp), BRICK, skip=("+x", "-y", "+y"),
          top_mat=ROOF)
    q.facade((-FACADE_X, p0, PASSAGE_H), (1, 0, 0), p1 - p0, hp - PASSAGE_H, BRICK, detail)
    _row(q, rng, -1, 54.0, 130.0, -FACADE_X, 18.0, (9.0, 28.0), detail)
    (sx0, sy0), (sx1, sy1), sh = SHELTER
    shelter.box((sx0, sy0, sh), (sx1 + 0.3, sy1, sh + 0.15), ROOF)                # roof slab
    # Clear side panels: they keep the sky and the rain out but let the camera see inside.
    shelter.box((sx0 + 0.05, sy0, 0.12), (sx1 - 0.2, sy0 + 0.05, sh), CLEAR)
    shelter.box((sx0 + 0.05, sy1 - 0.05, 0.12), (sx1 - 0.2, sy1, sh), CLEAR)

    # The far building at the end of the street, to vanish in the haze.
    building(far, (-FAR_HALF_WIDTH, FAR_Y, 0.0), (FAR_HALF_WIDTH, FAR_Y + 20.0, FAR_HEIGHT),
             "-y", CONCRETE, detail)
    return {"Street Pavements": pav.arrays(), "Street Buildings": q.arrays(),
            "Street Shelter": shelter.arrays(), "Street Far Building": far.arrays()}


# --- bpy side -------------------------------------------------------------------------------

def _materials():
    import bpy
    mats = []
    for name, rgb in _MATERIALS:
        m = bpy.data.materials.get(name)
        if m is None:
            m = bpy.data.materials.new(name)
            m.diffuse_color = (*rgb, 1.0)
            bsdf = m.node_tree.nodes.get("Principled BSDF")
            if bsdf is not None:
                bsdf.inputs["Base Color"].default_value = (*rgb, 1.0)
                bsdf.inputs["Roughness"].default_value = 0.2 if "Glass" in name else 0.8
                if name == "Street Clear Glass":
                    bsdf.inputs["Transmission Weight"].default_value = 1.0
                    bsdf.inputs["Roughness"].default_value = 0.0
        mats.append(m)
    return mats


def _mesh_object(scene, coll, name: str, corners: np.ndarray, mats: np.ndarray):
    import bpy
    k = len(corners)
    me = bpy.data.meshes.new(name)
    me.vertices.add(4 * k)
    me.vertices.foreach_set("co", corners.reshape(-1).astype(np.float32))
    me.loops.add(4 * k)
    me.loops.foreach_set("vertex_index", np.arange(4 * k, dtype=np.int32))
    me.polygons.add(k)
    me.polygons.foreach_set("loop_start", np.arange(0, 4 * k, 4, dtype=np.int32))
    for m in _materials():
        me.materials.append(m)
    me.polygons.foreach_set("material_index", mats.astype(np.int32))
    me.update(calc_edges=True)
    ob = bpy.data.objects.new(name, me)
    coll.objects.link(ob)
    return ob


def _collection(scene):
    import bpy
    coll = bpy.data.collections.new(COLLECTION)
    scene.collection.children.link(coll)
    return coll


def _camera(scene, coll, start, end, pitch_deg=4.0, yaw_deg=0.0, frames=(1, 24), lens=35.0):
    import bpy
    cd = bpy.data.cameras.new("Street Camera")
    cd.lens = lens
    cd.sensor_fit = "HORIZONTAL"
    cd.clip_start = 0.1
    cd.clip_end = 2000.0
    cam = bpy.data.objects.new("Street Camera", cd)
    coll.objects.link(cam)
    cam.rotation_mode = "XYZ"
    cam.rotation_euler = (math.radians(90.0 + pitch_deg), 0.0, math.radians(yaw_deg))
    for f, loc in zip(frames, (start, end)):
        cam.location = loc
        cam.keyframe_insert("location", frame=f)
    fc = cam.animation_data.action
    # Linear motion: a steady walk, no ease-in at the ends.
    for curve in _fcurves(fc):
        for kp in curve.keyframe_points:
            kp.interpolation = "LINEAR"
    scene.camera = cam
    scene.frame_start, scene.frame_end = frames
    scene.frame_set(frames[0])
    return cam


def _fcurves(action):
    """F-curves of an action (Blender 5 keeps them in layered channelbags)."""
    curves = list(getattr(action, "fcurves", []) or [])
    if curves:
        return curves
    for layer in getattr(action, "layers", []):
        for strip in layer.strips:
            for bag in getattr(strip, "channelbags", []):
                curves.extend(bag.fcurves)
    return curves


def _render_defaults(scene, res=(640, 360)):
    scene.render.resolution_x, scene.render.resolution_y = res
    scene.render.resolution_percentage = 100
    scene.render.fps = 24


def _finish(scene, coll, parts: dict, cam, probes: dict, bounds) -> dict:
    objects = {}
    tris = 0
    for name, (corners, mats) in parts.items():
        ob = _mesh_object(scene, coll, name, corners, mats)
        objects[name] = ob
        tris += 2 * len(corners)
    objects[cam.name] = cam
    return {"objects": objects, "camera": cam, "probes": dict(probes), "triangles": tris,
            "bounds": (np.asarray(bounds[0], float), np.asarray(bounds[1], float)),
            "collection": coll}


def _ground(size: float) -> tuple[np.ndarray, np.ndarray]:
    q = _Quads()
    h = size / 2
    q.rects([(-h, -h, 0.0)], (1, 0, 0), (0, 1, 0), size, size, ASPHALT)
    return q.arrays()


def _scene(scene):
    if scene is None:
        import bpy
        scene = bpy.context.scene
    return scene


#: Named probe points of the demo street (world metres).
STREET_PROBES = {
    "open_street": (0.0, 24.0, 1.5),          # middle of the carriageway, 16-20 m buildings
    "open_far": (0.0, 190.0, 1.5),            # the open ground before the far building
    "near_street": (1.0, 1.0, 1.6),           # the carriageway in the camera's near region
    "arcade_edge": (5.2, 1.0, 1.6),           # just outside the arcade columns (eaves)
    "under_arcade": (7.0, 30.0, 1.5),         # under the arcade ceiling, behind the columns
    "under_roof": (-7.3, 14.0, 1.3),          # under the bus-shelter roof
    "in_passage": (-17.0, 42.0, 1.5),         # middle of the closed covered passage
    "camera": CAMERA_START,                   # the camera at frame 1
}


def build_street_scene(scene=None, detail: float = 1.0) -> dict:
    """Build the demo street in ``scene`` (expected empty): ground, two rows of buildings with
    recessed windows (~20k triangles at detail=1), an arcade along the right pavement, a bus
    shelter and a covered passage on the left, a 48 m building 250 m down the street, and a
    35 mm camera at eye height (1.6 m) walking 3 m along the arcade over frames 1-24, turned
    12 degrees toward it, so that its near region (where streaks are drawn) holds both the
    open carriageway and the eaves of the arcade."""
    scene = _scene(scene)
    coll = _collection(scene)
    parts = {"Street Ground": _ground(1200.0), **_street_quads(detail)}
    cam = _camera(scene, coll, start=CAMERA_START, end=CAMERA_END, yaw_deg=CAMERA_YAW)
    _render_defaults(scene)
    bounds = ((-FACADE_X, -6.0, 0.0), (FACADE_X, 40.0, 12.0))
    return _finish(scene, coll, parts, cam, STREET_PROBES, bounds)


def build_open_square(scene=None, detail: float = 1.0) -> dict:
    """A 120 m open square with four low (6.4 m) buildings at its corners, far apart."""
    scene = _scene(scene)
    coll = _collection(scene)
    q = _Quads()
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = 45.0 * sx, 45.0 * sy
            side = "-x" if sx > 0 else "+x"
            building(q, (cx - 7, cy - 7, 0.0), (cx + 7, cy + 7, 6.4), side, GREY, detail)
    parts = {"Square Ground": _ground(1200.0), "Square Buildings": q.arrays()}
    cam = _camera(scene, coll, start=(0.0, -30.0, 1.6), end=(0.0, -27.0, 1.6))
    _render_defaults(scene)
    probes = {"center": (0.0, 0.0, 1.5), "near_wall": (37.5, 45.0, 0.5),
              "roof_level": (45.0, 45.0, 6.5), "camera": (0.0, -30.0, 1.6)}
    return _finish(scene, coll, parts, cam, probes, ((-30.0, -35.0, 0.0), (30.0, 10.0, 10.0)))


def build_canyon(scene=None, detail: float = 1.0) -> dict:
    """A narrow street canyon: 8 m wide, continuous 38-45 m buildings both sides, 200 m long."""
    scene = _scene(scene)
    coll = _collection(scene)
    rng = np.random.default_rng(6)
    q = _Quads()
    _row(q, rng, +1, -40.0, 160.0, 4.0, 16.0, (38.0, 45.0), detail)
    _row(q, rng, -1, -40.0, 160.0, -4.0, 16.0, (38.0, 45.0), detail)
    parts = {"Canyon Ground": _ground(1200.0), "Canyon Buildings": q.arrays()}
    cam = _camera(scene, coll, start=(0.0, 0.0, 1.6), end=(0.0, 3.0, 1.6), pitch_deg=8.0)
    _render_defaults(scene)
    probes = {"street_center": (0.0, 50.0, 1.5), "near_wall": (3.5, 50.0, 1.5),
              "mid_height": (0.0, 50.0, 20.0), "above_roofs": (0.0, 50.0, 50.0),
              "camera": (0.0, 0.0, 1.6)}
    return _finish(scene, coll, parts, cam, probes, ((-4.0, -2.0, 0.0), (4.0, 30.0, 12.0)))

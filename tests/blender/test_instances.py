"""Instanced and generated geometry occludes as the realized geometry does (issue 13 item 5), and
a function given a scene reads that scene, not the context's (issue 12 item 4)."""

import math

import bpy
import numpy as np
import pytest
from mathutils import Matrix

from rain_addon import api
from rain_addon.blender import camera as cam_mod
from rain_addon.blender.geometry import scene_triangles

from .scenes import box, camera, mesh_object, no_extinction, plane
from .test_sky_illuminance import disc_blocked


def assert_same_triangles(V, T, Vr, Tr, atol=1e-5):
    """The two meshes have the same triangles at the same places, whatever the order of the
    triangles and of their corners: each triangle's nearest (by centroid) in the other is a
    one-to-one match whose corners coincide within atol."""
    a, b = V[T], Vr[Tr]                                       # (n, 3, 3) corners
    assert a.shape == b.shape
    d = np.linalg.norm(a.mean(1)[:, None] - b.mean(1)[None], axis=2)
    j = d.argmin(axis=1)
    assert len(np.unique(j)) == len(j)
    gap = np.linalg.norm(a[:, :, None] - b[j][:, None, :], axis=3).min(axis=2)
    assert gap.max() < atol, gap.max()


def _link(ng, a, out, b, inp):
    ng.links.new(a.outputs[out], b.inputs[inp])


def gn_tree(name, realize: bool, nested: bool = False):
    """Geometry Nodes: a cube on two points (0, 0, 0), (5, 0, 0) and a cylinder on the same
    points moved by (0, 10, 0); with ``nested`` both sets are instanced again on the points
    (0, 0, 0) and (0, 0, 20) (instances of instances). ``realize`` ends in Realize Instances."""
    ng = bpy.data.node_groups.new(name, "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    N = ng.nodes.new
    go = N("NodeGroupOutput")
    pts = N("GeometryNodeMeshLine")          # two points: offset (5, 0, 0)
    pts.inputs["Count"].default_value = 2
    pts.inputs["Offset"].default_value = (5.0, 0.0, 0.0)
    cube, cyl = N("GeometryNodeMeshCube"), N("GeometryNodeMeshCylinder")
    cyl.inputs["Vertices"].default_value = 12
    on_a, on_b = N("GeometryNodeInstanceOnPoints"), N("GeometryNodeInstanceOnPoints")
    move = N("GeometryNodeTransform")
    move.inputs["Translation"].default_value = (0.0, 10.0, 0.0)
    join = N("GeometryNodeJoinGeometry")
    _link(ng, pts, "Mesh", on_a, "Points")
    _link(ng, cube, "Mesh", on_a, "Instance")
    _link(ng, pts, "Mesh", move, "Geometry")
    _link(ng, move, "Geometry", on_b, "Points")
    _link(ng, cyl, "Mesh", on_b, "Instance")
    ng.links.new(on_a.outputs[0], join.inputs[0])
    ng.links.new(on_b.outputs[0], join.inputs[0])
    last = join
    if nested:
        outer = N("GeometryNodeMeshLine")
        outer.inputs["Count"].default_value = 2
        outer.inputs["Offset"].default_value = (0.0, 0.0, 20.0)
        again = N("GeometryNodeInstanceOnPoints")
        _link(ng, outer, "Mesh", again, "Points")
        ng.links.new(join.outputs[0], again.inputs["Instance"])
        last = again
    if realize:
        r = N("GeometryNodeRealizeInstances")
        ng.links.new(last.outputs[0], r.inputs[0])
        last = r
    ng.links.new(last.outputs[0], go.inputs[0])
    return ng


def gn_object(scene, tree):
    ob = mesh_object(scene, "Host", [(0, 0, 0)], [])
    mod = ob.modifiers.new("GN", "NODES")
    mod.node_group = tree
    return ob


@pytest.mark.parametrize("nested", [False, True])
def test_geometry_nodes_instances_of_several_meshes_are_the_realized_geometry(scene, nested):
    """A cube (12 triangles) and a 12-sided cylinder (12 quads + 2 caps of 10 triangles: 44)
    on two points each: 2 (12 + 44) = 112 triangles, twice that nested. The instances give the
    same triangles, at the same places, as Blender's own Realize Instances of the same tree."""
    ob = gn_object(scene, gn_tree("inst", realize=False, nested=nested))
    V, T = scene_triangles(scene)
    ob.modifiers["GN"].node_group = gn_tree("real", realize=True, nested=nested)
    Vr, Tr = scene_triangles(scene)
    n = 2 * (12 + 44) * (2 if nested else 1)
    assert len(Tr) == n and len(T) == n
    assert_same_triangles(V, T, Vr, Tr)


def test_instanced_collections_with_their_own_offsets_sit_where_blender_puts_them(scene):
    """A box in collection C (instance offset (1, 2, 3)) instanced by an empty at (10, 0, 0)
    turned 90 degrees about z; C instanced again inside collection D (offset (0, 0, 5)), which
    an empty at (0, 30, 0) scaled 2 instances: a vertex v lands at
    M_empty (v - offset_C) and M_outer (M_inner (v - offset_C) - offset_D)."""
    C = bpy.data.collections.new("C")
    C.instance_offset = (1.0, 2.0, 3.0)
    lo, hi = np.array([2.0, 3.0, 4.0]), np.array([3.0, 5.0, 7.0])
    b = box(scene, "Box", lo, hi)
    scene.collection.objects.unlink(b)
    C.objects.link(b)
    e1 = bpy.data.objects.new("E1", None)
    e1.instance_type, e1.instance_collection = "COLLECTION", C
    e1.location, e1.rotation_euler = (10.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2)
    scene.collection.objects.link(e1)
    D = bpy.data.collections.new("D")
    D.instance_offset = (0.0, 0.0, 5.0)
    inner = bpy.data.objects.new("Inner", None)
    inner.instance_type, inner.instance_collection = "COLLECTION", C
    inner.location = (0.0, 0.0, 1.0)
    D.objects.link(inner)
    e2 = bpy.data.objects.new("E2", None)
    e2.instance_type, e2.instance_collection = "COLLECTION", D
    e2.location, e2.scale = (0.0, 30.0, 0.0), (2.0, 2.0, 2.0)
    scene.collection.objects.link(e2)

    corners = np.array([(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])

    def place(M, P):
        M = np.array(M)
        return P @ M[:3, :3].T + M[:3, 3]
    off_c = np.array(C.instance_offset)
    first = place(Matrix.Translation((10, 0, 0)) @ Matrix.Rotation(math.pi / 2, 4, "Z"),
                  corners - off_c)
    nested = place(Matrix.Translation((0, 30, 0)) @ Matrix.Diagonal((2, 2, 2, 1)),
                   place(Matrix.Translation((0, 0, 1)), corners - off_c) - (0, 0, 5))
    V, T = scene_triangles(scene)
    assert len(T) == 24  # two boxes of 12 triangles; the collections are not in the scene
    got = np.unique(np.round(V, 6), axis=0)
    want = np.unique(np.round(np.concatenate([first, nested]), 6), axis=0)
    np.testing.assert_allclose(got, want, atol=1e-6)


def two_scenes():
    """Scene A (the context scene): open ground, camera at (0, -10, 1.6). Scene B: the same
    ground under a 40 m square roof at z = 3, camera at (0, 0, 1.6) under it."""
    A = bpy.context.scene
    no_extinction(A)
    plane(A, "GroundA", (-50, -50), (50, 50), 0.0)
    camera(A)
    B = bpy.data.scenes.new("B")
    no_extinction(B)
    plane(B, "GroundB", (-50, -50), (50, 50), 0.0)
    plane(B, "Roof", (-20, -20), (20, 20), 3.0)
    cam = bpy.data.objects.new("CameraB", bpy.data.cameras.new("CameraB"))
    cam.location, cam.rotation_euler = (0.0, 0.0, 1.6), (math.pi / 2, 0.0, 0.0)
    B.collection.objects.link(cam)
    B.camera = cam
    return A, B


def test_a_scene_given_is_the_scene_read(scene):
    """Under B's roof, 2 m above the point, the sky is blocked at least over the disc of radius
    20 m the square covers (closed form), while A, the context scene, has an open sky there:
    B's E, its triangles and its camera are B's."""
    A, B = two_scenes()
    P = [(0.0, 0.0, 1.0)]
    assert api.sky_illuminance(P, A)[0] == pytest.approx(10000.0, rel=1e-12)
    # 1% of E: the estimator's error with the default 384 directions (test_sky_illuminance.py)
    assert api.sky_illuminance(P, B)[0] <= 10000.0 - disc_blocked(20.0, 2.0) + 100.0
    assert len(scene_triangles(B)[1]) == 4 and len(scene_triangles(A)[1]) == 2
    np.testing.assert_allclose(cam_mod.camera_model(B).position, (0.0, 0.0, 1.6), atol=1e-6)
    np.testing.assert_allclose(cam_mod.camera_position(A), (0.0, -10.0, 1.6), atol=1e-6)
    B.rain.direction_count, B.rain.lattice_spacing = 64, 1.0
    amap = api.bake_ambient_map(B, bounds=((-2, -2, 0.5), (2, 2, 2.5)))
    assert amap.info["triangles"] == 4
    st = api.map_status(B)
    assert st["state"] == "fresh", st["reasons"]
    assert "ambient_rain_map" not in A

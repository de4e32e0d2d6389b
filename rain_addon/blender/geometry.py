"""Occluders: the evaluated scene as world-space triangles, a BVHTree, and batched sky ray casts.

The tree is built in a local frame centred on the geometry (float64 subtraction before the
float32 BVH), so a city 1e5 m from the origin casts exactly like one at the origin. Ray casts
run in forked workers that inherit the prebuilt tree (BVHTree cannot be pickled).
"""

from __future__ import annotations

import contextlib
import hashlib
import multiprocessing
import os

import bpy
import numpy as np

from . import keys, units

#: Collection holding the add-on's own objects; they never occlude the sky.
RAIN_COLLECTION = "Rain (Ambient Rain)"

#: Object types whose evaluated geometry occludes the sky.
GEOMETRY_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META", "CURVES", "POINTCLOUD"}


def _render_hidden_objects(scene) -> set:
    """Names of objects that are in no collection enabled for rendering."""
    visible: set = set()

    def walk(coll, hidden: bool):
        hidden = hidden or coll.hide_render
        if not hidden:
            visible.update(o.name for o in coll.objects)
        for c in coll.children:
            walk(c, hidden)

    walk(scene.collection, False)
    return {o.name for o in scene.objects} - visible


def is_own(ob, own=None) -> bool:
    """Whether an object is the add-on's own (tagged, or in its collection; ``own``: the
    collection's objects from own_objects, for many objects at once)."""
    ob = ob.original if hasattr(ob, "original") else ob
    if ob.get(keys.OWNED):
        return True
    if own is not None:
        return ob.as_pointer() in own
    return any(c.name == RAIN_COLLECTION for c in ob.users_collection)


def own_objects() -> set:
    """Pointers of the objects in the add-on's collection (is_own's test, read once: an
    object's users_collection walks every collection of the file)."""
    return {o.as_pointer() for c in bpy.data.collections if c.name == RAIN_COLLECTION
            for o in c.objects}


def scene_depsgraph(scene):
    """The evaluated depsgraph of ``scene``: the context's when it is the context scene, else
    that of the scene's first rendered view layer (built and brought up to date here), so
    that a function given a scene reads that scene's geometry and camera, never another's."""
    ctx = bpy.context
    if getattr(ctx, "scene", None) == scene and getattr(ctx, "view_layer", None) is not None:
        return ctx.evaluated_depsgraph_get()
    layers = [vl for vl in scene.view_layers if vl.use] or list(scene.view_layers)
    vl = layers[0]
    if vl.depsgraph is None:
        with ctx.temp_override(scene=scene, view_layer=vl):
            return bpy.context.evaluated_depsgraph_get()
    vl.depsgraph.update()
    return vl.depsgraph


def _instance_key(ob, is_instance: bool) -> tuple:
    """What identifies an instance's geometry: the evaluated object and its data-block by session
    id and address, with the mesh's element counts as a check. Names do not: every mesh a
    Geometry Nodes tree instances is called 'Mesh', on the same object."""
    d = ob.data
    if d is None:
        return (ob.name, ob.type, is_instance)
    counts = (len(d.vertices), len(d.polygons)) if ob.type == "MESH" else ()
    return (ob.name, ob.type, is_instance, d.session_uid, d.as_pointer()) + counts


def _local_mesh(ob):
    """(vertices (V, 3) float64 in object space, triangles (T, 3) int32) of an evaluated object,
    or None when it has no mesh."""
    try:
        me = ob.to_mesh()
    except RuntimeError:
        me = None
    if me is None:
        return None
    me.calc_loop_triangles()
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    tri = np.empty(len(me.loop_triangles) * 3, np.int32)
    me.loop_triangles.foreach_get("vertices", tri)
    ob.to_mesh_clear()
    return co.reshape(-1, 3).astype(np.float64), tri.reshape(-1, 3)


def scene_triangles(scene, depsgraph=None,
                    casts_shadow: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """World-space vertices (V, 3) float64, in metres (scene units times the unit scale), and
    triangles (T, 3) int64 of every object of ``scene`` that renders: modifiers, geometry nodes
    and collection instances evaluated; objects hidden for rendering and the add-on's own rain
    objects left out (with ``casts_shadow``, also objects whose Shadow ray visibility is off).
    ``depsgraph``: the scene's own by default (scene_depsgraph)."""
    if depsgraph is None:
        depsgraph = scene_depsgraph(scene)
    hidden, own = _render_hidden_objects(scene), own_objects()
    local_cache: dict = {}
    verts, tris = [], []
    n = 0
    for inst in depsgraph.object_instances:
        ob = inst.object
        if ob.type not in GEOMETRY_TYPES or ob.type in {"CURVES", "POINTCLOUD"}:
            continue
        orig = ob.original
        src = inst.parent.original if inst.is_instance and inst.parent else orig
        if orig.hide_render or src.hide_render or src.name in hidden or is_own(orig, own):
            continue
        if casts_shadow and not getattr(orig, "visible_shadow", True):
            continue
        key = _instance_key(ob, inst.is_instance)
        if key not in local_cache:
            local_cache[key] = _local_mesh(ob)
        data = local_cache[key]
        if data is None or len(data[1]) == 0:
            continue
        co, tri = data
        M = np.array(inst.matrix_world, dtype=np.float64)
        verts.append(co @ M[:3, :3].T + M[:3, 3])
        tris.append(tri.astype(np.int64) + n)
        n += len(co)
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return units.to_m(scene, np.concatenate(verts)), np.concatenate(tris)


def geometry_digest(V: np.ndarray, T: np.ndarray) -> str:
    """A hash of the occluding geometry, to tell when a baked map is stale."""
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(np.round(V, 5)).tobytes())
    h.update(np.ascontiguousarray(T).tobytes())
    return h.hexdigest()[:16]


class Occluder:
    """A BVHTree of world triangles in a local frame, with batched visibility queries."""

    def __init__(self, V: np.ndarray, T: np.ndarray):
        from mathutils.bvhtree import BVHTree

        V = np.asarray(V, np.float64).reshape(-1, 3)
        T = np.asarray(T, np.int64).reshape(-1, 3)
        # Drop degenerate (zero-area) triangles: they cannot block light and upset the tree.
        if len(T):
            a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
            area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
            T = T[area2 > 1e-20 * max(1.0, float(np.abs(V).max()) ** 2)]
        self.n_triangles = len(T)
        if len(T):
            used = V[np.unique(T)]
            self.lo, self.hi = used.min(axis=0), used.max(axis=0)
            self.origin = np.round((self.lo + self.hi) / 2.0)
            self.extent = float(max(np.max(self.hi - self.lo), 1e-6))
            Vl = (V - self.origin).astype(np.float32)
            self.bvh = BVHTree.FromPolygons(Vl.tolist(), T.tolist(), all_triangles=True)
        else:
            self.lo = self.hi = self.origin = np.zeros(3)
            self.extent = 0.0
            self.bvh = None
        # Hits closer than this are the surface a point lies on, or float32 noise of a large
        # triangle (a 2 km wall resolves ~0.1 mm): they are stepped over, not counted.
        self.eps = 1e-6 * max(self.extent, 1e-3)
        self.rays_cast = 0  # running count of rays actually cast
        self._pool = None   # a fork pool kept open by pool(), its workers' copy of this tree

    @contextlib.contextmanager
    def pool(self, workers=None):
        """Keep one fork pool for every visibility query in the block: a bake of many small
        batches (the adaptive map's levels, its checks) forks once instead of per batch, and
        batches from POOL_MIN_RAYS up use it. Without fork, or with one worker, a no-op."""
        n = _worker_count(workers, 1 << 62)
        if self._pool is not None or n <= 1 or self.bvh is None:
            yield self
            return
        global _POOL_OCC
        _POOL_OCC = self
        pool = multiprocessing.get_context("fork").Pool(n)
        self._pool = (pool, n)
        try:
            yield self
        finally:
            self._pool = None
            _POOL_OCC = None
            pool.terminate()
            pool.join()

    @property
    def top(self) -> float:
        """World z of the highest occluder (-inf when there is none)."""
        return float(self.hi[2]) if self.bvh is not None else -np.inf

    def first_hits_below(self, points) -> np.ndarray:
        """(N,) world z of the first surface straight below each point (NaN: none), stepping
        over a surface the point lies on, as the sky rays do."""
        from mathutils import Vector
        P = np.asarray(points, np.float64).reshape(-1, 3)
        out = np.full(len(P), np.nan)
        if self.bvh is None:
            return out
        down = Vector((0.0, 0.0, -1.0))
        for i, q in enumerate((P - self.origin).tolist()):
            loc, _, _, t = self.bvh.ray_cast(Vector(q), down)
            for _ in range(4):
                if loc is None or t >= self.eps:
                    break
                loc, _, _, t = self.bvh.ray_cast(loc + down * self.eps, down)
            if loc is not None:
                out[i] = loc.z + self.origin[2]
        return out

    def candidate_distances(self, P_local: np.ndarray, D: np.ndarray) -> np.ndarray:
        """(N, M) ray lengths to leave the geometry's box, or 0 where the ray misses the box
        and no cast is needed (the answer is known: the sky is visible). Slabs per axis; a
        zero direction component is taken as +1e-300, so that axis's slab is entered and left
        far away (inside it) or never (outside)."""
        lo = self.lo - self.origin - 2 * self.eps
        hi = self.hi - self.origin + 2 * self.eps
        D = np.where(D == 0.0, 1e-300, D)
        inv = 1.0 / D
        near, far = np.where(D > 0, lo, hi), np.where(D > 0, hi, lo)
        t_enter = np.zeros((len(P_local), len(D)))
        t_exit = np.full((len(P_local), len(D)), np.inf)
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(3):
                x = P_local[:, k, None]
                np.maximum(t_enter, (near[None, :, k] - x) * inv[None, :, k], out=t_enter)
                np.minimum(t_exit, (far[None, :, k] - x) * inv[None, :, k], out=t_exit)
        return np.where(t_exit > t_enter, t_exit, 0.0)

    def visibility_chunks(self, points, dirs, workers=None, chunk_rays=60_000, max_dist=None):
        """Yield (start, end, blocked, backface) per batch of points: blocked[i, j] is True
        when the ray from point i along dirs[j] hits geometry, backface when it hits a
        triangle from behind. Rays that cannot reach the geometry's box are not cast.
        Closing the generator stops the workers."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        D = np.asarray(dirs, np.float64).reshape(-1, 3)
        N, M = len(P), len(D)
        if N == 0:
            return
        if self.bvh is None:
            z = np.zeros((N, M), bool)
            yield 0, N, z, z
            return
        Pl = P - self.origin
        if self._pool is not None and N * M >= POOL_MIN_RAYS:
            pool, n = self._pool
            per = max(1, min(chunk_rays // max(M, 1), -(-N // n)))
            chunks = [(s, min(N, s + per)) for s in range(0, N, per)]
            jobs = [(Pl[s:e], D, max_dist) for s, e in chunks]
            for (s, e), (b, bf, n_cast) in zip(chunks, pool.imap(_cast_pooled, jobs)):
                self.rays_cast += n_cast
                yield s, e, b, bf
            return
        per = max(1, chunk_rays // max(M, 1))
        chunks = [(s, min(N, s + per)) for s in range(0, N, per)]
        workers = _worker_count(workers, N * M)
        if self._pool is not None:
            workers = 1  # a small batch inside a pool's block: in-process
        global _JOB
        _JOB = (self, Pl, D, max_dist)
        pool = None
        try:
            if workers <= 1:
                results = map(_cast_chunk, chunks)
            else:
                pool = multiprocessing.get_context("fork").Pool(min(workers, len(chunks)))
                results = pool.imap(_cast_chunk, chunks)
            for (s, e), (b, bf, n_cast) in zip(chunks, results):
                self.rays_cast += n_cast
                yield s, e, b, bf
        finally:
            if pool is not None:
                pool.terminate()
                pool.join()
            _JOB = None

    def visibility(self, points, dirs, workers=None, max_dist=None):
        """(blocked, backface) flags, both (N, M), for all rays at once."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        N, M = len(P), len(np.asarray(dirs).reshape(-1, 3))
        blocked = np.zeros((N, M), bool)
        back = np.zeros((N, M), bool)
        for s, e, b, bf in self.visibility_chunks(P, dirs, workers, max_dist=max_dist):
            blocked[s:e] = b
            back[s:e] = bf
        return blocked, back


_JOB = None
_POOL_OCC = None
#: Inside Occluder.pool(), batches of at least this many rays go to the open pool (no fork to
#: pay, a few hundred microseconds of pickling); smaller ones are cast in-process. A bake's
#: paced steps are small: at 20,000 a quarter of the adaptive bake's rays ran on one core
#: (bench_map --targets compares).
POOL_MIN_RAYS = 2_000


def _cast_pooled(job):
    """A pool worker's chunk: the points (local frame), directions and segment lengths."""
    P, D, max_dist = job
    return _cast(_POOL_OCC, P, D, max_dist)


def _worker_count(requested: int | None, n_rays: int) -> int:
    if requested is not None:
        return max(1, int(requested))
    if not hasattr(os, "fork") or n_rays < 200_000:
        return 1
    env = os.environ.get("AMBIENT_RAIN_WORKERS")
    return max(1, int(env)) if env else (os.cpu_count() or 1)


def _cast_chunk(span):
    """Cast the rays of points [s, e) of the current job."""
    occ, Pl, D, max_dist = _JOB
    s, e = span
    return _cast(occ, Pl[s:e], D, max_dist)


def _cast(occ, P, D, max_dist):
    """(blocked, backface, rays cast) of points P (local frame) along D: the one per-ray Python
    loop of the add-on."""
    from mathutils import Vector

    dist = occ.candidate_distances(P, D)
    if max_dist is not None:  # segments, not rays
        dist = np.minimum(dist, max_dist)
    blocked = np.zeros(dist.shape, bool)
    back = np.zeros(dist.shape, bool)
    dirs_v = [Vector(d) for d in D]
    rc = occ.bvh.ray_cast
    eps = occ.eps
    for i in range(len(P)):
        js = np.nonzero(dist[i])[0]
        if len(js) == 0:
            continue
        o = Vector(P[i])
        row_d = dist[i].tolist()
        for j in js.tolist():
            d = dirs_v[j]
            loc, nor, _, t = rc(o, d, row_d[j])
            # A hit closer than eps is the surface the point lies on (or float32 noise of a
            # large triangle): step past it and cast on, at most a few times.
            steps = 0
            while loc is not None and t < eps and steps < 4:
                start = loc + d * eps
                left = row_d[j] - t - eps
                loc, nor, _, t = rc(start, d, left) if left > 0 else (None, None, None, None)
                steps += 1
            if loc is not None:
                blocked[i, j] = True
                back[i, j] = nor.dot(d) > 0.0
    return blocked, back, int(np.count_nonzero(dist))

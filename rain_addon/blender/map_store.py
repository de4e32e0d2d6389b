"""The baked ambient-light map in the scene: storing, loading (cached), clearing and checking it.

The map lives in one custom property of the scene (keys.MAP), so it is saved with the .blend.
Everything that reads or writes it goes through here; the hooks in handlers.MAP_HOOKS are told
after every store and clear.
"""

from __future__ import annotations

import bpy
from bpy.app.handlers import persistent

from ..physics.ambient_map import AmbientMap
from ..physics.errors import RainError
from ..physics.map_check import CorruptMap, check_stored
from ..physics.params import MAP_FIELDS
from . import camera, ground, handlers, keys
from .geometry import GEOMETRY_TYPES, is_own

#: The last map read per scene, with the identity of the bake it came from: the streaks read
#: the map every frame, and an adaptive map builds its fast lookup lattice once per object.
_LOADED: dict = {}


def store_map(scene, amap: AmbientMap) -> None:
    """Write the map into the scene (saved with the .blend) in one assignment. With Ground on
    Detect, Ground Level becomes the ground the map was baked on (ground.adopt)."""
    from .settings import batched_updates
    with batched_updates():  # the world and haze follow the ground once, with the new map
        ground.adopt(scene, amap.info)
        scene[keys.MAP] = amap.to_dict()
        _LOADED.pop(scene.as_pointer(), None)
        clear_geometry_change(scene)
    handlers.map_changed(scene)


def clear_map(scene) -> None:
    """Delete the stored map (the haze, preview and streaks are told, as after a bake)."""
    _LOADED.pop(scene.as_pointer(), None)
    if keys.MAP in scene:
        del scene[keys.MAP]
    clear_geometry_change(scene)
    handlers.map_changed(scene)


def has_map(scene) -> bool:
    return keys.MAP in scene


def _bake_identity(d) -> tuple:
    """What tells one stored bake from another, read without trusting the stored map: every
    value as text, and the length of its value array."""
    get = getattr(d, "get", None)
    if get is None:
        return (type(d).__name__,)
    info = get("info")
    info = info if hasattr(info, "get") else {}
    vals = get("vE", get("E"))
    return tuple(str(info.get(k)) for k in ("kind", "baked_at", "bake_seconds", "rays_cast",
                                            "settings_digest", "geometry_digest")) + (
        str(get("kind")), len(vals) if hasattr(vals, "__len__") else -1)


def load_map(scene) -> AmbientMap | None:
    """The stored map (an AmbientMap, or an AdaptiveMap whose hard leaves cast directly), or
    None. Read once per bake and cached. A map that cannot be used (a corrupt or foreign one:
    map_check) raises map_check.CorruptMap, a RainError saying why."""
    d = scene.get(keys.MAP)
    if d is None:
        _LOADED.pop(scene.as_pointer(), None)
        return None
    ident = _bake_identity(d)
    hit = _LOADED.get(scene.as_pointer())
    if hit is None or hit[0] != ident:
        hit = (ident, _read(scene, d))
        _LOADED[scene.as_pointer()] = hit
    if isinstance(hit[1], CorruptMap):
        raise CorruptMap(hit[1].reason)
    return hit[1]


def _read(scene, d):
    """The map in ``d``, or the CorruptMap saying why it cannot be used."""
    try:
        kind = check_stored(d)
    except CorruptMap as e:
        return e
    if kind == "adaptive":
        from ..physics.adaptive_map import AdaptiveMap
        from .bake_adaptive import attach_scene_exact
        from .settings import params_from_scene
        amap = AdaptiveMap.from_dict(d)
        try:
            attach_scene_exact(amap, scene, params_from_scene(scene))
        except RainError:
            pass  # settings typed wrong: the panel says so; the interpolant still reads
        return amap
    return AmbientMap.from_dict(d)


def map_status(scene, check_geometry: bool = True) -> dict:
    """{'state': 'missing'|'corrupt'|'fresh'|'stale', 'reasons': [...], **info} of the stored
    map (a corrupt map's reasons say why it cannot be used, and it has no info)."""
    from .geometry import geometry_digest, scene_triangles
    from .settings import params_from_scene
    try:
        amap = load_map(scene)
    except CorruptMap as e:
        return {"state": "corrupt", "reasons": [e.reason]}
    if amap is None:
        return {"state": "missing", "reasons": ["no map baked"]}
    info = dict(amap.info)
    info.setdefault("shape", amap.shape)
    reasons = []
    try:
        p = params_from_scene(scene)
        if info.get("settings_digest") != p.digest(MAP_FIELDS):
            reasons.append("settings changed")
    except RainError as e:
        reasons.append(f"invalid settings: {e}")
    if check_geometry:
        V, T = scene_triangles(scene)
        if info.get("geometry_digest") != geometry_digest(V, T):
            reasons.append("geometry changed")
    info.update(state="stale" if reasons else "fresh", reasons=reasons)
    return info


_status_cache: dict = {}


def cached_status(scene) -> dict:
    """map_status without the geometry hash (cheap), plus the geometry watcher's flag: what the
    panel draws. Cached on the stored bake's identity and the current settings, so a redraw
    does not unpack a large map again."""
    from .settings import params_from_scene
    d = scene.get(keys.MAP)
    if d is None:
        st = {"state": "missing", "reasons": ["no map baked"]}
    else:
        try:
            digest = params_from_scene(scene).digest()
        except RainError as e:
            digest = str(e)
        key = (scene.name_full, _bake_identity(d), digest)
        st = _status_cache.get(scene.name_full)
        if st is None or st[0] != key:
            st = (key, map_status(scene, check_geometry=False))
            _status_cache[scene.name_full] = st
        st = dict(st[1])
        st["reasons"] = list(st.get("reasons", []))
    why = geometry_change(scene)
    if why and st["state"] in ("fresh", "stale"):
        st["state"] = "stale"
        st["reasons"].append(why)
    return st


# --- Geometry watcher: flags edits since the bake without hashing the geometry -------------

#: scene name -> why the map's geometry looks changed, since the last bake or check (runtime).
_GEOMETRY_CHANGED: dict[str, str] = {}


def geometry_change(scene) -> str | None:
    return _GEOMETRY_CHANGED.get(scene.name_full)


def clear_geometry_change(scene) -> None:
    _GEOMETRY_CHANGED.pop(scene.name_full, None)
    _OBJECT_COUNTS[scene.name_full] = _geometry_object_count(scene)


def check_geometry(scene) -> dict:
    """The full map status (geometry hashed); the watcher's flag follows its verdict."""
    st = map_status(scene, check_geometry=True)
    if "geometry changed" in st.get("reasons", []):
        _GEOMETRY_CHANGED.setdefault(scene.name_full, "geometry changed")
    else:
        clear_geometry_change(scene)
    return st


#: scene name -> number of the user's geometry objects when the watcher last looked (runtime),
#: so that a deleted object, which sends no update of its own, is noticed too.
_OBJECT_COUNTS: dict[str, int] = {}


def _geometry_object_count(scene) -> int:
    return sum(1 for ob in scene.objects if ob.type in GEOMETRY_TYPES and not is_own(ob))


@persistent
def _on_depsgraph_update(scene, depsgraph) -> None:
    if camera.SAMPLING_FRAMES or scene.name_full in _GEOMETRY_CHANGED:
        return
    if keys.MAP not in scene:
        return
    n = _geometry_object_count(scene)
    before = _OBJECT_COUNTS.setdefault(scene.name_full, n)
    if n != before:
        _OBJECT_COUNTS[scene.name_full] = n
        _GEOMETRY_CHANGED[scene.name_full] = (f"{abs(n - before)} object(s) "
                                              f"{'added' if n > before else 'removed'} since "
                                              "the bake")
        return
    for u in depsgraph.updates:
        ob = u.id
        if not isinstance(ob, bpy.types.Object) or ob.type not in GEOMETRY_TYPES:
            continue
        if not (u.is_updated_geometry or u.is_updated_transform) or is_own(ob):
            continue
        _GEOMETRY_CHANGED[scene.name_full] = f"'{ob.original.name}' changed since the bake"
        return


@persistent
def _on_load(*_args) -> None:
    # A loaded file's scenes may reuse a freed scene's address and name: nothing read before
    # stands for their maps.
    _LOADED.clear()
    _status_cache.clear()
    _GEOMETRY_CHANGED.clear()
    _OBJECT_COUNTS.clear()




def register() -> None:
    handlers.add_handler(bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update)
    handlers.add_handler(bpy.app.handlers.load_post, _on_load)


def unregister() -> None:
    handlers.remove_handler(bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update)
    handlers.remove_handler(bpy.app.handlers.load_post, _on_load)

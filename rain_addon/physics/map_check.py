"""Checks of a stored ambient-light map before anything reads it (no bpy).

A map comes back from the .blend as a group of plain arrays (``AmbientMap.to_dict``,
``AdaptiveMap.to_dict``); a file from elsewhere, an old or edited one may hold anything there.
``check_stored`` refuses, with ``CorruptMap`` and one line saying why, a map whose kind is
unknown, whose fields are missing, of the wrong type or size, not finite, out of range or
inconsistent with each other, and whose info record holds what the panel and the exact answers
cannot use (``directions`` outside the setting's range, a digest that is not a string, ...).

The work is bounded: sizes are read from the header fields and compared with the arrays'
lengths before any array is converted, and no map larger than the largest bake allows
(``max_lattice_points``' upper limit) is converted at all.
"""

from __future__ import annotations

import json
import math
import reprlib

import numpy as np

from . import settings_table as table
from .adaptive_lattice import _C8, _find, _Keys
from .errors import RainError

#: No bake stores more points (or leaves) than the largest Max Map Points allows.
MAX_POINTS = int(table.get("max_lattice_points").max)
#: Octree depth a stored adaptive map may claim (its keys must fit int64 anyway).
MAX_LEVEL = 30
#: Info values are scalars, 3-vectors and short strings (map_params: one JSON object).
MAX_INFO_ARRAY = 64
MAX_INFO_STRING = 1 << 16
#: Info fields read by the panel, map_status, the batch and the exact answers, with their type:
#: 'count' an integer >= 0, 'number' a finite number >= 0, 'text' a string, 'vec3' 3 finite
#: numbers, 'flag' a bool; the others are checked below.
_INFO = {
    "baked_at": "text", "settings_digest": "text", "geometry_digest": "text",
    "bake_seconds": "number", "points": "count",
    "rays_cast": "count", "triangles": "count", "leaves": "count", "hard_leaves": "count",
    "check_points": "count", "max_level": "count", "cost": "number",
    "error_rms": "number", "error_sampling_rms": "number", "error_interp_rms": "number",
    "error_max_check": "number", "root_cell": "number", "min_cell": "number",
    "tolerance": "number", "hard_fraction": "number",
    "bounds_min": "vec3", "bounds_max": "vec3", "exact": "flag", "kind": "text",
    "map_params": "text",
}

_REPR = reprlib.Repr()
_REPR.maxstring, _REPR.maxother, _REPR.maxlevel = 40, 40, 2


class CorruptMap(RainError):
    """A stored map that cannot be used; ``reason`` says why, the message what to do."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(f"the stored ambient-light map is corrupt ({reason}): bake it again "
                         "or clear it")


def check_stored(d) -> str:
    """The kind ('uniform' or 'adaptive') of the map ``d`` stored by a bake: its fields
    (``check_fields``) and its info record (``check_info``); CorruptMap if it cannot be used."""
    kind = check_fields(d)
    check_info(d.get("info"), kind)
    return kind


def check_fields(d, kind: str | None = None) -> str:
    """The kind of the map ``d`` after checking its fields (what ``from_dict`` reads), and that
    it is ``kind`` when given; CorruptMap otherwise."""
    if not (hasattr(d, "keys") and hasattr(d, "get")):
        raise CorruptMap(f"it is a {type(d).__name__}, not a group of fields")
    found = d.get("kind")
    if kind is not None and found != kind:
        raise CorruptMap(f"its kind is {_REPR.repr(found)}, not {kind!r}")
    if found == "uniform":
        _check_uniform(d)
    elif found == "adaptive":
        _check_adaptive(d)
    else:
        raise CorruptMap(f"unknown kind {_REPR.repr(found)}")
    return found


# --- Fields ------------------------------------------------------------------------------------

#: What each field holds, for the messages.
_WHAT = {
    "shape": "points per axis", "origin": "corner", "spacing": "point spacing",
    "E": "illuminance values", "valid": "validity flags", "links": "open-edge flags",
    "dims": "root cells per axis", "root": "root cell size", "max_level": "octree depth",
    "leaf_level": "leaf levels", "leaf_ijk": "leaf corners", "vkeys_hi": "vertex keys",
    "vkeys_lo": "vertex keys", "vE": "vertex illuminances", "vvalid": "vertex validity flags",
    "leaf_hard": "hard-leaf flags",
}


def _name(key: str) -> str:
    return f"'{key}' ({_WHAT[key]})" if key in _WHAT else f"'{key}'"


def _field(d, key: str):
    if key not in d:
        raise CorruptMap(f"the field {_name(key)} is missing")
    return d[key]


def _length(d, key: str) -> int:
    """The length of array field ``key`` (nothing converted)."""
    v = _field(d, key)
    if isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or hasattr(v, "keys"):
        raise CorruptMap(f"{_name(key)} is a {type(v).__name__}, not an array")
    return len(v)


def _array(d, key: str, n: int, kinds: str) -> np.ndarray:
    """Field ``key`` as an (n,) array of a numpy dtype kind in ``kinds``, its length checked
    before it is converted."""
    m = _length(d, key)
    if m != n:
        raise CorruptMap(f"{_name(key)} has {m:,} values where {n:,} are expected")
    try:
        a = np.asarray(d[key])
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (n,) or a.dtype.kind not in kinds:
        raise CorruptMap(f"{_name(key)} is not an array of "
                         f"{'integers' if 'f' not in kinds else 'numbers'}")
    return a


def _finite(d, key: str, n: int, positive: bool = False):
    a = _array(d, key, n, "iuf")
    if not np.all(np.isfinite(a)):
        raise CorruptMap(f"{_name(key)} holds NaN or infinite values")
    if positive and not np.all(a > 0):
        raise CorruptMap(f"{_name(key)} must be positive")
    return a


def _flags(d, key: str, n: int) -> None:
    a = _array(d, key, n, "iub")
    if a.dtype.kind != "b" and not np.all((a == 0) | (a == 1)):
        raise CorruptMap(f"{_name(key)} holds values other than 0 and 1")


def _ints(d, key: str, n: int, lo: int, hi: int) -> list[int] | np.ndarray:
    a = _array(d, key, n, "iu")
    if n and not (int(a.min()) >= lo and int(a.max()) <= hi):
        raise CorruptMap(f"{_name(key)} holds values outside [{lo:,}, {hi:,}]")
    return a


def _count_of(d, key: str, lo: int, hi: int, where: str = "") -> int:
    """A scalar integer field in [lo, hi]."""
    v = _field(d, key)
    name = f"'{where}{key}'" if where else _name(key)
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise CorruptMap(f"{name} is a {type(v).__name__}, not an integer")
    if not lo <= int(v) <= hi:
        raise CorruptMap(f"{name} = {int(v):,} is outside [{lo:,}, {hi:,}]")
    return int(v)


def _check_uniform(d) -> None:
    shape = [int(v) for v in _ints(d, "shape", 3, 2, MAX_POINTS)]
    n = math.prod(shape)
    if n > MAX_POINTS:
        raise CorruptMap(f"'shape' {shape[0]}x{shape[1]}x{shape[2]} is more points than any "
                         f"bake stores ({MAX_POINTS:,})")
    origin = _finite(d, "origin", 3)
    spacing = _finite(d, "spacing", 3, positive=True)
    if not np.all(np.isfinite(origin + spacing * (np.array(shape) - 1))):
        raise CorruptMap("its far corner is not a finite point")
    _finite(d, "E", n)
    _flags(d, "valid", n)
    if "links" in d:
        _flags(d, "links", 3 * n)


def _check_adaptive(d) -> None:
    dims = np.array(_ints(d, "dims", 3, 1, MAX_POINTS), np.int64)
    D = _count_of(d, "max_level", 0, MAX_LEVEL)
    _finite(d, "origin", 3)
    _finite(d, "root", 3, positive=True)
    nf = dims * 2 ** D
    try:
        keys = _Keys(nf)
    except RainError:
        raise CorruptMap("its finest lattice is too large to index") from None
    K, V = _length(d, "leaf_level"), _length(d, "vE")
    if K > MAX_POINTS or V > MAX_POINTS:
        raise CorruptMap(f"{K:,} leaves and {V:,} values: more than any bake stores")
    level = np.asarray(_ints(d, "leaf_level", K, 0, D), np.int64)
    ijk = np.asarray(_ints(d, "leaf_ijk", 3 * K, 0, int(nf.max())), np.int64).reshape(-1, 3)
    size = 2 ** (D - level)
    if np.any(ijk % size[:, None]) or np.any(ijk + size[:, None] > nf):
        raise CorruptMap("a leaf is not aligned to its level or lies outside the region")
    hi = np.asarray(_ints(d, "vkeys_hi", V, 0, 2**31 - 1), np.int64)
    lo = np.asarray(_ints(d, "vkeys_lo", V, 0, 2**31 - 1), np.int64)
    vkeys = (hi << 31) | lo
    if V and (np.any(np.diff(vkeys) <= 0) or int(vkeys[-1]) >= int(np.prod(keys.n))):
        raise CorruptMap("its vertex keys are not sorted, unique and inside the region")
    _finite(d, "vE", V)
    _flags(d, "vvalid", V)
    if "leaf_hard" in d:
        _flags(d, "leaf_hard", K)
    holes = "open_z" in d or "open_E" in d
    if holes:
        nz = _length(d, "open_z")
        _finite(d, "open_z", nz)
        _finite(d, "open_E", nz)
    _check_tiling(level, ijk, dims, D, keys, holes)
    for s in range(0, K, 1 << 20):   # every leaf corner has a value (in bounded chunks)
        c = ijk[s:s + (1 << 20), None, :] + size[s:s + (1 << 20), None, None] * _C8[None]
        if not _find(vkeys, keys(c))[1].all():
            raise CorruptMap("a leaf corner has no value")


def _check_tiling(level, ijk, dims, D: int, keys, holes: bool = False) -> None:
    """The leaves tile the root cells they lie in: their volumes add up to each such cell, no
    leaf lies in another (aligned octree cells either nest or are disjoint), and a root cell
    without leaves (a hole, outside a camera's near region) only where the map says what holes
    hold (``holes``)."""
    d = np.asarray(dims, np.int64)
    r = ijk // 2 ** D
    rk = (r[:, 0] * d[1] + r[:, 1]) * d[2] + r[:, 2]
    order = np.argsort(rk, kind="stable")
    rk = rk[order]
    start = np.flatnonzero(np.r_[True, np.diff(rk) != 0]) if len(rk) else np.zeros(0, np.int64)
    vol = np.add.reduceat((8 ** (D - level[order])).astype(np.int64), start) if len(rk) else []
    if np.any(np.asarray(vol) != 8 ** D) or (len(start) < math.prod(int(v) for v in dims)
                                               and not holes):
        raise CorruptMap("its leaves do not tile the region")
    by_level = {}
    for L in range(D + 1):
        k = np.sort(keys(ijk[level == L]))
        if len(k) > 1 and np.any(np.diff(k) == 0):
            raise CorruptMap("two leaves are the same cell")
        by_level[L] = k
    for L in range(1, D + 1):
        c = ijk[level == L]
        for A in range(L):   # the cell of level A holding each leaf must not be a leaf
            s = 2 ** (D - A)
            if len(by_level[A]) and _find(by_level[A], keys(c // s * s))[1].any():
                raise CorruptMap("its leaves overlap")


# --- Rain-shadow maps ------------------------------------------------------------------------

def check_shadow(d) -> None:
    """The stored rain-shadow maps (RainShadowSet.to_dict): each field ``from_dict`` reads, of
    its type, size and range, in bounded work; CorruptMap if they cannot be used."""
    from .rainshadow import MAX_CELLS, MAX_CLASSES
    if not (hasattr(d, "keys") and hasattr(d, "get")):
        raise CorruptMap(f"it is a {type(d).__name__}, not a group of fields")
    n = _count_of(d, "count", 1, MAX_CLASSES)
    nb = _length(d, "bin_class")
    if nb > 4096:
        raise CorruptMap(f"'bin_class' has {nb:,} values: more than any bake stores")
    _ints(d, "bin_class", nb, 0, n - 1)
    for k in range(n):
        m = _field(d, f"map_{k}")
        if not (hasattr(m, "keys") and hasattr(m, "get")):
            raise CorruptMap(f"'map_{k}' is a {type(m).__name__}, not a group of fields")
        shape = [int(v) for v in _ints(m, "shape", 2, 1, MAX_CELLS)]
        if shape[0] * shape[1] > MAX_CELLS:
            raise CorruptMap(f"'map_{k}' has {shape[0]}x{shape[1]} columns, more than any bake "
                             f"stores ({MAX_CELLS:,})")
        _finite(m, "origin", 2)
        sp = _field(m, "spacing")
        if isinstance(sp, bool) or not isinstance(sp, (int, float, np.number)) \
                or not (np.isfinite(sp) and sp > 0):
            raise CorruptMap(f"'map_{k}' spacing {_REPR.repr(sp)} is not a positive length")
        v = _finite(m, "direction", 3)
        if not (abs(float(np.linalg.norm(v)) - 1.0) < 1e-6 and v[2] < 0):
            raise CorruptMap(f"'map_{k}' direction is not a downward unit vector")
        _finite(m, "heights", shape[0] * shape[1])


# --- Info ----------------------------------------------------------------------------------------

def check_info(info, kind: str) -> None:
    """The bake's info record: the fields the add-on reads, where present, of their types and
    ranges (a map without its bake's digests is stale, not corrupt: map_status says so)."""
    if info is None:
        return
    if not (hasattr(info, "keys") and hasattr(info, "get")):
        raise CorruptMap(f"'info' is a {type(info).__name__}, not a group of fields")
    for key in info.keys():
        v = info[key]
        if (isinstance(v, str) and len(v) > MAX_INFO_STRING) or \
                (not isinstance(v, str) and hasattr(v, "__len__") and len(v) > MAX_INFO_ARRAY):
            raise CorruptMap(f"'info.{key}' is too large")
        if hasattr(v, "keys"):
            raise CorruptMap(f"'info.{key}' is a group, not a value")
        _check_info_value(key, v, _INFO.get(key))
    if "directions" in info:
        s = table.get("direction_count")
        _count_of(info, "directions", int(s.min), int(s.max), "info.")
    if "kind" in info and info["kind"] != kind:
        raise CorruptMap(f"'info.kind' {_REPR.repr(info['kind'])} is not the map's kind {kind}")
    if "hard_fraction" in info and float(info["hard_fraction"]) > 1.0:
        raise CorruptMap("'info.hard_fraction' is above 1")
    if "map_params" in info:
        _check_map_params(info["map_params"])


def _check_info_value(key: str, v, what: str | None) -> None:
    name = f"'info.{key}'"
    if what == "text" and not isinstance(v, str):
        raise CorruptMap(f"{name} is a {type(v).__name__}, not text")
    if what == "flag" and not (isinstance(v, (bool, np.bool_))
                               or isinstance(v, (int, np.integer)) and v in (0, 1)):
        raise CorruptMap(f"{name} is not true or false")
    if what in ("count", "number"):
        ok = not isinstance(v, bool) and (isinstance(v, (int, np.integer)) if what == "count"
                                          else isinstance(v, (int, float, np.number)))
        if not ok:
            raise CorruptMap(f"{name} is a {type(v).__name__}, not "
                             f"{'an integer' if what == 'count' else 'a number'}")
        if not (_finite_number(v) and v >= 0):
            raise CorruptMap(f"{name} = {_REPR.repr(v)} is not a finite number >= 0")
    if what == "vec3":
        _finite({key: v}, key, 3)


def _finite_number(v) -> bool:
    try:
        return math.isfinite(float(v))
    except OverflowError:   # an integer no float holds
        return False


def _check_map_params(text) -> None:
    """map_params: the JSON object of RainParams fields the exact answers are cast with."""
    from .params import RainParams
    try:
        params = json.loads(text) if isinstance(text, str) else None
    except (ValueError, RecursionError):
        params = None
    if not isinstance(params, dict):
        raise CorruptMap("'info.map_params' is not a JSON object of settings")
    fields = {s.name: s for s in table.PARAMS}
    for k, v in params.items():
        if k not in fields:
            raise CorruptMap(f"'info.map_params' names an unknown setting {_REPR.repr(k)}")
        why = table.check(fields[k], tuple(v) if isinstance(v, list) else v)
        if why is not None:
            raise CorruptMap(f"'info.map_params': {why}")
    try:
        RainParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in params.items()})
    except RainError as e:
        raise CorruptMap(f"'info.map_params': {e}") from None

"""Hooks run when the map changes, and the one way the add-on connects its hooks and app
handlers (added and removed cleanly, never duplicated by a reload)."""

from __future__ import annotations

#: Functions ``f(scene)`` run after a bake stores a new map (or the map is cleared).
MAP_HOOKS: list = []


def map_changed(scene) -> None:
    for hook in list(MAP_HOOKS):
        hook(scene)


def add_handler(handler_list, func) -> None:
    """Append func to a bpy.app.handlers list, replacing a stale copy from an earlier load
    of the add-on (same module and name), so reloading never duplicates a handler."""
    remove_handler(handler_list, func)
    handler_list.append(func)


def _key(func) -> tuple[str, str]:
    return ((getattr(func, "__module__", None) or "").rsplit(".", 1)[-1],
            getattr(func, "__qualname__", ""))


def remove_handler(handler_list, func) -> None:
    """Remove func, and a stale copy of it from an earlier load (same module and name; only
    for functions that have a module), from the list."""
    key = _key(func)
    handler_list[:] = [h for h in handler_list if h is not func and h != func
                       and not (key[0] and _key(h) == key)]


def connect(pairs) -> None:
    """add_handler for each (list, function) pair: app handlers, MAP_HOOKS, settings.HOOKS."""
    for handler_list, func in pairs:
        add_handler(handler_list, func)


def disconnect(pairs) -> None:
    for handler_list, func in pairs:
        remove_handler(handler_list, func)

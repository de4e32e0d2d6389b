"""Values of settings for the tests (no bpy)."""

from rain_addon.physics import settings_table as table


def other(s):
    """A valid value of setting s other than its default (a collection setting: a collection
    named 'other', made in bpy.data when missing)."""
    if s.kind == "collection":
        import bpy
        return bpy.data.collections.get("other") or bpy.data.collections.new("other")
    if s.kind == "bool":
        return not s.default
    if s.kind == "enum":
        return next(c for c in s.choice_ids if c != s.default)
    if s.kind == "vector":
        return tuple(x + 1.0 for x in s.default)
    lo, hi = table.limits(s)
    if s.kind == "int":
        return s.default + 1 if s.default < hi else s.default - 1
    return next(v for v in (s.default * 1.5, s.default + 1.0, (lo + hi) / 2)
                if v != s.default and table.in_range(s, v))

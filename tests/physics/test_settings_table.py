"""The settings table: one declaration per setting, from which RainParams, its validation, the
preset schema and MAP_FIELDS are generated (no bpy).

Blender's FloatProperty stores float32 and clamps to the float32 rounding of its hard limits, so
the values a float setting can hold are exactly the float32 numbers in [f32(min), f32(max)]. The
validation and the preset schema must accept all of them (issue 12: the UI minimum 0.01 of
drop_min_diameter is stored as 0.0099999998) and refuse the next float32 beyond each limit.
"""

import dataclasses

import numpy as np
import pytest

from rain_addon.physics import presets as pr
from rain_addon.physics import settings_table as table
from rain_addon.physics.directions import overcast_directions
from rain_addon.physics.errors import RainError
from rain_addon.physics.illuminance import illuminance
from rain_addon.physics.params import MAP_FIELDS, RainParams, validate

from tests.setting_values import other  # a valid non-default value of a setting

HEAD = '[preset]\nname = "edge"\nkind = "full"\n\n[settings]\n'
#: The two corners no partner value can satisfy: drop_min_diameter at its maximum (10 mm) needs
#: drop_max_diameter > 10 mm, drop_max_diameter at its minimum (0.01 mm) needs
#: drop_min_diameter < 0.01 mm; both are outside the partner's limits, so the cross-field check
#: (not the limit check) refuses them.
IMPOSSIBLE = {("drop_min_diameter", "max"), ("drop_max_diameter", "min")}
BOUNDED = [s for s in table.PARAMS if s.kind in ("float", "int", "vector")]


def f32(x) -> float:
    """x as a FloatProperty stores it (float32, read back as a Python float)."""
    return float(np.float32(x))


def beyond(s, side) -> float | int:
    """The nearest value past a limit that the property cannot hold (it clamps to the limit)."""
    lo, hi = table.limits(s)
    if s.kind == "int":
        return lo - 1 if side == "min" else hi + 1
    x = np.float32(lo if side == "min" else hi)
    return float(np.nextafter(x, np.float32(-np.inf if side == "min" else np.inf)))


def value_of(s, x):
    return (x,) * s.size if s.kind == "vector" else x


def limit_params(s, side, stored=True):
    """RainParams kwargs with s at a limit (float32-stored when ``stored``), and the partner drop
    size moved out of the way where the cross-field check needs it."""
    lo, hi = table.limits(s)
    x = lo if side == "min" else hi
    if stored and s.kind != "int":
        x = f32(x)
    kw = {s.name: value_of(s, x)}
    if s.name == "drop_min_diameter":
        kw["drop_max_diameter"] = 10.0
    if s.name == "drop_max_diameter":
        kw["drop_min_diameter"] = f32(0.01) if stored else 0.01
    return kw


# --- The table itself ---------------------------------------------------------------------------

def test_table_is_well_formed():
    names = [s.name for s in table.TABLE]
    assert len(names) == len(set(names))
    for s in table.TABLE:
        assert s.kind in table.KINDS, s.name
        assert s.depends <= set(table.DEPENDENCIES), s.name
        assert s.label and len(s.description) >= 20, s.name
        assert s.panel and all(pl.section in table.SECTIONS for pl in s.panel), s.name
        assert table.check(s, s.default) is None, s.name           # the default is valid
        if s.kind == "enum":
            assert len(set(s.choice_ids)) == len(s.choices) >= 2, s.name
        else:
            assert not s.choices, s.name
        if s.kind in ("float", "int", "vector") and s.min is not None:
            lo, hi = table.limits(s)
            soft = (lo if s.soft_min is None else s.soft_min,
                    hi if s.soft_max is None else s.soft_max)
            assert lo <= soft[0] < soft[1] <= hi, s.name
            for d in np.atleast_1d(s.default):
                assert soft[0] <= d <= soft[1], s.name
        for cond in (s.visible_if, s.active_if):
            if cond is not None:
                other = table.get(cond[0])
                assert other.kind == "enum" and set(cond[1]) < set(other.choice_ids), s.name


def test_rain_params_fields_are_the_tables():
    fields = dataclasses.fields(RainParams)
    assert [f.name for f in fields] == [s.name for s in table.PARAMS]
    p = RainParams()
    for s in table.PARAMS:
        assert getattr(p, s.name) == s.default
        assert type(getattr(p, s.name)) is type(s.default), s.name
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.rain_rate = 1.0


def test_ui_only_settings_are_not_params():
    ui_only = {s.name for s in table.TABLE if not s.param}
    assert ui_only == {"map_bounds_mode", "map_bounds_min", "map_bounds_max", "map_padding",
                       "use_haze", "use_streaks", "use_lights", "lights_from",
                       "lights_collection"}
    assert not ui_only & {f.name for f in dataclasses.fields(RainParams)}
    assert not ui_only & set(pr.setting_keys())


def test_panel_sections_order_each_setting_once():
    for sec in table.SECTIONS:
        rows = table.section(sec)
        orders = [pl.order for _, pl in rows]
        assert orders == sorted(orders) and len(set(orders)) == len(orders), sec
        assert len({s.name for s, _ in rows}) == len(rows), sec


def test_map_fields_are_the_map_dependencies():
    assert MAP_FIELDS == tuple(s.name for s in table.PARAMS if "map" in s.depends)
    # What the map is baked from (unchanged by the table): the sky model (every input of
    # sky.py and illuminance.py), the direction set (count and seed) and the lattice; and how
    # the ground was found (ground_mode: switching it asks for a bake that finds it again).
    assert set(MAP_FIELDS) == {
        "rain_rate", "sky_illuminance", "sky_reference", "aerosol_extinction",
        "extinction_model", "extinction_a", "extinction_b", "extinction_linear",
        "cloud_base_model", "cloud_base_height", "ground_mode", "ground_level",
        "lattice_spacing", "direction_count", "seed", "map_mode", "map_exact"}


def test_map_values_depend_on_map_fields_only():
    """E at a point (illuminance.py, what the bake stores) is unchanged by every field outside
    MAP_FIELDS: a change of those need not make the map stale."""
    base = RainParams(rain_rate=12.0)
    dirs = overcast_directions(64, 3)
    rng = np.random.default_rng(1)
    z = np.array([0.0, 1.5, 7.0])
    blocked = rng.random((3, 64)) < 0.3
    E0, _ = illuminance(z, dirs, blocked, base)
    assert np.all(E0 > 0)
    for s in table.PARAMS:
        if "map" in s.depends:
            continue
        E, _ = illuminance(z, dirs, blocked, dataclasses.replace(base, **{s.name: other(s)}))
        np.testing.assert_array_equal(E, E0, err_msg=s.name)


# --- Validation at the limits, in float32 ----------------------------------------------------

@pytest.mark.parametrize("s", BOUNDED, ids=lambda s: s.name)
@pytest.mark.parametrize("side", ["min", "max"])
def test_every_storable_limit_validates_and_the_next_float32_does_not(s, side):
    for stored in (True, False):      # the float32 the property holds, and the exact limit
        kw = limit_params(s, side, stored)
        if (s.name, side) in IMPOSSIBLE:
            with pytest.raises(RainError, match="drop_min_diameter must be smaller"):
                RainParams(**kw)
        else:
            RainParams(**kw)
    kw = limit_params(s, side)
    kw[s.name] = value_of(s, beyond(s, side))
    with pytest.raises(RainError, match=s.name):
        RainParams(**kw)


def test_issue_12_values_validate():
    # The UI minimum of drop_min_diameter as Blender stores it, and lattice_spacing = 1e-4 as a
    # preset leaves it in the property: both are the float32 rounding of the limit, below it.
    assert f32(0.01) < 0.01 and f32(1e-4) < 1e-4
    RainParams(drop_min_diameter=f32(0.01))
    RainParams(lattice_spacing=f32(1e-4))
    with pytest.raises(RainError, match="lattice_spacing"):
        RainParams(lattice_spacing=0.0)       # the old panel minimum: 0 m between map points


def test_drifted_minimums_are_one_value_everywhere():
    # direction_count: the panel allowed 0 rays, validation needed 1; lattice_spacing: 0 m
    # against 1e-4 m. The table has one value; validation and presets both use it.
    for name, lo in (("direction_count", 1), ("lattice_spacing", 1e-4)):
        assert table.limits(table.get(name))[0] == lo
        with pytest.raises(RainError, match=name):
            RainParams(**{name: 0})
        with pytest.raises(RainError, match=name):
            pr.validate_settings({name: 0})


@pytest.mark.parametrize("field,value,words", [
    ("rain_rate", float("nan"), "finite number"), ("rain_rate", "4", "finite number"),
    ("rain_rate", True, "finite number"), ("seed", -1, "out of range"),
    ("max_lattice_points", 100_000_001, "out of range"),
    ("wind", (0.0,), "2 numbers"), ("wind", (0.0, float("inf")), "wind[1]"),
    ("method", "FANCY", "PHYSICAL"), ("map_exact", 1, "True or False"),
])
def test_messages_name_the_field(field, value, words):
    with pytest.raises(RainError) as e:
        RainParams(**{field: value})
    assert field.split("_")[0] in str(e.value) and words in str(e.value)


def test_validate_is_the_one_for_replaced_params():
    p = RainParams()
    object.__setattr__(p, "drop_k", -1.0)      # bypass __post_init__: validate still refuses
    with pytest.raises(RainError, match="drop_k"):
        validate(p)


# --- The preset schema agrees with validation ------------------------------------------------

def _probes(s):
    """Values around the limits and a few wrong types."""
    if s.kind == "enum":
        return list(s.choice_ids) + ["NOPE", 1]
    if s.kind == "bool":
        return [True, False, 1, "true"]
    lo, hi = table.limits(s)
    xs = [lo, hi, beyond(s, "min"), beyond(s, "max"), s.default if s.kind != "vector" else 0.0]
    if s.kind != "int":
        xs += [f32(lo), f32(hi), float("nan"), float("inf")]
    return [value_of(s, x) for x in xs]


@pytest.mark.parametrize("s", table.PARAMS, ids=lambda s: s.name)
def test_preset_schema_and_validation_agree(s):
    """A value passes the preset schema exactly when RainParams takes it (the schema is stricter
    only on types: an integer setting wants an integer, a vector a list)."""
    for v in _probes(s):
        try:
            pr.validate_settings({s.name: v})
            ok_preset = True
        except RainError as e:
            ok_preset = False
            assert f"'{s.name}'" in str(e)
        ok_params = table.check(s, v) is None
        assert ok_preset == ok_params, (s.name, v)


@pytest.mark.parametrize("s", BOUNDED, ids=lambda s: s.name)
@pytest.mark.parametrize("side", ["min", "max"])
def test_a_preset_at_a_limit_loads_merges_and_survives_float32(s, side):
    lo, hi = table.limits(s)
    x = lo if side == "min" else hi
    v = list(value_of(s, x)) if s.kind == "vector" else x
    text = HEAD + f"{s.name} = {pr._toml_value(v)}\n"
    p = pr.parse_preset(text, "edge.toml")
    assert p.settings[s.name] == value_of(s, x)
    base = RainParams(**{k: w for k, w in limit_params(s, side, stored=False).items()
                         if k != s.name})
    if (s.name, side) in IMPOSSIBLE:
        with pytest.raises(RainError, match="smaller"):
            pr.merged_params(base, p)
        return
    m = pr.merged_params(base, p)
    # Blender then stores it as float32; the stored value validates and saves as a preset
    stored = {k: (tuple(f32(w) for w in v) if isinstance(v, tuple) else
                  f32(v) if isinstance(v, float) else v)
              for k, v in dataclasses.asdict(m).items()}
    again = RainParams(**stored)
    text = pr.dump_preset("again", "full", {k: stored[k] for k in pr.KIND_KEYS["full"]})
    assert pr.merged_params(RainParams(), pr.parse_preset(text, "again.toml")) == again


def test_issue_12_preset_lattice_spacing_1e_4():
    p = pr.parse_preset(HEAD + "lattice_spacing = 0.0001\n", "fine.toml")
    m = pr.merged_params(RainParams(), p)
    assert m.lattice_spacing == 1e-4
    RainParams(lattice_spacing=f32(m.lattice_spacing))          # as the property stores it
    pr.validate_settings({"lattice_spacing": f32(1e-4)})         # and as a saved preset holds it

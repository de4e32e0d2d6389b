"""Scene.rain generated from the settings table: the properties, the validation and the preset
schema agree for every setting, float32 round trips at both limits included, and a change of a
setting runs exactly the hooks of what depends on it."""

import dataclasses
import os

import bpy
import numpy as np
import pytest

from rain_addon import api
from rain_addon.blender import compositor, settings, world
from rain_addon.blender import presets as presets_ui
from rain_addon.physics import presets as pr
from rain_addon.physics import settings_table as table
from rain_addon.physics.errors import RainError

from tests.setting_values import other  # a valid non-default value of a setting

from .scenes import box, camera

FLT_MAX = float(np.finfo(np.float32).max)
TYPES = {"float": "FLOAT", "vector": "FLOAT", "int": "INT", "bool": "BOOLEAN", "enum": "ENUM",
         "collection": "POINTER"}
BOUNDED = [s for s in table.TABLE if s.kind in ("float", "int", "vector") and s.min is not None]
#: No partner value satisfies min < max here (see tests/physics/test_settings_table.py).
IMPOSSIBLE = {("drop_min_diameter", "max"), ("drop_max_diameter", "min")}


def f32(x) -> float:
    return float(np.float32(x))


@pytest.fixture
def recorded(scene, monkeypatch):
    """Each dependency's hooks replaced by one recorder: the list of the deps called."""
    calls = []
    for dep in table.DEPENDENCIES:
        monkeypatch.setitem(settings.HOOKS, dep, [lambda sc, dep=dep: calls.append((dep, sc))])
    return calls


# --- The properties are the table's ----------------------------------------------------------

@pytest.mark.parametrize("s", table.TABLE, ids=lambda s: s.name)
def test_property_is_the_tables(addon, s):
    p = settings.RainSettings.bl_rna.properties[s.name]
    assert p.type == TYPES[s.kind]
    assert (p.name, p.description) == (s.label, s.description)
    if s.kind == "enum":
        assert [(i.identifier, i.name, i.description) for i in p.enum_items] == \
            [(c.id, c.label, c.description) for c in s.choices]
        assert p.default == s.default
        return
    if s.kind == "bool":
        assert p.default == s.default
        return
    if s.kind == "collection":
        assert p.fixed_type.identifier == "Collection" and s.default is None
        return
    if s.kind == "vector":
        assert p.array_length == s.size
        assert tuple(p.default_array) == tuple(f32(x) for x in s.default)
    else:
        assert p.array_length == 0
        assert p.default == (f32(s.default) if s.kind == "float" else s.default)
    lo, hi = table.limits(s)
    if s.bl_unit == "LENGTH":
        # metres: the property clamps at the scene's unit scale itself (units.py; at scale 1
        # test_property_at_a_limit_reads_back_and_validates), its own range is unbounded
        lo = hi = None
    if s.kind == "int":
        assert (p.hard_min, p.hard_max) == (lo, hi)
    else:
        assert (p.hard_min, p.hard_max) == (-FLT_MAX if lo is None else f32(lo),
                                            FLT_MAX if hi is None else f32(hi))
    conv = int if s.kind == "int" else f32
    assert p.soft_min == conv(s.soft_min if s.soft_min is not None else p.hard_min)
    assert p.soft_max == conv(s.soft_max if s.soft_max is not None else p.hard_max)
    if s.kind != "int":
        # bpy 5.0 reads the subtype of a property with a unit with the unit's bits in it:
        # XYZ + LENGTH reads 'XYZ_LENGTH', NONE + LENGTH reads '' (and warns)
        sub = p.subtype.removesuffix(f"_{p.unit}") or "NONE"
        assert (p.unit, sub) == (s.bl_unit, s.bl_subtype)
    if s.precision is not None:
        assert p.precision == s.precision
    if s.step is not None:
        assert p.step == s.step


def test_every_setting_and_only_those(addon):
    rna = settings.RainSettings.bl_rna.properties
    shown = {p.identifier for p in rna if p.identifier not in ("rna_type", "name")
             and not p.is_hidden}
    assert shown == set(table.BY_NAME)
    assert {p.identifier for p in rna if p.is_hidden} == {"rna_type", "previous_world",
                                                          "previous_compositor"}
    assert pr.setting_keys() == tuple(s.name for s in table.PARAMS)


def test_params_from_scene_reads_every_field(scene):
    s = scene.rain
    want = {}
    for st in table.PARAMS:
        v = other(st)
        setattr(s, st.name, v)
        want[st.name] = (tuple(f32(x) for x in v) if st.kind == "vector"
                         else f32(v) if st.kind == "float" else v)
    p = settings.params_from_scene(scene)
    assert dataclasses.asdict(p) == want
    assert api.params_from_scene(scene) == p


# --- Float32 round trips at both limits --------------------------------------------------------

@pytest.mark.parametrize("st", BOUNDED, ids=lambda s: s.name)
@pytest.mark.parametrize("side", ["min", "max"])
def test_property_at_a_limit_reads_back_and_validates(scene, recorded, st, side):
    s = scene.rain
    lo, hi = table.limits(st)
    x = lo if side == "min" else hi
    want = x if st.kind == "int" else f32(x)
    if st.name == "drop_min_diameter":
        s.drop_max_diameter = 10.0
    if st.name == "drop_max_diameter":
        s.drop_min_diameter = 0.01
    # Past the limit the property clamps to it: it holds exactly [f32(min), f32(max)].
    past = (x - 1 if side == "min" else x + 1) if st.kind == "int" else \
        float(np.nextafter(np.float32(x), np.float32(-np.inf if side == "min" else np.inf)))
    for v in (x, past):
        if st.kind == "int" and not table.INT32[0] <= v <= table.INT32[1]:
            with pytest.raises(ValueError):        # past int32: Python cannot even set it
                setattr(s, st.name, v)
            continue
        setattr(s, st.name, (v,) * st.size if st.kind == "vector" else v)
        got = getattr(s, st.name)
        assert (tuple(got) == (want,) * st.size) if st.kind == "vector" else got == want
    if not st.param:
        return
    if (st.name, side) in IMPOSSIBLE:
        with pytest.raises(RainError, match="drop_min_diameter must be smaller"):
            settings.params_from_scene(scene)
        return
    p = settings.params_from_scene(scene)
    assert getattr(p, st.name) == ((want,) * st.size if st.kind == "vector" else want)
    # and a preset saved from it (dump validates) reads back to the same
    cur = presets_ui.current_settings(scene)
    text = pr.dump_preset("edge", "full", cur)
    assert pr.merged_params(p, pr.parse_preset(text, "edge.toml")) == p


@pytest.mark.parametrize("st", [s for s in BOUNDED if s.param], ids=lambda s: s.name)
@pytest.mark.parametrize("side", ["min", "max"])
def test_preset_at_a_limit_applies_and_works(scene, recorded, st, side):
    lo, hi = table.limits(st)
    x = lo if side == "min" else hi
    v = (x,) * st.size if st.kind == "vector" else x
    if (st.name, side) in IMPOSSIBLE:
        partner = {"drop_min_diameter": ("drop_max_diameter", 10.0),
                   "drop_max_diameter": ("drop_min_diameter", 0.01)}[st.name]
        setattr(scene.rain, *partner)
        with pytest.raises(RainError, match="smaller"):
            presets_ui.apply_preset(scene, pr.Preset("edge", "full", {st.name: v}))
        return
    settings_ = {st.name: v}
    if st.name == "drop_min_diameter":
        settings_["drop_max_diameter"] = 10.0
    presets_ui.apply_preset(scene, pr.Preset("edge", "full", pr.validate_settings(settings_)))
    p = settings.params_from_scene(scene)           # the stored (float32) value validates
    want = x if st.kind == "int" else f32(x)
    assert getattr(p, st.name) == ((want,) * st.size if st.kind == "vector" else want)
    presets_ui.apply_preset(scene, "rain_jma_heavy")  # and the next preset still applies
    assert scene.rain.rain_rate == 25.0


def test_issue_12_drop_min_at_its_ui_minimum_sets_up(scene, tmp_path):
    """drop_min_diameter = 0.01 (its UI minimum, stored as 0.0099999998) and a preset with
    lattice_spacing = 0.0001 (stored as 9.99e-05) no longer make every set-up refuse."""
    box(scene, "Ground", (-5, -5, -0.1), (5, 5, 0))
    camera(scene, location=(0, -4, 1.6))
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    s = scene.rain
    s.drop_min_diameter = 0.01
    assert s.drop_min_diameter < 0.01
    path = tmp_path / "fine.toml"
    path.write_text('[preset]\nname = "fine"\nkind = "full"\n[settings]\n'
                    'lattice_spacing = 0.0001\n')
    presets_ui.apply_preset(scene, str(path))
    assert s.lattice_spacing < 1e-4
    s.method, s.drop_budget = "CONVENTIONAL", 200    # no map needed; few drops
    api.setup_rain(scene, bake=False)
    assert {"sky world", "haze", "streaks"} <= set(api.rain_parts(scene))
    api.remove_rain(scene)


# --- Hooks: only those of the setting's dependencies ------------------------------------------

@pytest.mark.parametrize("st", table.TABLE, ids=lambda s: s.name)
def test_a_change_runs_exactly_the_hooks_of_its_dependencies(scene, recorded, st):
    setattr(scene.rain, st.name, other(st))
    assert sorted(d for d, _ in recorded) == sorted(st.depends)
    assert all(sc == scene for _, sc in recorded)


def test_a_hook_in_several_dependencies_runs_once(scene, monkeypatch):
    calls = []
    hook = calls.append
    for dep in table.DEPENDENCIES:
        monkeypatch.setitem(settings.HOOKS, dep, [])
        settings.add_hook(dep, hook)
    scene.rain.rain_rate = 7.0              # all four depend on it
    assert calls == [scene]
    scene.rain.max_bake_minutes = 5.0       # nothing does
    assert calls == [scene]
    settings.remove_hook("map", hook)
    assert settings.hooks_for({"map"}) == []
    assert settings.hooks_for({"map", "world"}) == [hook]


def test_batched_updates_run_each_needed_hook_once_after(scene, recorded):
    with settings.batched_updates():
        scene.rain.ground_albedo = 0.3       # world
        scene.rain.drop_k = 0.2              # streaks
        scene.rain.wind = (1.0, 0.0)         # streaks
        assert recorded == []
    assert sorted(d for d, _ in recorded) == ["streaks", "world"]
    recorded.clear()
    with settings.batched_updates():
        scene.rain.max_bake_minutes = 3.0
    assert recorded == []
    with pytest.raises(ValueError):
        with settings.batched_updates():
            scene.rain.rain_rate = 2.0
            raise ValueError("stop")
    assert recorded == []


def test_preset_runs_the_hooks_of_its_keys_once(scene, recorded, tmp_path):
    path = tmp_path / "drops.toml"
    path.write_text('[preset]\nname = "drops"\nkind = "full"\n[settings]\n'
                    'drop_k = 0.2\ndrop_budget = 500\nground_albedo = 0.3\n')
    presets_ui.apply_preset(scene, str(path))
    assert sorted(d for d, _ in recorded) == ["streaks", "world"]


def test_the_addons_hooks_are_registered_under_their_dependency(addon):
    def names(dep):
        return {(h.__module__.rsplit(".", 1)[-1], h.__qualname__) for h in settings.HOOKS[dep]}
    assert ("compositor", "_hook") in names("haze")
    assert ("world", "_hook") in names("world")
    assert ("streaks", "_hook") in names("streaks")
    every = [h for dep in table.DEPENDENCIES for h in settings.HOOKS[dep]]
    assert len(every) == len(set(every)) == 3


# --- What a hook does not depend on does not change what it writes ----------------------------

def _independent(dep):
    return [s for s in table.TABLE if dep not in s.depends]


def _street(scene):
    box(scene, "Ground", (-20, -20, -0.1), (20, 20, 0))
    box(scene, "Wall", (-3, 3, 0), (3, 4, 5))
    camera(scene, location=(0, -6, 1.6))
    # 320x240: streaks narrower than a pixel are not drawn, so a smaller frame has ~none
    scene.render.resolution_x, scene.render.resolution_y = 320, 240
    scene.rain.rain_rate, scene.rain.drop_budget, scene.rain.direction_count = 50.0, 300, 64


def _same(a, b, what):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), what
        for k in a:
            _same(a[k], b[k], f"{what}.{k}")
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=what)
    else:
        assert a == b, what


def _check_independent(scene, dep, value_of):
    """Setting each setting ``dep`` does not depend on to another value leaves value_of(scene)
    exactly as it was (so not running dep's hook then loses nothing)."""
    ref = value_of(scene)
    for st in _independent(dep):
        old = getattr(scene.rain, st.name)
        old = tuple(old) if st.kind == "vector" else old
        setattr(scene.rain, st.name, other(st))
        _same(value_of(scene), ref, f"{dep} / {st.name}")
        setattr(scene.rain, st.name, old)


def test_world_values_need_only_the_world_dependencies(scene, recorded):
    _check_independent(scene, "world",
                       lambda sc: world.sky_values(settings.params_from_scene(sc)))


def test_haze_values_need_only_the_haze_dependencies(scene, recorded):
    _street(scene)      # no map: E_hv is cast directly (direction_count and seed matter)
    _check_independent(scene, "haze", lambda sc: compositor.haze_values(sc, track=False))


def test_streaks_need_only_the_streak_dependencies(scene, recorded):
    _street(scene)

    def drops(sc):
        d = api.streaks_for_frame(sc, 1)
        assert len(d["ids"]) > 10
        return {k: v for k, v in d.items() if isinstance(v, (np.ndarray, float, int, str))}
    _check_independent(scene, "streaks", drops)


def test_user_preset_file_round_trip_at_limits(scene, recorded):
    """A full user preset saved with every bounded setting at a limit applies back."""
    s = scene.rain
    for st in BOUNDED:
        if st.param and st.name not in ("drop_min_diameter", "drop_max_diameter"):
            lo, hi = table.limits(st)
            setattr(s, st.name, (lo,) * st.size if st.kind == "vector" else lo)
    s.drop_min_diameter, s.drop_max_diameter = 0.01, 10.0
    path = presets_ui.save_preset(scene, "Limits", "full", overwrite=True)
    try:
        before = settings.params_from_scene(scene)
        for st in table.PARAMS:
            setattr(s, st.name, st.default)
        presets_ui.apply_preset(scene, path)
        assert settings.params_from_scene(scene) == before
    finally:
        os.remove(path)


# --- The panel draws the table's sections --------------------------------------------------------

#: The rows each panel drew when they were written by hand (before the table), default settings
#: and the other modes: the table's sections, orders and conditions reproduce them.
OLD_PANEL = {
    "Ambient Rain": ["rain_rate", "sky_illuminance", "method"],
    "Sky": ["sky_illuminance", "sky_reference", "ground_albedo", "cloud_base_model",
            "cloud_base_height", "ground_mode", "ground_level"],     # ground_mode: issue 13
    "Rain": ["rain_rate", "aerosol_extinction", "extinction_model", "extinction_a",
             "extinction_b", "wind"],
    "Haze": ["use_haze", "aerosol_extinction", "method"],
    "Streaks": ["use_streaks", "method", "streak_light", "drop_reflectance", "drop_k",
                "drop_min_diameter", "drop_max_diameter", "drop_budget"],
    "Ambient Map": ["map_bounds_mode", "map_padding", "map_mode", "map_exact", "lattice_spacing",
                    "direction_count", "seed", "max_lattice_points", "max_bake_minutes"],
    # issue 15 (not drawn by hand before the table)
    "Scene Lights": ["use_lights", "lights_from", "light_threshold", "light_exact"],
}
OLD_PANEL_OTHER_MODES = dict(
    OLD_PANEL,
    Rain=["rain_rate", "aerosol_extinction", "extinction_model", "extinction_linear", "wind"],
    **{"Ambient Map": ["map_bounds_mode", "map_bounds_min", "map_bounds_max", "map_mode",
                       "lattice_spacing", "direction_count", "seed", "max_lattice_points",
                       "max_bake_minutes"]})


def test_panel_rows_follow_the_table(scene, recorded):
    from .test_ui import draw_all
    drawn = {k: v.get("props", []) for k, v in draw_all(bpy.context).items()}
    assert drawn == OLD_PANEL
    s = scene.rain
    s.extinction_model, s.map_bounds_mode, s.map_mode = "LINEAR", "CUSTOM", "UNIFORM"
    drawn = {k: v.get("props", []) for k, v in draw_all(bpy.context).items()}
    assert drawn == OLD_PANEL_OTHER_MODES

"""Hostile input: the public API's arguments, corrupted or foreign stored maps, and the batch
command line's options. Each is refused with one line saying what is wrong (RainError, map state
'corrupt', exit status 2 or 1), before any work starts, and the user's data is left as it was."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from rain_addon import api
from rain_addon.blender import keys
from rain_addon.physics.errors import RainError

from . import scenes

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BOUNDS = ((-3.0, -3.0, 0.2), (3.0, 3.0, 3.0))
NAN = float("nan")


def _small_scene(sc, mode="UNIFORM"):
    scenes.camera(sc)
    scenes.box(sc, "Block", (-1, -1, 0), (1, 1, 2))
    sc.rain.map_mode = mode
    sc.rain.lattice_spacing = 1.0
    sc.rain.direction_count = 16
    return sc


def _forbid_work(monkeypatch):
    """Fail the test if any geometry is read or any occluder built: the work of a bake or a
    cast, which a refused argument must never reach."""
    from rain_addon.blender import bake, bake_adaptive, geometry, sky_light

    def boom(*_a, **_k):
        raise AssertionError("work started before the arguments were checked")
    for mod in (bake, bake_adaptive, sky_light, geometry):
        monkeypatch.setattr(mod, "scene_triangles", boom)
    monkeypatch.setattr(geometry.Occluder, "__init__", boom)


@pytest.fixture
def no_work(monkeypatch):
    _forbid_work(monkeypatch)


# --- 3. Public arguments --------------------------------------------------------------------

BAD_BAKE_ARGS = [
    (dict(spacing="abc"), "spacing must be a number"),
    (dict(spacing=NAN), "spacing must be a finite length"),
    (dict(spacing=-1.0), "spacing must be a finite length"),
    (dict(spacing=0.0), "spacing must be a finite length"),
    (dict(spacing=1e5), "spacing must be a finite length in [0.0001, 10000] m"),
    (dict(spacing=True), "spacing must be a number"),
    (dict(directions=NAN), "directions must be a whole number"),
    (dict(directions=2.7), "directions must be a whole number"),
    (dict(directions="64"), "directions must be a number"),
    (dict(directions=True), "directions must be a number"),
    (dict(directions=0), "directions = 0 is out of range [1, 65536]"),
    (dict(directions=65537), "directions = 65,537 is out of range"),
    (dict(directions=100_000), "directions = 100,000 is out of range"),
    (dict(directions=10**7), "directions = 10,000,000 is out of range"),
    (dict(directions=1e300), "directions = "),
    (dict(bounds=(1, 2)), "bounds must be two 3-vectors"),
    (dict(bounds=((0, 0), (1, 1))), "bounds must be two 3-vectors"),
    (dict(bounds=((0, 0, 0), (1, 1, 1), (2, 2, 2))), "bounds must be two 3-vectors"),
    (dict(bounds="abc"), "bounds must be two 3-vectors"),
    (dict(bounds=((0, 0, 0), (1, 1, "x"))), "bounds must be two 3-vectors"),
    (dict(bounds=((0, 0, NAN), (1, 1, 1))), "bounds must be finite"),
    (dict(bounds=((0, 0, 0), (1, float("inf"), 1))), "bounds must be finite"),
    (dict(bounds=((1, 1, 1), (0, 0, 0))), "bounds are empty"),
    (dict(bounds=((0, 0, 0), (1, 0, 1))), "bounds are empty"),
    (dict(progress=5), "progress must be a function"),
]


@pytest.mark.parametrize("kw, words", BAD_BAKE_ARGS, ids=[str(k) for k, _ in BAD_BAKE_ARGS])
def test_bad_bake_arguments_are_refused_before_any_work(scene, monkeypatch, kw, words):
    sc = _small_scene(scene)
    api.bake_ambient_map(sc, bounds=BOUNDS)
    before = sc[keys.MAP].to_dict()
    _forbid_work(monkeypatch)
    args = dict(bounds=BOUNDS, **kw) if "bounds" not in kw else kw
    with pytest.raises(RainError) as e:
        api.bake_ambient_map(sc, **args)
    assert words in str(e.value) and "\n" not in str(e.value), str(e.value)
    if "progress" not in kw:   # the generator form refuses when called, not when first run
        with pytest.raises(RainError, match=words.split(" ")[0]):
            api.bake_iter(sc, **args)
    assert sc[keys.MAP].to_dict() == before    # the previous map is kept, untouched


@pytest.mark.parametrize("mode", ["UNIFORM", "ADAPTIVE"])
@pytest.mark.parametrize("half, spacing", [(3e5, 1e-4), (1e30, 0.5)])
def test_a_huge_box_is_refused_by_its_true_point_count(scene, monkeypatch, mode, half, spacing):
    """(2 half / spacing + 1)^3 points, counted exactly: 6e9 per axis must not wrap around in
    int64 into a small count (and an array of 44.7 GiB), nor 4e30 per axis into 2."""
    sc = _small_scene(scene, mode)
    _forbid_work(monkeypatch)
    with pytest.raises(RainError, match=r"more than Max Map Points \(2,000,000\)"):
        api.bake_ambient_map(sc, bounds=((-half,) * 3, (half,) * 3), spacing=spacing)
    assert keys.MAP not in sc


def test_scene_argument_must_be_a_scene(scene):
    import bpy
    sc = _small_scene(scene)
    for bad in ("Scene", 5, bpy.data.objects["Block"]):
        for call in (lambda: api.map_status(bad), lambda: api.bake_ambient_map(bad),
                     lambda: api.sky_illuminance([[0, 0, 5]], bad)):
            with pytest.raises(RainError, match="scene must be a bpy.types.Scene"):
                call()
    assert keys.MAP not in sc


@pytest.mark.parametrize("points, words", [
    (np.zeros((3, 2)), "shape (N, 3), got (3, 2)"),     # not read as two points
    (np.zeros((2, 3, 1)), "shape (N, 3)"),
    ([[0.0, 0.0, NAN]], "finite"),
    ([[0.0, 0.0, float("inf")]], "finite"),
    ("abc", "numbers of shape (N, 3)"),
    ([[0, 0, 1], [1, 2]], "numbers of shape (N, 3)"),
])
def test_bad_points_are_refused_before_any_cast(scene, no_work, points, words):
    sc = _small_scene(scene)
    with pytest.raises(RainError) as e:
        api.sky_illuminance(points, sc)
    assert words in str(e.value) and len(str(e.value)) < 120, str(e.value)


@pytest.mark.parametrize("directions, words", [
    (2.7, "whole number"), (NAN, "whole number"), (0, "out of range"), ("8", "a number"),
    (10**7, "out of range"),
])
def test_bad_directions_for_direct_casts_are_refused(scene, no_work, directions, words):
    sc = _small_scene(scene)
    with pytest.raises(RainError, match=f"directions .*{words}"):
        api.sky_illuminance([[0.0, -5.0, 1.0]], sc, directions=directions)
    with pytest.raises(RainError, match="occluder_ must be an Occluder"):
        api.sky_illuminance([[0.0, -5.0, 1.0]], sc, occluder_="bvh")


def test_other_arguments(scene):
    sc = _small_scene(scene)
    with pytest.raises(RainError, match="check_geometry must be True or False"):
        api.map_status(sc, check_geometry="yes")
    for frame in (1.5, NAN, 10**12, "1"):
        with pytest.raises(RainError, match="frame"):
            api.streaks_for_frame(sc, frame)


def test_numpy_scalars_and_whole_floats_are_taken(scene):
    """Arguments of numpy types (what a caller's arithmetic gives) are numbers like any other;
    the map stores the values given."""
    sc = _small_scene(scene)
    amap = api.bake_ambient_map(sc, bounds=np.array(BOUNDS), spacing=np.float32(1.5),
                                directions=np.int64(8))
    assert amap.info["directions"] == 8 and tuple(amap.spacing) == (1.5, 1.5, 1.5)
    E = api.sky_illuminance(np.array([0.0, -5.0, 1.0]), sc, directions=8.0)
    assert E.shape == (1,) and E[0] > 0


# --- 5. Corrupted or foreign stored maps ------------------------------------------------------

@pytest.fixture(scope="module")
def baked(addon, tmp_path_factory):
    """A small scene with a uniform and one with an adaptive map (Exact Near Walls, so its
    hard leaves cast with info.directions when read), each saved to a .blend."""
    import bpy
    out = {}
    tmp = tmp_path_factory.mktemp("maps")
    for mode in ("UNIFORM", "ADAPTIVE"):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        sc = _small_scene(bpy.context.scene, mode)
        api.bake_ambient_map(sc, bounds=BOUNDS)
        assert api.map_status(sc)["state"] == "fresh"
        out[mode] = tmp / f"{mode.lower()}.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(out[mode]), copy=True)
    return out


def _del(key):
    def f(g):
        del g[key]
    return f


def _put(g, key, value):
    """g[key] = value, as a new property: bpy 5.0.1 writes a numpy array assigned to an
    existing array property into the old buffer, keeping its length (a longer one overruns
    it and crashes the process)."""
    if key in g:
        del g[key]
    g[key] = value


def _set(key, value):
    def f(g):
        _put(g, key, value)
    return f


def _info(key, value):
    def f(g):
        _put(g["info"], key, value)
    return f


def _first(key, value):
    def f(g):
        a = g[key]
        a[0] = value
    return f


def _swap_keys(g):
    lo = g["vkeys_lo"]
    hi = g["vkeys_hi"]
    a, b = (lo[1], hi[1]), (lo[2], hi[2])
    lo[1], hi[1] = b
    lo[2], hi[2] = a


def _drop_leaf(g):
    """One leaf fewer, every array still of a consistent length: a hole in the tiling."""
    for k, n in (("leaf_level", 1), ("leaf_hard", 1), ("leaf_ijk", 3)):
        _put(g, k, np.asarray(g[k])[:-n].copy())


def _shift_leaf(g):
    a = g["leaf_ijk"]
    a[0] += 1   # off its level's alignment


CORRUPTIONS = {
    "UNIFORM": [
        ("shape changed", _set("shape", np.array([3, 3, 3], np.int32)),
         ["'E' (illuminance values)", "expected"]),
        ("shape huge", _set("shape", np.array([10**5] * 3, np.int32)), ["more points"]),
        ("shape beyond any", _set("shape", np.array([2**31 - 1] * 3, np.int32)),
         ["'shape'", "outside [2, 100,000,000]"]),
        ("shape of floats", _set("shape", np.array([7.0, 7.0, 4.0])), ["'shape'", "integers"]),
        ("E a string", _set("E", "abc"), ["'E'", "not an array"]),
        ("E deleted", _del("E"), ["'E'", "missing"]),
        ("valid deleted", _del("valid"), ["'valid'", "missing"]),
        ("kind flipped", _set("kind", "adaptive"), ["missing"]),
        ("kind foreign", _set("kind", "octree2"), ["unknown kind 'octree2'"]),
        ("kind deleted", _del("kind"), ["unknown kind None"]),
        ("E NaN", _first("E", NAN), ["'E'", "NaN"]),
        ("valid not a flag", _first("valid", 7), ["'valid'", "0 and 1"]),
        ("links short", _set("links", np.ones(5, np.int32)), ["'links'", "expected"]),
        ("origin NaN", _first("origin", NAN), ["'origin'", "NaN"]),
        ("spacing zero", _first("spacing", 0.0), ["'spacing'", "positive"]),
        ("info.directions 1e9", _info("directions", 10**9),
         ["'info.directions' = 1,000,000,000 is outside [1, 65,536]"]),
        ("info.directions float", _info("directions", 1e9), ["'info.directions'", "float"]),
        ("info.bake_seconds text", _info("bake_seconds", "abc"), ["'info.bake_seconds'"]),
        ("info.baked_at number", _info("baked_at", 3), ["'info.baked_at'", "not text"]),
        ("info.points NaN", _info("points", NAN), ["'info.points'"]),
        ("info.error_rms NaN", _info("error_rms", NAN), ["'info.error_rms'"]),
        ("info a string", _set("info", "x"), ["'info' is a str"]),
        ("info huge array", _info("bounds_min", np.zeros(10**6)), ["'info.bounds_min'",
                                                                  "too large"]),
    ],
    "ADAPTIVE": [
        ("kind flipped", _set("kind", "uniform"), ["'shape'", "missing"]),
        ("vE NaN", _first("vE", NAN), ["'vE'", "NaN"]),
        ("vE a string", _set("vE", "x"), ["not an array"]),
        ("vkeys_lo deleted", _del("vkeys_lo"), ["'vkeys_lo'", "missing"]),
        ("vkeys unsorted", _swap_keys, ["vertex keys are not sorted"]),
        ("leaf level too deep", _first("leaf_level", 9), ["'leaf_level'", "outside"]),
        ("leaf misaligned", _shift_leaf, ["not aligned"]),
        ("leaf dropped", _drop_leaf, ["do not tile"]),
        ("max_level huge", _set("max_level", 99), ["'max_level'", "outside"]),
        ("dims zero", _first("dims", 0), ["'dims'", "outside"]),
        ("info.directions 1e9", _info("directions", 10**9), ["'info.directions'"]),
        ("info.map_params not JSON", _info("map_params", "{oops"), ["'info.map_params'"]),
        ("info.map_params foreign key", _info("map_params", '{"bogus": 1}'),
         ["'info.map_params'", "unknown setting 'bogus'"]),
        ("info.map_params bad value", _info("map_params", '{"direction_count": 1e9}'),
         ["'info.map_params'", "direction_count"]),
        ("info.exact text", _info("exact", "yes"), ["'info.exact'"]),
        ("info.kind differs", _info("kind", "uniform"), ["'info.kind'"]),
    ],
}
CASES = [(m, *c) for m, cs in CORRUPTIONS.items() for c in cs]


def _corrupt(baked, tmp_path, mode, edit):
    """Open the saved file, corrupt its stored map, save it and open it again (what a user
    meets: a damaged or foreign .blend)."""
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(baked[mode]))
    edit(bpy.context.scene[keys.MAP])
    path = tmp_path / "corrupt.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.context.scene


@pytest.mark.parametrize("mode, name, edit, words", CASES,
                         ids=[f"{m}-{n}" for m, n, _, _ in CASES])
def test_a_corrupt_map_is_reported_and_never_used(baked, tmp_path, mode, name, edit, words):
    from rain_addon.blender import map_preview, map_store
    from rain_addon.ui import panels
    sc = _corrupt(baked, tmp_path, mode, edit)
    st = api.map_status(sc)
    assert st["state"] == "corrupt" and set(st) == {"state", "reasons"}, st
    (reason,) = st["reasons"]
    for w in words:
        assert w in reason, (w, reason)
    assert "\n" not in reason and len(reason) < 200
    # the panel: the same reason, and none of the map's info lines
    lines = panels.status_lines(map_store.cached_status(sc))
    assert lines[0] == ("ERROR", f"Map corrupt: {reason}") and len(lines) == 2
    # reading it (sample), the haze, the preview and the streaks refuse it with the reason
    for call in (lambda: api.ambient_map(sc), lambda: api.build_haze(sc),
                 lambda: map_preview.build_preview(sc), lambda: api.streaks_for_frame(sc, 1)):
        with pytest.raises(RainError) as e:
            call()
        assert f"the stored ambient-light map is corrupt ({reason})" in str(e.value)
    assert sc.compositing_node_group is None and map_preview.preview_object(sc) is None
    assert keys.MAP in sc            # nothing deleted: reporting changes nothing
    api.remove_rain(sc)              # and it can be removed
    assert keys.MAP not in sc and api.map_status(sc)["state"] == "missing"


def _shadow_scene(sc):
    """A street with a roof over part of it and streaks set up: its rain-shadow map stored."""
    from .test_streaks import street
    street(sc, rate=100.0)
    sc.rain.drop_min_diameter = 1.0
    scenes.box(sc, "roof", (-3, -7, 2.8), (3, -3, 3.0))
    api.build_streaks(sc)


SHADOW_CORRUPTIONS = [
    ("count huge", _set("count", 99), ["'count'", "outside"]),
    ("count a string", _set("count", "two"), ["'count'", "not an integer"]),
    ("bin_class out of range", _first("bin_class", 7), ["'bin_class'", "outside"]),
    ("map deleted", _del("map_0"), ["'map_0'", "missing"]),
    ("heights NaN", lambda g: _first("heights", NAN)(g["map_0"]), ["'heights'", "NaN"]),
    ("heights short", lambda g: _set("heights", np.zeros(3, np.float32))(g["map_0"]),
     ["'heights'", "expected"]),
    ("shape huge", lambda g: _set("shape", np.array([2**20, 2**20], np.int32))(g["map_0"]),
     ["columns, more than"]),
    ("direction upward", lambda g: _set("direction", np.array([0.0, 0.0, 1.0]))(g["map_0"]),
     ["downward unit vector"]),
    ("spacing zero", lambda g: _set("spacing", 0.0)(g["map_0"]), ["spacing", "positive"]),
    ("not a group", None, ["is a str"]),
]


@pytest.mark.parametrize("name, edit, words", SHADOW_CORRUPTIONS,
                         ids=[c[0] for c in SHADOW_CORRUPTIONS])
def test_a_corrupt_rain_shadow_map_is_never_used_and_is_baked_again(scene, caplog, name, edit,
                                                                    words):
    """The rain-shadow map is a cache of the geometry: a corrupt one is not read (a warning
    names why, bounded work) and the next frame bakes it again, giving the drops of the
    intact map exactly."""
    from rain_addon.blender import rain_shadow_bake, streaks
    from rain_addon.physics.map_check import CorruptMap, check_shadow
    _shadow_scene(scene)
    check_shadow(scene[keys.RAINSHADOW])                 # what a bake stores passes
    before = api.streaks_for_frame(scene, 3)
    P = before["positions"]
    under = (np.abs(P[:, 0]) < 3) & (P[:, 1] > -7) & (P[:, 1] < -3) & (P[:, 2] < 2.8)
    assert len(P) > 300 and under.sum() == 0            # the map is in use
    if edit is None:
        _put(scene, keys.RAINSHADOW, "not a map")
    else:
        edit(scene[keys.RAINSHADOW])
    with pytest.raises(CorruptMap) as e:
        check_shadow(scene[keys.RAINSHADOW])
    for w in words:
        assert w in e.value.reason, (w, e.value.reason)
    rain_shadow_bake.clear_cache()
    assert streaks.load_shadow(scene) is None
    assert f"rain-shadow map is corrupt ({e.value.reason})" in caplog.text
    after = api.streaks_for_frame(scene, 3)              # baked again on the way
    check_shadow(scene[keys.RAINSHADOW])
    np.testing.assert_array_equal(after["positions"], before["positions"])
    np.testing.assert_array_equal(after["E_R"], before["E_R"])


def test_a_map_edited_in_place_is_read_again(baked, tmp_path):
    """The cache of the read map follows the stored bake: a corrupt file opened after a good one
    with the same bake record (same scene address, name and info) is not taken for it."""
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(baked["UNIFORM"]))
    assert api.map_status(bpy.context.scene)["state"] == "fresh"
    sc = _corrupt(baked, tmp_path, "UNIFORM", _first("E", NAN))
    assert api.map_status(sc)["state"] == "corrupt"


def test_a_whole_map_that_is_not_a_group(scene):
    sc = _small_scene(scene)
    for value in ("garbage", 17, [1.0, 2.0]):
        sc[keys.MAP] = value
        st = api.map_status(sc)
        assert st["state"] == "corrupt" and "not a group of fields" in st["reasons"][0], st
    api.remove_rain(sc)
    assert keys.MAP not in sc


# --- 8. The batch command line ------------------------------------------------------------------

def run_cli(args, tmp_path, timeout=300):
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    return subprocess.run([sys.executable, "-m", "rain_addon", *map(str, args)], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=timeout)


def _user_presets(tmp_path):
    """The user preset folder run_cli's processes use (Blender's user config under
    BLENDER_USER_RESOURCES; blender/presets.py user_dir)."""
    d = tmp_path / "user" / "config" / "ambient_rain" / "presets"
    d.mkdir(parents=True, exist_ok=True)
    return d


BAD_OPTIONS = [
    (["--samples", "0"], ["--samples", "out of range 1..16777216"]),
    (["--samples", "16777217"], ["--samples", "out of range"]),
    (["--samples", "many"], ["--samples", "not a whole number"]),
    (["--rain-rate", "nan"], ["--rain-rate", "rain_rate must be a finite number, got nan"]),
    (["--rain-rate", "-5"], ["--rain-rate", "rain_rate = -5.0 mm/h is out of range"]),
    (["--rain-rate", "1e400"], ["--rain-rate", "finite"]),
    (["--sky-illuminance", "inf"], ["--sky-illuminance", "finite number, got inf"]),
    (["--sky-illuminance", "3e5"], ["--sky-illuminance", "out of range"]),
    (["--preset", "rain_jma_heavvy"], ["--preset rain_jma_heavvy", "no preset named"]),
    (["--preset", "broken"], ["--preset broken", "broken.toml", "'rain_rate'"]),
    (["--preset", "deep"], ["--preset deep", "nested too deeply"]),
    (["--frames", "99999999999"], ["--frames", "outside Blender's frames -1048574..1048574"]),
    (["--frames", "1048570-1048575"], ["--frames", "outside Blender's frames"]),
    (["--frames", "-1048575"], ["--frames", "outside"]),
    (["--output", "/proc/rain_out/f_#.png"], ["--output: cannot write to /proc/rain_out"]),
    (["--output", "{file}/f_#.png"], ["--output: cannot write to", "Not a directory"]),
    (["--save", "/proc/rain.blend"], ["--save: cannot write to /proc"]),
]


def test_bad_option_values_exit_2_before_anything_is_baked(tmp_path):
    users = _user_presets(tmp_path)
    (users / "broken.toml").write_text('[preset]\nname = "b"\nkind = "rain"\n[settings]\n'
                                       'rain_rate = 900.0\n')
    (users / "deep.toml").write_text('[preset]\nname = "d"\nkind = "rain"\n[settings]\n'
                                     'rain_rate = ' + "[" * 5000 + "]" * 5000 + "\n")
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for opts, words in BAD_OPTIONS:
        opts = [o.replace("{file}", str(a_file)) for o in opts]
        out = [] if "--output" in opts else ["--output", tmp_path / "out" / "f_#.png"]
        r = run_cli(["--builtin", "boxes", "--frames", "1", *opts, *out], tmp_path)
        assert r.returncode == 2, (opts, r.returncode, r.stderr[-2000:])
        err = r.stderr.strip().splitlines()[-1]
        assert err.startswith("ambient-rain: error: ")
        for w in words:
            assert w in err, (opts, w, err)
        assert "Traceback" not in r.stderr and "baking" not in r.stdout, r.stderr[-2000:]
    assert not (tmp_path / "out").exists() and not os.path.exists("/proc/rain_out")


def test_frame_limits_are_blenders(addon):
    import bpy

    from rain_addon.blender import args
    fn = bpy.types.Scene.bl_rna.functions["frame_set"].parameters["frame"]
    assert (args.FRAME_MIN, args.FRAME_MAX) == (fn.hard_min, fn.hard_max)
    from rain_addon.batch_options import SAMPLES_MAX
    assert SAMPLES_MAX == bpy.context.scene.cycles.bl_rna.properties["samples"].hard_max


def _blend_with(tmp_path, name, body):
    """A .blend of the built-in box scene after running ``body`` on its scene ``sc``."""
    path = tmp_path / name
    script = textwrap.dedent("""
        import bpy, numpy as np, rain_addon
        rain_addon.register()
        from rain_addon import api, batch
        from rain_addon.blender import keys
        bpy.ops.wm.read_factory_settings(use_empty=True)
        sc = bpy.context.scene
        batch.build_builtin(sc, "boxes")
    """) + textwrap.dedent(body) + f"\nbpy.ops.wm.save_as_mainfile(filepath={str(path)!r})\n"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    r = subprocess.run([sys.executable, "-c", script], env=env, cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return path


def test_a_nan_setting_in_the_file_is_reported_as_the_files(tmp_path):
    blend = _blend_with(tmp_path, "nan.blend", "sc.rain.rain_rate = float('nan')\n")
    for extra in ([], ["--rain-rate", "5"], ["--preset", "rain_jma_heavy"]):
        r = run_cli([blend, *extra, "--no-setup", "--no-bake", "--no-render"], tmp_path)
        assert r.returncode == 1, r.stderr[-2000:]
        err = r.stderr.strip().splitlines()[-1]
        assert ("nan.blend: the rain settings stored in the file are invalid: rain_rate must "
                "be a finite number, got nan") in err, err
        assert "command line" not in err and "Traceback" not in r.stderr


def test_a_corrupt_stored_map_in_the_batch(tmp_path):
    """--no-bake refuses the corrupt map with its reason (before rendering anything); by
    default it is baked again, set-up included, and the saved file holds a fresh map."""
    blend = _blend_with(tmp_path, "corrupt.blend", """
        sc.rain.map_mode = "UNIFORM"
        sc.rain.lattice_spacing = 2.0
        sc.rain.direction_count = 16
        api.bake_ambient_map(sc, bounds=((-4, -4, 0.2), (4, 4, 3)))
        sc[keys.MAP]["E"][0] = float("nan")
    """)
    out = tmp_path / "x_#.png"
    r = run_cli([blend, "--no-bake", "--no-setup", "--frames", "1", "--output", out], tmp_path)
    assert r.returncode == 1, r.stderr[-2000:]
    assert ("--no-bake: the stored ambient map is corrupt ('E' (illuminance values) holds NaN "
            "or infinite values): bake it again with --bake") in r.stderr
    assert not list(tmp_path.glob("x_*.png"))
    saved = tmp_path / "fixed.blend"
    r = run_cli([blend, "--save", saved, "--no-render"], tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "baking the ambient map ('E' (illuminance values) holds NaN" in r.stdout
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(saved))
    assert api.map_status(bpy.context.scene)["state"] == "fresh"
    assert "haze" in api.rain_parts(bpy.context.scene)


def test_help_lists_the_presets_and_stacked_presets_warn(tmp_path):
    r = run_cli(["--help"], tmp_path)
    assert r.returncode == 0
    shipped = sorted(f[:-5] for f in os.listdir(os.path.join(ROOT, "presets"))
                     if f.endswith(".toml"))
    assert len(shipped) >= 10
    for pid in shipped:
        assert pid in r.stdout, pid
    users = _user_presets(tmp_path)
    os.mkfifo(users / "pipe.toml")   # skipped with a warning naming it, never waited on
    r = run_cli(["--builtin", "boxes", "--preset", "rain_jma_heavy", "--preset",
                 "sky_overcast_dark", "--preset", "rain_jma_weak", "--method", "CONVENTIONAL",
                 "--no-setup", "--no-bake", "--no-render"], tmp_path, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert ("warning: --preset rain_jma_weak sets rain_rate again (set by rain_jma_heavy): "
            "the later one wins") in r.stdout
    assert "warning: preset file skipped: pipe.toml: cannot read preset: not a regular file" \
        in r.stdout
    assert r.stdout.count("warning: --preset") == 1   # the sky preset stacks without one


def test_builtin_scene_with_the_installed_extension(tmp_path):
    """--builtin inside Blender with the extension installed: setting up the built-in scene
    must not disable the extension that is running."""
    import bpy
    ext_cli = os.path.join(bpy.utils.system_resource("SCRIPTS"), "addons_core", "bl_pkg", "cli",
                           "blender_ext.py")
    dist = tmp_path / "dist"
    dist.mkdir()
    r = subprocess.run([sys.executable, ext_cli, "build", "--source-dir", ROOT, "--output-dir",
                        str(dist)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    saved = tmp_path / "built.blend"
    script = textwrap.dedent(f"""
        import sys, bpy
        r = bpy.ops.extensions.package_install_files(
            filepath={str(next(dist.glob("*.zip")))!r}, repo="user_default",
            enable_on_install=True)
        assert r == {{"FINISHED"}}, r
        import bl_ext.user_default.ambient_rain.rain_addon.batch as b
        code = b.main(["--builtin", "boxes", "--method", "CONVENTIONAL", "--rain-rate", "12",
                       "--no-setup", "--no-bake", "--no-render", "--save", {str(saved)!r}],
                      exit=False)
        print("CODE", code, "ENABLED",
              "bl_ext.user_default.ambient_rain" in bpy.context.preferences.addons)
    """)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env,
                       cwd=str(tmp_path), timeout=300)
    assert "CODE 0 ENABLED True" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]
    assert "Traceback" not in r.stderr and saved.is_file()

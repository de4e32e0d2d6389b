"""The batch / render-farm command line: options, failures, and frames split over processes."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from rain_addon import batch

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def run_cli(args, tmp_path, timeout=300):
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    return subprocess.run([sys.executable, "-m", "rain_addon", *map(str, args)], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=timeout)


def read_exr(path):
    from .scenes import load_exr  # bpy is imported there; the option tests do without it
    return load_exr(path)


# --- Option parsing (no Blender needed) ----------------------------------------------------

@pytest.mark.parametrize("text, frames", [
    ("7", [7]), ("1-4", [1, 2, 3, 4]), ("1..3", [1, 2, 3]), ("-2-1", [-2, -1, 0, 1]),
    ("1-3,7,5..6", [1, 2, 3, 5, 6, 7]), ("3-3", [3]),
])
def test_parse_frames(text, frames):
    assert batch.parse_frames(text) == frames


@pytest.mark.parametrize("text", ["", "a-b", "5-2", "1-", "1,,2", "1-3-5"])
def test_parse_frames_refuses(text):
    with pytest.raises(batch.BatchError, match="--frames"):
        batch.parse_frames(text)


def test_parse_resolution():
    assert batch.parse_resolution("1920x1080") == (1920, 1080)
    assert batch.parse_resolution("64X48") == (64, 48)
    for bad in ("64", "0x10", "axb", "64x48x2"):
        with pytest.raises(batch.BatchError, match="--resolution"):
            batch.parse_resolution(bad)


def test_engine_names_are_blender_5_identifiers(addon):
    import bpy
    sc = bpy.context.scene
    for name, ident in batch.ENGINES.items():
        sc.render.engine = ident           # raises TypeError for a name 5.0 does not know
        assert sc.render.engine == ident, name
    assert batch.ENGINES["BLENDER_EEVEE_NEXT"] == "BLENDER_EEVEE"


def test_argv_after_double_dash(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["blender", "-b", "x.blend", "--python-expr", "...", "--",
                                      "--frames", "2"])
    assert batch._argv_after_dashes() == ["--frames", "2"]
    monkeypatch.setattr(sys, "argv", ["blender", "-b", "x.blend"])
    assert batch._argv_after_dashes() == []


# --- Whole runs in subprocesses ------------------------------------------------------------

@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    """The built-in box scene with rain set up and the map baked, saved to a .blend."""
    tmp = tmp_path_factory.mktemp("batch")
    blend = tmp / "prepared.blend"
    r = run_cli(["--builtin", "boxes", "--preset", "rain_jma_heavy", "--sky-illuminance", "8000",
                 "--bake", "--save", blend, "--no-render"], tmp)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "map:" in r.stdout and "saved" in r.stdout and "rendering" not in r.stdout
    assert blend.is_file()
    return blend


def test_prepared_file_holds_the_map_and_settings(prepared, scene):
    import bpy

    from rain_addon import api
    bpy.ops.wm.open_mainfile(filepath=str(prepared))
    sc = bpy.context.scene
    st = api.map_status(sc, check_geometry=True)
    assert st["state"] == "fresh", st
    assert sc.rain.rain_rate == 25.0 and sc.rain.sky_illuminance == 8000.0
    assert sc.camera is not None


def _preset_file_settings(pid):
    """A shipped preset's [settings], read from its TOML file with tomllib (not the add-on)."""
    import tomllib
    with open(os.path.join(ROOT, "presets", pid + ".toml"), "rb") as fh:
        return tomllib.load(fh)["settings"]


def _open(blend):
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    return bpy.context.scene


def _stored_map_info(sc):
    """The stored map's info as saved (baked_at, bake_seconds to the microsecond, rays, digests):
    a bake that ran again gives a different one."""
    from rain_addon.blender import keys
    return sc[keys.MAP].to_dict()["info"]


def test_several_presets_all_apply_later_ones_win(scene, tmp_path):
    """--preset given several times applies every preset in order: the rain preset's rate and
    the sky preset's illuminance are both in the saved scene; of two rain presets the later
    one's rate wins, and an earlier sky preset stays."""
    heavy, weak = (_preset_file_settings(p)["rain_rate"] for p in ("rain_jma_heavy",
                                                                   "rain_jma_weak"))
    dark = _preset_file_settings("sky_overcast_dark")["sky_illuminance"]
    props = scene.rain.bl_rna.properties
    # none of the values is the default, so none can be in the file by chance
    assert len({heavy, weak, props["rain_rate"].default}) == 3
    assert dark != props["sky_illuminance"].default
    for presets, rate in ((["rain_jma_heavy", "sky_overcast_dark"], heavy),
                          (["sky_overcast_dark", "rain_jma_heavy", "rain_jma_weak"], weak)):
        out = tmp_path / f"{len(presets)}.blend"
        args = [a for p in presets for a in ("--preset", p)]
        r = run_cli(["--builtin", "boxes", *args, "--no-setup", "--bake", "--save", out,
                     "--no-render"], tmp_path)
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        sc = _open(out)
        # float32 properties: the values (1.5, 25, 5000) are exact in float32
        assert (sc.rain.rain_rate, sc.rain.sky_illuminance) == (rate, dark), presets


# --- --bake's default: bake only when the stored map is missing or stale --------------------

def test_default_bakes_a_missing_map(scene, tmp_path):
    out = tmp_path / "baked.blend"
    r = run_cli(["--builtin", "boxes", "--no-setup", "--save", out, "--no-render"], tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "baking the ambient map (no map baked)" in r.stdout
    from rain_addon import api
    assert api.map_status(_open(out), check_geometry=True)["state"] == "fresh"


def test_default_keeps_a_fresh_map(prepared, scene, tmp_path):
    before = _stored_map_info(_open(prepared))
    out = tmp_path / "again.blend"
    r = run_cli([prepared, "--save", out, "--no-render"], tmp_path)   # all defaults
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "baking" not in r.stdout and "map:" not in r.stdout
    assert _stored_map_info(_open(out)) == before   # the same bake, not a new one


@pytest.mark.parametrize("change", ["settings", "geometry"])
def test_default_rebakes_a_stale_map(prepared, scene, tmp_path, change):
    from rain_addon import api
    sc = _open(prepared)
    before = _stored_map_info(sc)
    src, extra = prepared, ["--rain-rate", "30"]
    if change == "geometry":
        sc.objects["Boxes"].location.x += 0.5
        src, extra = tmp_path / "moved.blend", []
        import bpy
        bpy.ops.wm.save_as_mainfile(filepath=str(src), copy=True)
    out = tmp_path / "rebaked.blend"
    r = run_cli([src, *extra, "--save", out, "--no-render"], tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert f"baking the ambient map ({change} changed)" in r.stdout
    sc = _open(out)
    assert _stored_map_info(sc) != before
    assert api.map_status(sc, check_geometry=True)["state"] == "fresh"


def test_frames_split_over_processes_give_the_same_pixels(prepared, tmp_path):
    farm = ["--no-setup", "--no-bake", "--engine", "CYCLES", "--samples", "4",
            "--resolution", "48x32"]
    one = run_cli([prepared, *farm, "--frames", "1-3", "--output", tmp_path / "one" / "f_####.exr"],
                  tmp_path)
    assert one.returncode == 0, one.stdout[-3000:] + one.stderr[-3000:]
    for i, f in enumerate((1, 2, 3), 1):
        assert f"frame {f} ({i}/3)" in one.stdout
    assert "elapsed" in one.stdout and "remaining" in one.stdout
    assert "baking" not in one.stdout
    for chunk in ("1-1", "2..3"):
        r = run_cli([prepared, *farm, "--frames", chunk, "--output",
                     tmp_path / "split" / "f_####.exr"], tmp_path)
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    images = []
    for f in (1, 2, 3):
        a = read_exr(tmp_path / "one" / f"f_{f:04d}.exr")
        b = read_exr(tmp_path / "split" / f"f_{f:04d}.exr")
        assert a.shape == (32, 48, 4)
        np.testing.assert_array_equal(a, b)
        images.append(a)
    # not a vacuous comparison: lit pixels, and the moving camera changes the frames
    assert images[0][..., :3].max() > 0.01
    assert np.abs(images[0] - images[2]).max() > 1e-3


def test_setup_again_on_a_prepared_file_renders_the_same(prepared, tmp_path):
    """Farm workers may also run with the default --setup: set-up is idempotent."""
    common = ["--no-bake", "--samples", "4", "--resolution", "48x32", "--frames", "2"]
    a = run_cli([prepared, "--no-setup", *common, "--output", tmp_path / "a_#.exr"], tmp_path)
    b = run_cli([prepared, *common, "--output", f"//{tmp_path.name}/b_#.exr"], tmp_path)
    assert a.returncode == 0 and b.returncode == 0, a.stderr[-2000:] + b.stderr[-2000:]
    b_path = prepared.parent / tmp_path.name / "b_2.exr"     # "//" is next to the .blend
    np.testing.assert_array_equal(read_exr(tmp_path / "a_2.exr"), read_exr(b_path))


def test_plain_blender_frame_render_matches_the_batch(prepared, tmp_path):
    """A worker may also render the prepared file with Blender's own frame rendering (what
    `blender -b prepared.blend -f 2` does) with the extension enabled: the same pixels."""
    r = run_cli([prepared, "--no-setup", "--no-bake", "--samples", "4", "--resolution", "48x32",
                 "--frames", "2", "--output", tmp_path / "batch_####.exr"], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    script = textwrap.dedent(f"""
        import bpy, rain_addon
        rain_addon.register()
        bpy.ops.wm.open_mainfile(filepath={str(prepared)!r})
        sc = bpy.context.scene
        sc.cycles.samples = 4
        sc.render.resolution_x, sc.render.resolution_y = 48, 32
        sc.render.resolution_percentage = 100
        sc.render.image_settings.file_format = "OPEN_EXR"
        sc.render.image_settings.color_depth = "32"
        sc.render.filepath = {str(tmp_path / "anim_####")!r}
        sc.frame_start = sc.frame_end = 2
        bpy.ops.render.render(animation=True)
    """)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    r = subprocess.run([sys.executable, "-c", script], env=env, cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    np.testing.assert_array_equal(read_exr(tmp_path / "batch_0002.exr"),
                                  read_exr(tmp_path / "anim_0002.exr"))


def test_scene_option_picks_the_scene(tmp_path):
    script = textwrap.dedent(f"""
        import bpy, rain_addon
        from rain_addon import batch
        from rain_addon.demo.boxes import build_boxes_scene
        rain_addon.register()
        bpy.ops.wm.read_factory_settings(use_empty=True)
        main = bpy.context.scene
        build_boxes_scene(main)
        other = bpy.data.scenes.new("Street")
        build_boxes_scene(other)
        other.rain.rain_rate = 40.0
        bpy.data.scenes.new("Empty")
        bpy.ops.wm.save_as_mainfile(filepath={str(tmp_path / 'two.blend')!r})
    """)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    subprocess.run([sys.executable, "-c", script], check=True, env=env, cwd=ROOT,
                   capture_output=True)
    r = run_cli([tmp_path / "two.blend", "--scene", "Empty", "--no-render"], tmp_path)
    assert r.returncode == 1 and "scene 'Empty' has no camera" in r.stderr
    r = run_cli([tmp_path / "two.blend", "--scene", "Street", "--no-setup", "--bake",
                 "--save", tmp_path / "baked.blend", "--no-render"], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    import bpy

    from rain_addon import api
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "baked.blend"))
    street = bpy.data.scenes["Street"]
    assert api.ambient_map(street) is not None and api.ambient_map(bpy.data.scenes["Scene"]) \
        is None
    assert street.rain.rain_rate == 40.0


def _no_camera_blend(tmp_path):
    script = textwrap.dedent(f"""
        import bpy
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.ops.wm.save_as_mainfile(filepath={str(tmp_path / 'nocam.blend')!r})
    """)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    subprocess.run([sys.executable, "-c", script], check=True, env=env, capture_output=True)
    return tmp_path / "nocam.blend"


def test_failures_exit_non_zero_with_a_message(prepared, tmp_path):
    bad = tmp_path / "wet.toml"
    bad.write_text('[preset]\nname = "wet"\nkind = "rain"\n[settings]\nrain_rate = 900.0\n')
    typo = tmp_path / "typo.toml"
    typo.write_text('[preset]\nname = "t"\nkind = "rain"\n[settings]\nrain_rat = 9.0\n')
    nocam = _no_camera_blend(tmp_path)
    unbaked = tmp_path / "unbaked.blend"
    r = run_cli(["--builtin", "boxes", "--no-bake", "--no-setup", "--save", unbaked,
                 "--no-render"], tmp_path)
    assert r.returncode == 1 and "no baked ambient map" in r.stderr   # nothing saved then
    r = run_cli(["--builtin", "boxes", "--bake", "--no-setup", "--save", unbaked, "--no-render"],
                tmp_path)
    assert r.returncode == 0, r.stderr
    r = run_cli([unbaked, "--rain-rate", "30", "--no-render", "--no-setup", "--bake"], tmp_path)
    assert r.returncode == 0
    cases = [
        (["/nonexistent/scene.blend"], 1, ["file not found: /nonexistent/scene.blend"]),
        ([], 1, ["no scene: give a .blend file"]),
        ([nocam], 1, ["has no camera"]),
        ([prepared, "--engine", "FOO"], 2, ["--engine", "unknown engine 'FOO'"]),
        ([prepared, "--frames", "9-3"], 2, ["--frames", "ends before it starts"]),
        ([prepared, "--resolution", "big"], 2, ["--resolution"]),
        ([prepared, "--bogus"], 2, ["unrecognized arguments: --bogus"]),
        # a bad option value is refused before the file is read: exit 2
        ([prepared, "--preset", bad], 2, ["wet.toml", "'rain_rate' = 900.0 mm/h is out of range"]),
        ([prepared, "--preset", typo], 2, ["typo.toml", "unknown setting 'rain_rat'"]),
        ([prepared, "--preset", "drizzle"], 2, ["no preset named 'drizzle'"]),
        ([prepared, "--rain-rate", "-4"], 2, ["--rain-rate", "rain_rate = -4.0 mm/h is out of"]),
        ([prepared, "--samples", "0", "--no-render"], 2, ["--samples", "out of range 1.."]),
        ([prepared, "--scene", "Nope", "--no-render"], 1, ["no scene named 'Nope'"]),
        ([prepared, "--builtin", "boxes"], 1, ["either a .blend file or --builtin"]),
    ]
    for args, code, words in cases:
        r = run_cli([*args, "--output", tmp_path / "x_#.png"], tmp_path)
        assert r.returncode == code, (args, r.returncode, r.stderr[-2000:])
        for w in words:
            assert w in r.stderr, (args, w, r.stderr[-2000:])
        assert "Traceback" not in r.stderr, r.stderr
    assert not list(tmp_path.glob("x_*.png"))


def test_no_bake_on_a_file_without_map_fails_clearly(tmp_path):
    plain = tmp_path / "plain.blend"
    r = run_cli(["--builtin", "boxes", "--no-setup", "--bake", "--save", plain, "--no-render"],
                tmp_path)
    assert r.returncode == 0, r.stderr
    script = textwrap.dedent(f"""
        import bpy, rain_addon
        rain_addon.register()
        bpy.ops.wm.open_mainfile(filepath={str(plain)!r})
        from rain_addon import api
        api.clear_ambient_map(bpy.context.scene)
        bpy.ops.wm.save_mainfile()
    """)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    subprocess.run([sys.executable, "-c", script], check=True, env=env, cwd=ROOT,
                   capture_output=True)
    r = run_cli([plain, "--no-bake", "--output", tmp_path / "y_#.png"], tmp_path)
    assert r.returncode == 1
    assert "--no-bake: the .blend holds no baked ambient map" in r.stderr
    assert not list(tmp_path.glob("y_*.png"))


def test_inside_blender_as_installed_extension(prepared, tmp_path):
    """The documented blender -b command: the batch module imported from the installed
    extension (bl_ext.user_default.ambient_rain), options after "--"."""
    ext_cli = os.path.join(_scripts(), "addons_core", "bl_pkg", "cli", "blender_ext.py")
    dist = tmp_path / "dist"
    dist.mkdir()
    r = subprocess.run([sys.executable, ext_cli, "build", "--source-dir", ROOT, "--output-dir",
                        str(dist)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    zip_path = str(next(dist.glob("*.zip")))
    out = tmp_path / "ext" / "f_####.png"
    script = textwrap.dedent(f"""
        import sys, bpy
        r = bpy.ops.extensions.package_install_files(filepath={zip_path!r}, repo="user_default",
                                                     enable_on_install=True)
        assert r == {{"FINISHED"}}, r
        bpy.ops.wm.open_mainfile(filepath={str(prepared)!r})   # what blender -b file.blend does
        sys.argv = ["blender", "-b", {str(prepared)!r}, "--python-expr", "...", "--",
                    "--no-setup", "--no-bake", "--frames", "2", "--resolution", "32x24",
                    "--samples", "2", "--output", {str(out)!r}]
        # the expression the README gives:
        import bl_ext.user_default.ambient_rain.rain_addon.batch as b; b.main()
        from bl_ext.user_default.ambient_rain.rain_addon.blender import presets as presets_ui
        print("USERDIR", presets_ui.user_dir(create=False))
        print("EXTDIR", bpy.utils.extension_path_user("bl_ext.user_default.ambient_rain",
                                                      path="presets"))
        print("PKGDIR", presets_ui.BUILTIN_DIR)
    """)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env,
                       cwd=str(tmp_path), timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert (tmp_path / "ext" / "f_0002.png").is_file()
    got = dict(ln.split(" ", 1) for ln in r.stdout.splitlines()
               if ln.startswith(("USERDIR", "EXTDIR", "PKGDIR")))
    assert got["USERDIR"] == got["EXTDIR"]
    assert not got["USERDIR"].startswith(got["PKGDIR"].rsplit(os.sep, 1)[0] + os.sep)
    assert got["PKGDIR"].endswith(os.path.join("ambient_rain", "presets"))

    # a failure inside Blender exits non-zero too; here with the expression that finds the
    # extension in whichever repository it was installed
    bad = script.replace('"--frames", "2"', '"--frames", "2", "--preset", "drizzle"').replace(
        "import bl_ext.user_default.ambient_rain.rain_addon.batch as b; b.main()", ANY_REPO)
    r = subprocess.run([sys.executable, "-c", bad], capture_output=True, text=True, env=env,
                       cwd=str(tmp_path), timeout=300)
    assert r.returncode == 2 and "no preset named 'drizzle'" in r.stderr


#: The README's repository-agnostic --python-expr.
ANY_REPO = ("import bpy, importlib; importlib.import_module(next(a for a in "
            "bpy.context.preferences.addons.keys() if a.endswith('.ambient_rain'))"
            " + '.rain_addon.batch').main()")


def _scripts():
    import bpy
    return bpy.utils.system_resource("SCRIPTS")


def test_a_set_up_file_is_not_rendered_with_workbench(prepared, tmp_path):
    """--no-setup renders the file's own set-up: with Workbench it would draw no sky, haze or
    streaks, so the CLI refuses (exit 1, one line) before rendering anything; the same file
    renders with Cycles (the refusal is the engine's, not the file's)."""
    out = tmp_path / "wb_#.png"
    r = run_cli([prepared, "--no-setup", "--no-bake", "--engine", "BLENDER_WORKBENCH",
                 "--frames", "1", "--resolution", "16x8", "--output", out], tmp_path)
    assert r.returncode == 1, r.stdout[-3000:] + r.stderr[-3000:]
    err = [ln for ln in r.stderr.splitlines() if "error:" in ln]
    assert len(err) == 1 and "Cycles or EEVEE only: Workbench" in err[0], r.stderr[-2000:]
    assert "rendering" not in r.stdout and not list(tmp_path.glob("wb_*"))
    ok = run_cli([prepared, "--no-setup", "--no-bake", "--engine", "CYCLES", "--samples", "1",
                  "--frames", "1", "--resolution", "16x8", "--output", out], tmp_path)
    assert ok.returncode == 0, ok.stdout[-3000:] + ok.stderr[-3000:]
    assert list(tmp_path.glob("wb_*"))

"""The repository is a valid Blender extension: validate, build, install the zip, enable,
disable."""

import json
import os
import subprocess
import sys
import textwrap
import zipfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def ext_cli():
    import bpy
    scripts = bpy.utils.system_resource("SCRIPTS")
    path = os.path.join(scripts, "addons_core", "bl_pkg", "cli", "blender_ext.py")
    assert os.path.isfile(path)
    return path


@pytest.fixture(scope="module")
def built_zip(ext_cli, tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    r = subprocess.run([sys.executable, ext_cli, "build", "--source-dir", ROOT,
                        "--output-dir", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    zips = list(out.glob("*.zip"))
    assert len(zips) == 1
    return str(zips[0])


def test_manifest_validates(ext_cli):
    r = subprocess.run([sys.executable, ext_cli, "validate", ROOT], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_zip_holds_the_addon_and_nothing_else(ext_cli, built_zip):
    names = zipfile.ZipFile(built_zip).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert "rain_addon/physics/sky.py" in names and "rain_addon/api.py" in names
    assert not [n for n in names
                if n.startswith((".venv/", "tests/", ".git/", "bench/", "tools/", "docs/"))]
    r = subprocess.run([sys.executable, ext_cli, "validate", built_zip], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_install_enable_disable_in_isolated_user_folder(built_zip, tmp_path):
    script = textwrap.dedent(f"""
        import json, sys
        import bpy, addon_utils
        res = {{}}
        r = bpy.ops.extensions.package_install_files(filepath={built_zip!r}, repo="user_default",
                                                     enable_on_install=True)
        res["install"] = sorted(r)
        mod = "bl_ext.user_default.ambient_rain"
        res["enabled"] = mod in bpy.context.preferences.addons.keys()
        res["has_settings"] = hasattr(bpy.types.Scene, "rain")
        import importlib
        api = importlib.import_module(mod + ".rain_addon.api")
        sc = bpy.context.scene
        sc.rain.rain_rate = 0.0
        sc.rain.aerosol_extinction = 0.0
        res["E"] = float(api.sky_illuminance([(0, 0, 100)], sc)[0])
        res["panel"] = hasattr(bpy.types, "RAIN_PT_main")
        addon_utils.disable(mod, default_set=True)
        res["disabled_settings"] = hasattr(bpy.types.Scene, "rain")
        res["disabled_panel"] = hasattr(bpy.types, "RAIN_PT_main")
        addon_utils.enable(mod, default_set=True)
        res["reenabled"] = hasattr(bpy.types.Scene, "rain")
        addon_utils.disable(mod, default_set=True)
        print("RESULT" + json.dumps(res))
    """)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env,
                       cwd=str(tmp_path), timeout=300)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT")]
    assert line, r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads(line[0][6:])
    assert res == {"install": ["FINISHED"], "enabled": True, "has_settings": True,
                   "E": 10000.0, "panel": True, "disabled_settings": False,
                   "disabled_panel": False, "reenabled": True}
    # installed into the isolated folder, not the home folder
    assert (tmp_path / "user").exists()

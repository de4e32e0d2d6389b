"""Test set-up: isolated Blender user folders, the add-on registered once, a fresh file per test."""

import os
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_user_"))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def addon():
    import bpy  # noqa: F401
    import rain_addon
    rain_addon.register()
    yield rain_addon
    rain_addon.unregister()


@pytest.fixture
def scene(addon):
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    yield sc

"""Command-line entry for batch and render-farm renders: presets, set-up, bake, per-frame renders.

Inside Blender (options after "--")::

    blender -b scene.blend --python-exit-code 1 --python-expr \
        "import bl_ext.user_default.ambient_rain.rain_addon.batch as b; b.main()" \
        -- --frames 1-10

With bpy as a module::

    python -m rain_addon scene.blend --frames 1-10

Each frame is rendered on its own (frame_set, then a still render) from the scene as loaded,
with the ambient-light map stored in the .blend, so any split of the frames over processes or
machines gives the same images.

Exit status: 0 done; 2 for an option value that is wrong by itself, found before any file is
opened or anything baked (a misspelt preset, a rate out of range, frames beyond Blender's
range, --samples 0, an --output or --save folder that cannot be written); 1 for every other
failure, options that do not fit the file included (--scene naming no scene, a preset that
contradicts the file's settings, a setting stored invalid in the .blend). The reason is one
line on stderr.
"""

from __future__ import annotations

import os
import sys
import time

from .batch_options import (ENGINES, FORMATS, PROG, BatchError, OptionError,  # noqa: F401
                            _argv_after_dashes, build_parser, parse_frames, parse_resolution)


def main(argv=None, exit: bool = True) -> int:
    """Run the batch job. ``argv``: the options (default: what follows "--" in sys.argv).

    Returns 0; on failure prints the reason and exits (or returns, with exit=False) with 1,
    or 2 for a bad option."""
    args_list = _argv_after_dashes(argv)
    parser = build_parser()
    try:
        args = parser.parse_args(args_list)
    except SystemExit as e:   # argparse has printed the usage and the error
        code = int(e.code or 0)
        if exit or code == 0:
            raise
        return code
    try:
        run(args)
    except KeyboardInterrupt:
        _err("interrupted")
        code = 130
    except Exception as e:  # every failure ends with a message and a non-zero status
        from .physics.errors import RainError
        if isinstance(e, (BatchError, RainError)):
            _err(str(e))
        else:
            import traceback
            traceback.print_exc()
            _err(f"{type(e).__name__}: {e}")
        code = 2 if isinstance(e, OptionError) else 1
    else:
        return 0
    if exit:
        sys.stdout.flush()
        sys.exit(code)
    return code


def _err(msg: str) -> None:
    sys.stdout.flush()
    print(f"{PROG}: error: {msg}", file=sys.stderr, flush=True)


def _say(msg: str) -> None:
    print(f"Ambient Rain: {msg}", flush=True)


def ensure_registered() -> None:
    """Register the add-on if it is not (python -m, or blender -b with the extension off)."""
    import bpy
    if hasattr(bpy.types.Scene, "rain"):
        return
    from .blender.presets import extension_package
    ext = extension_package(__name__)
    if ext is not None:
        import addon_utils
        addon_utils.enable(ext, default_set=False)
    else:
        from . import register
        register()
    if not hasattr(bpy.types.Scene, "rain"):
        raise BatchError("the Ambient Rain add-on could not be registered")


def load_scene(args):
    import bpy
    if args.blend and args.builtin:
        raise BatchError("give either a .blend file or --builtin, not both")
    if args.blend:
        path = os.path.abspath(args.blend)
        if not os.path.isfile(path):
            raise BatchError(f"file not found: {args.blend}")
        try:
            bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
        except RuntimeError as e:
            raise BatchError(f"cannot open {args.blend}: {e}") from None
        _say(f"opened {path}")
    elif args.builtin:
        # Factory data, not factory preferences: read_factory_settings would also disable the
        # installed extension running this (and every other add-on of the user).
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        ensure_registered()
        build_builtin(bpy.context.scene, args.builtin)
        _say(f"built the built-in '{args.builtin}' scene")
    elif not bpy.data.filepath:
        raise BatchError("no scene: give a .blend file (or --builtin boxes|street)")
    scene = bpy.context.scene
    if args.scene:
        scene = bpy.data.scenes.get(args.scene)
        if scene is None:
            names = ", ".join(s.name for s in bpy.data.scenes)
            raise BatchError(f"no scene named '{args.scene}' (scenes: {names})")
        # Background Blender has no window to switch; everything below takes the scene itself.
        for win in bpy.context.window_manager.windows:
            win.scene = scene
    if scene.camera is None:
        raise BatchError(f"scene '{scene.name}' has no camera: add one and make it the scene "
                         "camera")
    return scene


def resolve_presets(args) -> list:
    """The --preset files, found and checked before any file is opened (OptionError naming
    the one that is wrong); warns of preset files skipped in the folders and of a preset
    whose values an earlier one set too (the later wins)."""
    if not args.preset:
        return []
    from .blender import presets as presets_ui
    from .physics import presets as pr
    from .physics.errors import RainError
    for e in pr.discover_errors(presets_ui.folders()):
        _say(f"warning: preset file skipped: {e}")
    found, first = [], {}
    for ref in args.preset:
        try:
            p = presets_ui.get_preset(ref)
        except RainError as e:
            raise OptionError(f"--preset {ref}: {e}") from None
        again = sorted(k for k in p.settings if k in first)
        if again:
            _say(f"warning: --preset {p.id} sets {', '.join(again)} again (set by "
                 f"{', '.join(sorted({first[k] for k in again}))}): the later one wins")
        first.update({k: p.id for k in p.settings if k not in first})
        found.append(p)
    return found


def apply_settings(scene, args, presets=()) -> None:
    """Presets in order, then --rain-rate/--sky-illuminance/--method; all checked before any
    is applied. Settings stored invalid in the .blend are reported as the file's (and nothing
    is applied over them)."""
    from .blender import presets as presets_ui
    from .physics import presets as pr
    from .physics.errors import RainError
    from .physics.params import RainParams
    settings = presets_ui.current_settings(scene)
    try:
        RainParams(**settings)
    except RainError as e:
        raise BatchError(f"{_file_name()}: the rain settings stored in the file are invalid: "
                         f"{e}") from None
    source = {}
    for p in presets:
        settings.update(p.settings)
        source.update({k: f"--preset {p.id}" for k in p.settings})
    over = {k: v for k, v in (("rain_rate", args.rain_rate),
                              ("sky_illuminance", args.sky_illuminance),
                              ("method", args.method)) if v is not None}
    settings.update(pr.validate_settings(over, "command line"))
    source.update({k: "--" + k.replace("_", "-") for k in over})
    try:
        RainParams(**settings)
    except RainError as e:
        raise BatchError(f"{' + '.join(dict.fromkeys(source.values()))} do not fit the "
                         f"settings of {_file_name()}: {e}") from None
    changed = {k: settings[k] for k in settings if k in source}
    if changed:
        presets_ui.apply_preset(scene, pr.Preset(name="command line", kind="full",
                                                 settings=changed))
        _say("settings: " + ", ".join(f"{k}={v}" for k, v in changed.items()))


def _file_name() -> str:
    import bpy
    return os.path.basename(bpy.data.filepath) or "the scene"


def apply_render_settings(scene, args) -> None:
    r = scene.render
    if args.engine:
        try:
            r.engine = args.engine
        except TypeError:
            raise OptionError(f"render engine {args.engine} is not available here") from None
    if args.samples is not None:
        if r.engine == "CYCLES":
            scene.cycles.samples = args.samples
        elif r.engine == "BLENDER_EEVEE":
            scene.eevee.taa_render_samples = args.samples
    if args.resolution:
        r.resolution_x, r.resolution_y = args.resolution
        r.resolution_percentage = 100
    if args.output:
        out = args.output          # "//..." stays relative to the .blend, as in Blender
        if not out.startswith("//"):
            out = os.path.abspath(os.path.expanduser(out))
        ext = os.path.splitext(out)[1].lower()
        if ext in FORMATS:
            fmt, depth = FORMATS[ext]
            r.image_settings.media_type = "IMAGE"
            r.image_settings.file_format = fmt
            r.image_settings.color_depth = depth   # explicit: after a 32-bit EXR a PNG stays 16 bit
        r.filepath = out


def check_outputs(scene, args, frames) -> None:
    """Before any bake: the render's output folder and --save's can be written (a folder that
    does not exist yet is made for the test and removed again)."""
    import bpy
    if args.render:
        if not scene.render.filepath:
            raise BatchError("no output path: give --output (or set one in the file)")
        path = bpy.path.abspath(scene.render.frame_path(frame=frames[0]))
        _check_writable(os.path.dirname(path) or ".",
                        "--output" if args.output else "the file's output path")
    if args.save:
        _check_writable(os.path.dirname(os.path.abspath(args.save)), "--save")


def _check_writable(folder: str, what: str) -> None:
    import tempfile
    missing, d = [], os.path.abspath(folder)
    while not os.path.lexists(d) and os.path.dirname(d) != d:
        missing.append(d)
        d = os.path.dirname(d)
    try:
        for m in reversed(missing):
            os.mkdir(m)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".ambient_rain_write_test_")
        os.close(fd)
        os.remove(tmp)
    except OSError as e:
        err = OptionError if what.startswith("--") else BatchError
        raise err(f"{what}: cannot write to {folder}: {e.strerror or e}") from None
    finally:
        for m in missing:
            try:
                os.rmdir(m)
            except OSError:
                pass


#: The parts of a set-up a render draws (a map alone renders nothing).
RENDERED_PARTS = frozenset({"sky world", "haze", "streaks"})


def prepare(scene, args) -> None:
    """Set up and/or bake as asked (a corrupt stored map is baked again, or refused with
    --no-bake)."""
    from . import api
    from .blender.engine import checked
    if args.setup or set(api.rain_parts(scene)) & RENDERED_PARTS:
        checked(scene)       # refuse Workbench before the map's status and bake messages
    status = api.map_status(scene, check_geometry=True)
    if args.bake is None:
        bake = status["state"] != "fresh"
        if bake:
            _say(f"baking the ambient map ({'; '.join(status['reasons'])})")
    else:
        bake = args.bake
    if not bake:
        if status["state"] == "missing" and scene.rain.method == "PHYSICAL":
            raise BatchError("--no-bake: the .blend holds no baked ambient map; bake it first "
                             "(run once with --bake --save prepared.blend --no-render)")
        if status["state"] == "corrupt":
            raise BatchError(f"--no-bake: the stored ambient map is corrupt "
                             f"({'; '.join(status['reasons'])}): bake it again with --bake")
        if status["state"] == "stale":
            _say("warning: the stored map is stale (" + "; ".join(status["reasons"]) +
                 "), rendering with it as --no-bake asks")
    t0 = time.perf_counter()
    if bake and (status["state"] == "corrupt" or not args.setup):
        # the corrupt map cannot be kept to put back if the set-up fails: bake over it first
        api.bake_ambient_map(scene, bounds=api.map_bounds(scene))
    if args.setup:
        api.setup_rain(scene, bake=bake and status["state"] != "corrupt")
        _say(f"rain set up in {time.perf_counter() - t0:.1f} s")
    if bake:
        info = api.map_status(scene, check_geometry=False)
        _say(f"map: {int(info['points']):,} points, baked in {info['bake_seconds']:.1f} s, "
             f"error ~{info['error_rms'] * 100:.2f}% of E")


def render_frames(scene, frames) -> list[str]:
    import bpy
    r = scene.render
    pattern = r.filepath
    t0 = time.perf_counter()
    written = []
    try:
        for i, f in enumerate(frames, 1):
            t = time.perf_counter()
            scene.frame_set(f)
            path = bpy.path.abspath(scene.render.frame_path(frame=f))
            os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
            r.filepath = path
            result = bpy.ops.render.render(write_still=True, scene=scene.name)
            if "FINISHED" not in result or not os.path.isfile(path):
                raise BatchError(f"frame {f}: the render did not write {path}")
            r.filepath = pattern
            written.append(path)
            now = time.perf_counter()
            el = now - t0
            left = el / i * (len(frames) - i)
            _say(f"frame {f} ({i}/{len(frames)}) {now - t:.2f} s -> {path}  "
                 f"[elapsed {_hms(el)}, remaining ~{_hms(left)}]")
    finally:
        r.filepath = pattern
    return written


def _hms(s: float) -> str:
    s = max(0.0, s)
    m, sec = divmod(s, 60.0)
    h, m = divmod(int(m), 60)
    return f"{h:d}:{m:02d}:{sec:04.1f}" if h else f"{m:d}:{sec:04.1f}"


def run(args) -> list[str]:
    try:
        import bpy  # noqa: F401
    except ImportError:
        raise BatchError("bpy is not available: run inside Blender or with bpy installed "
                         "(pip install bpy==5.0.1)") from None
    ensure_registered()
    presets = resolve_presets(args)
    scene = load_scene(args)
    import bpy
    if scene == bpy.context.scene:
        return _run_scene(scene, args, presets)
    # --scene names another scene: make it the context scene, since the evaluated depsgraph
    # (geometry for the bake and the streaks) is the context's
    with bpy.context.temp_override(scene=scene, view_layer=scene.view_layers[0]):
        return _run_scene(scene, args, presets)


def _run_scene(scene, args, presets) -> list[str]:
    apply_settings(scene, args, presets)
    apply_render_settings(scene, args)
    frames = args.frames or list(range(scene.frame_start, scene.frame_end + 1))
    check_outputs(scene, args, frames)
    prepare(scene, args)
    if args.save:
        import bpy
        path = os.path.abspath(args.save)
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
        _say(f"saved {path}")
    if not args.render:
        return []
    _say(f"rendering {len(frames)} frame(s) with {scene.render.engine} at "
         f"{scene.render.resolution_x}x{scene.render.resolution_y}")
    written = render_frames(scene, frames)
    _say(f"done: {len(written)} frame(s)")
    return written


# --- Built-in scenes -----------------------------------------------------------------------

def build_builtin(scene, name: str) -> None:
    if name == "street":
        try:
            from .demo.street import build_street_scene
        except ImportError as e:
            raise BatchError(f"the street demo scene is not available: {e}") from None
        build_street_scene(scene)
        return
    from .demo.boxes import build_boxes_scene
    build_boxes_scene(scene)

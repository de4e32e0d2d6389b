"""Command-line entry for batch and render-farm renders: presets, set-up, bake, per-frame renders.

Inside Blender (options after "--")::

    blender -b scene.blend --python-exit-code 1 --python-expr \
        "import bl_ext.user_default.ambient_rain.rain_addon.batch as b; b.main()" \
        -- --frames 1-10

With bpy as a module::

    python -m rain_addon scene.blend --frames 1-10

Each frame is rendered on its own (frame_set, then a still render) from the scene as loaded,
with the ambient-light map stored in the .blend, so any split of the frames over processes or
machines gives the same images. Exit status: 0 done, 1 failed (message on stderr), 2 bad option.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

PROG = "ambient-rain"
#: Accepted --engine names -> Blender 5.0 identifiers (5.0 calls EEVEE 'BLENDER_EEVEE' again;
#: 'BLENDER_EEVEE_NEXT' was its name in 4.2-4.5).
ENGINES = {
    "CYCLES": "CYCLES",
    "EEVEE": "BLENDER_EEVEE", "BLENDER_EEVEE": "BLENDER_EEVEE",
    "BLENDER_EEVEE_NEXT": "BLENDER_EEVEE",
    "WORKBENCH": "BLENDER_WORKBENCH", "BLENDER_WORKBENCH": "BLENDER_WORKBENCH",
}
#: Output file extension -> (file_format, color_depth)
FORMATS = {".png": ("PNG", "8"), ".exr": ("OPEN_EXR", "32"), ".jpg": ("JPEG", "8"),
           ".jpeg": ("JPEG", "8"), ".tif": ("TIFF", "16"), ".tiff": ("TIFF", "16")}
MAX_FRAMES = 1_000_000


class BatchError(Exception):
    """A problem with the command line or the input files; the message is for the user."""


def parse_frames(text: str) -> list[int]:
    """'7', '1-10', '1..10' (Blender's notation) or a comma list of those -> sorted frames."""
    frames: set[int] = set()
    for part in text.replace(" ", "").split(","):
        if not part:
            raise BatchError(f"--frames: empty item in '{text}'")
        sep = ".." if ".." in part else ("-" if "-" in part[1:] else None)
        try:
            if sep is None:
                a = b = int(part)
            else:
                i = part.index(sep, 1 if sep == "-" else 0)
                a, b = int(part[:i]), int(part[i + len(sep):])
        except ValueError:
            raise BatchError(f"--frames: '{part}' is not a frame or a range a-b") from None
        if b < a:
            raise BatchError(f"--frames: range '{part}' ends before it starts")
        if b - a >= MAX_FRAMES:
            raise BatchError(f"--frames: range '{part}' is too long")
        frames.update(range(a, b + 1))
    return sorted(frames)


def parse_resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise BatchError(f"--resolution: '{text}' is not WIDTHxHEIGHT, e.g. 1920x1080") from None
    if not (1 <= w <= 65536 and 1 <= h <= 65536):
        raise BatchError(f"--resolution: {w}x{h} is out of range 1..65536")
    return w, h


def _arg_type(fn):
    def conv(text):
        try:
            return fn(text)
        except BatchError as e:
            raise argparse.ArgumentTypeError(str(e).split(": ", 1)[-1]) from None
    conv.__name__ = fn.__name__
    return conv


def _engine(text: str) -> str:
    key = text.upper()
    if key not in ENGINES:
        raise BatchError(f"unknown engine '{text}' (use CYCLES, BLENDER_EEVEE or "
                         "BLENDER_WORKBENCH)")
    return ENGINES[key]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG, description="Ambient Rain: set up rain on a scene, bake the ambient-light "
        "map and render frames. Inside Blender put these options after '--'.")
    p.add_argument("blend", nargs="?", help="the .blend file to open (blender -b: the file "
                   "already loaded when left out)")
    p.add_argument("--builtin", choices=("boxes", "street"),
                   help="render a built-in scene instead of a .blend file")
    p.add_argument("--scene", help="the scene to use (default: the file's active scene)")
    g = p.add_argument_group("rain settings (applied in this order: presets, then values)")
    g.add_argument("--preset", action="append", default=[], metavar="NAME",
                   help="a preset id (e.g. rain_jma_heavy, sky_overcast_dark), name or .toml "
                   "path; may be given more than once")
    g.add_argument("--rain-rate", type=float, metavar="MM_PER_H", help="rain rate R in mm/h")
    g.add_argument("--sky-illuminance", type=float, metavar="LUX",
                   help="horizontal illuminance of the open overcast sky E_soc in lux")
    g.add_argument("--method", choices=("PHYSICAL", "CONVENTIONAL"),
                   help="PHYSICAL (ambient light, haze) or CONVENTIONAL (constant light)")
    g = p.add_argument_group("pipeline")
    g.add_argument("--setup", action=argparse.BooleanOptionalAction, default=True,
                   help="set up world, haze and streak layer before rendering (default: on; "
                   "--no-setup renders the file as saved)")
    g.add_argument("--bake", action=argparse.BooleanOptionalAction, default=None,
                   help="bake the ambient map (--no-bake: use the map saved in the .blend and "
                   "fail if there is none; default: bake only when it is missing or stale)")
    g.add_argument("--save", metavar="BLEND", help="save the prepared scene (map inside) to this "
                   ".blend before rendering, for farm workers to render with --no-bake")
    g.add_argument("--render", action=argparse.BooleanOptionalAction, default=True,
                   help="render the frames (default: on)")
    g = p.add_argument_group("render")
    g.add_argument("--frames", type=_arg_type(parse_frames), metavar="A-B",
                   help="frames to render: 7, 1-10, 1..10 or 1-3,7 (default: the scene range)")
    g.add_argument("--engine", type=_arg_type(_engine),
                   help="CYCLES, BLENDER_EEVEE (EEVEE, BLENDER_EEVEE_NEXT) or BLENDER_WORKBENCH")
    g.add_argument("--samples", type=int, help="render samples (Cycles or EEVEE)")
    g.add_argument("--resolution", type=_arg_type(parse_resolution), metavar="WxH",
                   help="output size in pixels, e.g. 1280x720 (percentage set to 100)")
    g.add_argument("--output", metavar="PATH", help="output path; # marks the frame number "
                   "(f_####.png), // starts a path relative to the .blend; the extension "
                   ".png/.exr/.jpg/.tif picks the format")
    return p


def _argv_after_dashes(argv=None) -> list[str]:
    if argv is not None:
        return list(argv)
    if "--" in sys.argv:
        return sys.argv[sys.argv.index("--") + 1:]
    return []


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
        code = 1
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
        bpy.ops.wm.read_factory_settings(use_empty=True)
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


def apply_settings(scene, args) -> None:
    """Presets in order, then --rain-rate/--sky-illuminance/--method; all checked before any
    is applied."""
    from .blender import presets as presets_ui
    from .physics import presets as pr
    from .physics.params import RainParams
    from .physics.errors import RainError
    settings = presets_ui.current_settings(scene)
    names, keys = [], set()
    for ref in args.preset:
        p = presets_ui.get_preset(ref)
        settings.update(p.settings)
        keys.update(p.settings)
        names.append(p.id)
    over = {k: v for k, v in (("rain_rate", args.rain_rate),
                              ("sky_illuminance", args.sky_illuminance),
                              ("method", args.method)) if v is not None}
    settings.update(pr.validate_settings(over, "command line"))
    keys.update(over)
    try:
        RainParams(**settings)
    except RainError as e:
        raise BatchError(f"settings {' + '.join(names + ['command line'])}: {e}") from None
    changed = {k: settings[k] for k in settings if k in keys}
    if changed:
        presets_ui.apply_preset(scene, pr.Preset(name="command line", kind="full",
                                                 settings=changed))
        _say("settings: " + ", ".join(f"{k}={v}" for k, v in changed.items()))


def apply_render_settings(scene, args) -> None:
    r = scene.render
    if args.engine:
        try:
            r.engine = args.engine
        except TypeError:
            raise BatchError(f"render engine {args.engine} is not available here") from None
    if args.samples is not None:
        if args.samples < 1:
            raise BatchError("--samples must be at least 1")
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


def prepare(scene, args) -> None:
    """Set up and/or bake as asked."""
    from . import api
    from .blender.engine import checked
    if args.setup:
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
        if status["state"] == "stale":
            _say("warning: the stored map is stale (" + "; ".join(status["reasons"]) +
                 "), rendering with it as --no-bake asks")
    t0 = time.perf_counter()
    if args.setup:
        api.setup_rain(scene, bake=bake)
        _say(f"rain set up in {time.perf_counter() - t0:.1f} s")
    elif bake:
        api.bake_ambient_map(scene, bounds=api.map_bounds(scene))
    if bake:
        info = api.map_status(scene, check_geometry=False)
        _say(f"map: {int(info['points']):,} points, baked in {info['bake_seconds']:.1f} s, "
             f"error ~{info['error_rms'] * 100:.2f}% of E")


def render_frames(scene, frames) -> list[str]:
    import bpy
    r = scene.render
    pattern = r.filepath
    if not pattern:
        raise BatchError("no output path: give --output (or set one in the file)")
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
    scene = load_scene(args)
    import bpy
    if scene == bpy.context.scene:
        return _run_scene(scene, args)
    # --scene names another scene: make it the context scene, since the evaluated depsgraph
    # (geometry for the bake and the streaks) is the context's
    with bpy.context.temp_override(scene=scene, view_layer=scene.view_layers[0]):
        return _run_scene(scene, args)


def _run_scene(scene, args) -> list[str]:
    apply_settings(scene, args)
    apply_render_settings(scene, args)
    frames = args.frames or list(range(scene.frame_start, scene.frame_end + 1))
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

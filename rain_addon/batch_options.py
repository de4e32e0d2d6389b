"""The batch command line's options (batch.py runs them): parsing and every check that needs no
file, so that a wrong value stops the run before anything is opened or baked (exit status 2).

Nothing here imports bpy at import time; ``--help`` lists the presets (which needs bpy's user
folders) only when it is asked for.
"""

from __future__ import annotations

import argparse
import sys
import textwrap

from .blender.args import FRAME_MAX, FRAME_MIN
from .physics import settings_table as table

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
#: The most render samples --samples takes: Cycles' hard maximum (scene.cycles.samples;
#: EEVEE's taa_render_samples allows more).
SAMPLES_MAX = 1 << 24


class BatchError(Exception):
    """A problem with the command line or the input files; the message is for the user
    (exit status 1)."""


class OptionError(BatchError):
    """An option value that is wrong by itself, whatever the file (exit status 2)."""


def parse_frames(text: str) -> list[int]:
    """'7', '1-10', '1..10' (Blender's notation) or a comma list of those -> sorted frames,
    each within Blender's frame range (Scene.frame_set clamps beyond it)."""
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
        if not (FRAME_MIN <= a and b <= FRAME_MAX):
            raise BatchError(f"--frames: '{part}' is outside Blender's frames "
                             f"{FRAME_MIN}..{FRAME_MAX}")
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


def parse_samples(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise BatchError(f"--samples: '{text}' is not a whole number") from None
    if not 1 <= n <= SAMPLES_MAX:
        raise BatchError(f"--samples: {n} is out of range 1..{SAMPLES_MAX}")
    return n


def _arg_type(fn):
    def conv(text):
        try:
            return fn(text)
        except BatchError as e:
            raise argparse.ArgumentTypeError(str(e).split(": ", 1)[-1]) from None
    conv.__name__ = fn.__name__
    return conv


def _setting(name: str):
    """The argparse type of a number option setting ``name``: a finite number within the
    setting's limits (settings_table)."""
    s = table.get(name)

    def conv(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
        why = table.check(s, v)
        if why is not None:
            raise argparse.ArgumentTypeError(why)
        return v
    conv.__name__ = name
    return conv


def _engine(text: str) -> str:
    key = text.upper()
    if key not in ENGINES:
        raise BatchError(f"unknown engine '{text}' (use CYCLES, BLENDER_EEVEE or "
                         "BLENDER_WORKBENCH)")
    return ENGINES[key]


class _Parser(argparse.ArgumentParser):
    def format_help(self) -> str:
        self.epilog = _presets_epilog()
        return super().format_help()


def _presets_epilog() -> str:
    """The preset ids --preset takes, by kind (shipped and the user's own)."""
    try:
        from .blender import presets as presets_ui
        found = presets_ui.list_presets()
    except ImportError:
        return "presets: run with bpy (inside Blender or with the bpy module) to list them"
    lines = []
    for kind in ("rain", "sky", "full"):
        ids = [p.id for p in found if p.kind == kind]
        if ids:
            lines.append(textwrap.fill(f"{kind} presets: " + ", ".join(ids), 78,
                                       subsequent_indent="  "))
    return "\n".join(lines) or "presets: none found"


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Ambient Rain: set up rain on a scene, bake the ambient-light map and "
        "render frames. Inside Blender put these options after '--'.")
    p.add_argument("blend", nargs="?", help="the .blend file to open (blender -b: the file "
                   "already loaded when left out)")
    p.add_argument("--builtin", choices=("boxes", "street"),
                   help="render a built-in scene instead of a .blend file")
    p.add_argument("--scene", help="the scene to use (default: the file's active scene)")
    g = p.add_argument_group("rain settings (applied in this order: presets, then values)")
    g.add_argument("--preset", action="append", default=[], metavar="NAME",
                   help="a preset id (listed below), name or .toml path; may be given more "
                   "than once: a rain and a sky preset add up; where two set the same value "
                   "the later one wins, with a warning")
    g.add_argument("--rain-rate", type=_setting("rain_rate"), metavar="MM_PER_H",
                   help="rain rate R in mm/h")
    g.add_argument("--sky-illuminance", type=_setting("sky_illuminance"), metavar="LUX",
                   help="horizontal illuminance of the open overcast sky E_soc in lux")
    g.add_argument("--method", choices=("PHYSICAL", "CONVENTIONAL"),
                   help="PHYSICAL (ambient light, haze) or CONVENTIONAL (constant light)")
    g = p.add_argument_group("pipeline")
    g.add_argument("--setup", action=argparse.BooleanOptionalAction, default=True,
                   help="set up world, haze and streak layer before rendering (default: on; "
                   "--no-setup renders the file as saved)")
    g.add_argument("--bake", action=argparse.BooleanOptionalAction, default=None,
                   help="bake the ambient map (--no-bake: use the map saved in the .blend and "
                   "fail if there is none; default: bake only when it is missing, stale or "
                   "corrupt)")
    g.add_argument("--save", metavar="BLEND", help="save the prepared scene (map inside) to this "
                   ".blend before rendering, for farm workers to render with --no-bake")
    g.add_argument("--render", action=argparse.BooleanOptionalAction, default=True,
                   help="render the frames (default: on)")
    g = p.add_argument_group("render")
    g.add_argument("--frames", type=_arg_type(parse_frames), metavar="A-B",
                   help="frames to render: 7, 1-10, 1..10 or 1-3,7 (default: the scene range)")
    g.add_argument("--engine", type=_arg_type(_engine),
                   help="CYCLES, BLENDER_EEVEE (EEVEE, BLENDER_EEVEE_NEXT) or BLENDER_WORKBENCH")
    g.add_argument("--samples", type=_arg_type(parse_samples),
                   help=f"render samples (Cycles or EEVEE), 1..{SAMPLES_MAX}")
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

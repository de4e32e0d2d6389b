"""``python -m rain_addon.demo [--out DIR] [--quick]``: render the paper's Fig. 5 on the street."""

import argparse
import dataclasses
import sys


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"resolution must look like 640x360, got {text!r}")
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise argparse.ArgumentTypeError("resolution must be 16..8192 pixels each way")
    return w, h


def _positive(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rain_addon.demo", description=__doc__)
    ap.add_argument("--out", default="rain_demo", help="output folder (default: ./rain_demo)")
    ap.add_argument("--quick", action="store_true",
                    help="64x36 px, 2 samples, 2 animation frames (a smoke test, seconds)")
    ap.add_argument("--resolution", type=_resolution, help="e.g. 640x360 (default 1280x720)")
    ap.add_argument("--samples", type=_positive, help="Cycles samples (default 8, denoised)")
    ap.add_argument("--frames", type=_positive, help="animation frames of (c) (default 6)")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    from . import fig5
    q = fig5.QUICK if args.quick else fig5.FULL
    changes = {k: v for k, v in (("resolution", args.resolution), ("samples", args.samples),
                                 ("anim_frames", args.frames)) if v is not None}
    try:
        fig5.run(args.out, quality=dataclasses.replace(q, **changes))
    except Exception as e:  # noqa: BLE001 - one clear line and a non-zero exit for any failure
        from ..physics.errors import RainError
        kind = "" if isinstance(e, RainError) else f"{type(e).__name__}: "
        print(f"Ambient Rain demo failed: {kind}{e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

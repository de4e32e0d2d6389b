"""``python -m rain_addon.demo [--out DIR] [--quick]``: render the paper's Fig. 5 on the street."""

import argparse
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rain_addon.demo", description=__doc__)
    ap.add_argument("--out", default="rain_demo", help="output folder (default: ./rain_demo)")
    ap.add_argument("--quick", action="store_true",
                    help="tiny resolution and few samples (a smoke test, seconds)")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    from . import fig5
    try:
        fig5.run(args.out, quick=args.quick)
    except Exception as e:  # noqa: BLE001 - one clear line and a non-zero exit for any failure
        from ..physics.errors import RainError
        kind = "" if isinstance(e, RainError) else f"{type(e).__name__}: "
        print(f"Ambient Rain demo failed: {kind}{e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

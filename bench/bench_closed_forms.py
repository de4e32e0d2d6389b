"""The direct estimator's error at the closed-form test points, over seeds and orientations.

    .venv/bin/python -m bench.bench_closed_forms [--directions 384,4096] [--seeds 256]

The per-point estimate E = E_open sum(tau V) / sum(tau) (physics/illuminance.py) over the
default direction sets (physics/directions.py) against tests/closed_forms.py at the points the
tests use: long walls, roof discs, half-plane roof edges, the foot of a wall, a canyon and a
square shaft, dry and at 4 and 50 mm/h. Visibility comes from each occluder's exact ray test
(pure numpy, no Blender: a direction is blocked where it meets the occluder), which reproduces
the BVHTree casts of api.sky_illuminance bit for bit for the same set and orientation
(tests/blender/test_references.py compares them). Each occluder is turned by 0, 90, 180 and
270 degrees about the vertical (the direction sets are not isotropic for one seed). Prints the
RMS, 99th percentile and worst error as fractions of E_open per direction count, and per point;
nothing is asserted (the tests' tolerances quote these figures).
"""

from __future__ import annotations

import argparse


import numpy as np  # noqa: E402

from tests import closed_forms as cf  # noqa: E402
from rain_addon.physics.directions import overcast_directions  # noqa: E402
from rain_addon.physics.illuminance import illuminance  # noqa: E402
from rain_addon.physics.params import RainParams  # noqa: E402


def _wall(d, x, hw):
    """A long wall whose face is x away along +X, top hw above the point."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return (d[:, 0] > 0) & (x / d[:, 0] * d[:, 2] < hw)


def _half_plane(d, h, e):
    """A roof h above the point over X > e."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return (d[:, 2] > 0) & (h / d[:, 2] * d[:, 0] > e)


def _disc(d, a, h):
    with np.errstate(divide="ignore", invalid="ignore"):
        return (d[:, 2] > 0) & (h / d[:, 2] * np.hypot(d[:, 0], d[:, 1]) < a)


def _shaft(d, w, h):
    """Inside a closed square shaft of half-width w whose open top is h above the point."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = h / d[:, 2]
        return ~((d[:, 2] > 0) & (np.abs(t * d[:, 0]) < w) & (np.abs(t * d[:, 1]) < w))


def _open_wall(x, h):
    b, k = cf.wall(x, h)
    return (lambda mu: 1.0 - b(mu)), k


#: (name, blocked(dirs), (v(mu), kinks)) at a point at height 0.
CASES = (
    [(f"wall x={x} h={h}", lambda d, x=x, h=h: _wall(d, x, h), _open_wall(x, h))
     for x, h in [(1, 10), (4, 10), (10, 5), (25, 30)]]
    + [(f"disc a={a} h={h}", lambda d, a=a, h=h: _disc(d, a, h), cf.disc(a, h))
       for a, h in [(2, 3), (10, 2.5), (1, 4)]]
    + [("foot of a wall", lambda d: _wall(d, 1e-9, 30.0), cf.half_plane(1.0, 0.0))]
    + [(f"half-plane h={h} d={e}", lambda d, h=h, e=e: _half_plane(d, h, e),
        cf.half_plane(h, e)) for h, e in [(3, 1.5), (3, -1.0)]]
    + [("canyon 3/12 5/8", lambda d: _wall(d, 3, 12) | _wall(d * (-1, 1, 1), 5, 8),
        cf.walls((3, 12), (5, 8)))]
    + [("shaft w=3 h=5.5", lambda d: _shaft(d, 3.0, 5.5), cf.square_opening(3.0, 5.5))]
)
RATES = ((0.0, 0.0), (4.0, 0.26), (50.0, 0.26))  # (mm/h, aerosol 1/km); (0, 0): no extinction


def _turn(d, k):
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][k]
    return np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=-1)


def errors(M: int, seeds) -> np.ndarray:
    """(case, rate, orientation, seed) errors of the estimate, fractions of E_open."""
    out = np.zeros((len(CASES), len(RATES), 4, len(seeds)))
    sets = [overcast_directions(M, s) for s in seeds]
    for ci, (_, blocked, (v, kinks)) in enumerate(CASES):
        for ri, (R, aer) in enumerate(RATES):
            p = RainParams(rain_rate=R, aerosol_extinction=aer)
            sky = cf.Sky(p)
            ref, Eo = sky.E(0.0, v, kinks), sky.E_open(0.0)
            for o in range(4):
                for si, d in enumerate(sets):
                    E, _ = illuminance(np.zeros(1), d, blocked(_turn(d, o))[None, :], p)
                    out[ci, ri, o, si] = (E[0] - ref) / Eo
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--directions", default="384,4096")
    ap.add_argument("--seeds", type=int, default=256)
    a = ap.parse_args(argv)
    for M in (int(m) for m in a.directions.split(",")):
        e = errors(M, range(a.seeds))
        ab = np.abs(e)
        print(f"{M} directions, {a.seeds} seeds x 4 orientations x {len(RATES)} rain rates x "
              f"{len(CASES)} points: RMS {np.sqrt(np.mean(e ** 2)):.3%}, 99th percentile "
              f"{np.quantile(ab, 0.99):.3%}, worst {ab.max():.3%} of E_open (seed 0: worst "
              f"{ab[..., 0].max():.3%})")
        for ci, (name, _, _) in enumerate(CASES):
            print(f"  {name:22s}" + "".join(
                f"  R={R:g}: RMS {np.sqrt(np.mean(e[ci, ri] ** 2)):.3%} worst "
                f"{ab[ci, ri].max():.3%}" for ri, (R, _) in enumerate(RATES)))


if __name__ == "__main__":
    main()

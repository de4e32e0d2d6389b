"""The step at the faces between hard and interpolated leaves of the adaptive map (issue 6).

    .venv/bin/python -m bench.bench_hard_faces

With Exact Near Walls a query in a hard leaf takes the direct estimate and one in any other leaf
the interpolant, so E steps across their shared faces by the interpolant's error there. On the
box city of bench.report (2 m lattice) this bakes the map at the uniform lattice's cost and
with the add-on's defaults, finds points of hard leaves within 2 cm of a non-hard leaf, and
prints |exact - interpolant| there as fractions of E_open (the step a drop crossing the face
would see). Prints its figures; nothing is asserted.
"""

from __future__ import annotations

import os
import tempfile

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_bench_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import rain_addon  # noqa: E402
from rain_addon import api  # noqa: E402

from bench.options import equal_cost_options  # noqa: E402
from rain_addon.blender import bake_adaptive  # noqa: E402
from rain_addon.physics.sky import open_sky_illuminance  # noqa: E402
from tests.blender.city import build_city  # noqa: E402

#: How far a probe steps across a face, and how many probes to keep.
STEP = 0.02
PROBES = 600


def main() -> None:
    rain_addon.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    lo, hi = (np.asarray(b, float) for b in build_city(sc, seed=0, blocks=3)["bounds"])
    sc.rain.lattice_spacing = 2.0
    p = api.params_from_scene(sc)
    Eo = float(open_sky_illuminance(p.ground_level, p)[0])
    X = lo + np.random.default_rng(0).random((200_000, 3)) * (hi - lo)
    for name, kw in (("at the uniform lattice's cost", equal_cost_options(2.0)),
                     ("the add-on's defaults", {})):
        m = api.run_to_end(bake_adaptive.bake_iter(sc, p, bounds=(lo, hi), **kw))
        h = m.hard(X)
        near = np.zeros(len(X), bool)
        for ax in range(3):
            for sg in (-1.0, 1.0):
                Y = X.copy()
                Y[:, ax] += sg * STEP
                near |= h & ~m.hard(Y)
        idx = np.nonzero(near)[0][:PROBES]
        Ee, Ei = m.sample(X[idx]), m.sample(X[idx], exact=False)
        out = Ee > 0  # points inside geometry (E = 0) are not where drops fall
        j = np.abs(Ee - Ei)[out] / Eo
        print(f"{name}: {int(out.sum())} points of hard leaves within {STEP * 100:g} cm of an "
              f"interpolated leaf: |exact - interpolant| median {np.median(j) * 100:.2f}%, "
              f"90th percentile {np.percentile(j, 90) * 100:.2f}%, max {j.max() * 100:.1f}% of "
              "E_open")
    rain_addon.unregister()


if __name__ == "__main__":
    main()

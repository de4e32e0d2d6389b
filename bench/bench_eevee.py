"""EEVEE against Cycles on the same frame (issue 13): what the streaks add to the final picture,
and the hazed background.

    .venv/bin/python -m bench.bench_eevee [--res 320 180] [--samples 4] [--frame 1]
                                          [--rate 50] [--film-only]

Scene: the batch entry's built-in boxes (rain_addon/demo/boxes.py: ground, boxes, a roof on
posts, a 24 mm camera), rain set up with a bake (api.setup_rain), the set-up's view exposure
(photometry.EXPOSURE_EV). Each engine renders the same frame's final composite to a 32-bit EXR
twice: with the streaks and with them emptied (Scene.rain.use_streaks off); EEVEE once more at
view exposure 0 (which leaves the linear pixels of an EXR as they are in Cycles, and turns off
the luma weighting of EEVEE's film). From the difference D (mean of R, G, B) and the picture
without streaks B, per engine:

- streak pixels: |D| > 0 and |D| > 1% of B;
- what the streaks change: the sum of D (Blender radiance x pixels) over sky pixels (the user's
  layer alpha 0 in Cycles: there B is the same in both engines) and over geometry, and EEVEE /
  Cycles (D = S - alpha B for streak light S and coverage alpha, so over geometry it also
  carries the engines' different lighting of the scene);
- the hazed background B: its mean over the sky and over geometry, EEVEE / Cycles, and the
  largest relative difference of a sky pixel.

Then EEVEE's film on its own: the add-on's streak object and material holding vertical bands
0.5, 1, 1.4, 2 and 3 pixels wide (alpha 0.05, radiance 10) on a transparent film, 64x16 pixels,
16 samples; per band, the summed alpha and light of a row in pixels of the band's alpha and
light (its width if drawn right), in the Combined pass at view exposure 0 and -5 and in the
Transparent pass at -5 (--film-only: this part alone).

Nothing is asserted (tests/blender/test_eevee.py does); the figures go into bench/report.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="rain_bench_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import rain_addon  # noqa: E402
from rain_addon import api  # noqa: E402
from rain_addon.demo.boxes import build_boxes_scene  # noqa: E402

CASES = (("CYCLES", None), ("BLENDER_EEVEE", None), ("BLENDER_EEVEE", 0.0))
BANDS = (0.5, 1.0, 1.4, 2.0, 3.0)


def load(path) -> np.ndarray:
    im = bpy.data.images.load(path)
    w, h = im.size
    a = np.empty(w * h * 4, np.float32)
    im.pixels.foreach_get(a)
    bpy.data.images.remove(im)
    return a.reshape(h, w, 4)


def render(sc, path) -> tuple[np.ndarray, float]:
    sc.render.filepath = path
    t0 = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    return load(path), time.perf_counter() - t0


def sky_mask(sc, path) -> np.ndarray:
    """Pixels where Cycles sees no geometry: the alpha of an uncomposited transparent-film
    render of the user's layers."""
    r = sc.render
    film, comp = r.film_transparent, r.use_compositing
    r.film_transparent, r.use_compositing = True, False
    try:
        return render(sc, path)[0][..., 3] == 0.0
    finally:
        r.film_transparent, r.use_compositing = film, comp


def film_check(tmp) -> None:
    """Bands of BANDS pixels' width through EEVEE's film (see the module's docstring)."""
    from rain_addon.blender import keys, streaks
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    w, h, depth, a, e = 64, 16, 3.0, 0.05, 10.0
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = 36.0                      # the frame is `depth` wide at `depth`
    sc.collection.objects.link(cam)
    sc.camera = cam
    r = sc.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = w, h, 100
    r.engine, r.film_transparent = "BLENDER_EEVEE", True
    r.image_settings.file_format, r.image_settings.color_depth = "OPEN_EXR", "32"
    sc.eevee.taa_render_samples = 16
    sc.world = None
    ob = streaks._object(sc, create=True)
    del sc[keys.STREAKS_OBJECT]               # not driven by the frame handler
    me = ob.data
    n = len(me.polygons)
    px = depth / w
    P = np.zeros((n, 4, 3), np.float32)
    for i, bw in enumerate(BANDS):
        x0 = (-w / 2 + 6 + 12 * i + 0.3 - bw / 2) * px
        x1 = x0 + bw * px
        P[i] = [(x0, -h * px, -depth), (x1, -h * px, -depth), (x1, h * px, -depth),
                (x0, h * px, -depth)]
    alpha, emis = np.zeros(n, np.float32), np.zeros(n, np.float32)
    alpha[:len(BANDS)], emis[:len(BANDS)] = a, e
    me.attributes["position"].data.foreach_set("vector", P.ravel())
    me.attributes[streaks.ALPHA_ATTR].data.foreach_set("value", alpha)
    me.attributes[streaks.EMISSION_ATTR].data.foreach_set("value", emis)
    me.vertices[0].co = me.vertices[0].co
    me.update_tag()
    sc.view_layers[0].eevee.use_pass_transparent = True
    ng = bpy.data.node_groups.new("transparent", "CompositorNodeTree")
    ng.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    ng.links.new(ng.nodes.new("CompositorNodeRLayers").outputs["Transparent"],
                 ng.nodes.new("NodeGroupOutput").inputs[0])
    print(f"\nEEVEE's film, bands of alpha {a} and radiance {e:g}, 16 samples: a row's summed "
          f"alpha / {a} and light / {a * e:g} (right: {', '.join(f'{b:g}' for b in BANDS)})")
    for name, ev, tree in (("Combined, exposure 0", 0.0, None),
                           ("Combined, exposure -5", -5.0, None),
                           ("Transparent pass, exposure -5", -5.0, ng)):
        sc.view_settings.exposure = ev
        sc.compositing_node_group = tree
        r.filepath = os.path.join(tmp, f"film_{ev:g}_{tree is not None}.exr")
        bpy.ops.render.render(write_still=True)
        row = load(r.filepath)[h // 2]
        cov = [row[12 * i:12 * i + 12, 3].sum() / a for i in range(len(BANDS))]
        light = [row[12 * i:12 * i + 12, :3].mean(axis=1).sum() / (a * e)
                 for i in range(len(BANDS))]
        print(f"  {name:<30} alpha " + " ".join(f"{v:6.3f}" for v in cov) + "   light "
              + " ".join(f"{v:6.3f}" for v in light))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--res", type=int, nargs=2, default=(320, 180))
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--frame", type=int, default=1)
    ap.add_argument("--rate", type=float, default=50.0, help="rain rate, mm/h")
    ap.add_argument("--film-only", action="store_true", help="only EEVEE's film on bands")
    a = ap.parse_args(argv)
    rain_addon.register()
    if a.film_only:
        film_check(tempfile.mkdtemp(prefix="rain_bench_eevee_"))
        rain_addon.unregister()
        return
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    build_boxes_scene(sc)
    sc.render.resolution_x, sc.render.resolution_y = a.res
    sc.rain.rain_rate = a.rate
    sc.frame_set(a.frame)
    t0 = time.perf_counter()
    api.setup_rain(sc)
    n = len(api.streaks_for_frame(sc, a.frame)["ids"])
    print(f"set-up with bake: {time.perf_counter() - t0:.1f} s; {a.res[0]}x{a.res[1]}, "
          f"{a.samples} samples (Cycles CPU, no denoising; EEVEE taa_render_samples), frame "
          f"{a.frame}, {a.rate:g} mm/h, {n} streaks, view exposure {sc.view_settings.exposure:g}")
    r = sc.render
    r.image_settings.file_format, r.image_settings.color_depth = "OPEN_EXR", "32"
    sc.cycles.samples = sc.eevee.taa_render_samples = a.samples
    sc.cycles.use_denoising = False
    tmp = tempfile.mkdtemp(prefix="rain_bench_eevee_")
    ev0 = sc.view_settings.exposure
    out = {}
    for eng, ev in CASES:
        r.engine = eng
        sc.view_settings.exposure = ev0 if ev is None else ev
        name = eng if ev is None else f"{eng} at exposure {ev:g}"
        tag = f"{eng}_{'set' if ev is None else ev}"
        sc.rain.use_streaks = True
        F, tf = render(sc, os.path.join(tmp, f"{tag}_rain.exr"))
        sc.rain.use_streaks = False
        B, tb = render(sc, os.path.join(tmp, f"{tag}_bg.exr"))
        out[name] = (F[..., :3].mean(axis=2), B[..., :3].mean(axis=2))
        print(f"{name}: {tf:.1f} s with the streaks, {tb:.1f} s without")
    sc.view_settings.exposure = ev0
    r.engine = "CYCLES"
    sky = sky_mask(sc, os.path.join(tmp, "sky.exr"))
    ref = out["CYCLES"]
    print(f"\n{'':<34}{'streak pixels':>15}{'sum of D':>22}{'hazed background B':>24}")
    print(f"{'engine':<34}{'|D|>0':>7}{'|D|>1%':>8}{'sky':>11}{'geometry':>11}{'sky':>12}"
          f"{'geometry':>12}")
    for name, (F, B) in out.items():
        D = F - B
        print(f"{name:<34}{(np.abs(D) > 0).sum():>7}{(np.abs(D) > 0.01 * B).sum():>8}"
              f"{D[sky].sum():>11.4f}{D[~sky].sum():>11.4f}{B[sky].mean():>12.5f}"
              f"{B[~sky].mean():>12.5f}")
    for name, (F, B) in list(out.items())[1:]:
        rel = np.abs(B[sky] - ref[1][sky]) / ref[1][sky]
        D, Dc = F - B, ref[0] - ref[1]
        print(f"{name} / Cycles: D over the sky {D[sky].sum() / Dc[sky].sum():.3f}, over "
              f"geometry {D[~sky].sum() / Dc[~sky].sum():.3f}; B over the sky "
              f"{B[sky].mean() / ref[1][sky].mean():.4f} (largest pixel difference "
              f"{rel.max() * 100:.2f}%), over geometry {B[~sky].mean() / ref[1][~sky].mean():.4f}")
    film_check(tmp)
    rain_addon.unregister()


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)

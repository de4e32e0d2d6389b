"""Raindrops near the camera: sizes, fall speed, a seeded world-space rain field, streak quads.

Pure numpy, no bpy. Units: diameters in mm where a name says ``_mm`` and in metres otherwise,
speeds in m/s, times in s, positions in world metres, illuminance in lux.

The rain field
--------------
Diameters are split into narrow bins, uniform in fall speed (at most BIN_DV m/s and
BIN_MAX_DD mm wide), so that one velocity per bin, v_b = (wind_x, wind_y, -v(D_b)), moves the
whole bin with an error of at most BIN_DV/2 against the drop's own Atlas speed. A bin's field at
time t is a static field shifted by v_b t. The static field is a lattice of cubic cells (edge
chosen per bin so a cell holds about CELL_TARGET drops); a cell's drops come from a
counter-based hash (splitmix64) of (seed, bin, ix, iy, iz) and the drop's index k in the cell:
no random-number-generator state anywhere, so a frame depends only on the settings, the seed
and the time t = frame / fps. The same id at t + dt is the same drop moved by v_b dt, whatever
the camera does, and the field never repeats (the hash of every cell is different).

A cell with expected count lambda holds floor(lambda) + (u < frac(lambda)) drops (less variance
than Poisson, the same mean), each at a uniform position in the cell with a diameter from the
Marshall-Palmer law truncated to the bin.

Modules: drop_physics (sizes and fall speeds), rain_field (hashing, bins, the drops of hash
cells), drop_culling (the cells and drops a camera resolves), streak_geometry (width, opacity,
quads); their public names are re-exported here. This module makes the drops of one instant
(field_drops) and lights them (streak_layer), both as a StreakLayer.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from . import drop_lighting
from .camera import CameraModel
from .drop_culling import _camera_frame, cells_in_view, expected_count, in_view  # noqa: F401
from .drop_physics import (BIN_DV, BIN_MAX_DD, N0, diameter_for_speed,  # noqa: F401
                           fall_speed, mean_fall_velocity, mp_density, mp_lambda,
                           sample_diameter, size_bins)
from .rain_field import (_D_SALT, CELL_TARGET, FieldBins, _budget_uniform,  # noqa: F401
                         _cell_drops, _diameters, box_drops, cell_hash, drops_of_cells,
                         field_bins, splitmix64, unit_float)
from .streak_geometry import (MIN_WIDTH_PX, streak_opacity, streak_quads,  # noqa: F401
                              streak_width, time_coverage)

#: Under a drop budget the field is thinned before culling to this many times the budget's
#: share of the expected count (so the cost follows the budget, not the rain), then capped.
PRETHIN_HEADROOM = 1.25


@dataclasses.dataclass
class StreakLayer:
    """The drops of one instant that the camera resolves (field_drops) and, once lit
    (streak_layer), what each streak looks like. Arrays hold one row per drop (N)."""

    positions: np.ndarray     # (N, 3) m, world, at the time t (the middle of the shutter)
    velocities: np.ndarray    # (N, 3) m/s
    diameters: np.ndarray     # (N,) m
    ids: np.ndarray           # (N,) uint64: the same drop in every frame
    bins: np.ndarray          # (N,) int32 size bin (FieldBins)
    depth: np.ndarray         # (N,) m in front of the camera
    u_keep: np.ndarray        # (N,) the drops' budget uniforms in [0, 1)
    time: float               # s
    count_total: float        # drops before the budget (int; a float estimate when thinned)
    budget_scale: float       # count_total / N, or 1: the opacity factor of the budget
    # The light, filled in by streak_layer (None before):
    E_R: np.ndarray | None = None        # (N,) lux, E_R_sky + the luminance of E_R_lights
    widths: np.ndarray | None = None     # (N,) m
    opacity: np.ndarray | None = None    # (N,) material alpha, 0..1
    emission: np.ndarray | None = None   # (N, 3) cd/m^2 RGB: k E_R_sky + I_lights / r
    exposure: float | None = None        # s, the shutter time T
    light_source: str | None = None      # 'map', 'open sky' or 'constant'
    E_R_sky: np.ndarray | None = None    # (N,) lux, the sky's part (the map)
    E_R_lights: np.ndarray | None = None  # (N, 3) lux RGB, the scene lights' part
    I_lights: np.ndarray | None = None   # (N, 3) cd/m^2 RGB, the drop's radiance from them
    light_pairs: int = 0                 # drop-light pairs lit (not skipped)

    @classmethod
    def empty(cls, t: float = 0.0, lit: bool = False) -> "StreakLayer":
        """No drops at time t (s); ``lit``: with empty light arrays and a zero exposure."""
        light = {}
        if lit:
            light = dict(E_R=np.zeros(0), widths=np.zeros(0), opacity=np.zeros(0),
                         emission=np.zeros((0, 3)), exposure=0.0, E_R_sky=np.zeros(0),
                         E_R_lights=np.zeros((0, 3)), I_lights=np.zeros((0, 3)))
        return cls(positions=np.zeros((0, 3)), velocities=np.zeros((0, 3)),
                   diameters=np.zeros(0), ids=np.zeros(0, np.uint64),
                   bins=np.zeros(0, np.int32), depth=np.zeros(0), u_keep=np.zeros(0),
                   time=float(t), count_total=0, budget_scale=1.0, **light)

    def as_dict(self) -> dict:
        """The fields as a dict of the same arrays (not copies)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


# --- The drops of one instant ----------------------------------------------------------------

def field_drops(p, cam: CameraModel, t: float, exposure: float = 0.0, shadow=None,
                bins: FieldBins | None = None, timings: dict | None = None,
                budget: int | None = None) -> StreakLayer:
    """All drops of the field at time t (s) whose streak can be resolved by the camera, as a
    StreakLayer without light.

    A drop is kept when its centre is in front of the camera between clip_start and
    min(clip_end, visible_distance(D)), inside the image grown by its streak's half length
    (so a streak entering from outside the frame is drawn), and (with ``shadow``, a
    RainShadow or RainShadowSet) above the highest blocker on its fall column.

    With ``budget``, at most that many drops are kept: those with the smallest budget
    uniforms (the same drops stay chosen from frame to frame); the layer's opacity is then
    scaled by budget_scale = count_total / kept, so its mean contribution is unchanged. When
    the expected count (expected_count) exceeds the budget, the field is thinned before the
    culling to the drops with uniforms below PRETHIN_HEADROOM x budget / expected, so the cost
    follows the budget; count_total is then the thinned count divided by that level (an
    unbiased estimate), and the cap still keeps the smallest uniforms.
    ``timings``, if given, receives the seconds of 'cells', 'generate' and 'cull'.
    """
    clock = time.perf_counter
    t0 = clock()
    bins = field_bins(p) if bins is None else bins
    cam_t, Rinv = _camera_frame(cam)
    RinvT = Rinv.T
    cells, cb = cells_in_view(bins, cam, t, exposure, cam_t, RinvT)
    keep = _prethin_level(bins, cam, exposure, budget)
    t1 = t2 = clock()
    if len(cells) == 0 or keep <= 0.0:
        layer = StreakLayer.empty(t)
    else:
        # Thin in advance by each drop's budget uniform (exact subset semantics are kept: the
        # budget's drops are those with the smallest uniforms, all below the thinning level).
        cell_drops = _cell_drops(p, bins, cells, cb, t, keep, filter_keep=False)
        t2 = clock()
        layer = _resolved(bins, cam, (cam_t, RinvT), cell_drops, t, exposure, keep, shadow,
                          budget)
    if timings is not None:
        timings.update(cells=t1 - t0, generate=t2 - t1, cull=clock() - t2)
    return layer


def _prethin_level(bins: FieldBins, cam: CameraModel, exposure: float,
                   budget: int | None) -> float:
    """The budget uniform below which drops are made at all: 1 without a budget, 0 for a
    budget of 0, else PRETHIN_HEADROOM x budget / expected count (at most 1)."""
    if budget is None:
        return 1.0
    if budget <= 0:
        return 0.0
    n_est = expected_count(bins, cam, exposure)
    return min(1.0, PRETHIN_HEADROOM * budget / n_est) if n_est > 0 else 1.0


def _resolved(bins: FieldBins, cam: CameraModel, frame, cell_drops, t: float, exposure: float,
              keep: float, shadow, budget: int | None) -> StreakLayer:
    """The StreakLayer of the drops of the candidate cells (``cell_drops``, from _cell_drops)
    that the camera (``frame``: its translation and inverse rotation, transposed) resolves,
    under the rain shadow and the budget."""
    X, ids, b, hd, (k, row, lam_c) = cell_drops
    speeds = np.linalg.norm(bins.velocity, axis=1)
    D = _diameters(bins, hd, b)
    half = (0.5 * exposure * speeds)[b]
    half += D
    idx, depth = in_view(cam, X, D, half, *frame)
    # The budget uniforms of the drops in view; with a thinned field only those below
    # the thinning level exist (the test _cell_drops leaves to here: the same drops).
    u = _budget_uniform(np.take(hd, idx), np.take(k, idx), np.take(lam_c, np.take(row, idx)))
    idx, u, total = _kept(idx, u, keep, shadow, X, b, budget)
    scale = total / len(idx) if len(idx) and total > len(idx) else 1.0
    P = np.empty((len(idx), 3))
    for j in range(3):
        np.take(X[j], idx, out=P[:, j])
    b = np.take(b, idx)
    return StreakLayer(positions=P, velocities=np.take(bins.velocity, b, axis=0),
                       diameters=np.take(D, idx), ids=np.take(ids, idx),
                       bins=b.astype(np.int32), depth=np.take(depth, idx), u_keep=u,
                       time=float(t), count_total=total, budget_scale=scale)


def _kept(idx, u, keep: float, shadow, X, b, budget: int | None):
    """Of the drops in view (indices idx, budget uniforms u): those below the thinning level
    ``keep``, open to the sky (``shadow``; positions X as rows, bins b) and, of those, the
    ``budget`` with the smallest uniforms. Returns their indices, uniforms and the count
    before the budget (estimated from a thinned field)."""
    if keep < 1.0:
        sel = np.nonzero(u < keep)[0]
        if len(sel) < len(idx):
            idx, u = np.take(idx, sel), np.take(u, sel)
    if shadow is not None and len(idx):
        keep_s = shadow.is_open(np.take(X, idx, axis=1).T, np.take(b, idx))
        if not keep_s.all():
            sel = np.nonzero(keep_s)[0]
            idx, u = np.take(idx, sel), np.take(u, sel)
    n_in = len(idx)
    # Drops before the budget: counted, or estimated from the thinned field.
    total = n_in if keep >= 1.0 else n_in / keep
    if budget is not None and n_in > budget:
        # The budget's subset: the drops with the smallest own uniforms (coherent).
        sel = np.nonzero(u <= np.partition(u, budget - 1)[budget - 1])[0]
        if len(sel) > budget:              # ties at the threshold (32-bit uniforms)
            sel = np.sort(np.argpartition(u, budget - 1)[:budget])
        idx, u = np.take(idx, sel), np.take(u, sel)
    return idx, u, total


# --- Lighting the streaks --------------------------------------------------------------------

def streak_layer(p, cam: CameraModel, t: float, exposure: float, shadow=None,
                 sample_E=None, sky_E=None, bins: FieldBins | None = None,
                 timings: dict | None = None, lights=None,
                 light_visibility=None) -> StreakLayer:
    """The drops of one instant with everything a renderer needs: field_drops' StreakLayer
    (with the settings' drop budget) with its light filled in.

    ``sample_E(points) -> lux`` gives E_R (the ambient-light map); ``sky_E(z) -> lux`` is the
    fall-back without a map. PHYSICAL: E_R per drop ('PER_DROP') or one value at the centroid
    of the frame's drops ('CENTER', the paper's single value), r = drop_reflectance.
    CONVENTIONAL (paper Fig. 5b): E_R = sky_illuminance everywhere, r = 0.5 and no time
    coverage (opacity = min(1, 0.5 (D / width) budget_scale)): the earlier method's bright lines.

    ``lights`` (physics.lights.Light, PHYSICAL only) add their part per drop
    (drop_lighting.drop_light, skipped under p.light_threshold; ``light_visibility(i, points)``
    gives light i's visible fraction): a streak emits k E_R_sky + I_lights / r, so at its
    alpha a r D / width it adds its sky light as the paper has it, and the light the drop
    scatters from the lamps (the phase function times E) in full.
    """
    drops = field_drops(p, cam, t, exposure, shadow, bins, timings, budget=int(p.drop_budget))
    t1 = time.perf_counter()
    total, scale = drops.count_total, drops.budget_scale
    P, D = drops.positions, drops.diameters
    speed = np.sqrt(np.einsum("ij,ij->i", drops.velocities, drops.velocities))
    E, r, source = _drop_light(p, P, D, sample_E, sky_E)
    lit = drop_lighting.DropLight.none(len(D))
    if lights and p.method == "PHYSICAL":
        lit = drop_lighting.drop_light(lights, P, cam.position, E, float(p.light_threshold),
                                       light_visibility)
    emission = np.repeat((float(p.drop_k) * E)[:, None], 3, axis=1)
    if r > 0.0 and lit.pairs:
        emission += lit.I / r
    W = streak_width(cam, P, D, depth=drops.depth)
    layer = dataclasses.replace(
        drops, E_R=E + lit.Y if lit.pairs else E, widths=W,
        opacity=streak_opacity(D, speed, W, exposure, r, scale,
                               coverage=p.method != "CONVENTIONAL"),
        emission=emission, count_total=total, budget_scale=scale,
        exposure=float(exposure), light_source=source, E_R_sky=E, E_R_lights=lit.E,
        I_lights=lit.I, light_pairs=lit.pairs)
    if timings is not None:
        timings.update(light=time.perf_counter() - t1)
    return layer


def _drop_light(p, P: np.ndarray, D: np.ndarray, sample_E, sky_E):
    """E_R (N,) lux of the drops at P (N, 3), the reflectance r and where E_R came from
    ('map', 'open sky' or 'constant'); see streak_layer."""
    if p.method == "CONVENTIONAL":
        return np.full(len(D), float(p.sky_illuminance)), 0.5, "constant"
    r = float(p.drop_reflectance)
    if p.streak_light == "CENTER" and len(D):
        Q = P.mean(axis=0, keepdims=True)
    else:
        Q = P
    if sample_E is not None:
        E, source = np.asarray(sample_E(Q), np.float64), "map"
    elif sky_E is not None:
        E, source = np.asarray(sky_E(Q[:, 2]), np.float64), "open sky"
    else:
        E, source = np.full(len(Q), float(p.sky_illuminance)), "constant"
    if len(E) != len(D):
        E = np.full(len(D), float(E[0]) if len(E) else 0.0)
    return E, r, source

"""The light a drop gets from the scene's lights, and how bright that makes it (pure numpy).

For drops at P (N, 3) seen from a camera at C, and lights i (physics/lights.py):

    E_lights = sum_i V_i E_i c_i                      (N, 3) lux, per colour channel
    I_lights = sum_i V_i E_i c_i p(Theta_i)           (N, 3) cd/m^2, the drop's radiance

E_i is the light's unoccluded illuminance at the drop (lights.illuminance times
LUMINOUS_EFFICACY: the world's and the map's lux scale), c_i its linear colour, V_i in [0, 1]
the visible fraction (shadow rays, from the caller's ``visibility``), and p the water sphere's
phase function (drop_phase.py) at the scattering angle Theta_i between the light's direction of
travel and the direction from the drop to the camera.

Skipping: at each drop the lights whose unoccluded shares are smallest are left out while their
sum stays within ``threshold`` x E_R, E_R being the drop's sky illuminance plus every light's
unoccluded share (luminances, Rec.709 Y). So the lights skipped at a drop change its E_R by at
most that fraction: the same kind of bound as the map's tolerance, a fraction of the light the
drop is lit by. A light that adds nothing (zero power, outside its cone, behind an area light)
is always skipped, and no shadow ray is cast for a skipped pair. The rule exactly: sort a
drop's shares by (value, light index); the skipped ones are the longest prefix whose running
sum is <= threshold x E_R, and every zero share (most drops need no sort: see _skipped_rows).

The work per frame: the shares as rows per light (L, N); a light is evaluated only over the
groups of GROUP consecutive drops whose bounding balls it can reach (lights.misses: 0 there
exactly, so the numbers do not depend on the grouping or the drops' order); each drop's sums
over the lights in a fixed order, without BLAS.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .drop_phase import phase
from .lights import LUMA, Light, illuminance_rows, misses_many
from .photometry import LUMINOUS_EFFICACY

#: Points per group whose bounding ball decides whether a light is evaluated there.
GROUP = 32
#: Points per block of an area light's float64 work (its arrays stay small: numpy's
#: temporaries of more than 128 KiB cost fresh pages from the system each time).
BLOCK = 4096
#: A light is evaluated over the groups it reaches only where they are fewer than this share
#: of all (else gathering them costs more than the points it spares).
SPARSE = 0.25


@dataclasses.dataclass
class DropLight:
    """The lights' part of the streak light of N drops."""

    E: np.ndarray         # (N, 3) lux per channel
    I: np.ndarray         # (N, 3) cd/m^2 per channel, the drops' radiance toward the camera
    Y: np.ndarray         # (N,) lux, E's luminance (Rec.709)
    pairs: int = 0        # drop-light pairs that reached the visibility test
    skipped: int = 0      # pairs left out by the threshold (or adding nothing)

    @classmethod
    def none(cls, n: int) -> "DropLight":
        return cls(E=np.zeros((n, 3)), I=np.zeros((n, 3)), Y=np.zeros(n))


def unoccluded(lights, P: np.ndarray) -> np.ndarray:
    """(N, L) lux of white light: each light's unoccluded share at points P (float64)."""
    PT = np.ascontiguousarray(np.asarray(P, np.float64).reshape(-1, 3).T)
    return _shares(lights, PT, None)[0].T


def _shares(lights, PT: np.ndarray, view, origin=None, out=None):
    """(E, C, live): the unoccluded shares E (L, N) lux of white light at points PT (3, N)
    taken from ``origin`` (None: the world's), in PT's dtype, and with the unit directions
    ``view`` (3, N) from the points to the camera the cosines C (L, N) of the scattering
    angles (each light's direction of travel against the view; None without); live, the
    lights that reach any point (the others' rows are 0).
    A light is evaluated only over the groups of GROUP points it can reach (lights.misses of
    their bounding balls; 0 elsewhere, exactly its value) when they are few (SPARSE), an area
    light in blocks of BLOCK points."""
    n = PT.shape[1]
    if out is None:
        E = np.zeros((len(lights), n), PT.dtype)
        C = None if view is None else np.zeros(E.shape, PT.dtype)
    else:
        E, C = out
        E[:] = 0.0
        C[:] = 0.0
    live = []
    if n == 0:
        return E, C, live
    # The balls in float64 (of points exactly as PT has them): they hold every point.
    centres, radii = _group_balls(PT.astype(np.float64, copy=False))
    reaches = ~misses_many(lights, centres, radii, origin)
    for i, light in enumerate(lights):
        reach = reaches[i]
        if not reach.any():
            continue
        live.append(i)
        idx = None
        if reach.mean() < SPARSE:     # the points of the groups it reaches, in order
            idx = (np.flatnonzero(reach)[:, None] * GROUP + np.arange(GROUP)).ravel()
            idx = idx[idx < n] if reach[-1] else idx
        m = n if idx is None else len(idx)
        step = BLOCK if light.kind == "AREA" and PT.dtype == np.float64 else m
        for s in range(0, m, step):
            cols = slice(s, s + step) if idx is None else idx[s:s + step]
            e, w = illuminance_rows(light, PT[:, cols], origin)
            if idx is None:
                np.multiply(e, LUMINOUS_EFFICACY, out=E[i, cols])
            else:
                E[i, cols] = e * LUMINOUS_EFFICACY
            if view is not None:
                v = view[:, cols]
                w[0] *= v[0]
                w[0] += w[1] * v[1]
                w[0] += w[2] * v[2]
                if idx is None:
                    np.negative(w[0], out=C[i, cols])
                else:
                    C[i, cols] = -w[0]
    return E, C, live


def _group_balls(PT: np.ndarray):
    """Centres (3, G) and radii (G,) of balls holding each group of GROUP consecutive points
    (the drops come cell by cell: neighbours in the list are mostly near in space)."""
    starts = np.arange(0, PT.shape[1], GROUP)
    lo, hi = np.minimum.reduceat(PT, starts, axis=1), np.maximum.reduceat(PT, starts, axis=1)
    return 0.5 * (lo + hi), 0.5 * np.sqrt(((hi - lo) ** 2).sum(axis=0))


def skipped(E: np.ndarray, E_sky: np.ndarray, threshold: float) -> np.ndarray:
    """(N, L) True where a light is left out at a drop: its share E (N, L) (luminance, lux) is
    among the smallest whose running sum stays within threshold x (E_sky + sum of E), and
    wherever a share is 0."""
    E = np.asarray(E, np.float64)
    return _skipped_rows(np.ascontiguousarray(E.T), E_sky, threshold).T


def _skipped_rows(Y: np.ndarray, E_sky, threshold: float) -> np.ndarray:
    """``skipped`` of shares as rows per light, Y (L, N) -> (L, N). Where the shares at or
    below the limit threshold x total add up to less than it (most drops) they are exactly
    the skipped ones; the other drops sort their shares."""
    L, n = Y.shape
    total = np.array(E_sky, np.float64).reshape(-1) + (Y.sum(axis=0) if L else 0.0)
    lim = (float(threshold) * total).astype(Y.dtype)
    skip = Y <= lim
    # (Y * skip: the same row-by-row sum as ``where=skip``, which numpy runs far slower)
    small = (Y * skip).sum(axis=0) if L else np.zeros(n, Y.dtype)
    # Far beyond the rounding of a running sum of L shares (float64 1e-12, float32 1e-5), so
    # a drop taken as easy is one whose sorted running sum stays within the limit too.
    margin = 1e-12 if Y.dtype == np.float64 else 1e-5
    hard = np.flatnonzero(small > lim * (1.0 - margin))
    if len(hard):
        # Two shares in (0, limit] (the usual hard case): the smaller goes (the lower index
        # at a tie), the larger only if their sum fits. More: sort.
        cand = skip[:, hard] & (Y[:, hard] > 0.0)
        two = cand.sum(axis=0) == 2
        cols = hard[two]
        if len(cols):
            c2 = cand[:, two]
            j = np.argmin(np.where(c2, Y[:, cols], np.inf), axis=0)
            c2[j, np.arange(len(cols))] = False              # the other one, the larger
            skip[:, cols] &= ~(c2 & (small[cols] > lim[cols]))
        rest = hard[~two]
        if len(rest):
            skip[:, rest] = _sorted_rule(np.ascontiguousarray(Y[:, rest].T), lim[rest]).T
    return skip


def _sorted_rule(E: np.ndarray, lim: np.ndarray) -> np.ndarray:
    """The rule by sorting: (N, L) shares, (N,) limits."""
    order = np.argsort(E, axis=1, kind="stable")
    run = np.cumsum(np.take_along_axis(E, order, axis=1), axis=1)
    k = (run <= lim[:, None]).sum(axis=1)                            # a prefix: run grows
    # The k-th smallest share and its light (ties in the stable order, by light index).
    rows = np.arange(len(E))
    last = order[rows, np.maximum(k - 1, 0)]
    t = np.where(k > 0, E[rows, last], -np.inf)
    idx = np.arange(E.shape[1])[None, :]
    out = (E < t[:, None]) | ((E == t[:, None]) & (idx <= last[:, None]))
    return out | (E <= 0.0)


def drop_light(lights: list[Light], P, camera_position, E_sky, threshold: float,
               visibility=None) -> DropLight:
    """The lights' part of the light of drops at P (N, 3) seen from camera_position, with the
    drops' sky illuminance E_sky (N,) lux for the skipping rule. ``visibility(i, points)`` ->
    (n,) visible fractions of light i at those points (world, float64; None: nothing blocks).
    The shares, the rule and the sums run in float32 on the drops' offsets from the camera
    (metres: 1e-7 of them; the streaks' attributes are float32), E and I come back float64."""
    P = np.asarray(P, np.float64).reshape(-1, 3)
    n = len(P)
    if n == 0 or not lights:
        return DropLight.none(n)
    cam = np.asarray(camera_position, np.float64).reshape(3)
    PT = np.ascontiguousarray((P - cam).T, np.float32)     # (3, N) offsets
    view = -PT / np.maximum(np.sqrt(PT[0] ** 2 + PT[1] ** 2 + PT[2] ** 2), 1e-12)
    rows = _frame_rows(len(lights), n)
    E, cos_theta, live = _shares(lights, PT, view, cam, rows[:2])
    # The rule over the lights that reach a drop (the others' 0 shares change no sum).
    skip = np.ones(E.shape, bool)
    if live:
        Y = rows[2][:len(live)]                             # E[live] * luminance, row by row
        for j, i in enumerate(live):
            np.multiply(E[i], _luma(lights[i].color), out=Y[j])
        skip[live] = _skipped_rows(Y, E_sky, threshold)
    sums, pairs = _kept_sums(lights, np.ascontiguousarray(P.T), E, cos_theta, skip, visibility)
    if not sums:
        return dataclasses.replace(DropLight.none(n), skipped=len(lights) * n)
    groups = [(np.asarray(colour, np.float64), e, ep) for colour, (e, ep) in sums.items()]
    Y = np.zeros(n)
    for c, e, _ in groups:
        Y += e * _luma(c)
    return DropLight(E=_by_channel([(c, e) for c, e, _ in groups]),
                     I=_by_channel([(c, ep) for c, _, ep in groups]), Y=Y,
                     pairs=pairs, skipped=len(lights) * n - pairs)


#: The shares', cosines' and luminances' rows of the last frames, (3, L, capacity) float32:
#: reused, so a frame takes no fresh pages from the system for them.
_ROWS: list = [np.zeros((3, 0, 0), np.float32)]


def _frame_rows(L: int, n: int):
    """Views (L, n) of the reused rows for one frame's shares, cosines and luminances."""
    buf = _ROWS[0]
    if buf.shape[1] < L or buf.shape[2] < n:
        buf = np.zeros((3, max(L, buf.shape[1]), max(n, int(1.25 * buf.shape[2]))), np.float32)
        _ROWS[0] = buf
    return buf[0, :L, :n], buf[1, :L, :n], buf[2, :L, :n]


def _kept_sums(lights, PT, E, cos_theta, skip, visibility):
    """({colour: (V E, V E p(Theta)) (N,) each, summed over the kept pairs of the lights of
    that colour in the lights' order}, pairs kept), in E's dtype. The caller multiplies by the
    colours: explicit sums, the same in any process, and no BLAS threads woken (they spin on
    after a product) for an (N, L) @ (L, 3). The kept drops go to ``visibility`` as world
    points (n, 3) column-major (views of PT's (3, n) rows, float64): the look-ups' per-axis
    work runs down contiguous columns (half the time of 3-wide rows)."""
    sums: dict = {}
    pairs, n, dt = 0, PT.shape[1], E.dtype
    vis = _visible(visibility, PT)
    for i in range(len(lights)):
        keep = np.flatnonzero(~skip[i])
        if not len(keep):
            continue
        pairs += len(keep)
        colour = tuple(lights[i].color)
        if colour not in sums:
            sums[colour] = (np.zeros(n, dt), np.zeros(n, dt))
        tot_e, tot_ep = sums[colour]
        if len(keep) == n:
            e = E[i] if vis is None else E[i] * np.asarray(vis(i, None), dt)
            tot_e += e
            tot_ep += e * phase(cos_theta[i])
        elif 2 * len(keep) > n:       # most drops: whole rows, 0 at the skipped pairs
            V = np.zeros(n, dt)
            V[keep] = 1.0 if vis is None else vis(i, keep)
            e = E[i] * V
            tot_e += e
            tot_ep += e * phase(cos_theta[i])
        else:
            e = E[i].take(keep)
            if vis is not None:
                e *= np.asarray(vis(i, keep), dt)
            tot_e[keep] += e
            tot_ep[keep] += e * phase(cos_theta[i].take(keep))
    return sums, pairs


def _visible(visibility, PT):
    """``(i, keep) -> fractions`` of light i at the drops keep (indices, None: all) of PT
    (3, N): through ``visibility.frame(points).at`` (every light read at once) when the caller
    offers it, else ``visibility(i, points)``; None without visibility."""
    if visibility is None:
        return None
    if hasattr(visibility, "frame"):
        return visibility.frame(PT.T).at
    return lambda i, keep: visibility(i, PT.T if keep is None else _columns(PT, keep))


def _columns(PT: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """The points keep of PT (3, N) as (n, 3) column-major (row by row: numpy's take along
    the second axis of a (3, N) is half again slower)."""
    out = np.empty((3, len(keep)), PT.dtype)
    for c in range(3):
        np.take(PT[c], keep, out=out[c])
    return out.T


def _luma(colour) -> float:
    """Rec.709 luminance of a linear colour (3,)."""
    return float(LUMA @ np.asarray(colour, np.float64))


def _by_channel(terms) -> np.ndarray:
    """sum of colour (3,) times row (N,) over terms, as (N, 3), channel by channel."""
    out = np.empty((3, len(terms[0][1])), terms[0][1].dtype)
    for ch in range(3):
        np.multiply(terms[0][1], float(terms[0][0][ch]), out=out[ch])
        for c, row in terms[1:]:
            out[ch] += row * float(c[ch])
    return np.ascontiguousarray(out.T, np.float64)


def strength_and_colour(emission) -> tuple[np.ndarray, np.ndarray]:
    """Emission (N, 3) as its largest channel (N,) times a colour (N, 3) with that channel 1:
    exactly white (1, 1, 1) where the channels are equal (a streak lit by the sky alone)."""
    E = np.asarray(emission, np.float64).reshape(-1, 3)
    m = E.max(axis=1)
    rgb = np.where(m[:, None] > 0, E / np.where(m > 0, m, 1.0)[:, None], 1.0)
    return m, rgb

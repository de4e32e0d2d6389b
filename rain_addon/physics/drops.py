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
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .camera import CameraModel

#: Marshall & Palmer (1948) intercept, m^-3 mm^-1.
N0 = 8000.0
#: Widest fall-speed spread inside one diameter bin (m/s): per-drop speed error <= BIN_DV / 2.
BIN_DV = 0.25
#: Widest diameter bin (mm): bounds the culling waste of a bin's far distance.
BIN_MAX_DD = 0.5
#: Mean drops per hash cell.
CELL_TARGET = 8.0
#: Smallest on-screen streak width, in pixels (thinner drops are widened and made fainter).
MIN_WIDTH_PX = 1.0
#: Under a drop budget the field is thinned before culling to this many times the budget's
#: share of the expected count (so the cost follows the budget, not the rain), then capped.
PRETHIN_HEADROOM = 1.25

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_C1 = np.uint64(0xBF58476D1CE4E5B9)
_C2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31 = np.uint64(30), np.uint64(27), np.uint64(31)


# --- Drop sizes and speeds -------------------------------------------------------------------

def mp_lambda(rain_rate) -> np.ndarray:
    """Marshall-Palmer slope Lambda = 4.1 R^-0.21 (1/mm), R in mm/h (> 0)."""
    return 4.1 * np.asarray(rain_rate, np.float64) ** -0.21


def mp_density(rain_rate: float, d0_mm, d1_mm) -> np.ndarray:
    """Drops per m^3 with diameters in [d0, d1] mm: N0/Lambda (e^-Lambda d0 - e^-Lambda d1)."""
    if rain_rate <= 0.0:
        return np.zeros(np.broadcast(np.asarray(d0_mm), np.asarray(d1_mm)).shape)
    lam = float(mp_lambda(rain_rate))
    return N0 / lam * (np.exp(-lam * np.asarray(d0_mm, np.float64))
                       - np.exp(-lam * np.asarray(d1_mm, np.float64)))


def fall_speed(d_mm) -> np.ndarray:
    """Terminal fall speed (m/s) of Atlas, Srivastava & Sekhon (1973), clipped at 0:
    v = 9.65 - 10.3 exp(-0.6 D), D in mm (sea-level air)."""
    return np.maximum(0.0, 9.65 - 10.3 * np.exp(-0.6 * np.asarray(d_mm, np.float64)))


def diameter_for_speed(v) -> np.ndarray:
    """Inverse of fall_speed for 0 <= v < 9.65 m/s (mm)."""
    return -np.log((9.65 - np.asarray(v, np.float64)) / 10.3) / 0.6


def size_bins(d_min_mm: float, d_max_mm: float) -> np.ndarray:
    """Bin edges (mm) from d_min to d_max, uniform in fall speed, at most BIN_DV m/s and
    BIN_MAX_DD mm wide."""
    v0, v1 = float(fall_speed(d_min_mm)), float(fall_speed(d_max_mm))
    n = max(1, int(np.ceil((v1 - v0) / BIN_DV - 1e-9)))
    inner = diameter_for_speed(np.linspace(v0, v1, n + 1)[1:-1]) if n > 1 else np.zeros(0)
    edges = np.concatenate([[d_min_mm], inner[inner > d_min_mm], [d_max_mm]])
    out = [edges[0]]
    for e in edges[1:]:
        k = int(np.ceil((e - out[-1]) / BIN_MAX_DD - 1e-9))
        out.extend(np.linspace(out[-1], e, k + 1)[1:])
    return np.asarray(out)


def sample_diameter(u, lam: float, d0, d1) -> np.ndarray:
    """Inverse CDF of exp(-lam D) truncated to [d0, d1] (mm) at uniforms u in [0, 1)."""
    u = np.asarray(u, np.float64)
    a = np.exp(-lam * np.asarray(d0, np.float64))
    b = np.exp(-lam * np.asarray(d1, np.float64))
    return -np.log(a - u * (a - b)) / lam


def mean_fall_velocity(p) -> np.ndarray:
    """Velocity (m/s) of the drops one sees, weighted by N(D) D^3 (the near region of a drop
    reaches to a depth proportional to D, so its volume grows as D^3): the direction the
    rain-shadow map is baked along."""
    d = np.linspace(p.drop_min_diameter, p.drop_max_diameter, 512)
    lam = float(mp_lambda(max(p.rain_rate, 1e-6)))
    w = np.exp(-lam * d) * d ** 3
    v = float((fall_speed(d) * w).sum() / w.sum())
    return np.array([p.wind[0], p.wind[1], -v])


# --- Counter-based hashing -------------------------------------------------------------------

def splitmix64(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = np.asarray(x, np.uint64) + _GOLDEN
        if z.ndim == 0:
            z = (z ^ (z >> _S30)) * _C1
            z = (z ^ (z >> _S27)) * _C2
            return z ^ (z >> _S31)
        # The same operations in place (two buffers instead of nine temporaries).
        s = np.right_shift(z, _S30)
        z ^= s
        z *= _C1
        np.right_shift(z, _S27, out=s)
        z ^= s
        z *= _C2
        np.right_shift(z, _S31, out=s)
        z ^= s
        return z


def _u64(a) -> np.ndarray:
    return np.asarray(a).astype(np.int64).view(np.uint64)


def cell_hash(seed: int, bin_index, ijk: np.ndarray) -> np.ndarray:
    """uint64 key of cells (N, 3) int64; ``bin_index`` a scalar or one per cell."""
    h = splitmix64(np.uint64(seed) ^ np.uint64(0xA0761D6478BD642F))
    h = splitmix64(h ^ _u64(np.broadcast_to(bin_index, (len(ijk),))))
    ijk = _u64(ijk)
    h = splitmix64(h ^ ijk[:, 0])
    h = splitmix64(h ^ ijk[:, 1])
    return splitmix64(h ^ ijk[:, 2])


def unit_float(h: np.ndarray, bits: int = 53, shift: int = 11) -> np.ndarray:
    """Uniform [0, 1) from ``bits`` bits of h starting at bit ``shift``."""
    if bits <= 32:
        # Through uint32 (the same integers, exactly): numpy converts uint64 to float64
        # an order of magnitude slower than uint32.
        v = (h >> np.uint64(shift)).astype(np.uint32) if shift else h.astype(np.uint32)
        if bits < 32:
            v &= np.uint32((1 << bits) - 1)
        out = v.astype(np.float64)
        out *= 1.0 / (1 << bits)
        return out
    mask = np.uint64((1 << bits) - 1)
    return ((h >> np.uint64(shift)) & mask).astype(np.float64) * (1.0 / (1 << bits))


# --- Bins of the field -----------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class FieldBins:
    """The bins of one rain field: edges (mm), densities (m^-3), cell edges (m), velocities."""

    edges: np.ndarray      # (B+1,) mm
    density: np.ndarray    # (B,) drops per m^3
    cell: np.ndarray       # (B,) m
    velocity: np.ndarray   # (B, 3) m/s
    lam: float             # Marshall-Palmer Lambda, 1/mm


_BINS_CACHE: dict = {}


def field_bins(p) -> FieldBins:
    """The bins of the settings' rain field (cached: the same settings give the same bins)."""
    key = (float(p.rain_rate), float(p.drop_min_diameter), float(p.drop_max_diameter),
           tuple(float(w) for w in p.wind))
    fb = _BINS_CACHE.get(key)
    if fb is None:
        if len(_BINS_CACHE) > 32:
            _BINS_CACHE.clear()
        fb = _BINS_CACHE[key] = _field_bins(p)
    return fb


def _field_bins(p) -> FieldBins:
    edges = size_bins(p.drop_min_diameter, p.drop_max_diameter)
    if p.rain_rate <= 0:
        dens = np.zeros(len(edges) - 1)
        lam = 1.0
    else:
        lam = float(mp_lambda(p.rain_rate))
        dens = mp_density(p.rain_rate, edges[:-1], edges[1:])
    with np.errstate(divide="ignore"):
        cell = np.where(dens > 0, np.cbrt(CELL_TARGET / np.maximum(dens, 1e-300)), np.inf)
    # One speed per bin: the mid speed of the bin's speed range (error <= BIN_DV / 2).
    vb = 0.5 * (fall_speed(edges[:-1]) + fall_speed(edges[1:]))
    # Rounded so that a last-bit difference of exp/cbrt between CPUs cannot move the lattice
    # or the drops (the field must be the same on every machine of a render farm).
    cell = np.round(cell, 6)
    vb = np.round(vb, 9)
    vel = np.stack([np.full_like(vb, p.wind[0]), np.full_like(vb, p.wind[1]), -vb], axis=1)
    return FieldBins(edges=edges, density=dens, cell=cell, velocity=vel, lam=lam)


# --- Culling against the camera --------------------------------------------------------------

def _inv3(R: np.ndarray) -> np.ndarray:
    """Inverse of a 3x3 matrix by its adjugate (np.linalg.inv goes through LAPACK, whose
    thread start-up costs milliseconds on a busy machine)."""
    a, b, c = R[0]
    d, e, f = R[1]
    g, h, i = R[2]
    adj = np.array([[e * i - f * h, c * h - b * i, b * f - c * e],
                    [f * g - d * i, a * i - c * g, c * d - a * f],
                    [d * h - e * g, b * g - a * h, a * e - b * d]])
    return adj / (a * adj[0, 0] + b * adj[1, 0] + c * adj[2, 0])


def _camera_frame(cam: CameraModel):
    M = np.asarray(cam.matrix, np.float64)
    return M[:3, 3], _inv3(M[:3, :3])


def _apply(P: np.ndarray, t: np.ndarray, RT: np.ndarray) -> np.ndarray:
    """(P - t) @ RT without BLAS (a 3-wide matmul is cheaper as column operations)."""
    return _apply_rows(np.ascontiguousarray(np.asarray(P).T), t, RT).T


def _apply_rows(X: np.ndarray, t: np.ndarray, RT: np.ndarray) -> np.ndarray:
    """The same on points stored as rows (3, N): returns (3, N) camera coordinates."""
    x = X[0] - t[0]
    y = X[1] - t[1]
    z = X[2] - t[2]
    out = np.empty_like(X)
    for j in range(3):
        np.multiply(x, RT[0, j], out=out[j])
        out[j] += y * RT[1, j]
        out[j] += z * RT[2, j]
    return out


def _far_limit(cam: CameraModel, d_m) -> np.ndarray:
    return np.minimum(cam.visible_distance(d_m), cam.clip_end)


def _cells_near(cam: CameraModel, cell, shift, near: float, far, pad, cam_t: np.ndarray,
                RinvT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cells that may hold points of the frustum [near, far_b] grown by pad_b metres, for
    several lattices b at once (edge cell[b], displaced by shift[b]): integer cells (N, 3) and
    the lattice index (N,) of each."""
    cell, far, pad = (np.atleast_1d(np.asarray(a, np.float64)) for a in (cell, far, pad))
    shift = np.asarray(shift, np.float64).reshape(-1, 3)
    x0, x1, y0, y1 = cam.frame
    R = np.asarray(cam.matrix, np.float64)[:3, :3]
    rays = np.array([[x, y, -1.0] for x in (x0, x1) for y in (y0, y1)]) @ R.T  # unit depth
    ends = np.concatenate([np.broadcast_to(near * rays, (len(far), 4, 3)),
                           far[:, None, None] * rays[None]], axis=1) + cam_t    # (B, 8, 3)
    lo = np.floor((ends.min(axis=1) - pad[:, None] - shift) / cell[:, None]).astype(np.int64)
    hi = np.floor((ends.max(axis=1) + pad[:, None] - shift) / cell[:, None]).astype(np.int64)
    n = hi - lo + 1
    if np.prod(n.astype(np.float64), axis=1).sum() > 5e7:
        raise MemoryError("rain field query too large")
    # The candidate cells as rows (3, M): per-axis arithmetic on contiguous arrays.
    grids = [np.indices(tuple(int(v) for v in n[b])).reshape(3, -1) + lo[b][:, None]
             for b in range(len(far))]
    which = np.repeat(np.arange(len(far)), [g.shape[1] for g in grids])
    G = np.concatenate(grids, axis=1)
    sc = cell[which]
    X = np.empty(G.shape)
    for j in range(3):                     # (g + 0.5) * cell + shift, cell centres
        np.add(G[j], 0.5, out=X[j])
        X[j] *= sc
        X[j] += np.take(shift[:, j], which)
    c = _apply_rows(X, cam_t, RinvT)
    depth = -c[2]
    r = 0.5 * np.sqrt(3.0) * sc + pad[which]
    ok = (depth >= near - r) & (depth <= far[which] + r)
    ok &= (c[0] - x1 * depth) <= r * np.hypot(1.0, x1)
    ok &= (x0 * depth - c[0]) <= r * np.hypot(1.0, x0)
    ok &= (c[1] - y1 * depth) <= r * np.hypot(1.0, y1)
    ok &= (y0 * depth - c[1]) <= r * np.hypot(1.0, y0)
    sel = np.nonzero(ok)[0]
    return np.ascontiguousarray(np.take(G, sel, axis=1).T), np.take(which, sel)


def _expand(ch: np.ndarray, lam: np.ndarray, keep: float = 1.0):
    """Drops of cells with expected counts lam (one per cell): floor(lam) + (u < frac(lam))
    each. Returns per drop its cell row, id hash and index k in the cell. With keep < 1 only
    the indices k < keep * lam are made: the others cannot pass the budget (see
    _budget_uniform), so thinning costs nothing for the drops it removes."""
    base = np.floor(lam)
    counts = (base + (unit_float(splitmix64(ch ^ np.uint64(0x632BE59BD9B4E019)))
                      < lam - base)).astype(np.int64)
    if keep < 1.0:
        counts = np.minimum(counts, np.ceil(keep * lam).astype(np.int64))
    total = int(counts.sum())
    row = np.repeat(np.arange(len(ch)), counts)
    start = np.cumsum(counts) - counts
    k = np.arange(total, dtype=np.int64) - np.repeat(start, counts)
    with np.errstate(over="ignore"):
        ids = splitmix64(ch[row] ^ (_u64(k + 1) * _GOLDEN))
    return row, ids, k


_D_SALT = np.uint64(0x5851F42D4C957F2D)


def _budget_uniform(hd: np.ndarray, k: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """A drop's uniform for the drop budget, stratified within its cell: (k + v) / lam with v
    its own uniform (high half of its diameter hash) and lam the cell's expected count. Over
    the field it is uniform on [0, 1) (up to the last drop of a cell), and a drop with index
    k can only be below a level q if k < q lam."""
    u = unit_float(hd, 32, 32)
    u += k
    u /= lam
    return u


def _cell_drops(p, bins: FieldBins, cells: np.ndarray, cell_bins: np.ndarray, t: float,
                keep: float = 1.0, filter_keep: bool = True):
    """Every drop of the given cells at time t: positions (3, N) (one contiguous row per
    axis), ids, bins, diameter hashes and (k, cell row, cell lam) for the budget uniforms
    (computed later, for the drops that survive the culling); with keep < 1 only the drops
    whose budget uniform is below it (with filter_keep False that test is left to the caller,
    who applies it to fewer drops after culling: only the indices k < ceil(keep lam) are
    made here)."""
    cb = np.asarray(cell_bins, np.int64)
    ch = cell_hash(p.seed, cb, cells)
    s_c = bins.cell[cb]
    lam_c = bins.density[cb] * s_c ** 3
    row, ids, k = _expand(ch, lam_c, keep)
    hd = splitmix64(ids ^ _D_SALT)
    if keep < 1.0 and filter_keep:
        sel = np.nonzero(_budget_uniform(hd, k, np.take(lam_c, row)) < keep)[0]
        row, ids, hd, k = (np.take(a, sel) for a in (row, ids, hd, k))
    # cells * s + v t, one contiguous row per axis.
    base = np.empty((3, len(cells)))
    for j in range(3):
        np.multiply(cells[:, j], s_c, out=base[j])
        base[j] += np.take(bins.velocity[:, j], cb) * t
    # 3 x 21 bits of one hash place the drop in its cell (cell / 2^21: micrometres).
    hp = splitmix64(ids)
    sr = np.take(s_c, row)
    X = np.empty((3, len(ids)))
    for j, shift in enumerate((1, 22, 43)):
        u = unit_float(hp, 21, shift)
        u *= sr
        np.add(np.take(base[j], row), u, out=X[j])
    return X, ids, np.take(cb, row), hd, (k, row, lam_c)


def expected_count(bins: FieldBins, cam: CameraModel, exposure: float = 0.0,
                   n: int = 17) -> float:
    """Expected number of drops field_drops finds without a rain shadow: the sum over bins of
    int N(D) V(D) dD (Simpson's rule), V the volume between clip_start and z_far(D) =
    min(clip_end, D / pixel angle) of the image rectangle (slopes W x H, grown by a pixel)
    widened by the streak's half length h = v_b T / 2 + D on each side:
    V = W H (f^3 - n^3) / 3 + h (W + H) (f^2 - n^2) + 4 h^2 (f - n)."""
    if not np.any(bins.density > 0):
        return 0.0
    x0, x1, y0, y1 = cam.frame
    pa = cam.pixel_angle
    W, H = x1 - x0 + 2 * pa, y1 - y0 + 2 * pa
    near = float(cam.clip_start)
    u = np.linspace(0.0, 1.0, n)
    w = np.ones(n)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    w /= 3.0 * (n - 1)
    width = np.diff(bins.edges)
    d = bins.edges[:-1, None] + u[None, :] * width[:, None]                    # (B, n) mm
    f = np.maximum(np.minimum(cam.clip_end, d / 1000.0 / pa), near)
    speed = np.linalg.norm(bins.velocity, axis=1)[:, None]
    h = 0.5 * speed * exposure + d / 1000.0
    vol = (W * H * (f ** 3 - near ** 3) / 3 + h * (W + H) * (f ** 2 - near ** 2)
           + 4 * h ** 2 * (f - near))
    per_mm = N0 * np.exp(-bins.lam * d) * vol                 # N(D) x volume, per mm
    return float(((per_mm * w).sum(axis=1) * width).sum())


def _diameters(bins: FieldBins, hd: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Each drop's diameter (m), Marshall-Palmer truncated to its bin, from the low half of
    its diameter hash hd = splitmix64(id ^ _D_SALT)."""
    ea = np.exp(-bins.lam * bins.edges[:-1])
    diff = ea - np.exp(-bins.lam * bins.edges[1:])
    D = unit_float(hd, 32, 0)
    D *= np.take(-diff, b)
    D += np.take(ea, b)
    np.log(D, out=D)
    D *= -1.0 / (1000.0 * bins.lam)       # = sample_diameter(u, lam, d0, d1) / 1000
    return D


def drops_of_cells(p, bins: FieldBins, cells: np.ndarray, cell_bins: np.ndarray,
                   t: float) -> dict:
    """Every drop of the given cells (N, 3) of bins ``cell_bins`` at time t: positions (m),
    diameters (m), ids (uint64), bins. The static field is shifted by v_b t."""
    X, ids, b, hd, _ = _cell_drops(p, bins, cells, cell_bins, t)
    return dict(positions=X.T.copy(), diameters=_diameters(bins, hd, b), ids=ids,
                bins=b.astype(np.int32))


def box_drops(p, lo, hi, t: float = 0.0, bins: FieldBins | None = None) -> dict:
    """All drops of the field inside the box [lo, hi] at time t (for tests and tools)."""
    bins = field_bins(p) if bins is None else bins
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    cl, bl = [], []
    for b in np.nonzero(bins.density > 0)[0]:
        s, shift = bins.cell[b], bins.velocity[b] * t
        i0 = np.floor((lo - shift) / s).astype(np.int64)
        i1 = np.floor((hi - shift) / s).astype(np.int64)
        g = np.indices(tuple(int(v) for v in i1 - i0 + 1)).reshape(3, -1).T + i0
        cl.append(g)
        bl.append(np.full(len(g), b))
    if not cl:
        return _empty()
    d = drops_of_cells(p, bins, np.concatenate(cl), np.concatenate(bl), t)
    P = d["positions"]
    keep = np.all((P >= lo) & (P < hi), axis=1)
    return {k: a[keep] for k, a in d.items()}


def _empty() -> dict:
    return dict(positions=np.zeros((0, 3)), velocities=np.zeros((0, 3)), diameters=np.zeros(0),
                ids=np.zeros(0, np.uint64), bins=np.zeros(0, np.int32), depth=np.zeros(0))


# --- The drops of one instant ----------------------------------------------------------------

def field_drops(p, cam: CameraModel, t: float, exposure: float = 0.0, shadow=None,
                bins: FieldBins | None = None, timings: dict | None = None,
                budget: int | None = None) -> dict:
    """All drops of the field at time t (s) whose streak can be resolved by the camera.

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

    Returns positions (N, 3) m, velocities (N, 3) m/s, diameters (N,) m, ids (N,) uint64,
    bins (N,) int, depth (N,) m, u_keep (N,) uniforms for the drop budget, the time,
    count_total (drops before the budget; a float when estimated) and budget_scale
    (count_total / kept, or 1).
    ``timings``, if given, receives the seconds of 'cells', 'generate' and 'cull'.
    """
    clock = time.perf_counter
    t0 = clock()
    bins = field_bins(p) if bins is None else bins
    near = float(cam.clip_start)
    speeds = np.linalg.norm(bins.velocity, axis=1)
    cam_t, Rinv = _camera_frame(cam)
    RinvT = Rinv.T
    far_all = _far_limit(cam, bins.edges[1:] / 1000.0)
    active = np.nonzero((bins.density > 0) & (far_all > near))[0]
    cells, cb = np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    if len(active):
        pad = 0.5 * speeds[active] * exposure + bins.edges[active + 1] / 1000.0
        cells, which = _cells_near(cam, bins.cell[active], bins.velocity[active] * t, near,
                                   far_all[active], pad, cam_t, RinvT)
        cb = active[which]
    # Thin in advance by each drop's budget uniform (exact subset semantics are kept: the
    # budget's drops are those with the smallest uniforms, all below the thinning level).
    keep = 1.0
    if budget is not None and budget <= 0:
        keep = 0.0
    elif budget is not None:
        n_est = expected_count(bins, cam, exposure)
        if n_est > 0:
            keep = min(1.0, PRETHIN_HEADROOM * budget / n_est)
    t1 = t2 = clock()
    total, scale = 0, 1.0
    if len(cells) == 0 or keep <= 0.0:
        out = _empty()
        u_keep = np.zeros(0)
    else:
        X, ids, b, hd, (k, row, lam_c) = _cell_drops(p, bins, cells, cb, t, keep,
                                                     filter_keep=False)
        t2 = clock()
        c = _apply_rows(X, cam_t, RinvT)
        depth = c[2]
        np.negative(depth, out=depth)
        D = _diameters(bins, hd, b)
        x0, x1, y0, y1 = cam.frame
        pa = cam.pixel_angle
        # depth <= visible_distance(D) = D / pixel angle, and clip_end.
        ok = depth >= near
        ok &= depth * pa <= D
        ok &= depth <= cam.clip_end
        # Inside the image rectangle grown by the streak's half length (0.5 v T + D) and a
        # pixel: |x - xc z| <= xh z + half + pa z, written without a division.
        half = (0.5 * exposure * speeds)[b]
        half += D
        for col, lo_, hi_ in ((0, x0, x1), (1, y0, y1)):
            w = (0.5 * (hi_ - lo_) + pa) * depth
            w += half
            xc = (0.5 * (lo_ + hi_)) * depth
            np.subtract(c[col], xc, out=xc)
            np.abs(xc, out=xc)
            ok &= xc <= w
        idx = np.nonzero(ok)[0]
        # The budget uniforms of the drops in view; with a thinned field only those below
        # the thinning level exist (the test _cell_drops leaves to here: the same drops).
        u = _budget_uniform(np.take(hd, idx), np.take(k, idx),
                            np.take(lam_c, np.take(row, idx)))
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
        if len(idx) and total > len(idx):
            scale = total / len(idx)
        P = np.empty((len(idx), 3))
        for j in range(3):
            np.take(X[j], idx, out=P[:, j])
        b = np.take(b, idx)
        out = dict(positions=P, velocities=np.take(bins.velocity, b, axis=0),
                   diameters=np.take(D, idx),
                   ids=np.take(ids, idx), bins=b.astype(np.int32), depth=np.take(depth, idx))
        u_keep = u
    out["u_keep"] = u_keep
    out["time"] = float(t)
    out["count_total"] = total
    out["budget_scale"] = scale
    if timings is not None:
        timings.update(cells=t1 - t0, generate=t2 - t1, cull=clock() - t2)
    return out


# --- What each streak looks like -------------------------------------------------------------

def streak_width(cam: CameraModel, positions, diameters, min_px: float = MIN_WIDTH_PX,
                 depth=None):
    """World width (m) of each streak: D, but at least min_px pixels at the drop's depth."""
    if depth is None:
        depth = -cam.to_camera(positions)[:, 2]
    return np.maximum(np.asarray(diameters, np.float64), (min_px * cam.pixel_angle) * depth)


def time_coverage(diameters, speeds, exposure: float) -> np.ndarray:
    """Garg & Nayar's per-pixel time coverage min(1, D / (v T)); 1 for a zero exposure."""
    D = np.asarray(diameters, np.float64)
    vT = np.asarray(speeds, np.float64) * float(exposure)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(vT > 0, D / np.where(vT > 0, vT, 1.0), 1.0)
    return np.minimum(1.0, a)


def streak_opacity(diameters, speeds, widths, exposure: float, reflectance: float,
                   budget_scale: float = 1.0, coverage: bool = True) -> np.ndarray:
    """Material alpha of each streak: min(1, a * r * (D / width) * budget_scale).

    Per covered pixel and moment a drop shows I_v = r I_R + (1 - r) I_T; over the exposure a
    pixel is covered for a fraction a, so pixel = a r I_R + (1 - a r) I_T: an alpha-over with
    alpha = a r of the emission I_R. A streak widened to one pixel is made fainter by D/width
    and a thinned-out layer (drop budget) brighter by N/kept, so the mean is kept (the clip at
    1 only binds for streaks that are already opaque).

    ``coverage`` True (the 'PHYSICAL' method): a = time_coverage = min(1, D / (v T)), Garg &
    Nayar. False (the 'CONVENTIONAL' method, the paper's earlier rendering of Fig. 5b): a = 1,
    each streak a line blended at reflectance r over its whole length, with no motion-blur
    dilution, so alpha = min(1, r (D / width) budget_scale) -- about 1 / 0.015 times brighter
    than the physical streak of a 2 mm drop at 1/48 s (D / (v T) = 0.0147).
    """
    wf = np.asarray(diameters, np.float64) / np.asarray(widths, np.float64)
    if coverage:
        a = time_coverage(diameters, speeds, exposure)
    else:
        a = np.ones_like(wf)
    return np.minimum(1.0, a * reflectance * wf * budget_scale)


def streak_quads(cam: CameraModel, positions, velocities, diameters, widths,
                 exposure: float, origin=(0.0, 0.0, 0.0), out=None) -> np.ndarray:
    """(N, 4, 3) float32 corners of camera-facing quads from the drop's place at shutter open
    (t - T/2) to shutter close (t + T/2), each end grown by D/2: length v T + D, width
    ``widths``. Coordinates relative to ``origin`` (the mesh object's location).

    The quad's side is fall x view (normalised), so it faces the camera around the streak's
    axis; looking straight along the fall line the camera's x axis is used instead.
    ``out``, a float32 (M >= N, 4, 3) array, receives the corners in its first N rows."""
    # Computed per axis on contiguous (3, N) float32 rows (the same float32 operations, in
    # the same order, as on (N, 3) arrays: numpy loops over 3-wide rows are slow).
    o = np.asarray(origin, np.float64)
    Pin = np.asarray(positions, np.float64).reshape(-1, 3)
    Vin = np.asarray(velocities)
    N = len(Pin)
    P = np.empty((3, N), np.float32)
    V = np.empty((3, N), np.float32)
    for j in range(3):
        np.subtract(Pin[:, j], o[j], out=P[j], casting="unsafe")   # float64, then rounded
        V[j] = Vin[:, j]
    D = np.asarray(diameters, np.float32)
    speed = V[0] * V[0]
    speed += V[1] * V[1]
    speed += V[2] * V[2]
    np.sqrt(speed, out=speed)
    moving = speed > 0
    fall = V / np.where(moving, speed, 1.0)
    if not moving.all():
        fall[:, ~moving] = np.array([[0.0], [0.0], [-1.0]], np.float32)
    c = (np.asarray(cam.position, np.float64) - o).astype(np.float32)
    view = P - c[:, None]
    side = np.empty_like(P)
    np.subtract(fall[1] * view[2], fall[2] * view[1], out=side[0])
    np.subtract(fall[2] * view[0], fall[0] * view[2], out=side[1])
    np.subtract(fall[0] * view[1], fall[1] * view[0], out=side[2])
    n = side[0] * side[0]
    n += side[1] * side[1]
    n += side[2] * side[2]
    np.sqrt(n, out=n)
    bad = n < 1e-12
    if bad.any():
        cam_x = np.asarray(cam.matrix, np.float64)[:3, 0]
        side[:, bad] = (cam_x / np.linalg.norm(cam_x)).astype(np.float32)[:, None]
        n[bad] = 1.0
    side *= 0.5 * np.asarray(widths, np.float32) / n
    fall *= 0.5 * float(exposure) * speed + 0.5 * D
    Q = np.empty((N, 4, 3), np.float32) if out is None else out[:N]
    QT = Q.transpose(1, 2, 0)                 # (corner, axis, N) view of the output
    for j in range(3):
        a = P[j] - fall[j]
        b = P[j] + fall[j]
        np.subtract(a, side[j], out=QT[0, j])
        np.add(a, side[j], out=QT[1, j])
        np.add(b, side[j], out=QT[2, j])
        np.subtract(b, side[j], out=QT[3, j])
    return Q


def streak_layer(p, cam: CameraModel, t: float, exposure: float, shadow=None,
                 sample_E=None, sky_E=None, bins: FieldBins | None = None,
                 timings: dict | None = None) -> dict:
    """The drops of one instant with everything a renderer needs.

    ``sample_E(points) -> lux`` gives E_R (the ambient-light map); ``sky_E(z) -> lux`` is the
    fall-back without a map. PHYSICAL: E_R per drop ('PER_DROP') or one value at the centroid
    of the frame's drops ('CENTER', the paper's single value), r = drop_reflectance.
    CONVENTIONAL (paper Fig. 5b): E_R = sky_illuminance everywhere, r = 0.5 and no time
    coverage (opacity = min(1, 0.5 (D / width) budget_scale)): the earlier method's bright lines.

    Adds to field_drops' dict: E_R (lux), widths (m), opacity (alpha), emission (k E_R in
    cd/m^2), count_total (before the budget), budget_scale, exposure, light_source.
    """
    drops = field_drops(p, cam, t, exposure, shadow, bins, timings, budget=int(p.drop_budget))
    t0 = time.perf_counter()
    total, scale = drops["count_total"], drops["budget_scale"]
    t1 = time.perf_counter()
    P, D = drops["positions"], drops["diameters"]
    speed = np.sqrt(np.einsum("ij,ij->i", drops["velocities"], drops["velocities"]))
    if p.method == "CONVENTIONAL":
        E = np.full(len(D), float(p.sky_illuminance))
        r = 0.5
        source = "constant"
    else:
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
    W = streak_width(cam, P, D, depth=drops.get("depth"))
    drops.update(
        E_R=E, widths=W, opacity=streak_opacity(D, speed, W, exposure, r, scale,
                                                coverage=p.method != "CONVENTIONAL"),
        emission=float(p.drop_k) * E, count_total=total, budget_scale=scale,
        exposure=float(exposure), light_source=source)
    if timings is not None:
        timings.update(budget=t1 - t0, light=time.perf_counter() - t1)
    return drops

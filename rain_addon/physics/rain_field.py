"""The seeded world-space rain field: counter-based hashing, the field's size bins, and the
drops of any set of hash cells (see drops for the design).

Pure numpy. Units: diameters in mm for the bin edges and in metres for the drops, speeds in
m/s, times in s, positions in world metres.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .drop_physics import fall_speed, mp_density, mp_lambda, size_bins

#: Mean drops per hash cell.
CELL_TARGET = 8.0

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_C1 = np.uint64(0xBF58476D1CE4E5B9)
_C2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31 = np.uint64(30), np.uint64(27), np.uint64(31)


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


# --- The drops of hash cells ---------------------------------------------------------------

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

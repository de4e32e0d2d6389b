"""The adaptive ambient-light map without Blender: refinement, continuity, storage, limits."""

import numpy as np
import pytest

from rain_addon.physics.adaptive_lattice import cell_indicator
from rain_addon.physics.adaptive_map import AdaptiveMap
from rain_addon.physics.adaptive_refine import PointReply, SurfaceReply, SurfaceRequest, refine_iter
from rain_addon.physics.errors import RainError

LO, HI = (-5.0, -4.0, 0.0), (15.0, 4.0, 10.0)


def wall_field(P):
    """A stand-in for E/E_soc beside a wall x = 0 of height 6 (building at x < 0): the wall's
    elevation angle darkens the point; smooth in the street, singular along the roof edge."""
    x, z = P[:, 0], P[:, 2]
    ang = np.arctan2(np.maximum(6.0 - z, 0.0), np.maximum(x, 0.0) + 1e-9)
    return 1.0 - 0.5 * np.sin(ang)


def inside_wall(P):
    return (P[:, 0] < 0.0) & (P[:, 2] < 6.0)


def drive(gen, field, inside=None, count=None):
    """Answer a refine_iter generator's requests with an analytic field."""
    req = next(gen)
    n = 0
    try:
        while True:
            if isinstance(req, SurfaceRequest):  # answer "no surface found"
                req = gen.send(SurfaceReply(t=np.ones(len(req.outside)), E=field(req.outside)))
                continue
            P = req.points  # screened (cheap) estimates are exact here too
            n += 0 if req.screen else len(P)
            valid = np.ones(len(P), bool) if inside is None else ~inside(P)
            req = gen.send(PointReply(E=field(P), valid=valid))
    except StopIteration as stop:
        if count is not None:
            count.append(n)
        return stop.value


def street_points(n, seed=1):
    rng = np.random.default_rng(seed)
    Q = np.array(LO) + rng.random((3 * n, 3)) * (np.array(HI) - LO)
    return Q[~inside_wall(Q)][:n]


def test_refines_only_where_the_field_varies_and_meets_its_accuracy():
    n = []
    m = drive(refine_iter(LO, HI, 4.0, 0.125, tol=0.005), wall_field, inside_wall, n)
    Q = street_points(20000)
    e = m.sample(Q) - wall_field(Q)
    rms, p999 = np.sqrt(np.mean(e ** 2)), np.percentile(np.abs(e), 99.9)
    assert rms < 2e-3 and p999 < 1e-2, (rms, p999)
    # A uniform lattice at the finest cell would need (160+1)(64+1)(80+1) = 847,665 points.
    uniform = (20 / 0.125 + 1) * (8 / 0.125 + 1) * (10 / 0.125 + 1)
    assert n[0] == m.info["points"] and n[0] < 0.15 * uniform
    # Coarse far from the wall, finest next to the roof edge.
    sizes = m.leaf_sizes()[:, 0]
    far = m.locate(np.array([[14.0, 0.0, 9.0]]))[0]
    edge = m.locate(np.array([[0.05, 0.0, 6.02]]))[0]
    assert sizes[far] >= 8 * sizes[edge]


def test_linear_field_is_reproduced_exactly_on_mixed_cell_sizes():
    def lin(P):
        return 3.0 + 0.2 * P[:, 0] - 0.1 * P[:, 1] + 0.05 * P[:, 2]

    def kinked(P):  # forces refinement in one corner; equals lin elsewhere
        return lin(P) + 0.3 * np.maximum(0.0, 1.0 - np.linalg.norm(P - (1, 1, 1), axis=1) / 3)

    m = drive(refine_iter(LO, HI, 4.0, 0.25, tol=1e-3), kinked)
    assert len(np.unique(m.leaf_level)) >= 3
    # Far from the kink every cell interpolates the linear field exactly, even beside finer ones.
    Q = street_points(5000, seed=3)
    far = np.linalg.norm(Q - (1, 1, 1), axis=1) > 7.0
    np.testing.assert_allclose(m.sample(Q[far]), lin(Q[far]), rtol=0, atol=1e-9)


def _face_pairs(m, rng, per_face=4):
    """Points on the faces of every leaf, and the same points nudged to both sides."""
    lo = m.origin + m.leaf_ijk * m.unit
    size = m.leaf_sizes()
    P, N = [], []
    for axis in range(3):
        for side in (0, 1):
            uv = rng.random((len(lo), per_face, 3))
            pts = lo[:, None, :] + uv * size[:, None, :]
            pts[:, :, axis] = (lo[:, axis] + side * size[:, axis])[:, None]
            P.append(pts.reshape(-1, 3))
            nrm = np.zeros(3)
            nrm[axis] = 1.0
            N.append(np.broadcast_to(nrm, (pts.shape[0] * per_face, 3)))
    return np.concatenate(P), np.concatenate(N)


def test_interpolation_is_continuous_across_coarse_fine_faces():
    m = drive(refine_iter(LO, HI, 4.0, 0.125, tol=0.005), wall_field, inside_wall)
    P, N = _face_pairs(m, np.random.default_rng(5))
    lo, hi = m.bounds
    keep = np.all((P > lo + 1e-6) & (P < hi - 1e-6), axis=1)
    P, N = P[keep], N[keep]
    h = 1e-9
    a, b = m.sample(P - h * N), m.sample(P + h * N)
    la, lb = m.locate(P - h * N)[0], m.locate(P + h * N)[0]
    across = m.leaf_level[la] != m.leaf_level[lb]
    assert across.sum() > 1000  # many faces between cells of different sizes were tested
    # The field's steepest slope here is ~1/0.125 per m: a jump would be >> 1e-7.
    assert np.abs(a - b).max() < 1e-7


def test_round_trip_through_plain_arrays():
    m = drive(refine_iter(LO, HI, 4.0, 0.25, tol=0.01), wall_field, inside_wall)
    m.info = {"bake_seconds": 1.5, "error_rms": 0.004}
    d = m.to_dict()
    assert d["kind"] == "adaptive"
    m2 = AdaptiveMap.from_dict(d)
    Q = street_points(2000, seed=7)
    np.testing.assert_allclose(m2.sample(Q), m.sample(Q), rtol=1e-6)  # stored as float32
    np.testing.assert_array_equal(m2.vkeys, m.vkeys)
    assert m2.info["error_rms"] == 0.004
    lo, hi = m2.bounds
    pts = m2.points()
    assert pts.shape == (len(m2.vkeys), 3)
    assert np.all(pts >= lo - 1e-9) and np.all(pts <= hi + 1e-9)


def test_outside_the_region_samples_are_clamped_and_finite():
    m = drive(refine_iter(LO, HI, 4.0, 0.5, tol=0.01), wall_field, inside_wall)
    far = np.array([[100.0, 0.0, 5.0], [-100.0, 50.0, -3.0], [14.999, 0.0, 5.0]])
    v = m.sample(far)
    assert np.all(np.isfinite(v))
    np.testing.assert_allclose(v[0], m.sample(np.array([[15.0, 0.0, 5.0]]))[0])


def test_sample_says_which_points_lay_outside():
    """Issue 13 item 6: points beyond the region are flagged (the value is still the clamped
    one), points inside or on its faces are not, on both lookup paths (octree and the dense
    lattice of large batches)."""
    m = drive(refine_iter(LO, HI, 4.0, 0.5, tol=0.01), wall_field, inside_wall)
    lo, hi = m.bounds
    Q = np.array([[100.0, 0.0, 5.0], [5.0, 0.0, -0.5], lo, hi, [5.0, 0.0, 5.0]])
    want = [True, True, False, False, False]
    E, out = m.sample(Q, return_outside=True)
    np.testing.assert_array_equal(out, want)
    np.testing.assert_array_equal(E, m.sample(Q))
    big = np.repeat(Q, 2000, axis=0)            # the dense path (DENSE_MIN_QUERIES)
    E2, out2 = m.sample(big, return_outside=True)
    np.testing.assert_array_equal(out2, np.repeat(want, 2000))
    np.testing.assert_allclose(E2[::2000], E, rtol=1e-9)


def test_budget_caps_the_cost_and_worst_cells_are_refined_first():
    full, capped = [], []
    drive(refine_iter(LO, HI, 4.0, 0.125, tol=0.005), wall_field, inside_wall, full)
    m = drive(refine_iter(LO, HI, 4.0, 0.125, tol=0.005, budget=3000), wall_field,
              inside_wall, capped)
    assert capped[0] < 0.5 * full[0]
    assert capped[0] < 3000 * 1.2 + 2000  # the last level may overshoot by its test points
    edge = m.locate(np.array([[0.05, 0.0, 6.02]]))[0]
    assert m.leaf_level[edge] >= 3


def test_too_many_points_is_refused_before_any_evaluation():
    gen = refine_iter((0, 0, 0), (1e3, 1e3, 10), 1.0, 0.5, tol=0.01, max_points=10_000)
    with pytest.raises(RainError,
                       match=r"11,022,011 root points, more than Max Map Points \(10,000\)"):
        next(gen)
    with pytest.raises(RainError, match="root cells"):
        next(refine_iter((0, 0, 0), (1e5, 1e5, 100), 1.0, 0.5, tol=0.01))
    with pytest.raises(RainError, match="empty"):
        next(refine_iter((0, 0, 0), (0, 1, 1), 1.0, 0.5, tol=0.01))
    with pytest.raises(RainError, match="positive"):
        next(refine_iter((0, 0, 0), (1, 1, 1), float("nan"), 0.5, tol=0.01))


def test_indicator_zero_for_trilinear_cells_and_ignores_noise():
    rng = np.random.default_rng(0)
    from rain_addon.physics.adaptive_map import _P27
    X = _P27 / 2.0
    f = 1 + X[:, 0] + 2 * X[:, 1] * X[:, 2]  # trilinear
    E = np.tile(f, (3, 1))
    np.testing.assert_allclose(cell_indicator(E, np.ones_like(E, bool)), 0.0, atol=1e-12)
    noisy = E + rng.normal(0, 0.01, E.shape)
    assert cell_indicator(noisy, np.ones_like(E, bool)).min() > 0.005
    # each difference is reduced by NOISE_ALLOWANCE standard errors: an allowance of 0.04
    # (~3 sd of a difference of the 0.01 noise and the prediction's own) removes all of it
    from rain_addon.physics.adaptive_lattice import NOISE_ALLOWANCE
    sd = np.full(E.shape, 0.04 / NOISE_ALLOWANCE)
    assert cell_indicator(noisy, np.ones_like(E, bool), sd).max() == 0.0
    v = np.ones_like(E, bool)
    v[:, :9] = False  # a wall cuts off the x = 0 slab: a linear field fits the rest exactly
    lin = np.tile(1 + X[:, 0] - X[:, 2], (3, 1))
    np.testing.assert_allclose(cell_indicator(lin, v), 0.0, atol=1e-12)
    assert np.all(cell_indicator(E, np.zeros_like(v)) == 0.0)


def test_fast_lookup_lattice_reproduces_the_octree_interpolant():
    """Large batches go through the interpolant resampled on the finest lattice: the same
    values as the leaf-by-leaf octree path (a trilinear leaf restricted to a finest cell is
    that cell's trilinear interpolant), in and outside the region, on mixed cell sizes."""
    from rain_addon.physics import adaptive_map as am
    m = drive(refine_iter(LO, HI, 4.0, 0.25, tol=0.005), wall_field, inside_wall)
    assert len(np.unique(m.leaf_level)) >= 3  # coarse, middle and fine leaves
    rng = np.random.default_rng(7)
    lo, hi = np.array(LO) - 1.0, np.array(HI) + 1.0     # also clamped points outside
    Q = lo + rng.random((3 * am.DENSE_MIN_QUERIES, 3)) * (hi - lo)
    ref = m._sample_octree(Q)
    fast = m.sample(Q)
    assert m._dense_map() is not None
    np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-12)
    # Small batches keep the octree path; a finest lattice beyond the limit is never built.
    np.testing.assert_array_equal(m.sample(Q[:10]), ref[:10])
    big = AdaptiveMap.from_dict(m.to_dict())
    old = am.DENSE_MAX_POINTS
    try:
        am.DENSE_MAX_POINTS = 10
        np.testing.assert_allclose(big.sample(Q), ref, rtol=1e-6, atol=1e-6)  # float32 vE
        assert big._dense is False
    finally:
        am.DENSE_MAX_POINTS = old


def test_screened_refinement_keeps_passing_cells_whole_and_stays_continuous():
    """With screening, a cell whose test points pass stays one leaf and only refining cells'
    points are evaluated in full: fewer full evaluations for the same tolerance, the same
    accuracy class, and the interpolant still continuous across coarse-fine faces."""
    full, scr = [], []
    m0 = drive(refine_iter(LO, HI, 4.0, 0.125, tol=0.005), wall_field, inside_wall, full)
    m1 = drive(refine_iter(LO, HI, 4.0, 0.125, tol=0.005, screen=True), wall_field,
               inside_wall, scr)
    assert scr[0] == m1.info["points"] and scr[0] < 0.7 * full[0]
    Q = street_points(20000)
    e0 = m0.sample(Q) - wall_field(Q)
    e1 = m1.sample(Q) - wall_field(Q)
    rms0, rms1 = np.sqrt(np.mean(e0 ** 2)), np.sqrt(np.mean(e1 ** 2))
    assert rms1 < 2e-3 and rms1 < 2.0 * rms0, (rms0, rms1)
    # passing cells are leaves of the level they were tested at: coarse leaves far out
    assert m1.leaf_sizes()[:, 0].max() == pytest.approx(4.0)
    # continuity: points on leaf faces, just either side (as the unscreened test above)
    P, N = _face_pairs(m1, np.random.default_rng(5))
    lo, hi = m1.bounds
    keep = np.all((P > lo + 1e-6) & (P < hi - 1e-6), axis=1)
    P, N = P[keep], N[keep]
    a, b = m1._sample_octree(P - 1e-9 * N), m1._sample_octree(P + 1e-9 * N)
    la, lb = m1.locate(P - 1e-9 * N)[0], m1.locate(P + 1e-9 * N)[0]
    assert (m1.leaf_level[la] != m1.leaf_level[lb]).sum() > 500
    assert np.abs(a - b).max() < 1e-7


# --- Hard leaves: what the lattice cannot resolve, answered by an exact evaluator ------------

def _cell_boxes(m, leaves):
    lo = m.origin + m.leaf_ijk[leaves] * m.unit
    return lo, lo + m.leaf_sizes()[leaves]


def test_cut_leaves_are_hard_and_not_split_without_split_cut():
    """A leaf whose test points straddle the wall is hard; with split_cut=False such cells are
    never refined (their queries will be cast), while the singular roof edge in free space
    still refines the cells above it."""
    m = drive(refine_iter(LO, HI, 4.0, 0.25, tol=0.01, split_cut=False), wall_field, inside_wall)
    lo, hi = _cell_boxes(m, np.arange(len(m.leaf_level)))
    straddles = (lo[:, 0] < 0.0) & (hi[:, 0] > 0.0) & (lo[:, 2] < 6.0)
    assert straddles.any() and m.leaf_hard[straddles].all()
    # not refined: every cut leaf is one level below its tested parent, not at the finest level
    assert m.leaf_level[straddles].max() < m.max_level
    far = lo[:, 0] >= 8.0  # deep in the street the field is smooth: nothing hard there
    assert far.any() and not m.leaf_hard[far].any()
    # with split_cut (the pure map) the same cells refine to the finest level
    m2 = drive(refine_iter(LO, HI, 4.0, 0.25, tol=0.01), wall_field, inside_wall)
    v = m2.vvalid[m2._corner_index(np.arange(len(m2.leaf_level)))]
    cut2 = v.any(axis=1) & ~v.all(axis=1)
    assert cut2.any() and np.median(m2.leaf_level[cut2]) == m2.max_level


def test_exact_evaluator_answers_hard_queries_only():
    m = drive(refine_iter(LO, HI, 4.0, 0.25, tol=0.01, split_cut=False), wall_field, inside_wall)
    Q = street_points(3000, seed=11)
    interp = m.sample(Q)
    calls = []

    def exact(P):
        calls.append(len(P))
        return wall_field(P)
    m.attach_exact(exact)
    h = m.hard(Q)
    assert 0 < h.sum() < len(Q)
    out = m.sample(Q)
    np.testing.assert_array_equal(out[h], wall_field(Q[h]))
    np.testing.assert_array_equal(out[~h], interp[~h])
    assert calls == [int(h.sum())]
    np.testing.assert_array_equal(m.sample(Q, exact=False), interp)
    # the exact answers fix what the cut leaves got wrong: beside the wall the error drops
    err_i = np.abs(interp - wall_field(Q)).max()
    err_x = np.abs(out - wall_field(Q)).max()
    assert err_x < 0.5 * err_i, (err_x, err_i)
    # a point's value does not depend on the batch it comes in (fast-lookup batch or not)
    single = np.array([m.sample(Q[i:i + 1])[0] for i in range(0, len(Q), 150)])
    np.testing.assert_allclose(single, out[::150], rtol=1e-12, atol=1e-12)


def test_hard_lookup_grid_agrees_with_the_octree_and_round_trips():
    m = drive(refine_iter(LO, HI, 4.0, 0.25, tol=0.01, split_cut=False), wall_field, inside_wall)
    Q = np.concatenate([street_points(2000, seed=3), np.random.default_rng(2).uniform(
        LO, HI, (2000, 3))])
    leaf, _ = m.locate(Q)
    np.testing.assert_array_equal(m.hard(Q), m.leaf_hard[leaf])
    assert not m.hard(np.array([[HI[0] + 5.0, 0.0, 1.0]])).any()  # outside: never hard
    d = m.to_dict()
    m2 = AdaptiveMap.from_dict(d)
    np.testing.assert_array_equal(m2.leaf_hard, m.leaf_hard)
    assert m2.exact is None  # an evaluator is never stored; the reader attaches one
    d.pop("leaf_hard")  # a map stored before hard leaves existed: none is hard
    assert not AdaptiveMap.from_dict(d).leaf_hard.any()
    d["leaf_hard"] = np.zeros(3, np.int32)
    with pytest.raises(RainError, match="hard-leaf flag"):
        AdaptiveMap.from_dict(d)


def test_root_cells_leave_holes_that_read_the_open_profile_and_store():
    """Refining a subset of the root cells: the others are holes (no leaf, no vertex); the map
    interpolates as the full refinement does inside its cells (same vertices, same values), and
    a hole reads the open-sky profile (or the exact answer when one is attached)."""
    from rain_addon.physics.adaptive_lattice import plan
    full = drive(refine_iter(LO, HI, 4.0, 0.25, tol=0.01), wall_field, inside_wall)
    dims = plan(LO, HI, 4.0, 0.25)[0]
    keep = np.array([[i, j, k] for i in range(dims[0]) for j in range(dims[1])
                     for k in range(dims[2]) if i >= 2])  # the root cells from x = 3 m on
    m = drive(refine_iter(LO, HI, 4.0, 0.25, tol=0.01, root_cells=keep), wall_field, inside_wall)
    assert m.has_holes and not full.has_holes
    rng = np.random.default_rng(4)
    Q = np.array(LO) + rng.random((4000, 3)) * (np.array(HI) - LO)
    inside = Q[:, 0] >= LO[0] + 2 * full.root[0]
    np.testing.assert_array_equal(m.covers(Q), inside)
    # Inside the kept cells the map is the full one's, away from the cut (finalize's ghost
    # values near x = 3 m take neighbours from the dropped side in the full map).
    far = Q[:, 0] > LO[0] + 3 * full.root[0]
    np.testing.assert_allclose(m.sample(Q[far]), full.sample(Q[far]), atol=1e-12)
    assert (m.points()[:, 0] >= LO[0] + 2 * full.root[0] - 1e-9).all()
    np.testing.assert_array_equal(m.sample(Q[~inside]), 0.0)  # no profile: 0
    m.open_z, m.open_E = np.array([0.0, 10.0]), np.array([100.0, 200.0])
    m2 = AdaptiveMap.from_dict(m.to_dict())
    np.testing.assert_allclose(m2.sample(Q[~inside]), 100.0 + 10.0 * Q[~inside, 2])
    assert m2.hard(Q[~inside]).all()  # an exact evaluator answers holes
    m2.attach_exact(lambda P: np.full(len(P), -1.0))
    np.testing.assert_array_equal(m2.sample(Q[~inside]), -1.0)


def test_known_points_are_not_asked_for_again():
    """A refinement given the points of an earlier one (raw=True: its PointStore) asks only
    for the others, and builds the same map."""
    from rain_addon.physics.adaptive_lattice import plan
    dims = plan(LO, HI, 4.0, 0.25)[0]
    some = np.array([[0, 0, 0], [1, 1, 1], [3, 0, 2]])
    store = drive(refine_iter(LO, HI, 4.0, 0.25, tol=0.01, root_cells=some, raw=True),
                  wall_field, inside_wall)
    n_full, n_rest = [], []
    full = drive(refine_iter(LO, HI, 4.0, 0.25, tol=0.01), wall_field, inside_wall, n_full)
    m = drive(refine_iter(LO, HI, 4.0, 0.25, tol=0.01, known=store.arrays()), wall_field,
              inside_wall, n_rest)
    assert n_rest[0] == n_full[0] - len(store) and len(store) > 100
    np.testing.assert_array_equal(m.vkeys, full.vkeys)
    np.testing.assert_array_equal(m.vE, full.vE)
    assert dims.prod() > len(some)


def test_each_leaf_records_the_indicator_of_the_test_that_made_it():
    """The per-leaf indicator (a diagnostic: bench_exact_hard sorts the hard drops by it) is
    the indicator of the leaf's parent cell, recomputed here from the closed form at that
    cell's 27 test points; a leaf with every corner outside the wall is hard exactly when it
    is above the tolerance (refinement stopped by the budget or the finest level)."""
    from rain_addon.physics.adaptive_lattice import _P27
    tol = 0.005
    m = drive(refine_iter(LO, HI, 4.0, 0.25, tol=tol, budget=3000, cut_children=True),
              wall_field, inside_wall)
    ind = m._leaf_indicator
    assert ind.shape == m.leaf_level.shape
    D = m.max_level
    s = 2 ** (D - m.leaf_level + 1)  # the parent's size, finest units
    parent = m.leaf_ijk // s[:, None] * s[:, None]
    P27 = m.origin + (parent[:, None, :] + (s[:, None, None] // 2) * _P27[None]) * m.unit
    flat = P27.reshape(-1, 3)
    want = cell_indicator(wall_field(flat).reshape(-1, 27), ~inside_wall(flat).reshape(-1, 27))
    np.testing.assert_allclose(ind, want, rtol=1e-12, atol=1e-15)
    clear = m.vvalid[m._corner_index(np.arange(len(ind)))].all(axis=1)
    assert (clear & m.leaf_hard).any() and (clear & ~m.leaf_hard).any()
    np.testing.assert_array_equal(m.leaf_hard[clear], ind[clear] > tol)

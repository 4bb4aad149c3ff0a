"""Unit tests of Stage A (selection, centroid, Theorem 1), Stage C (merge) and renewal."""
import numpy as np
import pytest
from dataclasses import replace
from scipy.optimize import minimize

from onboard.core import (D2ocConfig, Readings, check_invariants, control_input, from_prior,
                          merge, renew, select_samples, farthest_point_indices)

CFG = D2ocConfig(n_agents=2)


def test_selection_takes_best_scores_until_budget_last_fractional():
    pos = np.array([[10.0, 0.0], [20.0, 0.0], [30.0, 0.0], [0.0, 40.0]])
    phi = np.array([1.0, 4.0, 1.0, 100.0])
    ledger = np.array([0.5, 0.3, 0.2, 0.0])  # the best-scored sample has no mass left
    sel = select_samples(pos, np.zeros(2), phi, ledger, budget=0.4, cfg=CFG)
    # scores phi/d: 0.1, 0.2, 0.033 -> order 1, 0, 2
    assert list(sel.idx) == [1, 0]
    assert np.allclose(sel.pi, [0.3, 0.1])
    assert np.allclose(sel.centroid_m, (0.3 * pos[1] + 0.1 * pos[0]) / 0.4)
    assert sel.gamma == pytest.approx(1.0)


def test_control_law_matches_numerical_minimum_of_stage_cost():
    p = np.array([3.0, -2.0])
    qc = np.array([10.0, 5.0])
    gamma, dt, r = 0.7, CFG.dt_s, CFG.input_weight
    cost = lambda u: gamma * np.sum((p + dt * u - qc) ** 2) + r * np.sum(u ** 2)
    u_num = minimize(cost, np.zeros(2)).x
    u = control_input(p, qc, gamma, CFG)
    assert np.allclose(u, u_num, atol=1e-4)


def test_merge_with_itself_is_idempotent_and_keeps_the_map():
    rng = np.random.default_rng(1)
    s = from_prior(rng.uniform(0, 200, (120, 2)), rng.random(120), CFG)
    m = merge(s, [s], CFG)
    assert m.n == s.n
    assert np.allclose(m.map_w, s.map_w, atol=1e-12)
    check_invariants(m, CFG)


def test_merge_unifies_close_samples_and_keeps_most_observed_stats():
    a = from_prior(np.array([[50.0, 50.0], [150.0, 150.0]]), np.array([0.5, 0.5]), CFG)
    b = from_prior(np.array([[50.5, 50.0], [100.0, 20.0]]), np.array([0.5, 0.5]), CFG)
    b = replace(b, mu=np.array([7.0, 1.0]), n_obs=np.array([9, 0]),
                consumed=np.array([[0.0, 0.01], [0.0, 0.0]]))
    m = merge(a, [b], CFG)
    assert m.n == 3
    j = int(np.argmin(np.hypot(*(m.pos_m - [50, 50]).T)))
    assert m.mu[j] == 7.0 and m.n_obs[j] == 9
    assert m.consumed[:, 1].sum() == pytest.approx(0.01)
    check_invariants(m, CFG)


def test_merge_does_not_double_count_consumed_coverage_on_re_exchange():
    rng = np.random.default_rng(5)
    a = from_prior(rng.uniform(0, 200, (300, 2)), np.ones(300), CFG)
    b = from_prior(rng.uniform(0, 200, (300, 2)), np.ones(300), CFG)
    b = replace(b, consumed=np.column_stack([np.zeros(300), np.full(300, 1e-4)]))
    m = a
    for _ in range(5):  # downsampling moves consumed mass between samples; totals must hold
        m = merge(m, [b], CFG)
    assert m.consumed[:, 1].sum() == pytest.approx(0.03)
    check_invariants(m, CFG)


def test_birth_above_threshold_and_death_below_inside_footprint():
    s = from_prior(np.array([[100.0, 100.0], [104.0, 100.0], [180.0, 180.0]]), np.ones(3), CFG)
    u = CFG.uniform_density
    # three low readings on the first two samples, one strong reading away from all samples
    pts = np.array([[100.0, 100.2]] * 3 + [[104.0, 100.1]] * 3 + [[95.0, 95.0]])
    vals = np.array([0.0] * 6 + [10 * CFG.create_threshold])
    s2, st = renew(s, Readings(pts, vals), np.array([100.0, 100.0]), 1.0, 1, CFG)
    assert st.deaths == 2 and st.births == 1
    assert s2.n == 2
    assert np.any(np.all(np.isclose(s2.pos_m, [95.0, 95.0]), axis=1))
    assert np.any(np.all(np.isclose(s2.pos_m, [180.0, 180.0]), axis=1))  # outside footprint: kept


def test_farthest_point_selection_spreads_points():
    pts = np.vstack([np.zeros((50, 2)) + np.random.default_rng(0).normal(0, 0.1, (50, 2)),
                     [[100.0, 0.0]], [[0.0, 100.0]]])
    idx = farthest_point_indices(pts, 3, 0)
    assert {50, 51} <= set(idx.tolist())



def _fps_reference(pts: np.ndarray, k: int, seed: int) -> np.ndarray:
    """Greedy farthest-point selection written out plainly (first index wins a tie)."""
    chosen = [seed]
    d = [float((pts[i, 0] - pts[seed, 0]) ** 2 + (pts[i, 1] - pts[seed, 1]) ** 2) for i in range(len(pts))]
    for _ in range(1, k):
        j = max(range(len(pts)), key=lambda i: (d[i], -i))
        chosen.append(j)
        d = [min(d[i], float((pts[i, 0] - pts[j, 0]) ** 2 + (pts[i, 1] - pts[j, 1]) ** 2))
             for i in range(len(pts))]
    return np.sort(np.array(chosen))


@pytest.mark.parametrize("n", [120, 900])  # the full-matrix path (n <= 800) and the row path
def test_farthest_point_selection_matches_the_plain_greedy_rule_on_both_paths(n):
    from onboard.core.stage_c import _FULL_MATRIX_MAX_POINTS
    assert (n <= _FULL_MATRIX_MAX_POINTS) == (n == 120)
    rng = np.random.default_rng(n)
    pts = np.round(rng.uniform(0, 50, (n, 2)), 0)  # a coarse lattice: many exact ties
    pts[: n // 4] = pts[n // 4: 2 * (n // 4)]  # and duplicates
    k = 40
    got = farthest_point_indices(pts, k, 3)
    assert np.array_equal(got, _fps_reference(pts, k, 3))

def test_incremental_cell_map_equals_a_rebuild():
    from onboard.core import cells as C
    cfg = D2ocConfig()
    rng = np.random.default_rng(11)
    s = from_prior(rng.uniform(0, 200, (200, 2)), rng.random(200), cfg)
    pos = np.array([100.0, 100.0])
    for k in range(60):
        vals = np.where(rng.random(16) < 0.5, 0.0, 1e-3)
        fr = Readings(pos + rng.uniform(-10, 10, (16, 2)), vals)
        s2, st = renew(s, fr, pos, float(k), 1, cfg)
        if s2.cells is not None and (st.births or st.deaths):
            full = C.build(s2.pos_m, cfg)
            assert np.array_equal(C.areas(s2.cells, s2.n, cfg), C.areas(full, s2.n, cfg))
        from onboard.core import derive
        s = derive(s2, cfg)
        pos = np.clip(pos + rng.normal(0, 4, 2), 0, 200)


def test_cell_map_after_merge_equals_a_rebuild():
    from onboard.core import cells as C
    cfg = D2ocConfig()
    rng = np.random.default_rng(12)
    a = from_prior(rng.uniform(0, 200, (300, 2)), rng.random(300), cfg)
    for n_new in (20, 250):  # few new samples: incremental path; many: rebuild
        pts = np.vstack([a.pos_m[:200], rng.uniform(0, 200, (n_new, 2))])
        b = from_prior(pts, rng.random(len(pts)), cfg)
        m = merge(a, [b, a], cfg)
        full = C.build(m.pos_m, cfg)
        assert np.array_equal(C.areas(m.cells, m.n, cfg), C.areas(full, m.n, cfg))

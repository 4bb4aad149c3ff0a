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


@pytest.mark.parametrize("n", [120, 900])
def test_farthest_point_selection_matches_the_plain_greedy_rule(n):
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


@pytest.mark.parametrize("n_query", [12, 400])  # few off-grid queries: measured directly; many: the tree
def test_nearest_within_matches_the_tree_query(n_query):
    from scipy.spatial import cKDTree
    from onboard.core.stage_c import nearest_within
    rng = np.random.default_rng(n_query)
    ref = np.vstack([rng.uniform(0, 200, (298, 2)), [[250.0, 250.0], [300.0, 250.0]]])
    q = np.vstack([ref[rng.permutation(300)[:150]],  # bit-identical copies (peers echo our samples)
                   ref[rng.integers(0, 298, n_query)] + rng.uniform(-2.5, 2.5, (n_query, 2)),  # near, not so near
                   [[252.0, 250.0], [300.0, 248.0]]])  # exactly on the radius: not within
    hit, near = nearest_within(ref, q, 2.0)
    dist, idx = cKDTree(ref).query(q, distance_upper_bound=2.0)
    assert np.array_equal(hit, np.isfinite(dist))
    assert np.array_equal(near[hit], idx[hit])
    assert not hit[-2:].any() and hit[:150].all()
    assert np.array_equal(nearest_within(np.zeros((0, 2)), q, 2.0)[0], np.zeros(len(q), bool))


def _unify_reference(acc, peer, pi, ai):
    """Stage C's unification rule written out sample by sample."""
    consumed, last, sig = acc.consumed.copy(), acc.last_visit_s.copy(), acc.sigma_v.copy()
    mu, var, n_obs = acc.mu.copy(), acc.var.copy(), acc.n_obs.copy()
    best: dict[int, int] = {}
    for p, a in zip(pi, ai):
        if peer.last_visit_s[p] > acc.last_visit_s[a]:
            sig[a] = peer.sigma_v[p]  # the last such peer sample in order wins
        consumed[a] = np.maximum(consumed[a], peer.consumed[p])
        last[a] = max(last[a], peer.last_visit_s[p])
        if peer.n_obs[p] > acc.n_obs[a] and (a not in best or peer.n_obs[p] > peer.n_obs[best[a]]):
            best[a] = p
    for a, p in best.items():
        mu[a], var[a], n_obs[a] = peer.mu[p], peer.var[p], peer.n_obs[p]
    return consumed, last, sig, mu, var, n_obs


@pytest.mark.parametrize("repeated_targets", [False, True])  # one-to-one, and several onto one
def test_unify_follows_the_rule_sample_by_sample(repeated_targets):
    from onboard.core import stage_c_loops as L
    rng = np.random.default_rng(3 + repeated_targets)
    a = from_prior(rng.uniform(0, 200, (60, 2)), rng.random(60), CFG)
    b = from_prior(rng.uniform(0, 200, (40, 2)), rng.random(40), CFG)
    a = replace(a, n_obs=rng.integers(0, 5, 60), last_visit_s=rng.uniform(-1, 50, 60),
                consumed=rng.uniform(0, 1e-3, (60, 2)), sigma_v=rng.random(60))
    b = replace(b, n_obs=rng.integers(0, 5, 40), last_visit_s=rng.uniform(-1, 50, 40),
                consumed=rng.uniform(0, 1e-3, (40, 2)), sigma_v=rng.random(40), mu=rng.random(40) * 9)
    pi = np.arange(40)
    ai = rng.integers(0, 20, 40) if repeated_targets else rng.permutation(60)[:40]
    got = [a.consumed.copy(), a.last_visit_s.copy(), a.sigma_v.copy(), a.mu.copy(), a.var.copy(),
           a.n_obs.astype(np.int64)]
    L.unify(*got, a.last_visit_s, a.n_obs.astype(np.int64), b.consumed, b.last_visit_s, b.sigma_v,
            b.mu, b.var, b.n_obs.astype(np.int64), pi.astype(np.int64), ai.astype(np.int64))
    want = _unify_reference(a, b, pi, ai)
    for g, exp in zip(got, want):
        assert np.array_equal(g, exp)


def test_merge_a_few_over_thins_the_closest_pairs_and_keeps_the_better_observed():
    cfg = D2ocConfig(n_agents=2, n_samples=100, merge_thin_excess=True)
    g = np.stack(np.meshgrid(np.arange(10) * 20.0 + 10, np.arange(10) * 20.0 + 10), -1).reshape(-1, 2)
    a = replace(from_prior(g, np.ones(100), cfg), n_obs=np.ones(100, np.int64))
    # the peer brings five measured samples 2.5 m from five of ours (not the same sample: > 2 m)
    near = g[[3, 17, 42, 66, 90]] + [2.5, 0.0]
    b = replace(from_prior(near, np.ones(5), cfg), n_obs=np.full(5, 7, np.int64))
    m = merge(a, [b], cfg)
    assert m.n == 100
    for p in near:  # each close pair lost its less-observed member: ours, not the peer's
        assert np.min(np.hypot(*(m.pos_m - p).T)) == 0.0
    assert not any(np.any(np.all(m.pos_m == q, axis=1)) for q in g[[3, 17, 42, 66, 90]])
    check_invariants(m, cfg)


def _thin_reference(s, k):
    """``samples.thin_idx`` as it was written first: every round measures every sample's nearest
    neighbour with a k-d tree."""
    from scipy.spatial import cKDTree
    alive = np.ones(s.n, bool)
    excess = s.n - k
    while excess > 0:
        idx = np.flatnonzero(alive)
        d, nb = cKDTree(s.pos_m[idx]).query(s.pos_m[idx], k=2)
        removed_any = False
        for o in np.argsort(d[:, 1], kind="stable"):
            a, b = idx[o], idx[nb[o, 1]]
            if not (alive[a] and alive[b]):
                continue
            alive[a if (s.n_obs[a], s.mu[a]) < (s.n_obs[b], s.mu[b]) else b] = False
            excess -= 1
            removed_any = True
            if excess == 0:
                break
        if not removed_any:
            break
    return np.flatnonzero(alive)


@pytest.mark.parametrize("spacing_m, n, k", [(None, 330, 300),  # random, close pairs aplenty
                                             (None, 306, 300),
                                             (None, 500, 300),  # many rounds
                                             (20.0, 104, 100),  # a lattice: no pair within 6 m
                                             (7.0, 130, 90)])  # pairs found, but too few
def test_thinning_keeps_what_measuring_every_sample_keeps(spacing_m, n, k):
    from onboard.core.samples import thin_idx
    rng = np.random.default_rng(n + k)
    if spacing_m is None:
        pts = rng.uniform(0, 200, (n, 2))
    else:
        g = np.stack(np.meshgrid(np.arange(10), np.arange(10)), -1).reshape(-1, 2) * spacing_m + 5.0
        pts = np.vstack([g, g[: n - 100] + rng.uniform(-0.3, 0.3, (n - 100, 2)) * spacing_m])
    s = replace(from_prior(pts, rng.random(n), CFG), n_obs=rng.integers(0, 4, n))
    kept_s, kept = thin_idx(s, k)
    assert np.array_equal(kept, _thin_reference(s, k))
    assert kept_s.n == k

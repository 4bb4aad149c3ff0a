from dataclasses import replace

import numpy as np

from onboard.core import AgentView, D2ocConfig
from onboard.mlp import AdaptiveStdConfig, AiEstimator, adaptive_target, sample_features


def _view(step, cfg, pos=(100.0, 100.0)):
    return AgentView(1, np.array(pos), np.zeros(2), step * cfg.dt_s, step)


def _run(scoring, s, cfg, steps, visit=None, start=0):
    """Drive update_virtual for ``steps`` steps; ``visit`` = index array sensed every step."""
    out = []
    for k in range(start, start + steps):
        t = k * cfg.dt_s
        if visit is not None:
            lv = s.last_visit_s.copy()
            lv[visit] = t
            s = replace(s, last_visit_s=lv)
        vu = scoring.update_virtual(s, _view(k, cfg), cfg)
        s = replace(s, sigma_v=vu.sigma_v)
        out.append(vu)
    return s, out


def test_target_rule(prior_set):
    a = AdaptiveStdConfig(tau_visit_s=40.0, sigma_max=10.0)
    s = replace(prior_set, last_visit_s=np.where(np.arange(300) < 100, 95.0, -1.0))
    sig = np.where(np.arange(300) % 2 == 0, 5.0, 0.0)
    tgt = adaptive_target(s, 100.0, sig, a)
    assert np.all(tgt[:100] == 0)                        # sensed 5 s ago
    assert np.allclose(tgt[100:], 1 - sig[100:] / 10.0)   # unvisited for 100 s
    assert np.all(adaptive_target(s, 30.0, sig, a)[100:] == 0)  # not yet beyond τ


def test_sigma_v_grows_unvisited_and_stops_once_visited(prior_set, cfg):
    a = AdaptiveStdConfig(tau_visit_s=10.0, iters_per_update=1)
    sc = AiEstimator(0, adaptive=a, meanvar=False)
    s, _ = _run(sc, prior_set, cfg, 600)            # 120 s, nothing visited
    assert s.sigma_v.mean() > 1.0 and np.all(s.sigma_v <= a.sigma_max)
    visited = np.arange(0, 300, 3)
    before = s.sigma_v.copy()
    s, _ = _run(sc, s, cfg, 50, visit=visited, start=600)
    assert np.all(s.sigma_v[visited] == 0.0)        # reset and held at 0 while sensed
    others = np.setdiff1d(np.arange(300), visited)
    assert s.sigma_v[others].mean() >= 0.9 * before[others].mean()


def test_online_update_lowers_the_loss_on_its_batch(prior_set, cfg):
    a = AdaptiveStdConfig()
    sc = AiEstimator(1, adaptive=a, meanvar=False)
    s = replace(prior_set, last_visit_s=np.where(np.arange(300) < 150, 290.0, -1.0))
    t = 300.0
    x = np.column_stack([sample_features(s, np.array([50.0, 50.0]), t, cfg), np.zeros(300, np.float32)])
    tgt = adaptive_target(s, t, np.zeros(300), a)
    l0 = sc.std_net.loss(x, tgt)
    first = sc.std_net.train_step(x, tgt, iters=5)
    assert abs(first - l0) < 1e-6
    assert sc.std_net.loss(x, tgt) < l0


def test_losses_recorded_every_update_period(prior_set, cfg):
    sc = AiEstimator(2, adaptive=AdaptiveStdConfig(update_period_steps=10), meanvar=False)
    _, out = _run(sc, prior_set, cfg, 41)
    steps = [k for k, vu in enumerate(out) if vu.loss is not None]
    assert steps == [10, 20, 30, 40] and [k for k, _ in sc.losses] == steps


def test_deterministic_under_a_seed(prior_set, cfg):
    runs = []
    for seed in (5, 5, 6):
        sc = AiEstimator(seed, adaptive=AdaptiveStdConfig(tau_visit_s=5.0), meanvar=True)
        s, out = _run(sc, prior_set, cfg, 120)
        est = sc.estimate(s, _view(120, cfg), cfg)
        runs.append((s.sigma_v, est.mu, [vu.loss for vu in out if vu.loss is not None]))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2]
    assert runs[0][0].max() > 0                     # σ_v did grow (beyond τ_visit)
    assert not np.array_equal(runs[0][0], runs[2][0])


def test_default_sigma_max_lets_a_far_unvisited_sample_outscore_the_plume_underfoot():
    """The escape term must be able to win Stage A's ranking s = φ/d: an agent 1 m from a vent
    sample (φ = 100) against a sample 40 m away whose σ_v has saturated (docs/ALGORITHM_AI.md,
    "Tuning"). With σ_max = 12 (the first default) the far sample could never be chosen."""
    from onboard.core.stage_a import select_samples
    cfg = D2ocConfig()
    a = AdaptiveStdConfig()
    pos = np.array([[101.0, 100.0], [140.0, 100.0]])
    ledger = np.array([0.5, 0.5])

    def chosen(sigma_max):
        phi = np.array([100.0, 0.0 + cfg.c2 * sigma_max ** 2])
        return select_samples(pos, np.array([100.0, 100.0]), phi, ledger, cfg.mass_budget, cfg).idx

    assert list(chosen(a.sigma_max)) == [1]
    assert list(chosen(12.0)) == [0]

"""Property tests of the D²OC core's invariants (Hypothesis)."""
import numpy as np
from hypothesis import given, settings, strategies as st

from onboard.core import (D2ocConfig, Readings, check_invariants, coverage_update, d2oc_step,
                          derive, from_prior, initial_agent, limit_command, merge, renew)

CFG = D2ocConfig(n_samples=60, n_agents=3, t_op_s=40.0)


def _prior(rng, n):
    pts = rng.uniform(0, 200, (n, 2))
    w = rng.random(n) + 1e-3
    return from_prior(pts, w, CFG)


def _frame(rng, center, hot):
    off = rng.uniform(-10, 10, (12, 2))
    vals = rng.normal(0, 4e-6, 12) + (hot * rng.random(12) * 1e-3)
    return Readings(center + off, vals)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(5, 80), steps=st.integers(1, 40),
       hot=st.floats(0, 1))
def test_invariants_hold_after_every_stage(seed, n, steps, hot):
    rng = np.random.default_rng(seed)
    s = _prior(rng, n)
    check_invariants(s, CFG)
    pos = rng.uniform(20, 180, 2)
    for k in range(steps):
        s, _ = renew(s, _frame(rng, pos, hot), pos, 0.2 * k, 1, CFG)
        s = derive(s, CFG)
        check_invariants(s, CFG)
        before = s.ledger.sum()
        s, removed = coverage_update(s, pos, s.belief_var(CFG), 1, CFG)
        check_invariants(s, CFG)
        assert abs((before - s.ledger.sum()) - removed) < 1e-12
        pos = np.clip(pos + rng.normal(0, 3, 2), 0, 200)
    peer = _prior(rng, n)
    m = merge(s, [peer], CFG)
    check_invariants(m, CFG)
    assert m.n <= CFG.n_samples


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_stage_b_removes_exactly_the_budget_while_mass_remains(seed):
    rng = np.random.default_rng(seed)
    s = _prior(rng, 40)
    alpha = CFG.mass_budget
    pos = rng.uniform(0, 200, 2)
    total = 0.0
    for _ in range(CFG.steps_total * CFG.n_agents + 5):
        rem = s.ledger.sum()
        s, removed = coverage_update(s, pos, s.belief_var(CFG), int(rng.integers(1, 4)), CFG)
        if rem >= alpha:
            assert abs(removed - alpha) < 1e-12
        else:
            assert abs(removed - rem) < 1e-12
        total += removed
        check_invariants(s, CFG)
    assert abs(total - 1.0) < 1e-9
    assert s.ledger.sum() < 1e-12


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 10_000), scale=st.floats(0.1, 1e4))
def test_commands_respect_speed_tilt_and_tilt_rate(seed, scale):
    rng = np.random.default_rng(seed)
    v, a = np.zeros(2), np.zeros(2)
    for _ in range(60):
        u = rng.normal(0, scale, 2)
        v_new, a_new = limit_command(u, v, a, CFG)
        assert np.hypot(*v_new) <= CFG.max_speed_m_s + 1e-9
        assert np.hypot(*a_new) <= CFG.max_accel_m_s2 + 1e-9
        assert np.hypot(*(a_new - a)) <= CFG.max_jerk_m_s3 * CFG.dt_s + 1e-9
        v, a = v_new, a_new


def test_full_step_commands_within_limits_and_invariants():
    rng = np.random.default_rng(3)
    s = _prior(rng, 60)
    ag = initial_agent(2, [10.0, 10.0], CFG)
    from dataclasses import replace
    prev_acc = np.zeros(2)
    for k in range(150):
        r = d2oc_step(ag, s, CFG, frame=_frame(rng, ag.pos_m, 0.5))
        check_invariants(r.samples, CFG)
        assert np.hypot(*r.cmd_vel_m_s) <= CFG.max_speed_m_s + 1e-9
        assert np.hypot(*(r.agent.acc_m_s2 - prev_acc)) <= CFG.max_jerk_m_s3 * CFG.dt_s + 1e-9
        prev_acc = r.agent.acc_m_s2
        ag = replace(r.agent, pos_m=ag.pos_m + r.cmd_vel_m_s * CFG.dt_s)
        s = r.samples

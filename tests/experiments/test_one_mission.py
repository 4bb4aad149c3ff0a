"""Issue 13: the in-process harness as N ``onboard.mission.Mission``.

The figures of a short mission, recorded when the one-Mission path was shown to give exactly the
results of the old per-agent wiring (commit c713303: ``tests/experiments/legacy_path``, the old
harness and policies, against the new path on seed 3, 200 steps: identical team-map and coverage
W2, per-agent W2, trajectories and map arrays for d2oc, d2oc-ai, static, lawnmower, lloyd, ergodic
and random; lawnmower-gp and d2oc-known likewise on 80 steps). Any change to what an agent does in a step, to the order of the exchange or to a
random stream moves these numbers.
"""
from __future__ import annotations

import numpy as np
import pytest

from experiments.harness import MissionConfig, run_mission
from sim_vehicle.world import load_scenario

pytestmark = pytest.mark.timeout(600)

# seed 3, 150 steps, W2 every 75 steps on the 4 m grid, recorded right after that commit
RECORDED = {
    "d2oc": dict(w2_map_final=34.33014555597443, w2_coverage_final=79.10899949463497,
        w2_map_series=[35.32026113975904, 35.07952629731465, 34.33014555597443],
        map_moment=[574.5198304864673, 474.16408410314034], traj_sum=102637.7037739679),
    "d2oc-ai": dict(w2_map_final=32.63364928545891, w2_coverage_final=81.01002843769133,
        w2_map_series=[35.32026113975904, 29.755753304215336, 32.63364928545891],
        map_moment=[526.0541241301232, 526.1090779910126], traj_sum=99290.38180239437),
    "lawnmower": dict(w2_map_final=33.218584900247514, w2_coverage_final=100.76306482909816,
        w2_map_series=[35.32026113975904, 34.70559403979125, 33.218584900247514],
        map_moment=[560.8939804224422, 478.2274617172819], traj_sum=81084.1764013147),
    "lloyd": dict(w2_map_final=34.25962801604239, w2_coverage_final=77.9527407363077,
        w2_map_series=[35.32026113975904, 35.251419602727395, 34.25962801604239],
        map_moment=[556.1370231843382, 478.5413349596706], traj_sum=97868.37575435654),
}


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


# the same missions with the cheaper Stage C option (a merge a few samples over N_s thins its
# closest pairs: ``D2ocConfig.merge_thin_excess``), recorded when it was written (session 10)
RECORDED_THIN = {
    "d2oc": dict(w2_map_final=32.27366764251617, w2_coverage_final=79.10659398971136,
        w2_map_series=[35.320261139759104, 34.72591861881919, 32.27366764251617],
        map_moment=[550.8280003535085, 489.5886503594261], traj_sum=102602.4306537116),
    "d2oc-ai": dict(w2_map_final=31.195884128551086, w2_coverage_final=80.93150572235918,
        w2_map_series=[35.320261139759104, 29.695246751707078, 31.195884128551086],
        map_moment=[533.3265354523965, 522.4116885659148], traj_sum=99338.95036266466),
}


CASES = [(m, False) for m in sorted(RECORDED)] + [(m, True) for m in sorted(RECORDED_THIN)]


@pytest.mark.parametrize("method, thin", CASES)
def test_short_mission_gives_the_recorded_figures(method, thin, scenario):
    """Farthest-point merges (the default): the merge's exact-position matching and its one-to-one
    unification (session 10) change no bit of these. ``thin``: the thinning merge's own figures."""
    from dataclasses import replace
    from onboard.core import D2ocConfig
    r = run_mission(MissionConfig(method=method, steps=150, seed=3, eval_every_steps=75, final_cell_m=4.0,
                                  d2oc=replace(D2ocConfig(), merge_thin_excess=thin)), scenario)
    pts = np.vstack([p for p, _ in r.maps])
    w = np.concatenate([w for _, w in r.maps])
    got = dict(w2_map_final=r.w2_map_final, w2_coverage_final=r.w2_coverage_final,
               w2_map_series=r.w2_map_series,
               map_moment=[float((pts[:, 0] * w).sum()), float((pts[:, 1] * w).sum())],
               traj_sum=float(r.trajectories_m.sum()))
    for k, v in (RECORDED_THIN if thin else RECORDED)[method].items():
        assert got[k] == pytest.approx(v, rel=1e-9, abs=1e-9), k
    assert r.step_errors == 0


class _Broken:
    """A policy whose step always fails (stands in for a core exception)."""

    def sense(self, agent, samples, frame, cfg):
        from onboard.core import RenewalStats
        return samples, RenewalStats()

    def act(self, agent, samples, frame, peers, cfg):
        raise FloatingPointError("boom")

    def map(self, samples):
        return samples.pos_m, samples.map_w

    def attach(self, exchange):
        pass


def test_a_failing_step_holds_with_zero_command_and_is_counted(scenario):
    from dataclasses import replace
    from experiments.team import MissionContext, Team, TeamPlan
    from onboard.core import D2ocConfig
    cfg = replace(D2ocConfig(), n_agents=2)
    starts = scenario.start_positions_m[:2]
    ctx = MissionContext(cfg, scenario.prior.points_m, scenario.prior.weights, starts, seed=0)
    team = Team(ctx, TeamPlan([_Broken(), _Broken()]), steps=3)
    for k in range(3):
        cmd = team.command(k, k * cfg.dt_s, starts, np.zeros((2, 2)), [None, None])
        assert np.array_equal(cmd, np.zeros((2, 2)))
    assert team.step_errors == 6 and all(m.step_errors == 3 and m.k == 3 for m in team.missions)
    assert team.extras()["counters"]["step_errors"] == 6
    assert team.missions[0].counters["step_errors"] == 3


def test_merge_rechecks_the_range_gate_against_where_the_receiver_is_now():
    """A set that passed the gate on arrival is dropped at merge time if the receiver has since
    moved out of r_c (the same rule, ``RangeGate.in_range``, for both harnesses)."""
    from comms import Keys, MemoryBus, MemoryTransport
    from onboard.core import D2ocConfig, from_prior
    from onboard.wire import PeerExchange
    cfg = D2ocConfig()
    bus, keys = MemoryBus(), Keys("sim")
    pos = {1: np.array([50.0, 50.0]), 2: np.array([60.0, 50.0])}
    ex = {i: PeerExchange(MemoryTransport(bus), i, cfg, keys, lambda i=i: pos[i]) for i in (1, 2)}
    s = from_prior(np.array([[40.0, 40.0], [80.0, 90.0]]), np.array([0.5, 0.5]), cfg)
    ex[1].publish(s, 0.0, pos[1])
    taken = ex[2].take_fresh(pos[2])
    assert [p.sender for p in taken] == [1] and taken[0].distance_m == pytest.approx(10.0)
    ex[1].publish(s, 1.0, pos[1])  # arrives in range ...
    pos[2] = np.array([50.0 + cfg.comm_radius_m + 0.5, 50.0])  # ... then the receiver moves away
    assert ex[2].take_fresh(pos[2]) == [] and ex[2].out_of_range == 1
    ex[1].publish(s, 2.0, pos[1])  # now out of range on arrival: the gate drops it at delivery
    assert ex[2].gate.gated_out == 1 and ex[2].take_fresh(pos[2]) == []

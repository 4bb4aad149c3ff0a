"""Issue 13: the in-process harness as N ``onboard.mission.Mission`` gives, seed for seed, the
results of the old per-agent wiring (``legacy_path``: the harness and policies before the move)."""
from __future__ import annotations

import numpy as np
import pytest

from experiments.harness import MissionConfig, run_mission
from sim_vehicle.world import load_scenario

pytestmark = pytest.mark.timeout(600)

METHODS = ["d2oc", "d2oc-ai", "static", "lawnmower", "lloyd", "ergodic", "random", "lawnmower-gp",
           "d2oc-known"]


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


def _assert_same(old, new):
    assert new.w2_map_final == old.w2_map_final
    assert new.w2_coverage_final == old.w2_coverage_final
    assert new.w2_map_series == old.w2_map_series
    assert new.w2_agents_final == old.w2_agents_final
    assert np.array_equal(new.trajectories_m, old.trajectories_m)
    assert len(new.maps) == len(old.maps)
    for (pn, wn), (po, wo) in zip(new.maps, old.maps):
        assert np.array_equal(pn, po) and np.array_equal(wn, wo)


@pytest.mark.parametrize("method", METHODS)
def test_old_and_new_path_same_seed_same_results(method, scenario):
    from legacy_path import harness as old_harness
    kw = dict(method=method, steps=200, seed=3, eval_every_steps=100, final_cell_m=4.0)
    old = old_harness.run_mission(old_harness.MissionConfig(**kw), scenario)
    new = run_mission(MissionConfig(**kw), scenario)
    _assert_same(old, new)
    assert new.step_errors == 0
    if method not in ("lawnmower-gp",):
        for k in ("births", "deaths", "merges", "peer_sets", "gated_out", "dropped_payloads"):
            assert new.extras["counters"][k] == old.extras["counters"][k], k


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

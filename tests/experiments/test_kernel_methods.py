"""``d2oc-kernel`` in the in-process harness: it learns the map, its agents exchange per-origin
kernel blocks through the range gate under the byte budget, and ``--estimator`` selects it."""
from __future__ import annotations

import numpy as np
import pytest

from experiments.cli import main as cli_main
from experiments.fields import build_field
from experiments.harness import MissionConfig, run_mission
from experiments.team import MissionContext, make_team, method_names
from onboard.core import D2ocConfig
from onboard.kernel_policy import KernelD2ocPolicy

pytestmark = pytest.mark.timeout(900)


def test_registered():
    assert "d2oc-kernel" in method_names()


def test_short_mission_explores_learns_and_exchanges():
    """60 s on ``compact``: the agents spread over the unread area first (a fifth of it read by
    the team), their map already beats the prior, and every agent has heard of another origin."""
    bf = build_field("compact")
    budget = 20000
    # the reported map without its wide kernel: at 60 s the wide kernel has already taken out the
    # prior's blob the agents read empty, which on compact leaves the prior's rest farther from
    # the source (72.8 against 64.2 m for the prior; docs/COMPARISON.md, "Session 12"); this test
    # is about the drive: exploration, learning, exchange
    mc = MissionConfig(method="d2oc-kernel", n_agents=5, steps=300, seed=101, eval_every_steps=0,
                       final_cell_m=4.0, options={"kernel_exchange": {"budget_bytes": budget},
                                                  "kernel": {"wide_kernel_m": 0.0}})
    seen = {}
    r = run_mission(mc, bf.scenario, observer=lambda k, frames, team: seen.setdefault("team", team))
    assert r.step_errors == 0
    assert r.w2_map_final < r.w2_prior, (r.w2_map_final, r.w2_prior)
    from onboard.core.kernel import estimate, ll_intercept
    pols = seen["team"].plan.policies
    read = []
    for p in pols:
        # the intercepts the agent refreshes on the cells each fold changed are the full fit's
        np.testing.assert_array_equal(p._own_ll, ll_intercept(p._own, p.kcfg))
        st, _ = p.team_stats()
        read.append(float((estimate(st, p._prior, p.kcfg).alpha > 0.5).mean()))
        assert p.known, "no peer block arrived"
    assert max(read) > 0.2, read
    sent = r.extras["kernel_bytes_sent"]
    msgs = r.extras["kernel_msgs_sent"]
    assert msgs == [60] * 5  # one message every merge period (5 steps) per agent
    assert all(b > 0 for b in sent)


def test_blocks_relay_only_through_the_gate_and_fit_the_budget():
    bf = build_field("compact")
    sc = bf.scenario
    cfg = D2ocConfig(n_agents=3)
    # agents 1-2 12 m apart (in range), agent 3 far away
    starts = np.array([[20.0, 20.0], [32.0, 20.0], [180.0, 180.0]])
    ctx = MissionContext(cfg=cfg, prior_points_m=sc.prior.points_m, prior_weights=sc.prior.weights,
                         start_positions_m=starts, seed=0,
                         options={"kernel_exchange": {"budget_bytes": 4000}})
    team = make_team("d2oc-kernel", ctx, 20)
    from onboard.core import Readings
    rng = np.random.default_rng(0)
    for k in range(11):
        frames = [Readings(p + rng.uniform(-8, 8, (16, 2)), np.full(16, 1e-5)) for p in starts]
        team.command(k, 0.2 * k, starts, np.zeros((3, 2)), frames)
    pols: list[KernelD2ocPolicy] = team.plan.policies
    assert set(pols[0].known) == {2} and set(pols[1].known) == {1}
    assert pols[2].known == {}
    for p in pols:  # 3 messages each; own block alone is ~1.5 kB, so relays fit the 4 kB budget
        assert p.msgs_sent == 3 and p.bytes_sent <= 3 * 4000


def test_cli_estimator_flag_rejects_a_method_without_a_kernel_variant(capsys):
    assert cli_main(["run", "--method", "lawnmower", "--estimator", "kernel", "--steps", "1"]) == 2
    assert "no kernel variant" in capsys.readouterr().err


def test_hidden_field_prior_misses_the_strong_source():
    """The benchmark field of issue 14: no uniform share in the prior, and its strong source (half
    the truth's mass within 15 m) lies more than 50 m from every prior point."""
    bf = build_field("hidden")
    sc = bf.scenario
    spot = bf.sources_m[-1]
    assert np.hypot(*(sc.prior.points_m - spot).T).min() > 50.0
    c, m = sc.field.cell_centers(), sc.field.cell_masses()
    assert m[np.hypot(*(c - spot).T) < 15.0].sum() / m.sum() > 0.45
    # the prior is drawn from the two plumes it knows only (no uniform share)
    near = np.hypot(*(sc.prior.points_m[:, None, :] - bf.sources_m[None, :2, :]).transpose(2, 0, 1))
    assert np.median(near.min(axis=1)) < 40.0


@pytest.mark.parametrize("gate_on_arrival", [True, False])
def test_kernel_messages_follow_the_exchanges_gating_rule(gate_on_arrival):
    """Real time: a kernel message from out of range is dropped on arrival by the range gate.
    Lockstep (``gate_on_arrival=False``): it is kept on arrival and judged only when taken, against
    our position at that vehicle time, so what a merge sees never depends on when a message
    arrived relative to our own tick (the lockstep mission equals the in-process one to the bit)."""
    from comms import Keys, MemoryBus, MemoryTransport
    from comms.schema import KernelStatsMsg
    from onboard.core import Readings
    from onboard.core.samples import from_prior
    from onboard.core.step import initial_agent
    from onboard.wire import PeerExchange

    cfg = D2ocConfig(n_agents=2)
    sc = build_field("compact").scenario
    bus, keys = MemoryBus(), Keys("t")
    where = {1: np.array([20.0, 20.0]), 2: np.array([180.0, 180.0])}   # far out of range at first
    pols, agents = {}, {}
    for i in (1, 2):
        ex = PeerExchange(MemoryTransport(bus), i, cfg, keys, lambda i=i: where[i],
                          gate_on_arrival=gate_on_arrival)
        pols[i] = KernelD2ocPolicy()
        pols[i].attach(ex)
        agents[i] = initial_agent(i, where[i], cfg, 0.0)
    s0 = from_prior(sc.prior.points_m, sc.prior.weights, cfg)
    frame = Readings(where[2] + np.zeros((4, 2)), np.full(4, 1e-5))
    pols[2].sense(agents[2], s0, frame, cfg)          # step 0: an exchange step, agent 2 publishes
    kept = [m for m in pols[1]._fresh if isinstance(m, KernelStatsMsg)]
    assert len(kept) == (0 if gate_on_arrival else 1)
    where[1] = np.array([175.0, 175.0])               # agent 1 flies into range before it takes
    from dataclasses import replace
    pols[1].act(replace(agents[1], pos_m=where[1]), s0, None, [], cfg)
    assert set(pols[1].known) == (set() if gate_on_arrival else {2})


def test_kernel_messages_are_the_round_lockstep_waits_for_and_the_emulated_loss_drops():
    """The kernel policy's message is its agent's only exchange message: the Mission publishes no
    sample set, ``PeerExchange.wait_round`` completes on kernel messages, and a message that the
    lockstep loss draws as lost is dropped (heard, so not waited for) as a sample set would be."""
    from comms import Keys, MemoryBus, MemoryTransport
    from onboard.mission import Mission
    from onboard.wire import PeerExchange

    cfg = D2ocConfig(n_agents=2)
    sc = build_field("compact").scenario
    bus, keys = MemoryBus(), Keys("t")
    samples_seen = []
    MemoryTransport(bus).subscribe(keys.all_samples(), lambda k, p: samples_seen.append(k))
    where = {1: np.array([100.0, 100.0]), 2: np.array([105.0, 100.0])}
    lose = {(1, 2, 0.0)}    # agent 1 loses agent 2's message of t = 0 s, nothing else
    ms = {}
    for i in (1, 2):
        ex = PeerExchange(MemoryTransport(bus), i, cfg, keys, lambda i=i: where[i], gate_on_arrival=False,
                          lost_fn=lambda sender, t_s, i=i: (i, sender, round(t_s, 3)) in lose)
        ms[i] = Mission(cfg, i, sc.prior.points_m, sc.prior.weights, KernelD2ocPolicy(), 20, ex)
    for k in range(11):
        t_s = k * cfg.dt_s
        for i in (1, 2):
            ms[i].sense(t_s, where[i], np.zeros(2), None)
        for i in (1, 2):
            ms[i].share()
        if k % cfg.merge_period_steps == 0:
            for i in (1, 2):
                assert ms[i].wait_peers(0.5) == []     # every round complete on kernel messages
        for i in (1, 2):
            ms[i].act()
    assert samples_seen == []
    assert [m.counters["published"] for m in ms.values()] == [0, 0]
    assert ms[1].exchange.lost == 1 and ms[2].exchange.lost == 0
    assert [ms[1].exchange.waits["complete"], ms[2].exchange.waits["complete"]] == [3, 3]
    # agent 1 took agent 2's messages of t = 1 s and 2 s (t = 0 s was lost); agent 2 took all three
    assert [m["peer_t_s"] for m in ms[1].merges] == [1.0, 2.0]
    assert [m["peer_t_s"] for m in ms[2].merges] == [0.0, 1.0, 2.0]
    assert ms[1].counters["merged_sets"] == 2 and ms[2].peers_in_range() == 1


def test_d2oc_ai_kernel_grows_the_virtual_std_where_read_long_ago_and_resets_it_where_read_now():
    """d2oc-ai-kernel: MLP-AdaptiveStd trains online on the drive's points (a loss every T_MLP
    steps); after 80 s a point whose cell was read more than τ_visit ago or never has grown
    σ_v, and a point in a cell read this step has σ_v = 0."""
    from onboard.core.kernel import estimate
    from onboard.core.kernel_drive import point_view
    assert "d2oc-ai-kernel" in method_names()
    bf = build_field("plumes")
    seen = {}
    r = run_mission(MissionConfig(method="d2oc-ai-kernel", n_agents=3, steps=400, seed=102,
                                  eval_every_steps=0, final_cell_m=4.0), bf.scenario,
                    observer=lambda k, frames, team: seen.setdefault("team", team))
    assert r.step_errors == 0
    losses = r.extras["mlp_loss"]["agent1"]
    assert len(losses) == 399 // 10 and all(np.isfinite(l) for _, l in losses)
    p = seen["team"].plan.policies[0]
    share = p._sigma_v_rel
    assert share.min() >= 0.0 and share.max() <= 1.0
    t_now = 399 * 0.2
    st, _ = p.team_stats()
    km = estimate(st, p._prior, p.kcfg)
    view = point_view(p._points, km, st.omega, p._last_read_s, p._g, D2ocConfig(n_agents=3), share)
    stale = (view.last_visit_s < t_now - 40.0 - 1e-9)
    now = view.last_visit_s >= t_now - 1e-9
    assert stale.sum() > 50 and share[stale].mean() > 0.3, (stale.sum(), share[stale].mean())
    assert now.any() and np.all(share[now] == 0.0)


def test_meanvar_gives_the_prior_value_of_an_unread_points_cells_and_nothing_else():
    """d2oc-ai-kernel's blend: where a drive point's own cell is unread, MLP-MeanVar's μ of that
    point replaces the prior value of the cells it owns; cells of read points keep the prior.
    (A stand-in estimator gives μ = 7 everywhere and no virtual std: no torch needed.)"""
    from onboard.core import AgentView, Estimates, Readings, VirtualUpdate
    from onboard.core.kernel import estimate
    from onboard.core.samples import from_prior
    from onboard.core.step import initial_agent

    class Seven:
        meanvar = object()
        calls = 0

        def estimate(self, s, agent: AgentView, cfg):
            Seven.calls += 1
            return Estimates(mu=np.full(s.n, 7.0), var=np.ones(s.n))

        def update_virtual(self, s, agent, cfg):
            return VirtualUpdate(sigma_v=np.zeros(s.n))

    cfg = D2ocConfig(n_agents=1)
    sc = build_field("compact").scenario
    s0 = from_prior(sc.prior.points_m, sc.prior.weights, cfg)
    pol = KernelD2ocPolicy(virtual=Seven())
    agent = initial_agent(1, [100.0, 100.0], cfg, 0.0)
    frame = Readings(np.array([100.0, 100.0]) + np.random.default_rng(0).uniform(-5, 5, (16, 2)), np.full(16, 1e-4))
    pol.sense(agent, s0, frame, cfg)
    pts = pol._points.copy()            # the points of this step (its Lloyd move comes after)
    pol.act(agent, s0, frame, [], cfg)
    assert Seven.calls == 1
    g = pol._g
    labels = pol._labels                # the partition this step used
    x0, _, y0, _ = g.domain_m
    own = (np.floor((pts[:, 1] - y0) / g.dy).astype(int) * g.nx
           + np.floor((pts[:, 0] - x0) / g.dx).astype(int))
    st, _ = pol.team_stats()
    unread_pt = st.omega[own] == 0
    assert unread_pt.any() and (~unread_pt).any()
    from_mlp = unread_pt[labels]
    assert np.all(pol._blend_prior[from_mlp] == 7.0)
    assert np.array_equal(pol._blend_prior[~from_mlp], pol._prior[~from_mlp])
    # the reported map blends with it: an unread cell of an unread point holds 7
    km = estimate(st, pol._blend_prior, pol.kcfg)
    far = from_mlp & (st.omega == 0)
    assert np.allclose(km.mean[far], 7.0)
    # an estimator without MeanVar leaves the prior map's values
    class NoMeanVar(Seven):
        meanvar = None

    pol2 = KernelD2ocPolicy(virtual=NoMeanVar())
    pol2.sense(agent, s0, frame, cfg)
    pol2.act(agent, s0, frame, [], cfg)
    assert pol2._blend_prior is None and Seven.calls == 1


def test_meanvar_probe_scores_unread_samples_against_the_truth():
    from experiments.meanvar_probe import probe
    snaps = probe("compact", 3, (10, 20))
    assert [s.step for s in snaps] == [10, 20]
    for s in snaps:
        assert s.n_unread > 0 and np.isfinite(s.mae_prior) and np.isfinite(s.mae_meanvar)
        assert s.mae_prior > 0 and s.mae_meanvar > 0


def test_the_fine_layer_travels_with_the_blocks_and_reading_the_map_changes_nothing():
    """60 s on ``compact`` with the fine layer: every fifth message carries fine blocks, each agent
    holds other origins' fine blocks of at most ``fine_cells`` cells' children, and ``map()`` is a
    pure read (asking for it mid-mission leaves the agent's state and the flight unchanged)."""
    bf = build_field("compact")
    opts = {"kernel": {"fine_cells": 16}}
    runs = []
    for ask in (False, True):
        seen = {}

        def observer(k, frames, team):
            seen.setdefault("team", team)
            if ask and k % 37 == 0:
                team.maps()

        mc = MissionConfig(method="d2oc-ai-kernel", n_agents=5, steps=300, seed=102, eval_every_steps=0,
                           final_cell_m=4.0, options=opts)
        runs.append((run_mission(mc, bf.scenario, observer=observer), seen["team"].plan.policies))
    (r0, p0), (r1, p1) = runs
    np.testing.assert_array_equal(r0.trajectories_m, r1.trajectories_m)
    for a, b in zip(p0, p1):
        np.testing.assert_array_equal(a._own_f.omega, b._own_f.omega)
        assert a.bytes_sent == b.bytes_sent
    from onboard.core.kernel import fine_grid
    for p in p0:
        assert p.known_fine, "no fine block arrived"
        fg = fine_grid(p._g)
        for o, blk in p.known_fine.items():
            assert blk.fine and o != p.exchange.sysid and blk.cov_idx.size == 0
            parents = np.unique((blk.idx.astype(int) // fg.nx // 2) * p._g.nx + (blk.idx.astype(int) % fg.nx) // 2)
            assert len(parents) <= 16
        m1, m2 = p.map(None), p.map(None)
        np.testing.assert_array_equal(m1[0], m2[0])
        np.testing.assert_array_equal(m1[1], m2[1])
    assert all(len(m[0]) == 300 for m in r0.maps)

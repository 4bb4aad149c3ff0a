"""The ground station's kernel map (missions flown with ``--estimator kernel``): ``ZenohIngest``
takes real encoded ``KernelStatsMsg`` payloads through the one ``Inbox``, ``SwarmState`` keeps per
origin the newest coarse and fine block heard from any sender (``onboard.core.fusion.join``), and
the fused map is the agents' own reported-map function on the mission's prior; the scorer, the
snapshot and a replay of the recording use it."""
from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from comms import DecodeLimits, Keys
from groundstation.kernel_map import KernelMapConfig, KernelTeamMap
from groundstation.state import SwarmState
from groundstation.zenoh_link import ZenohIngest
from kernel_payloads import EXTENT, GRID, KCFG, origin_blocks, payload, prior_rel, readings
from onboard.core.kernel import fine_grid
from onboard.core.kernel_drive import lloyd
from onboard.core.kernel_report import report_cells, sum_blocks
from sim_vehicle.world import load_scenario

pytestmark = pytest.mark.timeout(120)
KEYS = Keys("sim")


@pytest.fixture(scope="module")
def sc():
    return load_scenario()


@pytest.fixture(scope="module")
def blocks(sc):
    """Origin 1 read the west half of the landfill, origin 2 the east half; versions 1 and 2 of
    each (version 2 read twice as densely)."""
    out = {}
    for origin, xr in ((1, (0.0, 100.0)), (2, (100.0, 200.0))):
        for version, step in ((1, 4), (2, 2)):
            pos, val = readings(sc.field, xr, seed=10 * origin + version, step=step)
            out[(origin, version)] = origin_blocks(origin, version, 10.0 * version, pos, val, sc.prior)
    return out


def _station(sc, cfg: KernelMapConfig = KernelMapConfig()):
    st = SwarmState(kernel=KernelTeamMap(EXTENT, cfg, sc.prior.points_m, sc.prior.weights))
    return st, ZenohIngest(st, KEYS, DecodeLimits())


def _state_of(st: SwarmState) -> dict:
    k = st.kernel
    return {o: b.order_key() for o, b in k.known.items()} | {-o: b.order_key() for o, b in k.known_fine.items()}


def test_the_newest_block_per_origin_wins_from_any_sender_and_older_or_repeated_ones_change_nothing(sc, blocks):
    st, ing = _station(sc)
    ing.handle(KEYS.kernel(1), payload(1, 1, 10.0, blocks[(1, 1)]), 1.0)
    assert set(st.kernel.known) == {1} and st.kernel.known[1].version == 1 and set(st.kernel.known_fine) == {1}
    # agent 2 relays origin 1's version 2 with its own version 1: both advance
    ing.handle(KEYS.kernel(2), payload(2, 1, 10.0, blocks[(2, 1)] + blocks[(1, 2)]), 1.1)
    k = st.kernel
    assert {o: b.version for o, b in k.known.items()} == {1: 2, 2: 1}
    assert {o: b.version for o, b in k.known_fine.items()} == {1: 2, 2: 1}
    assert k.known[1].same(blocks[(1, 2)][0]) and k.known_fine[1].same(blocks[(1, 2)][1])
    assert st.counters["kernel_msgs"] == 2 and st.counters["kernel_blocks_new"] == 2 + 4
    before, version = _state_of(st), k.version
    m0 = st.kernel_map(fresh=True)
    # agent 1's next message comes late, after agent 2 relayed its newer state: its old version
    # (a newer message of agent 1's, carrying its version 1 block) changes nothing
    ing.handle(KEYS.kernel(1), payload(1, 2, 10.0, blocks[(1, 1)]), 1.2)
    assert _state_of(st) == before and k.version == version and st.counters["kernel_blocks_new"] == 6
    assert st.counters["kernel_msgs"] == 3 and st.counters["kernel_dropped"] == 0
    # the very same payload again (zenoh's redelivery, a replay attack): the Inbox refuses its
    # sequence number: a counted drop
    again = payload(2, 1, 10.0, blocks[(2, 1)] + blocks[(1, 2)])
    ing.handle(KEYS.kernel(2), again, 1.3)
    assert _state_of(st) == before and st.counters["kernel_dropped"] == 1 and st.counters["zenoh_dropped"] == 1
    m1 = st.kernel_map(fresh=True)
    assert m1 is m0, "nothing changed: the map must not be recomputed"
    assert st.agents[1].kernel_msgs == 2 and st.agents[2].kernel_msgs == 1


def test_malformed_foreign_or_mismatched_kernel_payloads_are_counted_drops_and_change_nothing(sc, blocks, caplog):
    st, ing = _station(sc)
    good = payload(1, 1, 10.0, blocks[(1, 1)])
    ing.handle(KEYS.kernel(1), good, 1.0)
    before = _state_of(st)
    ing.handle(KEYS.kernel(1), b"D2 not a kernel message", 1.1)               # garbage
    ing.handle(KEYS.kernel(1), payload(1, 2, 10.0, blocks[(1, 2)])[:-7], 1.2)  # truncated
    ing.handle(KEYS.kernel(1), payload(2, 1, 10.0, blocks[(2, 2)]), 1.3)      # agent 2's on agent 1's key
    bad = bytearray(payload(1, 3, 10.0, blocks[(1, 2)]))
    bad[38 + 6 + 22] = 9                                                     # first block's flags: 9
    ing.handle(KEYS.kernel(1), bytes(bad), 1.4)
    assert st.counters["zenoh_dropped"] == 4 and st.counters["kernel_dropped"] == 4
    with caplog.at_level(logging.WARNING, logger="groundstation.state"):
        for seq in (4, 5):                      # another area or cell size: decodes, but not our grid
            ing.handle(KEYS.kernel(1), payload(1, seq, 10.0, blocks[(1, 2)][:1], nx=60, ny=50), 1.5)
    assert st.counters["kernel_dropped"] == 6 and st.counters["zenoh_dropped"] == 4
    assert len([r for r in caplog.records if "not the ground station's 50x50" in r.getMessage()]) == 1
    assert _state_of(st) == before and st.counters["kernel_msgs"] == 1
    ing.handle(KEYS.kernel(1), payload(1, 6, 10.0, blocks[(1, 2)]), 1.6)       # and the stream goes on
    assert st.kernel.known[1].version == 2


def test_the_fused_map_is_the_agents_function_on_the_mission_prior(sc, blocks):
    st, ing = _station(sc)
    assert st.kernel_map() is None
    np.testing.assert_array_equal(st.kernel.prior_rel, prior_rel(sc.prior))   # the agents' prior, to the bit
    for seq, key in enumerate(((1, 2), (2, 2)), 1):
        ing.handle(KEYS.kernel(key[0]), payload(key[0], seq, 20.0, blocks[key]), 1.0)
    km = st.kernel_map(fresh=True)
    k = st.kernel
    st_c = sum_blocks([k.known[1], k.known[2]], GRID)
    st_f = sum_blocks([k.known_fine[1], k.known_fine[2]], fine_grid(GRID))
    cells, mass = report_cells(st_c, st_f, prior_rel(sc.prior), GRID, KCFG)
    assert len(cells) > GRID.n_cells, "the fine layer refined nothing"
    pts, w = lloyd(k.start_points_m, cells, mass, KernelMapConfig().lloyd_iters)
    np.testing.assert_array_equal(km.points_m, pts)
    np.testing.assert_array_equal(km.weights, w)
    assert km.points_m.shape == (len(sc.prior.points_m), 2) and w.sum() == pytest.approx(1.0)
    assert km.origins == (1, 2) and km.fine_origins == (1, 2)
    # the same blocks heard in the other order, through other senders: the same bits
    st2, ing2 = _station(sc)
    ing2.handle(KEYS.kernel(2), payload(2, 1, 20.0, blocks[(1, 1)] + blocks[(2, 2)]), 1.0)
    ing2.handle(KEYS.kernel(1), payload(1, 1, 20.0, blocks[(1, 2)]), 1.1)
    km2 = st2.kernel_map(fresh=True)
    np.testing.assert_array_equal(km2.points_m, km.points_m)
    np.testing.assert_array_equal(km2.weights, km.weights)


def test_the_scorer_scores_the_fused_map_and_it_beats_each_half_and_the_prior(sc, blocks):
    from groundstation.scoring import Scorer, ScorerConfig
    from sim_vehicle.world.metrics import grid_measure, w2
    truth = grid_measure(sc.field, ScorerConfig().cell_m)
    prior_w2 = w2(sc.prior.points_m, sc.prior.weights, truth)
    halves = []
    for origin in (1, 2):
        one, ing1 = _station(sc)
        ing1.handle(KEYS.kernel(origin), payload(origin, 1, 20.0, blocks[(origin, 2)]), 1.0)
        halves.append(w2(one.kernel_map().points_m, one.kernel_map().weights, truth))
    st, ing = _station(sc)
    ing.handle(KEYS.kernel(1), payload(1, 1, 20.0, blocks[(1, 2)] + blocks[(2, 2)]), 1.0)
    st.sim_time_s = 20.0
    scorer = Scorer(st, sc.field, ScorerConfig(eval_every_s=30.0))
    assert scorer.step(), "a kernel mission has no sample set: the scorer must score the fused map"
    team = st.series["w2_map"][-1]
    assert st.w2_agents == {} and st.series["w2_coverage"] == [None]
    # the whole area read: far better than the prior, and than either half alone
    assert team < 0.5 * prior_w2 and team < min(halves) - 1.0, (team, halves, prior_w2)


def test_the_recomputation_waits_for_a_new_block_and_swarm_time(sc, blocks):
    st, ing = _station(sc, KernelMapConfig(recompute_every_s=5.0))
    ing.handle(KEYS.kernel(1), payload(1, 1, 10.0, blocks[(1, 1)]), 1.0)
    m1 = st.kernel_map()
    assert m1.t_s == 10.0 and st.kernel.computes == 1
    assert st.kernel_map() is m1 and st.kernel.computes == 1              # nothing new
    ing.handle(KEYS.kernel(2), payload(2, 1, 12.0, blocks[(2, 1)]), 1.1)   # new, 2 s later
    assert st.kernel_map() is m1 and st.kernel.computes == 1              # throttled for the dashboard
    m2 = st.kernel_map(fresh=True)                                         # the scorer's
    assert m2.version > m1.version and m2.origins == (1, 2) and st.kernel.computes == 2
    ing.handle(KEYS.kernel(1), payload(1, 2, 14.0, blocks[(1, 2)]), 1.2)
    assert st.kernel_map() is m2
    ing.handle(KEYS.kernel(2), payload(2, 2, 17.5, blocks[(2, 2)]), 1.3)   # 5.5 s after m2's
    m3 = st.kernel_map()
    assert m3.version > m2.version and m3.t_s == 17.5 and st.kernel.computes == 3


def test_the_snapshot_carries_the_map_layer_and_the_counters(sc, blocks):
    st, ing = _station(sc)
    assert st.snapshot(0.0)["kernel_map"] is None
    ing.handle(KEYS.kernel(1), payload(1, 1, 10.0, blocks[(1, 2)] + blocks[(2, 1)]), 1.0)
    ing.handle(KEYS.kernel(1), b"junk", 1.1)
    snap = json.loads(json.dumps(st.snapshot(2.0), allow_nan=False))
    km = snap["kernel_map"]
    assert km["map_origins"] == [1, 2] and km["origins"] == [1, 2] and km["prior"] == "mission prior"
    assert len(km["points"]) == len(sc.prior.points_m) == len(km["weights"])
    assert sum(km["weights"]) == pytest.approx(1.0, abs=1e-3)
    assert snap["counters"]["kernel_msgs"] == 1 and snap["counters"]["kernel_dropped"] == 1
    assert snap["agents"][0]["kernel_msgs"] == 1
    assert "points" not in st.snapshot(2.0, with_samples=False)["kernel_map"]


def test_a_replayed_recording_of_kernel_payloads_shows_the_same_map(sc, blocks, tmp_path):
    import time

    from groundstation.recorder import ZenohLogWriter
    from groundstation.replay import ReplayConfig, Replayer
    from sim_vehicle.world import default_scenario_path, prior_path_for
    live, ing = _station(sc)
    zl = ZenohLogWriter(tmp_path / "zenoh.log")
    t0 = time.time() - 50
    feed = [(KEYS.kernel(1), payload(1, 1, 10.0, blocks[(1, 1)])),
            (KEYS.kernel(2), payload(2, 1, 10.0, blocks[(2, 1)] + blocks[(1, 1)])),
            (KEYS.kernel(2), b"junk"),
            (KEYS.kernel(1), payload(1, 2, 20.0, blocks[(1, 2)] + blocks[(2, 1)])),
            (KEYS.kernel(2), payload(2, 2, 20.0, blocks[(2, 2)]))]
    for i, (key, p) in enumerate(feed):
        zl.write(key, p, t0 + 0.1 * i)          # the monitor records each raw payload, then handles it
        ing.handle(key, p, t0 + 0.1 * i)
    zl.close()
    rep = Replayer(ReplayConfig(tmp_path, speed=50.0, prior_path=str(prior_path_for(default_scenario_path())))).start()
    assert rep.done.wait(20)
    rep.close()
    assert rep.fed["zenoh"] == len(feed)
    a, b = live.kernel_map(fresh=True), rep.state.kernel_map(fresh=True)
    np.testing.assert_array_equal(a.points_m, b.points_m)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert rep.state.counters["kernel_msgs"] == 4 and rep.state.counters["kernel_dropped"] == 1
    assert rep.state.kernel.summary()["versions"] == {"1": 2, "2": 2}


def test_a_monitor_without_the_prior_says_so_and_still_maps(blocks):
    st = SwarmState()                           # no prior given: a uniform prior, named in the snapshot
    ZenohIngest(st, KEYS, DecodeLimits()).handle(KEYS.kernel(1), payload(1, 1, 10.0, blocks[(1, 2)]), 1.0)
    km = st.kernel_map()
    assert km is not None and km.weights.sum() == pytest.approx(1.0)
    assert st.snapshot(0.0)["kernel_map"]["prior"].startswith("uniform")


def test_the_kernel_map_config_is_validated():
    from groundstation.errors import ConfigError
    for kw in ({"lloyd_iters": -1}, {"lloyd_iters": 2.5}, {"recompute_every_s": float("nan")},
               {"recompute_every_s": -1.0}, {"estimator": {"cell_m": 4.0}}):
        with pytest.raises(ConfigError):
            KernelMapConfig(**kw)

"""The agent's side of lockstep without sockets: the marker gate, the answer rule and the step timing
against the simulator's pure core (a scripted lockstep vehicle), the wall-clock watchdog, and the
exchange wait (arrival order, a dead peer)."""
from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from comms import Keys, MemoryBus, MemoryTransport
from comms.dialect import load_mavlink
from comms.mavlink import MavDecoder
from onboard.agent import EXIT_ABORTED, Agent
from onboard.config import AgentConfig
from onboard.core import D2ocConfig, EmpiricalEstimator, Readings
from onboard.errors import AgentConfigError
from onboard.lockstep import MarkerGate, answer_message
from onboard.mission import Mission
from onboard.policy import D2ocPolicy
from onboard.wire import PeerExchange
from sim_vehicle.cli import build_parser, config_from_args
from sim_vehicle.simcore import SimCore

mavlink = load_mavlink()
PRIOR = Path(__file__).resolve().parents[2] / "sim_vehicle" / "world" / "data" / "landfill_prior.npz"
_V = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _st(ms: int, sysid: int = 1):
    enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return MavDecoder(mavlink).decode(mavlink.MAVLink_system_time_message(123, ms).pack(enc))[0]


def _hb():
    return MavDecoder(mavlink).decode(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(_V))[0]


# ---------------------------------------------------------------------------- the marker gate
def test_gate_attaches_at_the_first_marker_cuts_at_new_ones_and_answers_repeats_without_ticking():
    g = MarkerGate(sysid=1, period_ms=200)
    ticks, ans = g.push([_hb(), _st(0), _hb()])  # T = 0 telemetry with its streamed SYSTEM_TIME ...
    assert ticks == [] and ans == [0] and g.attached_ms == 0
    ticks, ans = g.push([_hb(), _st(0)])  # ... then the real marker: everything before it is dropped
    assert ticks == [] and ans == [0] and g.buffered == 0 and g.counters["discarded_before_first"] == 3
    ticks, ans = g.push([_st(200)])
    assert [t.ms for t in ticks] == [200] and len(ticks[0].msgs) == 1 and ans == []
    hb1, hb2 = _hb(), _hb()
    ticks, ans = g.push([hb1, _st(200), _st(500), hb2])  # a repeat; a streamed SYSTEM_TIME off the period grid
    assert ticks == [] and ans == [200] and g.buffered == 3
    ticks, ans = g.push([_st(400), _st(600, sysid=2)])  # another vehicle's SYSTEM_TIME is data
    assert [t.ms for t in ticks] == [400] and ans == [] and g.buffered == 1
    assert [m.get_type() for m in ticks[0].msgs] == ["HEARTBEAT", "SYSTEM_TIME", "HEARTBEAT", "SYSTEM_TIME"]
    assert ticks[0].msgs[0] is hb1 and ticks[0].msgs[2] is hb2 and ticks[0].t_s == 0.4
    ticks, ans = g.push([_st(200), _st(600), _st(800)])  # an old one is ignored; two new ones: two ticks
    assert [t.ms for t in ticks] == [600, 800] and g.counters["old_markers"] == 1
    assert [m.get_srcSystem() for m in ticks[0].msgs] == [2, 1] and len(ticks[1].msgs) == 1
    assert g.counters["repeats"] == 2 and g.counters["ticks"] == 4
    g.push([_st(30_000)])
    ticks, _ = g.push([_st(0)])  # more than 10 s back: the simulator restarted
    assert [t.ms for t in ticks] == [0] and g.counters["restarts"] == 1


def test_answer_is_system_time_zero_unix_and_the_marker_ms():
    m = answer_message(12_400)
    assert m.get_type() == "SYSTEM_TIME" and m.time_unix_usec == 0 and m.time_boot_ms == 12_400


def test_lockstep_config_is_validated():
    kw = dict(sysid=1, connect_url="udpin://127.0.0.1:1", prior_path=PRIOR)
    assert AgentConfig(**kw, lockstep=True).lockstep_period_ms == 200
    assert AgentConfig(**kw, lockstep=True, lockstep_period_s=0.1).lockstep_period_ms == 100
    for bad in (dict(exchange_grace_s=-1.0), dict(exchange_grace_s=float("nan")),
                dict(lockstep_watchdog_s=0.1), dict(lockstep=True, lockstep_period_s=0.15),
                dict(lockstep=True, lockstep_period_s=0.5), dict(lockstep=True, dt_s=0.2005)):
        with pytest.raises(AgentConfigError):
            AgentConfig(**kw, **bad)


# ---------------------------------------------------------------------------- a scripted lockstep vehicle
class LockstepSim:
    """One SimCore vehicle behind a fake Connection that behaves as ``sim_vehicle --lockstep``:
    the next period runs only once the current marker was answered; an unanswered marker is
    re-sent; every message is packed and decoded. ``pause_wall_s`` holds the clock once (a
    starved simulator), ``die_after_s`` stops it (a dead one), ``resend_every`` re-sends each
    answered marker too (duplicates, as UDP re-sends give)."""

    def __init__(self, pause_at_s: float = -1.0, pause_wall_s: float = 0.0, die_after_s: float = 1e9,
                 resend_every: bool = False):
        args = build_parser().parse_args(["--n", "1"])
        scfg, field = config_from_args(args)
        self.core = SimCore(scfg.sim, field, list(scfg.vehicles))
        self.enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.aenc = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
        self.dec, self.vdec = MavDecoder(mavlink), MavDecoder(mavlink)
        self.pause_at_s, self.pause_wall_s, self.die_after_s = pause_at_s, pause_wall_s, die_after_s
        self.resend_every = resend_every
        self.pending: list = []
        self.current_ms = self.core.queue_markers()
        self.answered = False
        self.answers: list[tuple[int, int]] = []  # (marker ms, answer ms)
        self.sent: list[list] = []  # per marker: what the agent sent before its answer
        self._batch: list = []
        self._hold_until = None
        self._first = True

    def _out(self) -> list:
        msgs = []
        for i, o in self.core.take_outgoing():
            if o.link in (None, "api"):
                msgs += self.dec.decode(o.msg.pack(self.enc))
        return msgs

    def recv(self, timeout_s: float) -> list:
        if self._first:
            self._first = False
            return self._out()
        if not self.answered:
            time.sleep(min(timeout_s, 0.001))
            return []
        if self.core.now_s >= self.die_after_s:
            time.sleep(timeout_s)
            return []
        if self.pause_at_s >= 0 and self.core.now_s >= self.pause_at_s:
            if self._hold_until is None:
                self._hold_until = time.monotonic() + self.pause_wall_s
            if time.monotonic() < self._hold_until:
                time.sleep(timeout_s)
                return []
            self.pause_at_s = -1.0
        extra = []
        if self.resend_every:
            self.core.queue_markers()
            extra = self._out()  # the same marker again, after the answer
        self.current_ms = self.core.step_period(0.2)
        self.answered = False
        return extra + self._out()

    def send(self, msgs: list) -> None:
        items = []
        for m in msgs:
            for d in self.vdec.decode(m.pack(self.aenc)):
                items.append(("api", d))
                if d.get_type() == "SYSTEM_TIME":
                    self.answers.append((self.current_ms, int(d.time_boot_ms)))
                    if int(d.time_boot_ms) == self.current_ms:
                        self.answered = True
                else:
                    self._batch.append(d)
            if m.get_type() == "SYSTEM_TIME":
                self.sent.append(self._batch)
                self._batch = []
        self.core.handle_inbox(0, items)

    def close(self) -> None:
        pass


def _agent(steps: int = 40, **kw) -> Agent:
    cfg = AgentConfig(sysid=1, connect_url="udpin://127.0.0.1:1", prior_path=PRIOR, n_agents=1, steps=steps,
                      lockstep=True, estimator="samples", **kw)
    return Agent(cfg, EmpiricalEstimator(), "d2oc", None)


def test_answers_every_marker_after_its_setpoint_and_steps_once_per_period_on_marker_times():
    sim = LockstepSim()
    agent = _agent()
    code = agent.run(sim, threading.Event())
    assert code == 0 and agent.flight.phase.value == "done", agent.exit_reason
    # every marker answered with its own time, in order, every one once; T = 0 is where the agent
    # attaches without a tick (answered twice if the T = 0 burst also carries a streamed SYSTEM_TIME)
    markers = [m for m, _ in sim.answers]
    n0 = markers.count(0)
    assert [a for _, a in sim.answers] == markers and n0 in (1, 2) and markers[n0:n0 + 2] == [200, 400]
    assert all(b - a == 200 for a, b in zip(markers[n0 - 1:], markers[n0:]))
    assert all(batch == [] for batch in sim.sent[:n0])  # nothing but the answer before the first tick
    # the answer is the last thing of each tick; setpoints carry the vehicle time they were computed at
    sp = [(ms, m) for ms, batch in zip(markers, sim.sent) for m in batch
          if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(sp) > 40 and all(m.time_boot_ms == ms for ms, m in sp)
    # one D2OC step per period of vehicle time, at marker times, while the mission ran
    times_ms = [round(t * 1000) for t in agent.mission.times_s]
    assert len(times_ms) == 40 and all(t in markers for t in times_ms)
    assert np.all(np.diff(times_ms) == 200)
    assert agent.lockstep_gate.counters["repeats"] == n0 - 1


def test_duplicate_markers_are_answered_again_and_change_nothing():
    base, dup = LockstepSim(), LockstepSim(resend_every=True)
    a, b = _agent(steps=20), _agent(steps=20)
    assert a.run(base, threading.Event()) == 0 and b.run(dup, threading.Event()) == 0
    assert b.lockstep_gate.counters["repeats"] > 50
    extra = b.lockstep_gate.counters["repeats"] - a.lockstep_gate.counters["repeats"]
    assert len(dup.answers) == len(base.answers) + extra
    pa, pb = a.mission.map(), b.mission.map()
    assert np.array_equal(pa[0], pb[0]) and np.array_equal(pa[1], pb[1])
    assert a.mission.times_s == b.mission.times_s and a.mission.trajectory == b.mission.trajectory


class EagerLockstepSim(LockstepSim):
    """The real simulator's timing: it advances the moment the current marker is answered (what
    the agent sends after that answer is handled at the next period), and a marker re-sent while
    the agent was too busy to read reaches it in the same batch as the original one."""

    def __init__(self, resend_unread: bool = False):
        super().__init__()
        self.resend_unread = resend_unread
        self._ready: list = []

    def recv(self, timeout_s: float) -> list:
        if self._first:
            self._first = False
            return self._out()
        if not self._ready:
            time.sleep(min(timeout_s, 0.001))
            return []
        out, self._ready = self._ready, []
        return out

    def send(self, msgs: list) -> None:
        items = []
        for m in msgs:
            for d in self.vdec.decode(m.pack(self.aenc)):
                items.append(("api", d))
                if d.get_type() == "SYSTEM_TIME" and int(d.time_boot_ms) == self.current_ms:
                    self.core.handle_inbox(0, items)      # what came before the answer acts at T_k
                    items = []
                    self.answers.append((self.current_ms, int(d.time_boot_ms)))
                    self.current_ms = self.core.step_period(0.2)
                    out = self._out()
                    if self.resend_unread:                # the agent was slow: a re-send is queued too
                        self.core.queue_markers()
                        out += self._out()
                    self._ready += out
        self.core.handle_inbox(0, items)                  # the rest: at the period it arrived in


def test_a_marker_resent_before_the_agent_read_it_is_answered_by_its_tick_not_before_it():
    """A busy agent finds period k's marker twice in one read (the simulator re-sent it after
    0.25 s). Answering the repeat before ticking would let the simulator run period k+1 before the
    setpoints computed for T_k arrived: they would act one period late, and the mission would part
    from the same seed's other runs without any failsafe to show it (a networked run under load
    diverged from the in-process reference this way)."""
    base, dup = EagerLockstepSim(), EagerLockstepSim(resend_unread=True)
    a, b = _agent(steps=30), _agent(steps=30)
    assert a.run(base, threading.Event()) == 0 and b.run(dup, threading.Event()) == 0
    assert b.lockstep_gate.counters["repeats"] > 20
    assert a.mission.times_s == b.mission.times_s and a.mission.trajectory == b.mission.trajectory
    pa, pb = a.mission.map(), b.mission.map()
    assert np.array_equal(pa[0], pb[0]) and np.array_equal(pa[1], pb[1])


def test_gate_does_not_answer_a_repeat_of_the_marker_it_is_about_to_tick():
    g = MarkerGate(sysid=1, period_ms=200)
    g.push([_st(0)])
    ticks, ans = g.push([_hb(), _st(200), _st(200)])      # re-sent before the agent read the first
    assert [t.ms for t in ticks] == [200] and ans == [] and g.counters["repeats"] == 1
    ticks, ans = g.push([_st(200)])                       # after its tick: answered again
    assert ticks == [] and ans == [200]


def test_a_held_clock_fires_no_link_timeout():
    # the clock stands for 2.5 s of wall time in the mission: more than the link watchdog (1.5 s),
    # less than the lockstep watchdog; on vehicle time nothing is late
    sim = LockstepSim(pause_at_s=15.0, pause_wall_s=2.5)
    agent = _agent(steps=60)
    t0 = time.monotonic()
    assert agent.run(sim, threading.Event()) == 0, agent.exit_reason
    assert time.monotonic() - t0 >= 2.5
    assert agent.mission.times_s[0] < 15.0 < agent.mission.times_s[-1]  # held mid-mission
    assert all(t.new != "link_lost" and t.new != "paused" for t in agent.flight.transitions)


def test_a_dead_simulator_ends_the_run_by_the_wall_clock_watchdog(caplog):
    sim = LockstepSim(die_after_s=25.0)
    agent = _agent(steps=500, lockstep_watchdog_s=1.0)
    t0 = time.monotonic()
    code = agent.run(sim, threading.Event())
    assert code == EXIT_ABORTED and time.monotonic() - t0 < 60
    assert "no end-of-period marker" in agent.exit_reason and "--lockstep" in agent.exit_reason
    assert any("no end-of-period marker" in r.message for r in caplog.records if r.levelname == "ERROR")


# ---------------------------------------------------------------------------- the exchange wait
CFG = D2ocConfig(n_agents=3, t_op_s=10.0)


def _exchanges(bus, pos):
    keys = Keys("sim")
    return {i: PeerExchange(MemoryTransport(bus), i, CFG, keys, lambda i=i: pos[i], gate_on_arrival=False)
            for i in (1, 2, 3)}


def _missions(order, pos):
    """Three missions at one exchange step, sharing in ``order``; returns their maps after act."""
    bus = MemoryBus()
    ex = _exchanges(bus, pos)
    prior = np.load(PRIOR)
    ms = {i: Mission(CFG, i, prior["points"], prior["weights"], D2ocPolicy(EmpiricalEstimator()), 5, ex[i])
          for i in (1, 2, 3)}
    rng = np.random.default_rng(0)
    for i in (1, 2, 3):
        ms[i].sense(0.0, np.r_[pos[i], 10.0], np.zeros(3), Readings(pos[i] + rng.normal(0, 3, (16, 2)),
                                                                  rng.uniform(0, 1e-4, 16)))
    for i in order:
        ms[i].share()
    out = {}
    for i in (1, 2, 3):
        assert ms[i].wait_peers(0.0) == []
        out[i] = (ms[i].act().copy(), ms[i].samples)
    return out, ms


def test_the_merge_does_not_depend_on_the_order_peers_arrive_in():
    pos = {1: np.array([50.0, 50.0]), 2: np.array([60.0, 55.0]), 3: np.array([45.0, 62.0])}  # all in range
    ref, ms = _missions((1, 2, 3), pos)
    assert all(m.counters["merged_sets"] == 2 for m in ms.values())
    assert [p["peer"] for p in ms[2].merges] == [1, 3]
    for order in ((3, 2, 1), (2, 3, 1), (3, 1, 2)):
        got, _ = _missions(order, pos)
        for i in (1, 2, 3):
            assert np.array_equal(got[i][0], ref[i][0])
            for f in ("pos_m", "mu", "var", "map_w", "consumed", "n_obs"):
                assert np.array_equal(getattr(got[i][1], f), getattr(ref[i][1], f)), (order, i, f)


def test_a_peer_out_of_range_is_heard_for_the_wait_and_gated_when_taken():
    bus = MemoryBus()
    pos = {1: np.array([10.0, 10.0]), 2: np.array([150.0, 150.0]), 3: np.array([14.0, 10.0])}
    ex = _exchanges(bus, pos)
    prior = np.load(PRIOR)
    from onboard.core import from_prior
    s = from_prior(prior["points"], prior["weights"], CFG)
    for i in (1, 2, 3):
        ex[i].publish(s, 1.0, pos[i])
    t0 = time.monotonic()
    assert ex[1].wait_round(1.0, [1, 2, 3], 5.0, 1.0) == [] and time.monotonic() - t0 < 1.0
    taken = ex[1].take_fresh(pos[1])
    assert [p.sender for p in taken] == [3] and ex[1].out_of_range == 1


def test_a_dead_peer_costs_one_grace_then_is_not_waited_for_until_heard_on_the_grid():
    bus = MemoryBus()
    pos = {i: np.array([50.0 + i, 50.0]) for i in (1, 2, 3)}
    ex = _exchanges(bus, pos)
    prior = np.load(PRIOR)
    from onboard.core import from_prior
    s = from_prior(prior["points"], prior["weights"], CFG)
    grace = 0.4
    # round at t=1: peer 3 is silent -> one grace, then it is not waited for
    ex[1].publish(s, 1.0, pos[1]); ex[2].publish(s, 1.0, pos[2])
    t0 = time.monotonic()
    assert ex[1].wait_round(1.0, [1, 2, 3], grace, 1.0) == [3]
    assert time.monotonic() - t0 >= grace - 0.01
    ex[1].take_fresh(pos[1])
    ex[2].publish(s, 2.0, pos[2])
    t0 = time.monotonic()
    assert ex[1].wait_round(2.0, [1, 2, 3], grace, 1.0) == [] and time.monotonic() - t0 < grace / 2
    assert ex[1].waits["timed_out"] == 1 and ex[1].missed == {3: 1.0}
    # peer 3 heard again, off our grid (t=2.5): still not waited for; on the grid (t=3): waited for again
    ex[3].publish(s, 2.5, pos[3])
    ex[2].publish(s, 3.0, pos[2])
    t0 = time.monotonic()
    assert ex[1].wait_round(3.0, [1, 2, 3], grace, 1.0) == [] and time.monotonic() - t0 < grace / 2
    ex[3].publish(s, 3.0, pos[3])
    ex[2].publish(s, 4.0, pos[2])
    late = threading.Timer(0.1, lambda: ex[3].publish(s, 4.0, pos[3]))  # arrives within the grace
    late.start()
    t0 = time.monotonic()
    assert ex[1].wait_round(4.0, [1, 2, 3], 2.0, 1.0) == []
    assert 0.05 <= time.monotonic() - t0 < 1.5 and ex[1].missed == {}
    late.join()


def test_lockstep_loss_is_the_same_whatever_the_arrival_order():
    from onboard.agent import _lockstep_loss
    cfg = AgentConfig(sysid=2, connect_url="udpin://127.0.0.1:1", prior_path=PRIOR, n_agents=3,
                      lockstep=True, comm_loss=0.5, seed=4)
    lost = _lockstep_loss(cfg)
    calls = [(p, t) for t in np.arange(0, 40, 1.0) for p in (1, 3)]
    a = [lost(p, t) for p, t in calls]
    b = [lost(p, t) for p, t in reversed(calls)][::-1]
    assert a == b and 0.3 < np.mean(a) < 0.7
    other = _lockstep_loss(dataclasses.replace(cfg, seed=5))
    assert [other(p, t) for p, t in calls] != a

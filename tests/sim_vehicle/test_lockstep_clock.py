"""The pure lockstep pieces: LockstepClock (attach, start hold, advance, re-send, detach,
re-attach, counters), LockstepConfig validation, and SimCore.step_period / handle_inbox."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_vehicle.cli import build_parser, config_from_args
from sim_vehicle.errors import ConfigError
from sim_vehicle.lockstep import RECENT_MARKERS, LockstepClock, LockstepConfig, marker_ms, ticks_per_period
from sim_vehicle.simcore import SimCore, estimate_rng, sensor_rng


def clock(n=3, **kw) -> LockstepClock:
    kw.setdefault("grace_s", 2.0)
    kw.setdefault("start_timeout_s", 60.0)
    return LockstepClock(LockstepConfig(**kw), n, start_wall_s=0.0)


# ---------------------------------------------------------------- config
@pytest.mark.parametrize("kw, flag", [
    ({"period_s": 0.0}, "--lockstep-period-s"), ({"period_s": -0.2}, "--lockstep-period-s"),
    ({"period_s": math.nan}, "--lockstep-period-s"), ({"grace_s": 0.0}, "--lockstep-grace-s"),
    ({"grace_s": math.inf}, "--lockstep-grace-s"), ({"expect": -1}, "--lockstep-expect"),
    ({"expect": 1.5}, "--lockstep-expect"), ({"start_timeout_s": -1.0}, "--lockstep-start-timeout-s"),
    ({"start_timeout_s": math.nan}, "--lockstep-start-timeout-s"), ({"resend_s": 0.0}, "resend_s"),
])
def test_config_rejects_bad_values(kw, flag):
    with pytest.raises(ConfigError, match=flag):
        LockstepConfig(**kw)


def test_period_must_be_whole_ticks():
    assert ticks_per_period(0.2, 0.02) == 10
    assert LockstepConfig(period_s=0.1).period_ticks(1 / 50) == 5
    for bad in (0.21, 0.01, 0.03):
        with pytest.raises(ConfigError, match="whole number of physics ticks"):
            ticks_per_period(bad, 0.02)


def test_expected_defaults_to_all_and_is_capped():
    assert LockstepConfig().expected(5) == 5
    assert LockstepConfig(expect=2).expected(5) == 2
    assert LockstepConfig(expect=9).expected(5) == 5
    assert LockstepConfig(expect=0).expected(5) == 0


def test_marker_ms_rounds_float_sim_time():
    assert marker_ms(29 * 0.02) == 580
    assert all(marker_ms(k * 10 * 0.02) == 200 * k for k in range(20000))


# ---------------------------------------------------------------- start hold and attach
def test_holds_until_expected_vehicles_attach():
    c = clock(3, expect=2)
    c.marker_sent(0, 0.0)
    assert not c.may_advance(0.1)
    assert c.answer(0, 0, 0.2) == "attached"
    assert not c.may_advance(0.3) and not c.started
    assert c.answer(0, 0, 0.35) is None  # idempotent
    assert c.answer(2, 0, 0.4) == "attached"
    assert c.may_advance(0.5) and c.started
    assert c.attached == {0, 2} and c.counters["attaches"] == 2


def test_start_timeout_starts_with_whoever_attached():
    c = clock(3, start_timeout_s=5.0)
    c.marker_sent(0, 0.0)
    c.answer(1, 0, 1.0)
    assert not c.may_advance(4.99)
    assert c.next_deadline_s(4.99) <= 5.0
    assert c.may_advance(5.0) and c.attached == {1}


def test_start_timeout_with_nobody_attached_runs_paced():
    c = clock(2, start_timeout_s=1.0)
    c.marker_sent(0, 0.0)
    assert not c.paced()
    assert c.may_advance(1.0) and c.paced()


def test_expect_zero_starts_at_once():
    c = clock(2, expect=0)
    c.marker_sent(0, 0.0)
    assert c.may_advance(0.0) and c.paced()


def test_answer_for_unannounced_time_neither_attaches_nor_counts():
    c = clock(2)
    c.marker_sent(0, 0.0)
    assert c.answer(0, 200, 0.1) is None  # period end not announced yet
    assert c.answer(1, 123, 0.1) is None
    assert c.attached == set() and c.counters["stale_answers"] == 2


def test_no_detach_during_start_hold():
    c = clock(2, grace_s=0.5)
    c.marker_sent(0, 0.0)
    c.answer(0, 0, 0.1)
    assert c.detach_due(30.0) == []


def test_answer_index_checked():
    c = clock(2)
    c.marker_sent(0, 0.0)
    with pytest.raises(IndexError):
        c.answer(2, 0, 0.0)


# ---------------------------------------------------------------- advancing
def started_clock(n=3, attached=(0, 1), **kw) -> LockstepClock:
    c = clock(n, expect=len(attached), **kw)
    c.marker_sent(0, 0.0)
    for i in attached:
        c.answer(i, 0, 0.0)
    assert c.may_advance(0.0)
    return c


def test_advances_only_when_every_attached_vehicle_answered():
    c = started_clock()
    c.marker_sent(200, 0.1)
    assert not c.may_advance(0.1) and c.missing() == [0, 1]
    c.answer(1, 200, 0.2)
    assert not c.may_advance(0.2) and c.missing() == [0]
    c.answer(0, 0, 0.25)  # an answer for an older period end does not count for T_k
    assert not c.may_advance(0.25)
    c.answer(0, 200, 0.3)
    assert c.may_advance(0.3)
    assert c.counters["waits"] == 1  # one period waited (counted once, not per question)
    assert c.counters["periods"] == 1


def test_unattached_vehicle_never_blocks():
    c = started_clock(3, attached=(0,))
    c.marker_sent(200, 0.0)
    c.answer(0, 200, 0.01)
    assert c.may_advance(0.01)  # vehicles 1 and 2 (no agent) are not waited for


def test_new_marker_resets_answers():
    c = started_clock(2, attached=(0, 1))
    c.marker_sent(200, 1.0)
    c.answer(0, 200, 1.0)
    c.answer(1, 200, 1.0)
    assert c.may_advance(1.0)
    c.marker_sent(400, 1.1)
    assert not c.may_advance(1.1) and c.answered == set()


# ---------------------------------------------------------------- re-send
def test_resend_schedule():
    c = started_clock(resend_s=0.25)
    c.marker_sent(200, 10.0)
    assert not c.resend_due(10.2)
    assert c.resend_due(10.25)
    assert c.next_deadline_s(10.1) == pytest.approx(10.25)
    c.marker_sent(200, 10.25)  # the re-send
    assert c.counters["resends"] == 1 and c.counters["periods"] == 1
    assert not c.resend_due(10.4) and c.resend_due(10.5)
    # a re-send does not restart the grace: it runs from the first announcement
    assert c.detach_due(11.99) == [] and c.detach_due(12.0) == [0, 1]


# ---------------------------------------------------------------- detach and re-attach
def test_detach_after_grace_then_clock_goes_on():
    c = started_clock(3, attached=(0, 1), grace_s=2.0)
    c.marker_sent(200, 5.0)
    c.answer(0, 200, 5.1)
    assert c.detach_due(6.9) == []
    assert c.next_deadline_s(6.0) == pytest.approx(min(5.0 + 0.25, 7.0))
    assert c.detach_due(7.0) == [1]
    assert c.attached == {0} and c.counters["detaches"] == 1
    assert c.may_advance(7.0)
    assert c.detach_due(8.0) == []  # detached once


def test_reattach_on_next_answer_and_grace_from_reattach():
    c = started_clock(2, attached=(0, 1), grace_s=1.0)
    c.marker_sent(200, 1.0)
    c.answer(0, 200, 1.0)
    assert c.detach_due(2.0) == [1]
    c.marker_sent(400, 2.0)
    c.answer(0, 400, 2.0)
    c.marker_sent(600, 2.1)
    # vehicle 1 comes back with an answer for an older (announced) period end: re-attached, and
    # the clock now waits for it again, but it gets a fresh grace from the re-attach
    assert c.answer(1, 200, 3.0) == "reattached"
    assert c.counters["reattaches"] == 1 and c.counters["attaches"] == 2
    c.answer(0, 600, 3.0)
    assert not c.may_advance(3.0)
    assert c.detach_due(3.5) == []
    assert c.answer(1, 600, 3.6) is None
    assert c.may_advance(3.6)


def test_only_recent_markers_attach():
    c = started_clock(2, attached=(0,))
    for k in range(1, RECENT_MARKERS + 3):
        c.marker_sent(200 * k, float(k))
    assert c.answer(1, 200, 20.0) is None  # fell out of the recent window
    assert c.answer(1, 200 * (RECENT_MARKERS + 2), 20.0) == "attached"


def test_snapshot_is_plain_data():
    c = started_clock(3, attached=(2,))
    snap = c.snapshot()
    assert snap["attached"] == [2] and snap["started"] and snap["attaches"] == 1


# ---------------------------------------------------------------- SimCore seams
def make_core(n=2, *extra):
    cfg, field = config_from_args(build_parser().parse_args(["--n", str(n), "--tcp-base", "0", *extra]))
    return SimCore(cfg.sim, field, list(cfg.vehicles))


def test_step_period_ends_with_the_marker_on_the_api_link():
    core = make_core(2)
    core.take_outgoing()
    for k in range(1, 12):
        ms = core.step_period(0.2)
        assert ms == 200 * k and core.ticks == 10 * k
        outs = core.take_outgoing()
        for i in range(2):
            api = [o.msg for j, o in outs if j == i and o.link in ("api", None)]
            assert api[-1].get_type() == "SYSTEM_TIME" and api[-1].time_boot_ms == ms
            # the only SYSTEM_TIME with T_k on the API link (a streamed one of the last tick is replaced)
            assert [m.time_boot_ms for m in api if m.get_type() == "SYSTEM_TIME"] == [ms]
            marker = api[-1]
            assert marker.time_unix_usec == int((1.7e9 + core.now_s) * 1e6)
    # the GCS link keeps its own 1 Hz SYSTEM_TIME stream and gets no marker
    gcs = [o.msg.time_boot_ms for j, o in outs if o.link == "gcs" and o.msg.get_type() == "SYSTEM_TIME"]
    assert gcs == []  # k = 11: T = 2.2 s is no whole second


def test_step_period_matches_plain_ticks():
    a, b = make_core(2, "--gps-noise-m", "0.5"), make_core(2, "--gps-noise-m", "0.5")
    for _ in range(7):
        a.step_period(0.2)
    b.run_for(1.4)
    assert a.now_s == pytest.approx(b.now_s)
    for va, vb in zip(a.vehicles, b.vehicles):
        np.testing.assert_array_equal(va.est_pos, vb.est_pos)


def test_step_period_refuses_partial_ticks():
    with pytest.raises(ConfigError):
        make_core(1).step_period(0.21)


def test_handle_inbox_applies_at_the_period_end_in_order():
    from sim_vehicle.common import mavlink
    core = make_core(1)
    core.step_period(0.2)
    enc = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    items = [("api", enc.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 7.0, 9)),
             ("api", enc.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 4.0, 9))]
    assert core.handle_inbox(0, items) == 2
    v = core.vehicles[0]
    assert v.params["MIS_TAKEOFF_ALT"] == pytest.approx(4.0)  # arrival order: the last one wins
    assert v.now_s == pytest.approx(0.2)


def test_random_streams_follow_the_shared_layout():
    core = make_core(3, "--seed", "7", "--gps-noise-m", "1.0")
    # the position-estimate error of vehicle i after one tick is drawn from default_rng([7, 2, i])
    core.step()
    for i, v in enumerate(core.vehicles):
        rng = estimate_rng(7, i)
        rng.standard_normal(3)  # construction's zero-length step (dt 0) drew once, weight 0
        a = math.exp(-core.dt_s / v.cfg.gps_noise_tau_s)
        expect = 1.0 * math.sqrt(1 - a * a) * rng.standard_normal(3) * np.array([1.0, 1.0, 0.5])
        np.testing.assert_allclose(v.est_err, expect, rtol=0, atol=1e-15)
    # the sensor stream of vehicle i is default_rng([7, 1, i]) (experiments/harness.py's layout)
    a, b = sensor_rng(7, 1).standard_normal(4), np.random.default_rng([7, 1, 1]).standard_normal(4)
    np.testing.assert_array_equal(a, b)
    core = make_core(3, "--seed", "7")  # construction read one frame (t = 0) per vehicle
    for i, v in enumerate(core.vehicles):
        ref_rng = np.random.default_rng([7, 1, i])
        core.sensor.read(v.truth_pos[:2], core.field, ref_rng)
        p = np.array([100.0, 100.0, 10.0])
        ref = core.sensor.read(p[:2], core.field, ref_rng)
        np.testing.assert_array_equal(v.sensor_fn(p).values, ref.values)


def test_t0_marker_replaces_the_initial_streamed_system_time():
    core = make_core(1)
    assert core.queue_markers() == 0
    api = [o.msg for _, o in core.take_outgoing() if o.link in ("api", None)]
    assert [m.get_type() for m in api].count("SYSTEM_TIME") == 1
    assert api[-1].get_type() == "SYSTEM_TIME" and api[-1].time_boot_ms == 0
    assert any(m.get_type() == "GAS_FOOTPRINT" for m in api)  # the t = 0 frame precedes the marker


def test_ardupilot_marker_also_on_the_tcp_link():
    core = make_core(1, "--autopilot", "ardupilot", "--tcp-base", "5760")
    core.take_outgoing()
    ms = core.step_period(0.2)
    outs = [o for _, o in core.take_outgoing()]
    for link in ("api", "tcp"):
        mine = [o.msg for o in outs if o.link in (link, None)]
        assert mine[-1].get_type() == "SYSTEM_TIME" and mine[-1].time_boot_ms == ms
    assert not any(o.link == "gcs" and o.msg.get_type() == "SYSTEM_TIME" and o.msg.time_boot_ms == ms
                   for o in outs)


def test_server_config_checks_the_lockstep_period_against_the_physics_rate():
    from dataclasses import replace
    cfg, _ = config_from_args(build_parser().parse_args(["--n", "1", "--tcp-base", "0", "--lockstep"]))
    assert cfg.lockstep == LockstepConfig()
    with pytest.raises(ConfigError, match="whole number of physics ticks"):
        replace(cfg, lockstep=LockstepConfig(period_s=0.25), sim=replace(cfg.sim, physics_rate_hz=50.0))
    replace(cfg, lockstep=LockstepConfig(period_s=0.25), sim=replace(cfg.sim, physics_rate_hz=100.0))
    with pytest.raises(ConfigError, match="LockstepConfig"):
        replace(cfg, lockstep=0.2)
    plain, _ = config_from_args(build_parser().parse_args(["--n", "1", "--tcp-base", "0"]))
    assert plain.lockstep is None

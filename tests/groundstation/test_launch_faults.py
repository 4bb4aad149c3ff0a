"""The launcher's fault schedule on mission time, and what doing a fault says (no processes)."""
from __future__ import annotations

import pytest

from groundstation.errors import ConfigError
from groundstation.launch import Fault, FaultSchedule, apply_fault, fault_summary, parse_kill, parse_outage


def test_schedule_releases_faults_in_time_order_once():
    late, early, mid = Fault("kill_agent", 3, 300.0), Fault("link_outage", 2, 200.0, 15.0), Fault("kill_agent", 1, 250.0)
    sched = FaultSchedule([late, early, mid])
    assert sched.pending == (early, mid, late)
    assert sched.due(None) == []                 # before the first OFFBOARD nothing is due
    assert sched.due(199.9) == []
    assert sched.due(200.0) == [early]           # due at its time, not a tick later
    assert sched.due(200.0) == []                # and only once
    assert sched.due(1000.0) == [mid, late]      # a long tick releases every fault it passed, in order
    assert sched.pending == () and sched.due(2000.0) == []


def test_faults_at_the_same_time_keep_their_order():
    a, b = Fault("kill_agent", 1, 10.0), Fault("link_outage", 2, 10.0, 1.0)
    assert FaultSchedule([a, b]).due(10.0) == [a, b]


def test_kill_calls_the_action_and_says_so_unless_the_agent_was_gone():
    killed = []
    def kill(sysid):
        killed.append(sysid)
        return sysid != 4                        # agent 4 had already exited
    def no_link(sysid, duration_s):
        raise AssertionError("a kill must not touch the links")
    assert apply_fault(Fault("kill_agent", 2, 12.0), 12.34, kill, no_link) == \
        "fault: agent 2 killed (SIGKILL) at mission time 12.3 s"
    assert apply_fault(Fault("kill_agent", 4, 12.0), 13.0, kill, no_link) is None
    assert killed == [2, 4]


def test_outage_calls_the_link_action_and_reports_failure():
    calls = []
    def drop(sysid, duration_s):
        calls.append((sysid, duration_s))
        return None if sysid == 1 else "no such vehicle"
    def no_kill(sysid):
        raise AssertionError("an outage must not kill")
    ok = apply_fault(Fault("link_outage", 1, 4.0, 2.0), 4.05, no_kill, drop)
    bad = apply_fault(Fault("link_outage", 3, 4.0, 2.5), 4.05, no_kill, drop)
    assert ok == "fault: vehicle 1 link outage (api+gcs) for 2 s at mission time 4.0 s"
    assert bad.endswith("FAILED: no such vehicle") and "for 2.5 s" in bad
    assert calls == [(1, 2.0), (3, 2.5)]


def test_fault_summary_names_every_fault():
    s = fault_summary([parse_kill("2@12"), parse_outage("1@4+2")], comm_loss=0.1)
    assert s == {"comm_loss": "0.1 packet loss on every agent's Zenoh gate",
                 "kill_agent 2": "at mission time 12 s", "link_outage 1": "at mission time 4 s for 2 s"}
    assert fault_summary([], 0.0) == {}


@pytest.mark.parametrize("text", ["three@10", "3@", "3@10+5", "@10", "3@-1"])
def test_kill_parser_refuses(text):
    with pytest.raises(ConfigError, match="expected K@T"):
        parse_kill(text)


@pytest.mark.parametrize("text", ["2@10", "2@10+", "x@1+2", "2@1+-2"])
def test_outage_parser_refuses(text):
    with pytest.raises(ConfigError, match="expected I@T"):
        parse_outage(text)


def test_unknown_fault_kind_is_refused():
    with pytest.raises(ConfigError, match="fault kind"):
        Fault("explode", 1, 1.0)

"""``groundstation mission`` in lockstep.

Pure parts first (flags to every process, the simulator-status watch, the held speedup, the
outcome lines of the report); then the CI missions: real processes (comms seed, sim_vehicle
--lockstep, onboard --lockstep, the monitor), real UDP MAVLink and real Zenoh on loopback with
explicit endpoints, flying d2oc-ai (the MLPs over the network)."""
from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from groundstation.cli import mission_config
from groundstation.errors import ConfigError
from groundstation.launch import MissionConfig, SimWatch, agent_argv, outcome_lines, sim_argv
from groundstation.state import StateConfig, SwarmState


# ------------------------------------------------------------------ flags
def test_lockstep_is_the_default_and_reaches_the_sim_and_every_agent():
    cfg, _ = mission_config(["--n", "3", "--lockstep-grace-s", "1.5", "--exchange-grace-s", "0.5"])
    assert cfg.lockstep and cfg.lockstep_grace_s == 1.5 and cfg.exchange_grace_s == 0.5
    sim = sim_argv("py", cfg, "/f.npz", [])
    i = sim.index("--lockstep")
    assert sim[sim.index("--lockstep-period-s") + 1] == str(cfg.dt_s)
    assert sim[sim.index("--lockstep-expect") + 1] == "3" and sim[sim.index("--lockstep-grace-s") + 1] == "1.5"
    assert i > sim.index("--seed")
    for sysid in (1, 2, 3):
        ag = agent_argv("py", cfg, sysid, "/p.npz", Path("/o"), [], [])
        assert "--lockstep" in ag and ag[ag.index("--exchange-grace-s") + 1] == "0.5"


@pytest.mark.parametrize("flag", ["--realtime", "--no-lockstep"])
def test_realtime_opts_out_everywhere(flag):
    cfg, _ = mission_config([flag, "--speedup", "4"])
    assert not cfg.lockstep and cfg.speedup == 4.0
    assert not any(a.startswith("--lockstep") for a in sim_argv("py", cfg, "/f.npz", []))
    ag = agent_argv("py", cfg, 1, "/p.npz", Path("/o"), [], [])
    assert "--lockstep" not in ag and "--exchange-grace-s" not in ag


def test_lockstep_and_realtime_exclude_each_other(capsys):
    with pytest.raises(SystemExit):
        mission_config(["--lockstep", "--realtime"])
    assert "not allowed with" in capsys.readouterr().err


@pytest.mark.parametrize("kw", [{"lockstep_grace_s": 0.0}, {"exchange_grace_s": -1.0},
                                {"lockstep_grace_s": float("nan")}])
def test_graces_must_be_positive(kw):
    with pytest.raises(ConfigError, match="grace"):
        MissionConfig(**kw)


def test_wall_bound_in_lockstep_does_not_trust_the_speedup():
    assert MissionConfig(steps=3000, speedup=1000.0).wall_bound_s == pytest.approx(600 / 2 + 120)
    assert MissionConfig(steps=3000, speedup=6.0, lockstep=False).wall_bound_s == pytest.approx(3 * 100 + 120)
    assert MissionConfig(timeout_s=50.0).wall_bound_s == 50.0


# ------------------------------------------------------------------ simulator status watch
def _status(t, modes, attached=None, since=None):
    st = {"ok": True, "sim_time_s": t,
          "vehicles": [{"sysid": i + 1, "mode": m, "mode_since_s": (since or {}).get(i + 1, 0.0)}
                       for i, m in enumerate(modes)]}
    if attached is not None:
        st["lockstep"] = {"started": True, "attached": attached, "missing": []}
    return st


def test_watch_reports_detach_failsafe_and_reattach_with_sim_times():
    w = SimWatch(grace_s=2.0)
    assert [e.kind for e in w.observe(_status(10.0, ["OFFBOARD"] * 3, [0, 1, 2]))] == ["attached"] * 3
    ev = w.observe(_status(12.4, ["OFFBOARD", "OFFBOARD", "OFFBOARD"], [0, 2]))
    assert [(e.kind, e.sysid, e.sim_time_s) for e in ev] == [("detached", 2, 12.4)]
    assert "lockstep clock" in ev[0].text and "2 s of wall time" in ev[0].text and ev[0].level == "warning"
    ev = w.observe(_status(15.0, ["OFFBOARD", "HOLD", "OFFBOARD"], [0, 2], since={2: 13.2}))
    assert [(e.kind, e.sysid, e.sim_time_s, e.modes) for e in ev] == [("mode", 2, 13.2, ("OFFBOARD", "HOLD"))]
    ev = w.observe(_status(16.0, ["OFFBOARD", "HOLD", "OFFBOARD"], [0, 1, 2]))
    assert [(e.kind, e.sysid) for e in ev] == [("reattached", 2)]
    assert w.detached_ever() == [2] and [e.modes for e in w.modes_since(2, 12.4)] == [("OFFBOARD", "HOLD")]
    assert w.modes_since(2, 13.3) == []


def test_watch_first_attach_is_not_a_reattach_and_realtime_has_no_clock():
    w = SimWatch()
    w.observe(_status(0.0, ["STANDBY"] * 2, []))
    ev = w.observe(_status(0.0, ["STANDBY"] * 2, [0, 1]))
    assert [(e.kind, e.sysid) for e in ev] == [("attached", 1), ("attached", 2)]
    rt = SimWatch()
    assert rt.observe(_status(1.0, ["HOLD"])) == [] and rt.lockstep_status is None and rt.attached == set()


def test_outcome_lines_tell_the_story_in_mission_time():
    w = SimWatch(grace_s=2.0)
    w.observe(_status(20.0, ["OFFBOARD"] * 2, [0, 1]))
    w.observe(_status(32.0, ["OFFBOARD"] * 2, [0]))
    w.observe(_status(35.0, ["OFFBOARD", "HOLD"], [0], since={2: 33.4}))
    events = [{"text": "fault: agent 2 killed (SIGKILL) at mission time 12.0 s", "sim_time_s": 32.0},
              {"text": "mission started", "sim_time_s": 20.0}]
    agents = {"agent1": {"exit_code": 0, "steps_done": 300}, "agent2": {"exit_code": -9}}
    lines = outcome_lines(w, events, agents, 300, t0_sim_s=20.0)
    assert lines[0] == "agent 2 killed (SIGKILL) at mission time 12.0 s"
    assert "vehicle 2 detached by the lockstep clock (seen at mission time 12.0 s)" in lines[1]
    assert lines[2] == ("vehicle 2: OFFBOARD -> HOLD at mission time 13.4 s "
                        "(its offboard-loss failsafe, in sim time)")
    assert lines[3] == "agent1 finished all 300 steps (exit code 0)"
    assert lines[4].startswith("agent2 did not finish") and "exit code -9" in lines[4]


def test_outcome_in_real_time_follows_the_killed_agents_vehicle():
    w = SimWatch()
    w.observe(_status(20.0, ["OFFBOARD"] * 2))
    w.observe(_status(40.0, ["OFFBOARD", "LAND"], since={2: 33.0}))
    events = [{"text": "fault: agent 2 killed (SIGKILL) at mission time 12.0 s", "sim_time_s": 32.0}]
    lines = outcome_lines(w, events, {"agent1": {"exit_code": 0, "steps_done": 10}}, 10, t0_sim_s=20.0)
    assert lines == ["agent 2 killed (SIGKILL) at mission time 12.0 s",
                     "vehicle 2: OFFBOARD -> LAND at mission time 13.0 s (its offboard-loss failsafe, in sim time)",
                     "agent1 finished all 10 steps (exit code 0)"]


# ------------------------------------------------------------------ held speedup (dashboard)
class _Msg:
    def __init__(self, t_ms):
        self.time_boot_ms = t_ms

    def get_srcSystem(self):
        return 1

    def get_srcComponent(self):
        return 1

    def get_type(self):
        return "ATTITUDE"


def test_held_speedup_over_the_recent_window_and_a_stopped_clock():
    st = SwarmState(StateConfig(speed_window_s=5.0))
    assert st.speedup_held(0.0) is None
    for k in range(101):                       # 10 wall s at 30x, then 10 wall s at 5x
        st.on_mavlink(_Msg(k * 3000), 100.0 + 0.1 * k)
    assert st.speedup_held(110.0) == pytest.approx(30.0, rel=0.03)
    for k in range(1, 101):
        st.on_mavlink(_Msg(300_000 + k * 500), 110.0 + 0.1 * k)
    assert st.speedup_held(120.0) == pytest.approx(5.0, rel=0.03)
    assert st.speedup_held(130.0) < 2.6                                    # nothing heard for 10 s
    snap = st.snapshot(120.0, with_samples=False)
    assert snap["speedup_held"] == pytest.approx(5.0, rel=0.03) and snap["lockstep"] is None
    st.lockstep = True
    assert st.snapshot(120.0, with_samples=False)["lockstep"] is True

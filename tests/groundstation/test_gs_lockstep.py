"""``groundstation mission`` in lockstep.

Pure parts first (flags to every process, the simulator-status watch, the held speedup, the
outcome lines of the report); then the CI missions: real processes (comms seed, sim_vehicle
--lockstep, onboard --lockstep, the monitor), real UDP MAVLink and real Zenoh on loopback with
explicit endpoints, flying d2oc-ai (the MLPs over the network)."""
from __future__ import annotations

import hashlib
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from groundstation.cli import mission_config
from groundstation.errors import ConfigError
from groundstation.launch import (MissionConfig, SimWatch, agent_argv, detach_times_from_log, outcome_lines,
                                 sim_argv)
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
    assert MissionConfig(steps=3000, speedup=1000.0).wall_bound_s == pytest.approx(600 / 0.5 + 120)
    assert MissionConfig(steps=3000, speedup=6.0, lockstep=False).wall_bound_s == pytest.approx(3 * 100 + 120)
    assert MissionConfig(timeout_s=50.0).wall_bound_s == 50.0


# ------------------------------------------------------------------ simulator status watch
def _status(t, modes, attached=None, since=None):
    st = {"ok": True, "sim_time_s": t,
          "vehicles": [{"sysid": i + 1, "mode": m, "mode_since_s": (since or {}).get(i + 1, 0.0)}
                       for i, m in enumerate(modes)]}
    st["lockstep"] = ({"on": False} if attached is None else     # sim_vehicle's status, lockstep block
                      {"on": True, "started": True, "attached": [i + 1 for i in attached], "waiting_for": []})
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
    ev = w.observe(_status(50.0, ["LAND"] * 2, [1]), finished={1})      # agent 1 ended its run
    assert [(e.kind, e.sysid, e.level) for e in ev if e.kind != "mode"] == [("released", 1, "info")]
    assert w.detached_ever() == []
    rt = SimWatch()
    assert rt.observe(_status(1.0, ["HOLD"])) == [] and rt.lockstep_status is None and rt.attached == set()


def test_outcome_lines_tell_the_story_in_mission_time():
    w = SimWatch(grace_s=2.0)
    w.observe(_status(20.0, ["OFFBOARD"] * 2, [0, 1]))
    w.observe(_status(34.0, ["OFFBOARD"] * 2, [0]))                      # the poll sees the detach late
    w.observe(_status(35.0, ["OFFBOARD", "HOLD"], [0], since={2: 33.4}))
    w.observe(_status(60.0, ["OFFBOARD", "LAND"], [0], since={2: 59.0}))   # the launcher's LAND
    events = [{"text": "fault: agent 2 killed (SIGKILL) at mission time 12.0 s", "sim_time_s": 32.0},
              {"text": "mission started", "sim_time_s": 20.0}]
    agents = {"agent1": {"exit_code": 0, "steps_done": 300}, "agent2": {"exit_code": -9}}
    log = ("... WARNING sim_vehicle.lockstep_task: lockstep: vehicle sysid 2 detached: no answer for "
           "T=32.400 s within 2.0 s of wall time; the clock goes on without it\n")
    lines = outcome_lines(w, events, agents, 300, 20.0, detach_times_from_log(log))
    assert lines == [
        "agent 2 killed (SIGKILL) at mission time 12.0 s",
        "vehicle 2 detached by the lockstep clock at mission time 12.4 s (at the period end it waited on; "
        "no answer within 2 s of wall time): the swarm went on without it",
        "vehicle 2: OFFBOARD -> HOLD at mission time 13.4 s (its offboard-loss failsafe, in sim time)",
        "vehicle 2: HOLD -> LAND at mission time 39.0 s (then, in sim time)",
        "agent1 finished all 300 steps (exit code 0)",
        "agent2 did not finish: ?/300 steps, exit code -9"]
    no_log = outcome_lines(w, events, agents, 300, 20.0)
    assert any("detached by the lockstep clock at mission time 14.0 s (seen by the status poll" in x for x in no_log)


def test_outcome_stops_following_a_vehicle_once_its_agent_answers_again():
    w = SimWatch(grace_s=2.0)
    w.observe(_status(20.0, ["OFFBOARD"] * 2, [0, 1]))
    w.observe(_status(26.0, ["HOLD", "OFFBOARD"], [1], since={1: 25.5}))
    w.observe(_status(30.0, ["HOLD", "OFFBOARD"], [0, 1]))
    w.observe(_status(40.0, ["OFFBOARD", "OFFBOARD"], [0, 1], since={1: 39.0}))   # RESUMEd later
    lines = outcome_lines(w, [], {}, 10, 20.0, {1: [24.6]})
    assert lines == [
        "vehicle 1 detached by the lockstep clock at mission time 4.6 s (at the period end it waited on; "
        "no answer within 2 s of wall time): the swarm went on without it",
        "vehicle 1: OFFBOARD -> HOLD at mission time 5.5 s (its offboard-loss failsafe, in sim time)",
        "vehicle 1 re-attached (its agent answered again), seen at mission time 10.0 s"]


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


# ------------------------------------------------------------------ the CI missions (real processes)
def _prior_w2() -> float:
    """The prior's exact W2 on the final 2 m grid (the report's baseline)."""
    from sim_vehicle.world import load_scenario
    from sim_vehicle.world.metrics import grid_measure, w2
    sc = load_scenario()
    return w2(sc.prior.points_m, sc.prior.weights, grid_measure(sc.field, 2.0))


def _mission(out: Path, *extra: str, offset: int, zenoh: int, http: int, poll_dashboard: bool = False):
    """One ``groundstation mission`` (lockstep, d2oc-ai); (returncode, stdout+stderr, wall s, dashboard
    snapshots taken while it flew)."""
    import urllib.request
    argv = [sys.executable, "-m", "groundstation", "mission", "--lockstep", "--out", str(out),
            "--port-offset", str(offset), "--zenoh-port", str(zenoh), "--http-port", str(http), *extra]
    t0 = time.monotonic()
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    snaps = []
    try:
        while poll_dashboard and p.poll() is None and time.monotonic() - t0 < 150:
            time.sleep(1.0)
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{http}/api/state", timeout=2) as r:
                    snaps.append(json.loads(r.read()))
            except OSError:
                continue
        text, _ = p.communicate(timeout=240)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
    return p.returncode, text, time.monotonic() - t0, snaps


def _no_process_left(out: Path, zenoh: int) -> None:
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(out) not in ps and f"127.0.0.1:{zenoh}" not in ps, "a mission process outlived the launcher"


# 2 agents x 300 steps (60 s of vehicle time) of d2oc-ai, seed 3. Measured (python -m experiments
# vehicles --n 2 --steps 300 --seed 3, the in-process reference this mission equals to the bit):
# final team W2 31.15 m against the prior's 35.38 m (-12 %) since the agents upload the geofence
# before arming (the mission starts 2.6 s of sim time later, other noise draws); 23.30 m (-34 %)
# without that phase. So short missions spread by several metres from one start to the next; the
# bound asks for IMPROVE_MIN = 8 % of improvement, under both: a lost map, MLPs that never ran or
# a swarm that never flew stays near the prior.
STEPS, SEED, IMPROVE_MIN = 300, 3, 0.08


@pytest.mark.timeout(600)
def test_lockstep_d2oc_ai_mission_improves_the_map_is_reproducible_and_matches_in_process(tmp_path):
    prior_w2 = _prior_w2()
    hashes, w2s = [], []
    for run in (1, 2):
        out = tmp_path / f"run{run}"
        rc, text, wall_s, snaps = _mission(out, "--n", "2", "--steps", str(STEPS), "--seed", str(SEED),
                                           "--estimator", "samples", "--timeout-s", "200", offset=30000, zenoh=17860, http=18094,
                                           poll_dashboard=run == 1)
        assert rc == 0, text[-3000:]
        assert wall_s < 240, wall_s
        s = json.loads((out / "summary.json").read_text())
        agents = s["extras"]["agents"]
        assert all(agents[f"agent{i}"]["exit_code"] == 0 and agents[f"agent{i}"]["steps_done"] == STEPS
                   for i in (1, 2)), agents
        texts = [str(e["text"]) for e in s["events"]]
        assert not any("Offboard lost" in t or "auto-resume" in t or "detached" in t for t in texts), texts
        assert s["timings"]["clock"] == "lockstep" and s["method"] == "d2oc-ai"
        assert s["extras"]["mlp_loss"], "the MLPs never trained over the network"
        assert s["w2_prior"] == pytest.approx(prior_w2, rel=1e-6)
        assert s["w2_map_final"] <= (1.0 - IMPROVE_MIN) * prior_w2, (s["w2_map_final"], prior_w2)
        assert "## Outcome (clock: lockstep)" in (out / "report.md").read_text()
        hashes.append(hashlib.sha256((out / "maps.npz").read_bytes()).hexdigest())
        w2s.append(s["w2_map_final"])
        if run == 1:     # the dashboard said lockstep and showed a held speedup while it flew
            live = [x for x in snaps if x.get("speedup_held")]
            assert live and all(x["lockstep"] is True for x in snaps), snaps[-1:] if snaps else "no snapshot"
            assert max(x["speedup_held"] for x in live) > 2.0
        _no_process_left(out, 17860)
    assert hashes[0] == hashes[1], f"same seed, different maps.npz: W2 {w2s}"
    assert w2s[0] == w2s[1]
    # the in-process reference of the same flags (one process, no sockets) gives the same bytes
    from experiments.vehicles import VehiclesConfig, run_vehicles
    ref = run_vehicles(VehiclesConfig(n=2, steps=STEPS, seed=SEED, estimator="samples"), tmp_path / "inprocess")
    assert ref.w2_map_final == w2s[0]
    assert hashlib.sha256((tmp_path / "inprocess" / "maps.npz").read_bytes()).hexdigest() == hashes[0]


# The kernel estimator over the network (onboard --estimator kernel, with the MLPs: method
# d2oc-ai-kernel, MLP-AdaptiveStd on the kernel drive): each agent publishes its per-origin kernel
# statistics on agent/<sysid>/kernel at every exchange step (its only exchange message: no sample
# set) and joins what its in-range peers relay; the lockstep mission must equal the in-process
# reference to the bit (the kernel messages are taken in lockstep as the sample sets are: judged by
# the range gate when taken, at the exchange step they were sent for), and its map must beat the
# prior by KERNEL_IMPROVE_MIN. The kernel map is worse than the prior early on (read cells forget
# the prior before the rest is read): measured with `python -m experiments vehicles --estimator
# kernel --n 2 --seed 3 --steps N`, session 9 (local-linear mean), 37.62 m after 150 steps, 43.76
# after 300, 35.82 after 600, 29.39 after 900 and 16.40 after 1 200 against the prior's 35.38 m.
# So this flies 1 200 steps (240 s of vehicle time, 240 exchange steps) and asks for 25 %: a map
# that lost its fusion, its MLP or its flight stays near or above the prior.
KSTEPS, KERNEL_IMPROVE_MIN = 1200, 0.25
# The ground station's own fusion of every block it heard (groundstation.kernel_map: no range gate,
# so it holds both origins' newest blocks where each agent may not): measured on this mission with
# wide_kernel_m 16 m, live W2 series 32.4, 30.0, 32.6, 31.1, 31.6, 18.6, 13.9, 3.9, 3.4 m against
# the prior's 35.3 m on the 4 m grid, final 3.23 m on the 2 m grid (the agents' team map 14.9 m);
# with wide_kernel_m 0, last 4.1 m and final 3.97 m. The bound asks for half the prior's W2: a
# ground station that lost the kernel topic, a layer or the prior stays at or above the prior.
GS_KERNEL_IMPROVE_MIN = 0.5


@pytest.mark.timeout(700)
def test_lockstep_kernel_mission_fuses_over_zenoh_and_matches_in_process(tmp_path):
    out = tmp_path / "kernel"
    # no --estimator: the kernel map is the mission's default (session 12), so this flies the default
    rc, text, wall_s, snaps = _mission(out, "--n", "2", "--steps", str(KSTEPS), "--seed", str(SEED),
                                       "--timeout-s", "400",
                                       offset=30200, zenoh=17862, http=18096, poll_dashboard=True)
    assert rc == 0, text[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["method"] == "d2oc-ai-kernel" and s["timings"]["clock"] == "lockstep"
    assert s["w2_prior"] == pytest.approx(_prior_w2(), rel=1e-6)
    assert s["w2_map_final"] <= (1.0 - KERNEL_IMPROVE_MIN) * s["w2_prior"], (s["w2_map_final"], s["w2_prior"])
    _check_groundstation_kernel_map(out, s, snaps)
    for i, peer in ((1, 2), (2, 1)):
        a = json.loads((out / "agents" / f"agent{i}" / "summary.json").read_text())
        assert a["exit"]["code"] == 0 and a["steps_done"] == KSTEPS
        pol = a["counters"]["policy"]
        # one message per exchange step (every merge_period_steps), and the peer's origin is known
        assert pol["kernel_msgs_sent"] == KSTEPS // 5 and pol["kernel_bytes_sent"] > 0, pol
        assert pol["kernel_msgs_taken"] > 0 and peer in pol["kernel_origins_known"], pol
        assert a["counters"]["mission"]["step_errors"] == 0
        assert len(a["mlp_loss"]) == (KSTEPS - 1) // 10, a["mlp_loss"]   # AdaptiveStd trained
        # the kernel message is the agent's one exchange message: no sample set went out, and
        # lockstep's every round completed on the peer's kernel messages
        assert a["counters"]["mission"]["published"] == 0, a["counters"]["mission"]
        waits = a["counters"]["exchange_waits"]
        assert waits["rounds"] == KSTEPS // 5 and waits["complete"] == waits["rounds"], waits
    _no_process_left(out, 17862)
    from experiments.vehicles import VehiclesConfig, run_vehicles
    assert VehiclesConfig().estimator == "kernel"          # the in-process reference's default too
    ref = run_vehicles(VehiclesConfig(n=2, steps=KSTEPS, seed=SEED), tmp_path / "inprocess")
    assert ref.w2_map_final == s["w2_map_final"]
    assert (hashlib.sha256((tmp_path / "inprocess" / "maps.npz").read_bytes()).hexdigest()
            == hashlib.sha256((out / "maps.npz").read_bytes()).hexdigest())


def _check_groundstation_kernel_map(out: Path, s: dict, snaps: list) -> None:
    """The ground station's own fusion of the kernel blocks it heard (groundstation.kernel_map):
    the dashboard drew it while the mission flew, the live W2 series scored it, and a replay of
    the recording rebuilds the same map."""
    from groundstation.replay import ReplayConfig, Replayer
    from groundstation.scoring import ScorerConfig
    from sim_vehicle.world import load_scenario
    from sim_vehicle.world.metrics import grid_measure, w2
    live = [x["kernel_map"] for x in snaps if x.get("kernel_map") and x["kernel_map"].get("points")]
    assert live, "the dashboard never had a kernel map layer"
    assert len(live[-1]["points"]) == 300 and live[-1]["map_origins"] == [1, 2], live[-1]["map_origins"]
    assert all(x["counters"]["kernel_dropped"] == 0 for x in snaps), snaps[-1]["counters"]
    gk = s["extras"]["groundstation_kernel_map"]
    assert gk["origins"] == [1, 2] and gk["fine_origins"] == [1, 2], gk
    assert s["extras"]["counters"]["kernel_msgs"] >= 2 * (KSTEPS // 5) - 4, s["extras"]["counters"]
    assert s["extras"]["counters"]["kernel_dropped"] == 0, s["extras"]["counters"]
    # the live series (4 m grid, every 30 s of sim time and once at the end) scored the fused map
    sc = load_scenario()
    prior4 = w2(sc.prior.points_m, sc.prior.weights, grid_measure(sc.field, ScorerConfig().cell_m))
    series = [v for v in s["series"]["w2_map"] if v is not None]
    assert len(series) >= KSTEPS * 0.2 / ScorerConfig().eval_every_s - 1, s["series"]
    assert series[-1] <= (1.0 - GS_KERNEL_IMPROVE_MIN) * prior4, (series, prior4)
    assert gk["w2_final"] <= (1.0 - GS_KERNEL_IMPROVE_MIN) * s["w2_prior"], (gk["w2_final"], s["w2_prior"])
    # a replay of the recording through the same ingest: the same blocks, the same map to the bit
    rep = Replayer(ReplayConfig(out, speed=1000.0, prior_path=s["prior"])).start()
    try:
        assert rep.done.wait(120), "the replay did not finish"
    finally:
        rep.close()
    assert rep.state.kernel.summary()["versions"] == gk["versions"]
    km = rep.state.kernel_map(fresh=True)
    assert w2(km.points_m, km.weights, grid_measure(sc.field, ScorerConfig().final_cell_m)) == gk["w2_final"]


# The old real-time --no-ai fault mission (test_gs_mission.py) moved here: the same faults, a link
# outage on vehicle 1 and agent 2 killed, now in lockstep flying d2oc-ai.
@pytest.mark.timeout(300)
def test_killed_agent_in_lockstep_others_finish_its_vehicle_fails_safe_in_sim_time(tmp_path):
    out = tmp_path / "mission"
    rc, text, wall_s, _ = _mission(out, "--n", "2", "--steps", "150", "--estimator", "samples", "--kill-agent", "2@12",
                                   "--link-outage", "1@4+2", "--timeout-s", "180",
                                   offset=30100, zenoh=17861, http=18095)
    assert rc == 0, text[-3000:]
    assert "[mission] report:" in text and "agents up" in text
    s = json.loads((out / "summary.json").read_text())
    texts = [e["text"] for e in s["events"]]
    kill = next(e for e in s["events"] if "agent 2 killed" in e["text"])
    # fired at its sim time: the launcher's fault clock says 12.x s of mission time, and the event
    # is stamped on the same clock (the summary's mission start is the vehicles' first OFFBOARD)
    fired_s = float(re.search(r"at mission time ([0-9.]+) s", kill["text"]).group(1))
    assert 12.0 <= fired_s <= 13.0, kill
    assert kill["sim_time_s"] == pytest.approx(fired_s, abs=0.05), kill
    assert any("vehicle 1 link outage" in t for t in texts), texts
    assert any("vehicle 2 detached by the lockstep clock" in t for t in texts), texts
    assert any("LAND sent by the ground station" in t for t in texts), texts   # agent 2's vehicle
    assert any("every vehicle on the ground" in t for t in texts), texts
    a1 = s["extras"]["agents"]["agent1"]
    assert a1["exit_code"] == 0 and a1["steps_done"] == 150
    assert s["extras"]["agents"]["agent2"]["exit_code"] == -9
    assert set(s["extras"]["vehicles"]) == {"1", "2"}
    from pymavlink import mavutil
    assert all(v["landed"] == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND for v in s["extras"]["vehicles"].values())
    # the dead agent's vehicle took its offboard-loss failsafe (COM_OF_LOSS_T = 1 s after its last
    # setpoint, COM_OBL_RC_ACT = Hold) on sim time, not after the wall-clock grace
    outcome = s["extras"]["outcome"]
    def at(prefix):
        line = next((x for x in outcome if x.startswith(prefix)), None)
        assert line is not None, (prefix, outcome)
        return float(line.split("at mission time ")[1].split(" s")[0])
    t_det = at("vehicle 2 detached by the lockstep clock")       # the period end it waited on
    assert kill["sim_time_s"] <= t_det <= kill["sim_time_s"] + 0.5, (kill, outcome)
    t_fs = at("vehicle 2: OFFBOARD -> HOLD")
    assert t_det <= t_fs <= kill["sim_time_s"] + 1.5, (kill, outcome)
    assert "agent1 finished all 150 steps (exit code 0)" in outcome
    # the team map stays near the prior in 30 s with one agent lost at 12 s (not emptied or collapsed)
    prior_w2 = _prior_w2()
    assert s["w2_map_final"] is not None and abs(s["w2_map_final"] - prior_w2) <= 0.25 * prior_w2
    assert s["timings"]["speedup_held"] > 1.0
    md = (out / "report.md").read_text()
    assert "## Outcome (clock: lockstep)" in md and "vehicle 2 detached by the lockstep clock at" in md
    assert "agent 2: [launcher] fault: agent killed" in md and "Fault injection" in md
    assert (out / "figures" / "w2.png").is_file() and (out / "mavlink.tlog").stat().st_size > 10_000
    assert (out / "agents" / "agent1" / "summary.json").is_file()
    _no_process_left(out, 17861)
    # bounded: 30 s of mission, one 2 s wall grace for the dead agent and one for the outage, plus
    # start-up, landing and the report's exact W2s; measured for the whole command on the 2-core
    # dev machine shared with other jobs: 115 s at a load average of 11, 220 s at about 20
    assert wall_s < 280, wall_s


def test_a_held_lockstep_clock_flags_no_vehicle_stale_but_a_silent_one_still_is():
    from comms.dialect import load_mavlink
    mav = load_mavlink()

    def msg(m, sysid):
        return mav.MAVLink(None).parse_buffer(m.pack(mav.MAVLink(None, srcSystem=sysid, srcComponent=1)))[0]

    def hb(sysid):
        return msg(mav.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3), sysid)

    def att(sysid, t_ms):
        return msg(mav.MAVLink_attitude_message(t_ms, 0, 0, 0, 0, 0, 0), sysid)

    for lockstep, held_stale in ((True, False), (False, True)):
        st = SwarmState(StateConfig(stale_after_s=3.0))
        st.lockstep = lockstep
        for sysid in (1, 2):
            st.on_mavlink(att(sysid, 10_000), 100.0)
            st.on_mavlink(hb(sysid), 100.0)
        st.tick(110.0)                       # the clock held 10 wall s: nothing heard, sim time stood
        assert st.vehicles[1].stale is held_stale and st.vehicles[2].stale is held_stale
        if not lockstep:
            continue
        for k in range(1, 51):               # the clock runs on; vehicle 2 alone goes silent
            st.on_mavlink(att(1, 10_000 + 200 * k), 110.0 + 0.1 * k)
            if k % 5 == 0:
                st.on_mavlink(hb(1), 110.0 + 0.1 * k)
        st.tick(115.0)
        assert not st.vehicles[1].stale and st.vehicles[2].stale


def test_battery_reaches_the_simulator_only_when_asked_and_is_validated():
    cfg, _ = mission_config(["--n", "2"])
    assert "--battery-mah" not in sim_argv("py", cfg, "/f.npz", [])    # the simulator's default
    cfg, _ = mission_config(["--n", "2", "--battery-mah", "22000"])
    sim = sim_argv("py", cfg, "/f.npz", [])
    assert sim[sim.index("--battery-mah") + 1] == "22000.0"
    for bad in (0.0, -5.0, float("nan")):
        with pytest.raises(ConfigError, match="battery"):
            MissionConfig(battery_mah=bad)

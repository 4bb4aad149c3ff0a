"""``python -m groundstation mission``: the whole simulated mission with one command.

Starts a Zenoh seed (``python -m comms seed``), ``python -m sim_vehicle --n N`` (``--lockstep`` by
default, else real time at ``--speedup K``), N x ``python -m onboard`` (separate processes, also in
lockstep) and the monitor (in this process, with its dashboard),
runs the mission, lands everyone, writes the team run folder and the report, and shuts every
process down (also on Ctrl-C: agents get SIGTERM and save their run folders; a second Ctrl-C
kills). Faults: ``--kill-agent K@T``, ``--comm-loss P``, ``--link-outage I@T+D`` (sim seconds).
The faults fall due on sim time (never wall time) in both clocks: the telemetry's, and in lockstep,
while a fault is near, the simulator's own clock (its control-channel ``status``) looked at every
10 ms, since sim time then runs as fast as the CPU allows. The simulator's status is also polled
for the lockstep clock's detaches and the vehicles' mode changes (exact sim times); with the
simulator's log (the period end of each detach) they make the summary's ``extras.outcome``, the
report's "Outcome" section.

This module only wires the parts in ``groundstation.launch``: the config (``MissionConfig``), the
process ``Supervisor``, the ``FaultSchedule``, the ``LandingWatch``, ``AutoResume`` and the
progress line, each readable and tested alone.
"""
from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path

from sim_vehicle.control import control_request
from sim_vehicle.world import default_scenario_path, prior_path_for

from .errors import ConfigError, LaunchError
from .gcs_link import GcsLinkConfig
from .launch import (AutoResume, Every, FaultSchedule, LandingConfig, LandingWatch, MissionClock, MissionConfig,
                     SimWatch, Supervisor, agent_argv, agent_name, apply_fault, detach_times_from_log, fault_summary,
                     outcome_lines, progress_line, sample_state, seed_argv, sim_argv, wait_port)
from .monitor import Monitor, MonitorConfig
from .web import WebConfig

__all__ = ["launch_mission"]

log = logging.getLogger(__name__)

TICK_S = 0.1
"""Wall seconds between two looks at the swarm."""
FAULT_TICK_S = 0.01
"""Lockstep: wall seconds between two looks while a fault is due within ``FAULT_NEAR_S`` of sim time;
each of those looks reads the simulator's own clock (its ``status``), not the telemetry heard."""
FAULT_NEAR_S = 10.0
"""Lockstep: sim seconds before a scheduled fault from which the launcher looks every ``FAULT_TICK_S``
(more than the ground station's telemetry may lag behind the simulator on a loaded machine)."""
SIM_POLL_S = 0.5
"""Wall seconds between two ``status`` requests to the simulator's control channel."""
AGENT_STOP_S = 15.0
"""Wall seconds an agent gets after SIGTERM to save its run folder."""


class _EventLog:
    """The launcher's events: kept for the summary and printed as ``[mission] ...`` lines."""

    def __init__(self, out) -> None:
        self.out = out
        self.events: list[dict] = []

    def __call__(self, text: str, sim_t: float | None = None, level: str = "warning") -> None:
        self.events.append({"sim_time_s": None if sim_t is None else round(sim_t, 2), "level": level,
                            "source": "launcher", "text": text})
        print(f"[mission] {text}", file=self.out, flush=True)


def launch_mission(cfg: MissionConfig, out=sys.stdout) -> Path:
    """Run one mission end to end; returns the team run folder."""
    field_path, prior_path = _inputs(cfg)
    out_dir = Path(cfg.out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    zen_sec, signing, mon_sec = _security_args(cfg)
    event = _EventLog(out)
    clock = MissionClock()
    watch = SimWatch(grace_s=cfg.lockstep_grace_s)
    exits: dict[int, int] = {}
    mon = None
    t_wall0 = time.time()
    try:
        with Supervisor(out_dir / "logs", dict(os.environ, PYTHONUNBUFFERED="1")) as sup:
            try:
                sup.spawn("zenoh_seed", seed_argv(sys.executable, cfg, zen_sec))
                if not wait_port(cfg.zenoh_port, 20.0):
                    raise LaunchError(f"zenoh seed did not open {cfg.zenoh_endpoint}: {sup.tail('zenoh_seed')}")
                mon = _start_monitor(cfg, out_dir, field_path, prior_path, mon_sec)
                print(f"[mission] dashboard: {mon.url}   output: {out_dir}", file=out, flush=True)
                sup.spawn("sim_vehicle", sim_argv(sys.executable, cfg, field_path, signing))
                for i in range(1, cfg.n + 1):
                    sup.spawn(agent_name(i), agent_argv(sys.executable, cfg, i, prior_path, out_dir, signing, zen_sec))
                _supervise(cfg, sup, mon, clock, watch, exits, event, t_wall0, out)
            finally:
                if mon is not None:
                    mon.state.frozen = True
                sup.terminate([agent_name(i) for i in range(1, cfg.n + 1)], AGENT_STOP_S)
                sup.terminate(["sim_vehicle"])
                sup.terminate(["zenoh_seed"])
        return _finish(cfg, mon, event.events, out_dir, exits, clock, watch, t_wall0, field_path, prior_path, out)
    finally:
        if mon is not None:
            # every way out, after the processes stopped: finish() closed them already; after an
            # error the monitor's open Zenoh session's callback threads would keep this process alive
            mon.close_links()


def _inputs(cfg: MissionConfig) -> tuple[str, str]:
    """Absolute paths of the ground truth and the prior; ConfigError if either file is missing."""
    field_path = str(Path(cfg.field_path).resolve()) if cfg.field_path else str(default_scenario_path())
    prior_path = str(Path(cfg.prior_path).resolve()) if cfg.prior_path else str(prior_path_for(field_path))
    for label, p in (("--field", field_path), ("--prior", prior_path)):
        if not Path(p).is_file():
            raise ConfigError(f"{label} {p}: no such file")
    return field_path, prior_path


def _start_monitor(cfg: MissionConfig, out_dir: Path, field_path: str, prior_path: str, mon_sec: dict) -> Monitor:
    p = cfg.ports
    return Monitor(MonitorConfig(out_dir=out_dir, gcs=GcsLinkConfig(port=p.gcs_out, gcs_in_base=p.gcs_in),
                                 web=WebConfig(port=cfg.http_port), zenoh_connect=(cfg.zenoh_endpoint,),
                                 swarm=cfg.swarm, field_path=field_path, prior_path=prior_path,
                                 title=f"D2OC mission · {cfg.n} agents · "
                                       + ("lockstep" if cfg.lockstep else f"{cfg.speedup:g}x real time"),
                                 lockstep=cfg.lockstep, **mon_sec)).start()


def _supervise(cfg: MissionConfig, sup: Supervisor, mon: Monitor, clock: MissionClock, watch: SimWatch,
               exits: dict[int, int], event: _EventLog, t_wall0: float, out) -> None:
    """The mission loop: every TICK_S, read the swarm and let each part act, until the landing watch,
    the wall-time bound or the operator ends it."""
    schedule = FaultSchedule(cfg.faults)
    landing = LandingWatch(LandingConfig.for_speedup(cfg.speedup))
    resume = AutoResume(cfg.resume_every_s)
    progress = Every(cfg.progress_every_s)
    sim_poll = Every(SIM_POLL_S)
    bound_s = cfg.wall_bound_s

    def drop_link(sysid: int, duration_s: float) -> str | None:
        try:
            rep = control_request(cfg.ports.control, {"op": "drop_link", "sysid": sysid, "link": "all",
                                                      "duration_s": duration_s})
        except (TimeoutError, OSError) as exc:
            return str(exc)
        return None if rep.get("ok") else str(rep.get("error"))

    s = sample_state(mon.state)
    while not sup.stop.is_set():
        time.sleep(_tick_s(cfg, schedule, s))
        now = time.time()
        s = sample_state(mon.state)
        if clock.observe(now, s):
            event(f"mission started (first vehicle in OFFBOARD) at vehicle time {s.first_offboard_s:.1f} s",
                  s.sim_time_s, "info")
        t_fault = _fault_time_s(cfg, schedule, s)
        for f in schedule.due(t_fault):
            text = apply_fault(f, t_fault, lambda i: sup.kill(agent_name(i)), drop_link)
            if text is not None:
                event(text, t_fault + s.first_offboard_s)
        _reap_agents(cfg.n, sup, exits, event, s.sim_time_s)
        if sim_poll.due(now):
            _poll_sim(cfg, watch, event, _finished(mon, exits, sup))
        if sup.poll("sim_vehicle") is not None:
            raise LaunchError(f"sim_vehicle exited with code {sup.poll('sim_vehicle')}: {sup.tail('sim_vehicle')}")
        if cfg.auto_resume:
            running = {i for i in range(1, cfg.n + 1) if i not in exits}
            for sysid, mode in resume.due(s, running):
                event(f"agent {sysid} paused after a failsafe (vehicle in {mode}): RESUME sent (auto-resume)",
                      s.sim_time_s)
                _command(mon, "resume", sysid, event, s.sim_time_s, f"RESUME to agent {sysid} failed")
        agents_done = len(exits) == cfg.n
        if agents_done:
            clock.mark_end(now, s.sim_time_s)
        decision = landing.update(now, agents_done, s.landed)
        for level, text in decision.events:
            event(text, s.sim_time_s, level)
        for sysid in decision.land:
            _command(mon, "land", sysid, event, s.sim_time_s, f"land vehicle {sysid} failed")
        if landing.over:
            break
        if now - t_wall0 > bound_s:
            event(f"mission wall-time bound of {bound_s:.0f} s reached: stopping", s.sim_time_s)
            break
        if progress.due(now):
            print(progress_line(now - t_wall0, s, cfg.steps, cfg.n), file=out, flush=True)
    if sup.stop.is_set():
        event("interrupted by the operator (Ctrl-C): shutting down", mon.state.sim_time_s)


def _tick_s(cfg: MissionConfig, schedule: FaultSchedule, s) -> float:
    """How long to sleep before the next look: short in lockstep while a fault is near in sim time."""
    if not cfg.lockstep or not schedule.pending or s.mission_time_s is None:
        return TICK_S
    return FAULT_TICK_S if schedule.pending[0].at_s - s.mission_time_s <= FAULT_NEAR_S else TICK_S


def _finished(mon: Monitor, exits: dict[int, int], sup: Supervisor) -> set[int]:
    """Agents done with their mission: exited on their own, or reported every step done (an agent
    lands, saves its run folder and only then exits; its vehicle leaving the lockstep clock in
    between is the end of its run, not a fault)."""
    with mon.state.lock:
        done = {s for s, a in mon.state.agents.items()
                if a.status is not None and a.status.steps_total and a.status.mission_step >= a.status.steps_total}
    return done | {i for i in exits if not sup.killed_by_us(agent_name(i))}


def _fault_time_s(cfg: MissionConfig, schedule: FaultSchedule, s) -> float | None:
    """Mission time the faults fall due on: the telemetry's; in lockstep, while a fault is near,
    the simulator's own clock (``status``), since the telemetry the ground station has decoded can
    lag it by seconds of sim time when the CPU is busy."""
    t = s.mission_time_s
    if (not cfg.lockstep or t is None or not schedule.pending
            or schedule.pending[0].at_s - t > FAULT_NEAR_S):
        return t
    try:
        st = control_request(cfg.ports.control, {"op": "status"}, timeout_s=0.2)
    except (TimeoutError, OSError):
        return t
    return max(t, float(st.get("sim_time_s", 0.0)) - s.first_offboard_s)


def _poll_sim(cfg: MissionConfig, watch: SimWatch, event: _EventLog, finished: set[int]) -> None:
    """Ask the simulator for its status; log what changed (lockstep detaches, mode changes);
    ``finished``: agents that exited on their own."""
    try:
        st = control_request(cfg.ports.control, {"op": "status"}, timeout_s=0.5)
    except (TimeoutError, OSError) as exc:
        log.debug("simulator status: %s", exc)
        return
    if not st.get("ok", True):
        return
    for e in watch.observe(st, finished):
        if e.kind != "mode":           # mode changes reach the report through the vehicles' STATUSTEXT
            event(e.text, e.sim_time_s, e.level)


def _reap_agents(n: int, sup: Supervisor, exits: dict[int, int], event: _EventLog, sim_t: float) -> None:
    """Record agents that exited since the last look; an exit the launcher did not cause is an event."""
    for i in range(1, n + 1):
        name = agent_name(i)
        if i in exits or (rc := sup.poll(name)) is None:
            continue
        exits[i] = rc
        if not sup.killed_by_us(name):
            event(f"agent {i} exited with code {rc}" + ("" if rc == 0 else f": {sup.tail(name, 3)}"),
                  sim_t, "info" if rc == 0 else "warning")


def _command(mon: Monitor, action: str, sysid: int, event: _EventLog, sim_t: float, failed: str) -> None:
    try:
        mon.command(action, sysid)
    except ValueError as exc:
        event(f"{failed}: {exc}", sim_t)


def _sim_log_detaches(out_dir: Path) -> dict[int, list[float]]:
    """The lockstep detaches the simulator logged (exact period ends), from logs/sim_vehicle.log."""
    try:
        return detach_times_from_log((out_dir / "logs" / "sim_vehicle.log").read_text(errors="replace"))
    except OSError:
        return {}


def _count(v):
    return len(v) if isinstance(v, list) else v


def _finish(cfg: MissionConfig, mon: Monitor | None, events: list[dict], out_dir: Path, agent_exit: dict[int, int],
            clock: MissionClock, watch: SimWatch, t_wall0: float, field_path: str, prior_path: str, out) -> Path:
    """Collect the agents' run folders, write the team run folder and the report, say where they are."""
    from runfolder import RunFolderError, read_run, read_summary
    agent_maps, mlp_loss, agents_info = {}, {}, {}
    for i in range(1, cfg.n + 1):
        d = out_dir / "agents" / f"agent{i}"
        try:
            r = read_run(d)
        except RunFolderError as exc:
            agents_info[f"agent{i}"] = {"run_folder": None, "error": str(exc), "exit_code": agent_exit.get(i)}
            continue
        if i in r.maps and len(r.maps[i][0]):
            agent_maps[i] = r.maps[i]
        if r.summary.mlp_loss:
            mlp_loss[f"agent{i}"] = r.summary.mlp_loss
        agents_info[f"agent{i}"] = {"run_folder": str(d), "exit_code": agent_exit.get(i),
                                    "exit": r.summary.exit, "steps_done": r.summary.steps_done,
                                    "merges": _count(r.summary.merges),
                                    "peer_gated_out": r.summary.counters.get("peer_gated_out")}
    heard = mon.state.maps() if mon is not None else {}
    for s, m in heard.items():       # killed agents: the last sample set the ground station heard
        if s not in agent_maps:
            agent_maps[s] = m
            events.append({"sim_time_s": None, "level": "warning", "source": "launcher",
                           "text": f"agent {s} left no run folder: its last broadcast map is used"})
    wall_total = time.time() - t_wall0
    if mon is not None:                                                     # interrupted / timed out
        clock.mark_end(time.time(), mon.state.sim_time_s)
    held = clock.speedup_held
    faults = fault_summary(cfg.faults, cfg.comm_loss)
    extra = {"method": cfg.method, "seed": cfg.seed,
             "scenario": Path(field_path).stem, "n_agents": cfg.n,
             "parameters": {"mission": {"n": cfg.n, "speedup": cfg.speedup, "steps": cfg.steps, "dt_s": cfg.dt_s,
                                        "takeoff_alt_m": cfg.takeoff_alt_m, "ai": cfg.ai, "estimator": cfg.estimator,
                                        "comm_loss": cfg.comm_loss, "lockstep": cfg.lockstep,
                                        "lockstep_grace_s": cfg.lockstep_grace_s,
                                        "exchange_grace_s": cfg.exchange_grace_s}},
             "faults": faults,
             "timings": {"wall_s": wall_total, "mission_wall_s": clock.mission_wall_s, "clock": cfg.clock_name,
                         **({} if cfg.lockstep else {"speedup_requested": cfg.speedup}), "speedup_held": held},
             "extras": {"agents": agents_info, **({"mlp_loss": mlp_loss} if mlp_loss else {}),
                        "outcome": outcome_lines(watch, events, agents_info, cfg.steps, clock.start_sim_s,
                                                _sim_log_detaches(out_dir)),
                        "lockstep": {"on": cfg.lockstep, "grace_s": cfg.lockstep_grace_s,
                                     "detached": watch.detached_ever(), "clock": watch.lockstep_status}},
             "events": events, "mission_start_sim_s": clock.start_sim_s}
    if mon is None:
        raise LaunchError("the monitor never started")
    d = mon.finish(extra, agent_maps, write_report=cfg.report)
    s = read_summary(d)
    w2 = s.w2_map_final
    print(f"[mission] done in {wall_total:.1f} s wall ({cfg.clock_name}); speedup held "
          f"{'-' if held is None else f'{held:.1f}x'}; final team W2 "
          f"{'-' if w2 is None else f'{w2:.2f} m'} (prior {s.w2_prior or float('nan'):.2f} m, "
          f"floor {s.w2_floor or float('nan'):.2f} m)", file=out, flush=True)
    print(f"[mission] run folder: {d}\n[mission] report: {d / 'report.md'}\n"
          f"[mission] recordings: {d / 'mavlink.tlog'}, {d / 'zenoh.log'}; process logs: {d / 'logs'}",
          file=out, flush=True)
    return d


def _security_args(cfg: MissionConfig) -> tuple[list[str], list[str], dict]:
    """(zenoh field flags, signing flags, MonitorConfig security fields) for ``cfg.secure_dir``."""
    if cfg.secure_dir is None:
        return [], [], {}
    from comms.security import FieldSecurity, SecurityError, load_signing_key  # ~0.4 s; only with --secure
    d = Path(cfg.secure_dir)
    agents = f"1-{cfg.n}"
    try:
        key = load_signing_key(d / "mavlink.key")
    except SecurityError as exc:
        raise LaunchError(f"--secure {d}: {exc}") from exc
    return (["--field", "--keys-dir", str(d), "--field-agents", agents],
            ["--signing-key", str(d / "mavlink.key")],
            {"signing_key": key, "zenoh_security": FieldSecurity.from_key_dir(d, "gcs", agents)})

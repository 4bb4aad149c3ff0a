"""``python -m groundstation mission``: the whole simulated mission with one command.

Starts a Zenoh seed (``python -m comms seed``), ``python -m sim_vehicle --n N --speedup K``, N x
``python -m onboard`` (separate processes) and the monitor (in this process, with its dashboard),
runs the mission, lands everyone, writes the team run folder and the report, and shuts every
process down (also on Ctrl-C: agents get SIGTERM and save their run folders; a second Ctrl-C
kills). Faults: ``--kill-agent K@T``, ``--comm-loss P``, ``--link-outage I@T+D`` (sim seconds).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ConfigError, LaunchError

__all__ = ["MissionConfig", "Fault", "parse_kill", "parse_outage", "run_mission", "run_mission_cli",
           "mission_parser"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Fault:
    """One injected fault; times in sim seconds since the mission start (first OFFBOARD)."""

    kind: str           # "kill_agent" | "link_outage"
    sysid: int
    at_s: float
    duration_s: float = 0.0


@dataclass(frozen=True)
class MissionConfig:
    """Root configuration of one launched mission."""

    out_dir: Path = Path("runs/mission")
    """Team run folder (agents' own folders under agents/, process logs under logs/)."""
    n: int = 5
    """Vehicles and agents."""
    speedup: float = 6.0
    """Sim time runs this many times faster than wall time."""
    seed: int = 0
    """Seed of the simulator's noise streams and of every agent."""
    field_path: str | None = None
    """Ground-truth field .npz (default: the shipped landfill scenario)."""
    prior_path: str | None = None
    """Prior .npz (default: <field>_prior.npz)."""
    steps: int = 3000
    """D2OC steps M (3000 x 0.2 s = the paper's 600 s)."""
    dt_s: float = 0.2
    """Step of vehicle time (s)."""
    ai: bool = True
    """Fly with the MLPs (method d2oc-ai) or without (--no-ai, method d2oc)."""
    comm_loss: float = 0.0
    """Packet loss probability on the agents' Zenoh gate (needs onboard --comm-loss)."""
    faults: tuple[Fault, ...] = ()
    """Kill / outage faults."""
    port_offset: int = 0
    """Added to every MAVLink port (API 14540/14580+i, GCS 14550/18570+i, control 14599)."""
    zenoh_port: int = 7447
    """TCP port of the Zenoh seed on 127.0.0.1."""
    http_port: int = 8080
    """Dashboard port (0 = any free port)."""
    swarm: str = "sim"
    """Zenoh swarm name."""
    takeoff_alt_m: float = 10.0
    """Mission altitude (m)."""
    timeout_s: float = 0.0
    """Wall-time bound on the whole mission (0 = 3 x the nominal duration + 120 s)."""
    progress_every_s: float = 2.0
    """Wall seconds between progress lines."""
    report: bool = True
    """Write the report at the end."""
    auto_resume: bool = True
    """Act as the operator when an agent pauses after a failsafe (vehicle left OFFBOARD) while its
    vehicle and agent are up: send it RESUME (at most every ``resume_every_s`` of sim time)."""
    resume_every_s: float = 10.0
    """Sim seconds between automatic RESUMEs to the same agent."""
    secure_dir: Path | None = None
    """Key directory from ``python -m comms keys init`` (None = off): field mode for every process,
    signed MAVLink (sim, agents, GCS) and mTLS Zenoh with CN access control (docs/SECURITY.md)."""


def parse_kill(text: str) -> Fault:
    m = re.fullmatch(r"(\d+)@(\d+(?:\.\d*)?)", text.strip())
    if not m:
        raise ConfigError(f"--kill-agent {text!r}: expected K@T, e.g. 3@300 (agent 3 at 300 s)")
    return Fault("kill_agent", int(m.group(1)), float(m.group(2)))


def parse_outage(text: str) -> Fault:
    m = re.fullmatch(r"(\d+)@(\d+(?:\.\d*)?)\+(\d+(?:\.\d*)?)", text.strip())
    if not m:
        raise ConfigError(f"--link-outage {text!r}: expected I@T+D, e.g. 2@200+15")
    return Fault("link_outage", int(m.group(1)), float(m.group(2)), float(m.group(3)))


@dataclass
class _Proc:
    name: str
    popen: subprocess.Popen
    log_path: Path
    killed_by_us: bool = False


@dataclass
class _Run:
    procs: dict[str, _Proc] = field(default_factory=dict)
    events: list[dict] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)
    interrupts: int = 0


def _spawn(run: _Run, name: str, argv: list[str], logs: Path, env=None) -> _Proc:
    logs.mkdir(parents=True, exist_ok=True)
    lp = logs / f"{name}.log"
    fh = open(lp, "wb")
    try:
        p = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             env=env, start_new_session=True)
    except OSError as exc:
        raise LaunchError(f"cannot start {name}: {exc}") from exc
    finally:
        fh.close()
    pr = _Proc(name, p, lp)
    run.procs[name] = pr
    return pr


def _terminate(pr: _Proc, timeout_s: float = 10.0) -> None:
    p = pr.popen
    if p.poll() is not None:
        return
    try:
        p.send_signal(signal.SIGTERM)
        p.wait(timeout_s)
    except subprocess.TimeoutExpired:
        log.warning("%s did not stop on SIGTERM; killing", pr.name)
        p.kill()
        p.wait(5)


def _tail(path: Path, n: int = 5) -> str:
    try:
        return " | ".join(path.read_text(errors="replace").strip().splitlines()[-n:])
    except OSError:
        return ""


def _onboard_flags() -> str:
    try:
        return subprocess.run([sys.executable, "-m", "onboard", "--help"], capture_output=True,
                              text=True, timeout=60).stdout
    except (OSError, subprocess.TimeoutExpired):
        return ""


def _wait_port(port: int, timeout_s: float) -> bool:
    import socket
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.1)
    return False


def run_mission(cfg: MissionConfig, out=sys.stdout) -> Path:
    """Run one mission end to end; returns the team run folder."""
    from sim_vehicle.world import default_scenario_path, prior_path_for

    from .gcs_link import GcsLinkConfig
    from .monitor import Monitor, MonitorConfig
    from .web import WebConfig

    if cfg.n < 1:
        raise ConfigError(f"--n must be >= 1, got {cfg.n}")
    if not (cfg.speedup > 0 and math.isfinite(cfg.speedup)):
        raise ConfigError(f"--speedup must be a positive number, got {cfg.speedup}")
    if not 0.0 <= cfg.comm_loss < 1.0:
        raise ConfigError(f"--comm-loss must be in [0, 1), got {cfg.comm_loss}")
    for f in cfg.faults:
        if not 1 <= f.sysid <= cfg.n:
            raise ConfigError(f"fault on agent/vehicle {f.sysid}: only 1..{cfg.n} exist")
    field_path = str(Path(cfg.field_path).resolve()) if cfg.field_path else str(default_scenario_path())
    prior_path = str(Path(cfg.prior_path).resolve()) if cfg.prior_path else str(prior_path_for(field_path))
    for label, p in (("--field", field_path), ("--prior", prior_path)):
        if not Path(p).is_file():
            raise ConfigError(f"{label} {p}: no such file")
    help_text = _onboard_flags()
    if cfg.comm_loss > 0 and "--comm-loss" not in help_text:
        raise ConfigError("--comm-loss needs `python -m onboard --comm-loss P`, which this onboard lacks")
    out_dir = Path(cfg.out_dir).resolve()
    logs = out_dir / "logs"
    out_dir.mkdir(parents=True, exist_ok=True)
    off = cfg.port_offset
    api_out, api_in, gcs_out, gcs_in, control = 14540 + off, 14580 + off, 14550 + off, 18570 + off, 14599 + off
    zep = f"tcp/127.0.0.1:{cfg.zenoh_port}"
    nominal_s = cfg.steps * cfg.dt_s / cfg.speedup
    timeout_s = cfg.timeout_s or 3.0 * nominal_s + 120.0
    run = _Run()
    py = sys.executable
    env = dict(os.environ, PYTHONUNBUFFERED="1")

    def on_signal(signum, frame):
        run.interrupts += 1
        run.stop.set()
        if run.interrupts >= 2:
            for pr in run.procs.values():
                if pr.popen.poll() is None:
                    pr.popen.kill()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}

    def event(text: str, sim_t: float | None = None, level: str = "warning") -> None:
        run.events.append({"sim_time_s": None if sim_t is None else round(sim_t, 2), "level": level,
                           "source": "launcher", "text": text})
        print(f"[mission] {text}", file=out, flush=True)

    mon = None
    t_wall0 = time.time()
    wall_mission = {"start": None, "end": None, "sim_start": None, "sim_end": None}
    agent_exit: dict[int, int | None] = {}
    try:
        sec_args, sim_sec, mon_sec = _security_args(cfg)
        seed = _spawn(run, "zenoh_seed", [py, "-m", "comms", "seed", "--listen", zep, *sec_args], logs, env)
        if not _wait_port(cfg.zenoh_port, 20.0):
            raise LaunchError(f"zenoh seed did not open {zep}: {_tail(seed.log_path)}")
        mon = Monitor(MonitorConfig(out_dir=out_dir, gcs=GcsLinkConfig(port=gcs_out, gcs_in_base=gcs_in),
                                    web=WebConfig(port=cfg.http_port), zenoh_connect=(zep,),
                                    swarm=cfg.swarm, field_path=field_path, prior_path=prior_path,
                                    title=f"D2OC mission · {cfg.n} agents · {cfg.speedup:g}x",
                                    **mon_sec)).start()
        print(f"[mission] dashboard: {mon.url}   output: {out_dir}", file=out, flush=True)
        from sim_vehicle.world import SensorConfig
        sens = SensorConfig()    # the in-process harness's sensor (Table 1), not the CLI's defaults
        _spawn(run, "sim_vehicle", [py, "-m", "sim_vehicle", "--n", str(cfg.n), "--speedup", str(cfg.speedup),
                                    "--field", field_path, "--seed", str(cfg.seed),
                                    "--sensor-radius-m", str(sens.radius_m),
                                    "--sensor-points", str(sens.points_per_frame),
                                    "--sensor-noise-rel", str(sens.noise_rel),
                                    "--sensor-noise-mult", str(sens.noise_mult),
                                    "--api-out-base", str(api_out), "--api-in-base", str(api_in),
                                    "--gcs-out", str(gcs_out), "--gcs-in-base", str(gcs_in),
                                    "--control-port", str(control), "--log-level", "WARNING", *sim_sec], logs, env)
        for i in range(1, cfg.n + 1):
            argv = [py, "-m", "onboard", "--sysid", str(i), "--connect", f"udpin://127.0.0.1:{api_out + i - 1}",
                    "--prior", prior_path, "--agents", str(cfg.n), "--steps", str(cfg.steps),
                    "--dt", str(cfg.dt_s), "--takeoff-alt", str(cfg.takeoff_alt_m),
                    "--zenoh-connect", zep, "--swarm", cfg.swarm, "--seed", str(cfg.seed),
                    "--out", str(out_dir / "agents" / f"agent{i}"), "--log-level", "WARNING"]
            argv += sim_sec + sec_args
            if not cfg.ai:
                argv.append("--no-ai")
            if cfg.comm_loss > 0:
                argv += ["--comm-loss", str(cfg.comm_loss)]
            _spawn(run, f"agent{i}", argv, logs, env)
            agent_exit[i] = None
        pending = sorted(cfg.faults, key=lambda f: f.at_s)
        last_resume: dict[int, float] = {}
        next_print = 0.0
        landed_all_at = None
        while not run.stop.is_set():
            time.sleep(0.1)
            now = time.time()
            st = mon.state
            with st.lock:
                sim_t = st.sim_time_s
                starts = [v.traj[0][0] for v in st.vehicles.values() if v.traj]
                on_ground = [v.landed_state == 1 for v in st.vehicles.values()]
                agents_up = sum(1 for a in st.agents.values() if a.alive)
                w2_last = next((v for v in reversed(st.series["w2_map"]) if v is not None), None)
                steps = [a.status.mission_step for a in st.agents.values() if a.status is not None]
            if starts and wall_mission["start"] is None:
                wall_mission["start"], wall_mission["sim_start"] = now, sim_t
                event(f"mission started (first vehicle in OFFBOARD) at vehicle time {min(starts):.1f} s",
                      sim_t, "info")
            t_mis = sim_t - min(starts) if starts else 0.0
            while pending and starts and t_mis >= pending[0].at_s:
                f = pending.pop(0)
                if f.kind == "kill_agent":
                    pr = run.procs[f"agent{f.sysid}"]
                    if pr.popen.poll() is None:
                        pr.killed_by_us = True
                        pr.popen.kill()
                        event(f"fault: agent {f.sysid} killed (SIGKILL) at mission time {t_mis:.1f} s", sim_t)
                else:
                    from sim_vehicle.control import control_request
                    try:
                        rep = control_request(control, {"op": "drop_link", "sysid": f.sysid, "link": "all",
                                                        "duration_s": f.duration_s})
                        ok = rep.get("ok")
                    except (TimeoutError, OSError) as exc:
                        ok, rep = False, {"error": str(exc)}
                    event(f"fault: vehicle {f.sysid} link outage (api+gcs) for {f.duration_s:g} s "
                          f"at mission time {t_mis:.1f} s" + ("" if ok else f" FAILED: {rep.get('error')}"), sim_t)
            for i in agent_exit:
                if agent_exit[i] is None:
                    rc = run.procs[f"agent{i}"].popen.poll()
                    if rc is not None:
                        agent_exit[i] = rc
                        pr = run.procs[f"agent{i}"]
                        if not pr.killed_by_us:
                            event(f"agent {i} exited with code {rc}" + ("" if rc == 0 else f": {_tail(pr.log_path, 3)}"),
                                  sim_t, "info" if rc == 0 else "warning")
            sim_proc = run.procs["sim_vehicle"].popen
            if sim_proc.poll() is not None:
                raise LaunchError(f"sim_vehicle exited with code {sim_proc.returncode}: "
                                  f"{_tail(run.procs['sim_vehicle'].log_path)}")
            if cfg.auto_resume:
                _auto_resume(mon, run, agent_exit, last_resume, cfg.resume_every_s, sim_t, event)
            all_exited = all(v is not None for v in agent_exit.values())
            if all_exited and wall_mission["end"] is None:
                wall_mission["end"], wall_mission["sim_end"] = now, sim_t
                not_down = [s for s, v in st.vehicles.items() if v.landed_state != 1]
                if not_down:
                    event(f"agents done; vehicles {not_down} still in the air: LAND sent by the ground station",
                          sim_t)
                    for s in not_down:
                        try:
                            mon.command("land", s)
                        except ValueError as exc:
                            event(f"land vehicle {s} failed: {exc}", sim_t)
            if all_exited and on_ground and all(on_ground):
                landed_all_at = landed_all_at or now
                if now - landed_all_at > 0.5:
                    event("every vehicle on the ground", sim_t, "info")
                    break
            if all_exited and now - wall_mission["end"] > 60.0 + 120.0 / cfg.speedup:
                event("vehicles did not all report ON_GROUND in time after the agents finished", sim_t)
                break
            if now - t_wall0 > timeout_s:
                event(f"mission wall-time bound of {timeout_s:.0f} s reached: stopping", sim_t)
                break
            if now >= next_print:
                next_print = now + cfg.progress_every_s
                step_txt = f"{min(steps)}-{max(steps)}/{cfg.steps}" if steps else "-"
                print(f"[mission] wall {now - t_wall0:6.1f} s | sim {sim_t:7.1f} s | mission t {t_mis:6.1f} s | "
                      f"steps {step_txt} | agents up {agents_up}/{cfg.n} | team W2 "
                      f"{'-' if w2_last is None else f'{w2_last:.2f} m'}", file=out, flush=True)
        if run.stop.is_set():
            event("interrupted by the operator (Ctrl-C): shutting down", mon.state.sim_time_s)
    finally:
        if mon is not None:
            mon.state.frozen = True
        for i in range(1, cfg.n + 1):
            pr = run.procs.get(f"agent{i}")
            if pr is not None:
                _terminate(pr, 15.0)
        for name in ("sim_vehicle", "zenoh_seed"):
            if name in run.procs:
                _terminate(run.procs[name])
        for s, h in old.items():
            signal.signal(s, h)
    return _finish(cfg, mon, run, out_dir, agent_exit, wall_mission, t_wall0, field_path, prior_path, out)


def _count(v):
    return len(v) if isinstance(v, list) else v


def _auto_resume(mon, run, agent_exit, last_resume, every_s, sim_t, event) -> None:
    from comms import FlightState
    st = mon.state
    with st.lock:
        paused = [s for s, a in st.agents.items()
                  if a.alive and a.status is not None and a.status.flight_state == FlightState.FAILSAFE
                  and a.status.mission_step < a.status.steps_total and agent_exit.get(s, 0) is None
                  and s in st.vehicles and not st.vehicles[s].stale]
    for s in paused:
        if sim_t - last_resume.get(s, -1e9) >= every_s:
            last_resume[s] = sim_t
            mode = st.vehicles[s].mode
            event(f"agent {s} paused after a failsafe (vehicle in {mode}): RESUME sent (auto-resume)", sim_t)
            try:
                mon.command("resume", s)
            except ValueError as exc:
                event(f"RESUME to agent {s} failed: {exc}", sim_t)


def _finish(cfg, mon, run, out_dir, agent_exit, wm, t_wall0, field_path, prior_path, out) -> Path:
    from comms.runfolder import RunFolderError, read_run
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
        loss = r.summary.get("mlp_loss")
        if loss:
            mlp_loss[f"agent{i}"] = loss
        agents_info[f"agent{i}"] = {"run_folder": str(d), "exit_code": agent_exit.get(i),
                                    "exit": r.summary.get("exit"), "steps_done": r.summary.get("steps_done"),
                                    "merges": _count(r.summary.get("merges")),
                                    "peer_gated_out": (r.summary.get("counters") or {}).get("peer_gated_out")}
    heard = mon.state.maps() if mon is not None else {}
    for s, m in heard.items():       # killed agents: the last sample set the ground station heard
        if s not in agent_maps:
            agent_maps[s] = m
            run.events.append({"sim_time_s": None, "level": "warning", "source": "launcher",
                               "text": f"agent {s} left no run folder: its last broadcast map is used"})
    wall_total = time.time() - t_wall0
    held = None
    if wm["start"] is not None and wm["end"] is None and mon is not None:   # interrupted / timed out
        wm["end"], wm["sim_end"] = time.time(), mon.state.sim_time_s
    if wm["start"] is not None and wm["end"] is not None and wm["end"] > wm["start"]:
        held = (wm["sim_end"] - wm["sim_start"]) / (wm["end"] - wm["start"])
    faults = {}
    if cfg.comm_loss:
        faults["comm_loss"] = f"{cfg.comm_loss:g} packet loss on every agent's Zenoh gate"
    for f in cfg.faults:
        faults[f"{f.kind} {f.sysid}"] = (f"at mission time {f.at_s:g} s"
                                         + (f" for {f.duration_s:g} s" if f.kind == "link_outage" else ""))
    extra = {"method": "d2oc-ai" if cfg.ai else "d2oc", "seed": cfg.seed,
             "scenario": Path(field_path).stem, "n_agents": cfg.n,
             "parameters": {"mission": {"n": cfg.n, "speedup": cfg.speedup, "steps": cfg.steps, "dt_s": cfg.dt_s,
                                        "takeoff_alt_m": cfg.takeoff_alt_m, "ai": cfg.ai,
                                        "comm_loss": cfg.comm_loss}},
             "faults": faults,
             "timings": {"wall_s": wall_total, "mission_wall_s": None if wm["end"] is None or wm["start"] is None
                         else wm["end"] - wm["start"], "speedup_requested": cfg.speedup, "speedup_held": held},
             "extras": {"agents": agents_info, **({"mlp_loss": mlp_loss} if mlp_loss else {})},
             "events": run.events, "mission_start_sim_s": wm["sim_start"]}
    if mon is None:
        raise LaunchError("the monitor never started")
    d = mon.finish(extra, agent_maps, write_report=cfg.report)
    s = json.loads((d / "summary.json").read_text())
    w2 = s.get("w2_map_final")
    print(f"[mission] done in {wall_total:.1f} s wall; speedup held "
          f"{'-' if held is None else f'{held:.1f}x'}; final team W2 "
          f"{'-' if w2 is None else f'{w2:.2f} m'} (prior {s.get('w2_prior') or float('nan'):.2f} m, "
          f"floor {s.get('w2_floor') or float('nan'):.2f} m)", file=out, flush=True)
    print(f"[mission] run folder: {d}\n[mission] report: {d / 'report.md'}\n"
          f"[mission] recordings: {d / 'mavlink.tlog'}, {d / 'zenoh.log'}; process logs: {d / 'logs'}",
          file=out, flush=True)
    return d


def mission_parser() -> argparse.ArgumentParser:
    from comms.netcheck import listen_port_arg, port_arg, port_offset_arg

    from .cli import pos_int
    p = argparse.ArgumentParser(prog="python -m groundstation mission",
                                description="One-command simulated mission: zenoh seed + sim_vehicle + "
                                            "N onboard agents + the monitor; report at the end.")
    p.add_argument("--n", type=pos_int, default=5, help="vehicles / agents (default 5)")
    p.add_argument("--speedup", type=float, default=6.0, help="sim time / wall time (default 6: the highest speedup that held for 5 agents on a 2-core machine)")
    p.add_argument("--out", default="runs/mission", help="team run folder (default runs/mission)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sim and the agents (default 0)")
    p.add_argument("--field", default=None, help="ground-truth .npz (default: the shipped landfill scenario)")
    p.add_argument("--prior", default=None, help="prior .npz (default: <field>_prior.npz)")
    p.add_argument("--steps", type=pos_int, default=3000, help="D2OC steps M (default 3000 = 600 s)")
    p.add_argument("--dt", type=float, default=0.2, help="step of vehicle time in s (default 0.2)")
    p.add_argument("--no-ai", action="store_true", help="fly D2OC without the MLPs (method d2oc)")
    p.add_argument("--kill-agent", action="append", default=[], metavar="K@T",
                   help="kill agent K at mission time T s (repeatable)")
    p.add_argument("--comm-loss", type=float, default=0.0, metavar="P",
                   help="packet loss probability on the agents' Zenoh gate")
    p.add_argument("--link-outage", action="append", default=[], metavar="I@T+D",
                   help="vehicle I loses both MAVLink links at mission time T for D s (repeatable)")
    p.add_argument("--port-offset", type=port_offset_arg, default=0, help="added to every MAVLink port (default 0)")
    p.add_argument("--zenoh-port", type=listen_port_arg, default=7447, help="zenoh seed TCP port (default 7447)")
    p.add_argument("--http-port", type=port_arg, default=8080, help="dashboard port (default 8080)")
    p.add_argument("--timeout-s", type=float, default=0.0, help="wall-time bound (default 3x nominal + 120 s)")
    p.add_argument("--no-report", action="store_true", help="skip the report")
    p.add_argument("--no-auto-resume", action="store_true",
                   help="do not RESUME agents paused by a failsafe (default: the launcher does, as an operator would)")
    p.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    p.add_argument("--secure", default=None, metavar="KEYS_DIR",
                   help="field mode: signed MAVLink + mTLS Zenoh for every process, keys from `python -m comms keys init`")
    return p


def _security_args(cfg: MissionConfig) -> tuple[list[str], list[str], dict]:
    """(zenoh field flags, signing flags, MonitorConfig security fields) for ``cfg.secure_dir``."""
    if cfg.secure_dir is None:
        return [], [], {}
    from comms.security import FieldSecurity, SecurityError, load_signing_key
    d = Path(cfg.secure_dir)
    agents = f"1-{cfg.n}"
    try:
        key = load_signing_key(d / "mavlink.key")
    except SecurityError as exc:
        raise LaunchError(f"--secure {d}: {exc}") from exc
    return (["--field", "--keys-dir", str(d), "--field-agents", agents],
            ["--signing-key", str(d / "mavlink.key")],
            {"signing_key": key, "zenoh_security": FieldSecurity.from_key_dir(d, "gcs", agents)})


def run_mission_cli(argv: list[str]) -> int:
    a = mission_parser().parse_args(argv)
    logging.basicConfig(level=getattr(logging, a.log_level),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    faults = tuple(parse_kill(k) for k in a.kill_agent) + tuple(parse_outage(o) for o in a.link_outage)
    cfg = MissionConfig(out_dir=Path(a.out), n=a.n, speedup=a.speedup, seed=a.seed, field_path=a.field,
                        prior_path=a.prior, steps=a.steps, dt_s=a.dt, ai=not a.no_ai,
                        comm_loss=a.comm_loss, faults=faults, port_offset=a.port_offset,
                        zenoh_port=a.zenoh_port, http_port=a.http_port, timeout_s=a.timeout_s,
                        report=not a.no_report, auto_resume=not a.no_auto_resume,
                        secure_dir=Path(a.secure) if a.secure else None)
    run_mission(cfg)
    return 0

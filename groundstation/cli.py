"""``python -m groundstation [monitor] | mission | report RUN_DIR | replay RUN_DIR``."""
from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from comms.argtypes import DEFAULT_ESTIMATOR, ESTIMATORS, pos_int
from comms.missionargs import GROUNDSTATION_MISSION as MISSION_KEYS, add_mission_arg, area_outside, parse_with_mission
from comms.netcheck import listen_port_arg, port_arg, port_offset_arg

from .errors import GroundStationError

if TYPE_CHECKING:
    from .launch import MissionConfig

__all__ = ["main", "mission_parser", "monitor_parser"]

log = logging.getLogger(__name__)
SUBCOMMANDS = ("monitor", "mission", "report", "replay")


def _port(s: str) -> int:
    v = int(s)
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"port {v} outside 0..65535")
    return v




def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--http-host", default="127.0.0.1", help="dashboard bind address (default 127.0.0.1)")
    p.add_argument("--http-port", type=_port, default=8080, help="dashboard port (default 8080; 0 = any)")
    p.add_argument("--stale-after-s", type=float, default=3.0,
                   help="flag a vehicle stale after this many wall seconds without HEARTBEAT (default 3)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def monitor_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m groundstation",
                                description="Live swarm monitor: MAVLink GCS link + Zenoh agents, "
                                            "browser dashboard, recorder. Subcommands: mission, "
                                            "report RUN_DIR, replay RUN_DIR (each has --help).")
    add_common(p)
    p.add_argument("--mavlink-port", type=_port, default=14550, help="GCS link UDP port (default 14550)")
    p.add_argument("--mavlink-host", default="127.0.0.1", help="GCS link bind address (default 127.0.0.1)")
    p.add_argument("--gcs-in-base", type=_port, default=18570,
                   help="vehicle i listens on this + i until heard (default 18570)")
    p.add_argument("--zenoh-connect", action="append", default=None,
                   help="zenoh endpoint to connect (repeatable; default tcp/127.0.0.1:7447)")
    p.add_argument("--zenoh-listen", default="tcp/127.0.0.1:0", help="zenoh listen endpoint")
    p.add_argument("--no-zenoh", action="store_true", help="MAVLink only")
    p.add_argument("--swarm", default="sim", help="swarm name (default sim)")
    p.add_argument("--field", default=None, help="ground-truth field .npz (simulation: GT layer + W2)")
    p.add_argument("--prior", default=None,
                   help="prior .npz the agents fly with (report; the prior of the fused kernel map of a kernel mission)")
    p.add_argument("--out", default="runs/groundstation", help="run folder for recordings and report")
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this many wall seconds (0 = Ctrl-C)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="32-byte MAVLink 2 signing key (mode 600): sign commands, drop unsigned vehicle frames")
    from comms.security.cli import add_field_args
    add_field_args(p, ("--field-profile",))  # --field is the ground-truth file here
    return p


def _security(a):
    """(signing key, FieldSecurity) from the monitor's flags; GroundStationError on bad key material."""
    from comms.security import FieldSecurity, SecurityError, load_signing_key
    try:
        key = load_signing_key(a.signing_key) if a.signing_key else None
        sec = None
        if a.field_profile:
            if not a.keys_dir:
                raise SecurityError("--field-profile needs --keys-dir DIR (from `python -m comms keys init`)")
            sec = FieldSecurity.from_key_dir(a.keys_dir, "gcs", a.field_agents)
    except (SecurityError, ValueError) as exc:
        raise GroundStationError(f"security: {exc}") from exc
    return key, sec


def _setup_logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("zenoh").setLevel(logging.WARNING)


def _stop_event(duration_s: float = 0.0) -> threading.Event:
    ev = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: ev.set())
    if duration_s > 0:
        t = threading.Timer(duration_s, ev.set)
        t.daemon = True             # an error before the end must not wait for it
        t.start()
    return ev


def run_monitor(argv: list[str]) -> int:
    from .gcs_link import GcsLinkConfig
    from .monitor import Monitor, MonitorConfig
    from .state import StateConfig
    from .web import WebConfig
    a = monitor_parser().parse_args(argv)
    _setup_logging(a.log_level)
    signing_key, zenoh_security = _security(a)
    cfg = MonitorConfig(out_dir=Path(a.out),
                        gcs=GcsLinkConfig(host=a.mavlink_host, port=a.mavlink_port, gcs_in_base=a.gcs_in_base),
                        web=WebConfig(host=a.http_host, port=a.http_port),
                        state=StateConfig(stale_after_s=a.stale_after_s),
                        zenoh_connect=tuple(a.zenoh_connect or ("tcp/127.0.0.1:7447",)),
                        zenoh_listen=(a.zenoh_listen,), swarm=a.swarm, field_path=a.field,
                        prior_path=a.prior, zenoh_enabled=not a.no_zenoh,
                        signing_key=signing_key, zenoh_security=zenoh_security)
    stop = _stop_event(a.duration_s)
    try:
        mon = Monitor(cfg).start()
    except OSError as exc:
        raise GroundStationError(f"cannot open the monitor's sockets: {exc}") from exc
    print(f"dashboard: {mon.url}  recording to {cfg.out_dir}", flush=True)
    stop.wait()
    d = mon.finish()
    print(f"run folder: {d}  report: {d / 'report.md'}", flush=True)
    return 0


def run_report(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m groundstation report",
                                description="Figures (PNG) and report.md for a run folder.")
    p.add_argument("run_dir")
    p.add_argument("--field", default=None, help="ground truth (default: the one named in summary.json)")
    p.add_argument("--prior", default=None, help="prior (default: the one named in summary.json)")
    a = p.parse_args(argv)
    from runfolder import read_summary, write_report
    summary = read_summary(a.run_dir)
    field = prior = None
    fp = a.field or summary.field
    pp = a.prior or summary.prior
    if fp:
        from sim_vehicle.world import load_field
        field = load_field(fp)
    if pp:
        from sim_vehicle.world import load_prior
        prior = load_prior(pp, field)
    rp = write_report(a.run_dir, field, prior)
    print(f"report: {rp}")
    return 0


def run_replay(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m groundstation replay",
                                description="Drive the dashboard from a recording (mavlink.tlog, zenoh.log).")
    p.add_argument("run_dir")
    add_common(p)
    p.add_argument("--speed", type=float, default=1.0, help="replay speed factor (default 1)")
    p.add_argument("--field", default=None, help="ground truth for the map layer and W2 (default: summary.json's)")
    p.add_argument("--prior", default=None,
                   help="the agents' prior, for a kernel mission's fused map (default: summary.json's)")
    p.add_argument("--swarm", default="sim")
    p.add_argument("--keys-dir", default=None, metavar="DIR",
                   help="a field mission's key directory: join kernel blocks only with their origin's valid "
                        "signature, as the live field-mode monitor did (default: every recorded block)")
    p.add_argument("--field-agents", default="1-5", metavar="RANGE",
                   help="with --keys-dir: the agents whose certificates verify the blocks (default 1-5)")
    p.add_argument("--exit-at-end", action="store_true", help="exit when the recording ends")
    a = p.parse_args(argv)
    _setup_logging(a.log_level)
    from runfolder import SUMMARY_NAME, RunFolderError, read_summary
    from .replay import ReplayConfig, Replayer
    from .scoring import Scorer
    from .state import StateConfig
    from .web import WebConfig, WebServer
    run_dir = Path(a.run_dir)
    fp, pp = a.field, a.prior
    if (fp is None or pp is None) and (run_dir / SUMMARY_NAME).is_file():
        try:
            s = read_summary(run_dir)
            fp, pp = fp or s.field, pp or s.prior
        except RunFolderError as exc:
            log.warning("replay without the ground truth or the prior: %s", exc)
    field = None
    if fp:
        from sim_vehicle.world import load_field
        field = load_field(fp)
    from .monitor import TLOG_NAME, ZLOG_NAME
    from .errors import RecordingError
    if not (run_dir / TLOG_NAME).is_file() and not (run_dir / ZLOG_NAME).is_file():
        raise RecordingError(f"{run_dir}: no {TLOG_NAME} or {ZLOG_NAME} to replay")
    rep = Replayer(ReplayConfig(run_dir, a.speed, a.swarm, prior_path=pp, keys_dir=a.keys_dir,
                                field_agents=a.field_agents), StateConfig(stale_after_s=a.stale_after_s))
    scorer = Scorer(rep.state, field).start() if field is not None else None
    web = WebServer(WebConfig(a.http_host, a.http_port), rep.state, field, commander=None,
                    clock=rep.clock.now, title=f"replay of {run_dir.name}").start()
    stop = _stop_event()
    rep.start()
    print(f"dashboard: {web.url}  replaying {run_dir} at {a.speed:g}x", flush=True)
    while not stop.wait(0.2):
        if a.exit_at_end and rep.done.is_set():
            break
    rep.close()
    if scorer is not None:
        scorer.close()
    web.close()
    print(f"replayed {rep.fed['mav']} MAVLink messages, {rep.fed['zenoh']} zenoh records")
    return 0


def mission_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m groundstation mission",
                                description="One-command simulated mission: zenoh seed + sim_vehicle + "
                                            "N onboard agents + the monitor; report at the end.")
    add_mission_arg(p, MISSION_KEYS)
    p.add_argument("--n", type=pos_int, default=5, help="vehicles / agents (default 5)")
    p.add_argument("--speedup", type=float, default=6.0,
                   help="real time: sim time / wall time, in (0, 1000] like sim_vehicle's (default 6: the highest "
                        "speedup that held for 5 agents on a 2-core machine); lockstep: ignored while agents are "
                        "attached (the clock runs as fast as they answer), the pace while none is")
    _add_clock_flags(p)
    p.add_argument("--out", default="runs/mission", help="team run folder (default runs/mission)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sim and the agents (default 0)")
    p.add_argument("--field", default=None, help="ground-truth .npz (default: the shipped landfill scenario)")
    p.add_argument("--prior", default=None, help="prior .npz (default: <field>_prior.npz)")
    p.add_argument("--steps", type=pos_int, default=3000, help="D2OC steps M (default 3000 = 600 s)")
    p.add_argument("--dt", type=float, default=0.2, help="step of vehicle time in s (default 0.2)")
    p.add_argument("--takeoff-alt", type=float, default=10.0, help="mission altitude above home in m (default 10)")
    p.add_argument("--no-ai", action="store_true", help="fly D2OC without the MLPs (method d2oc)")
    p.add_argument("--estimator", choices=ESTIMATORS, default=DEFAULT_ESTIMATOR,
                   help="the agents' map: kernel (default: method d2oc-ai-kernel; d2oc-kernel with --no-ai) "
                        "or samples (the paper's: d2oc-ai; d2oc with --no-ai)")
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
    p.add_argument("--battery-mah", type=float, default=None,
                   help="each simulated vehicle's battery in mAh (default: sim_vehicle's 8000, ~30 min of flight)")
    p.add_argument("--no-auto-resume", action="store_true",
                   help="do not RESUME agents paused by a failsafe (default: the launcher does, as an operator would)")
    p.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    p.add_argument("--secure", default=None, metavar="KEYS_DIR",
                   help="field mode: signed MAVLink + mTLS Zenoh for every process, keys from `python -m comms keys init`")
    return p


def _add_clock_flags(p: argparse.ArgumentParser) -> None:
    """``--lockstep`` (the default) / ``--realtime``, and the lockstep graces."""
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                       help="lockstep (default): the simulator advances one step of vehicle time once every "
                            "agent has answered, as fast as the CPU allows and deterministic")
    clock.add_argument("--realtime", "--no-lockstep", dest="lockstep", action="store_false",
                       help="real-time pacing: the simulator runs at wall time x --speedup whatever the agents do")
    p.add_argument("--lockstep-grace-s", type=float, default=2.0,
                   help="lockstep: wall seconds the simulator waits for an agent's answer before it detaches "
                        "its vehicle (whose failsafe then acts in sim time; default 2)")
    p.add_argument("--exchange-grace-s", type=float, default=1.0,
                   help="lockstep: wall seconds an agent waits for its peers' sample sets at an exchange step (default 1)")


def mission_config(argv: list[str]) -> tuple[MissionConfig, str]:
    """``python -m groundstation mission`` flags -> (validated ``MissionConfig``, log level); ConfigError on bad values."""
    # the launcher's parts pull in the world and pymavlink (~1.5 s): only for this subcommand
    from .launch import MissionConfig, parse_kill, parse_outage
    from .errors import ConfigError
    a = parse_with_mission(mission_parser(), argv, MISSION_KEYS)
    if a.mission is not None:
        from sim_vehicle.world import default_scenario_path, load_field
        outside = area_outside(a.mission, load_field(a.field or default_scenario_path()).extent,
                               f"--field {a.field or default_scenario_path()}")
        if outside:
            raise ConfigError(outside)
    faults = tuple(parse_kill(k) for k in a.kill_agent) + tuple(parse_outage(o) for o in a.link_outage)
    cfg = MissionConfig(out_dir=Path(a.out), n=a.n, speedup=a.speedup, lockstep=a.lockstep,
                        lockstep_grace_s=a.lockstep_grace_s, exchange_grace_s=a.exchange_grace_s,
                        seed=a.seed, field_path=a.field,
                        prior_path=a.prior, steps=a.steps, dt_s=a.dt, takeoff_alt_m=a.takeoff_alt, ai=not a.no_ai,
                        estimator=a.estimator,
                        comm_loss=a.comm_loss, faults=faults, port_offset=a.port_offset,
                        zenoh_port=a.zenoh_port, http_port=a.http_port, timeout_s=a.timeout_s,
                        report=not a.no_report, auto_resume=not a.no_auto_resume, battery_mah=a.battery_mah,
                        secure_dir=Path(a.secure) if a.secure else None,
                        mission_path=a.mission.path if a.mission is not None else None)
    return cfg, a.log_level


def run_launch(argv: list[str]) -> int:
    """``python -m groundstation mission``: flags -> one MissionConfig -> ``launch_mission``."""
    cfg, log_level = mission_config(argv)
    _setup_logging(log_level)
    from .mission import launch_mission   # the monitor's aiohttp, Zenoh and matplotlib (~2 s): after the flags are checked
    launch_mission(cfg)
    return 0

def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmd = argv[0] if argv and argv[0] in SUBCOMMANDS else "monitor"
    rest = argv[1:] if argv and argv[0] in SUBCOMMANDS else argv
    try:
        if cmd == "monitor":
            return run_monitor(rest)
        if cmd == "report":
            return run_report(rest)
        if cmd == "replay":
            return run_replay(rest)
        return run_launch(rest)
    except (GroundStationError, ValueError, OSError) as exc:
        print(f"groundstation {cmd}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130

"""``python -m groundstation [monitor] | mission | report RUN_DIR | replay RUN_DIR``."""
from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from pathlib import Path

from .errors import GroundStationError

__all__ = ["main", "monitor_parser"]

log = logging.getLogger(__name__)
SUBCOMMANDS = ("monitor", "mission", "report", "replay")


def _port(s: str) -> int:
    v = int(s)
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"port {v} outside 0..65535")
    return v


def pos_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {s!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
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
    p.add_argument("--prior", default=None, help="prior .npz (report)")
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
        threading.Timer(duration_s, ev.set).start()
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
    from comms.runfolder import read_run
    from .report import write_report
    run = read_run(a.run_dir)
    field = prior = None
    fp = a.field or run.summary.get("field")
    pp = a.prior or run.summary.get("prior")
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
    p.add_argument("--swarm", default="sim")
    p.add_argument("--exit-at-end", action="store_true", help="exit when the recording ends")
    a = p.parse_args(argv)
    _setup_logging(a.log_level)
    from .replay import ReplayConfig, Replayer
    from .scoring import Scorer
    from .state import StateConfig
    from .web import WebConfig, WebServer
    run_dir = Path(a.run_dir)
    fp = a.field
    if fp is None and (run_dir / "summary.json").is_file():
        import json
        try:
            fp = json.loads((run_dir / "summary.json").read_text()).get("field")
        except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
            log.warning("%s/summary.json unreadable: replay without the ground truth", run_dir)
    field = None
    if fp:
        from sim_vehicle.world import load_field
        field = load_field(fp)
    from .monitor import TLOG_NAME, ZLOG_NAME
    from .errors import RecordingError
    if not (run_dir / TLOG_NAME).is_file() and not (run_dir / ZLOG_NAME).is_file():
        raise RecordingError(f"{run_dir}: no {TLOG_NAME} or {ZLOG_NAME} to replay")
    rep = Replayer(ReplayConfig(run_dir, a.speed, a.swarm), StateConfig(stale_after_s=a.stale_after_s))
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
        from .mission import run_mission_cli
        return run_mission_cli(rest)
    except (GroundStationError, ValueError, OSError) as exc:
        print(f"groundstation {cmd}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130

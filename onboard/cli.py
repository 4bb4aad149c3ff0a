"""``python -m onboard``: flags -> one frozen AgentConfig -> the agent process."""
from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from pathlib import Path

from comms.argtypes import DEFAULT_ESTIMATOR, ESTIMATORS
from comms.missionargs import ONBOARD as MISSION_KEYS, add_mission_arg, parse_with_mission

from .config import AgentConfig, default_connect_url, default_prior_path
from .errors import AgentConfigError, LinkError, OnboardError
from .sensors.config import SensorConfig

__all__ = ["build_parser", "parse_args", "config_from_args", "main"]

log = logging.getLogger("onboard")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, no usage dump
        sys.stderr.write(f"onboard: error: {message} (see --help)\n")
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m onboard",
                description="The D2OC agent of one drone: flies its vehicle over MAVLink (PX4 OFFBOARD / "
                            "ArduPilot GUIDED) with velocity setpoints and swaps sample sets with peers over Zenoh.")
    a = p.add_argument
    a("--sysid", type=int, required=True, help="MAVLink system id of the vehicle (1..255); the agent is component 191")
    a("--connect", default=None, help="MAVLink URL: udpin://H:P (default udpin://127.0.0.1:14540+sysid-1), "
                                      "udpout://H:P, tcp://H:P, serial:///dev/ttyX:BAUD")
    a("--prior", type=Path, default=None, help="prior map .npz (points, weights); default: the shipped landfill prior")
    a("--scenario", type=Path, default=None, help="scenario .npz: use its <name>_prior.npz as the prior (the field itself is never read)")
    a("--domain", type=float, nargs=4, metavar=("X0", "X1", "Y0", "Y1"), default=(0.0, 200.0, 0.0, 200.0),
      help="mission area and geofence in metres (default 0 200 0 200)")
    a("--mission-origin", default=None, metavar="LAT,LON,ALT",
      help="origin of the mission frame (degrees, degrees, m AMSL): the agent asks its vehicle for "
           "GPS_GLOBAL_ORIGIN, maps its local frame into the mission frame and does not arm while that "
           "frame is missing or implausible (docs/ONBOARD.md \"Mission frame\"); default: the "
           "vehicle's local frame is the mission frame")
    add_mission_arg(p, MISSION_KEYS)
    a("--agents", type=int, default=5, help="team size N_a (default 5)")
    a("--n-samples", type=int, default=300, help="N_s: samples per agent map (default 300)")
    a("--fence-margin-m", type=float, default=5.0, help="setpoints keep the vehicle this far inside --domain in m (default 5)")
    a("--steps", type=int, default=3000, help="mission length M in steps (default 3000)")
    a("--dt", type=float, default=0.2, help="step of vehicle time in s (default 0.2)")
    a("--takeoff-alt", type=float, default=10.0, help="mission altitude above home in m (default 10)")
    a("--end-action", choices=("land", "hold", "rtl"), default="land", help="after the mission (default land)")
    a("--zenoh-connect", action="append", default=None, help="zenoh endpoint to connect to (repeatable; default tcp/127.0.0.1:7447)")
    a("--zenoh-listen", action="append", default=None, help="zenoh listen endpoint (repeatable; default tcp/127.0.0.1:0)")
    a("--swarm", default="sim", help="swarm name: zenoh keys d2oc/<swarm>/ (default sim)")
    a("--no-zenoh", action="store_true", help="fly alone without a zenoh session")
    a("--comm-loss", type=float, default=0.0, help="emulated loss probability on received peer sample sets (default 0)")
    a("--out", type=Path, default=None, help="run folder written on exit (summary.json, maps.npz, trajectories.npz)")
    a("--no-ai", action="store_true", help="fly D2OC without the MLPs")
    a("--estimator", choices=ESTIMATORS, default=DEFAULT_ESTIMATOR,
      help="the map D2OC drives on: kernel (the fused kernel map, default: method d2oc-ai-kernel, "
           "MLP-AdaptiveStd on its drive; d2oc-kernel with --no-ai) or samples (the paper's sample "
           "map: d2oc-ai; d2oc with --no-ai)")
    a("--mlp-weights", type=Path, default=None, help="MLP-MeanVar weights file (default: the shipped one)")
    a("--seed", type=int, default=0, help="seed of the agent's random streams (default 0)")
    a("--dry-run", action="store_true", help="compute and log setpoints without arming or sending them")
    a("--link-timeout-s", type=float, default=1.5, help="link watchdog in wall seconds (default 1.5)")
    a("--sensor", default="footprint", metavar="URL",
      help="gas readings from: footprint (the GAS_FOOTPRINT stream, default), udp://HOST:PORT (listen for a "
           "line-protocol sensor), serial:///dev/ttyX[:BAUD], replay:FILE.csv (docs/ONBOARD.md, Sensors)")
    a("--sensor-latency-s", type=float, default=0.0, help="sensor delay subtracted before placing a reading (default 0)")
    a("--sensor-time", choices=("vehicle", "sensor"), default="vehicle",
      help="reading stamps are vehicle time, or the sensor's own clock (aligned on arrival) (default vehicle)")
    a("--sensor-scale", type=float, default=1.0, help="line/replay sensors: value = scale * (reading - background) (default 1)")
    a("--sensor-background", type=float, default=0.0, help="line/replay sensors: ambient level subtracted (default 0)")
    a("--no-readings-warn-s", type=float, default=10.0, help="warn loudly after this long without readings (default 10)")
    a("--require-sensor", action="store_true",
      help="do not arm without gas readings; return home (RTL) when they stop in flight")
    a("--require-sensor-wait-s", type=float, default=30.0,
      help="with --require-sensor: wait this long (vehicle time) for the first readings before refusing to arm (default 30)")
    a("--pause-timeout-s", type=float, default=180.0,
      help="paused/held/link lost this long without an operator command: end the run, exit 3 (default 180)")
    a("--lockstep", action="store_true",
      help="lockstep with sim_vehicle --lockstep: tick at its end-of-period markers on vehicle time and answer "
           "each; exchange steps wait for the peers' sets (docs/ONBOARD.md, Lockstep)")
    a("--lockstep-period-s", type=float, default=None,
      help="with --lockstep: the simulator's lockstep period in s (default: --dt)")
    a("--exchange-grace-s", type=float, default=1.0,
      help="with --lockstep: wall seconds an exchange step waits for the live peers' sets (default 1.0)")
    a("--lockstep-watchdog-s", type=float, default=15.0,
      help="with --lockstep: no end-of-period marker for this many wall seconds ends the run, exit 3 (default 15)")
    a("--loop-rate-hz", type=float, default=50.0,
      help="real time: at most this many loop ticks per second of vehicle time; datagrams gather "
           "between ticks (default 50)")
    a("--no-fence", action="store_true",
      help="do not upload and enable the autopilot geofence before arming (benches only)")
    a("--autopilot-fence-margin-m", type=float, default=10.0,
      help="the autopilot geofence lies this far outside the survey area in m (default 10)")
    a("--fence-action", choices=("hold", "rtl", "land"), default="hold",
      help="what the autopilot does at its geofence (default hold)")
    a("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"), help="log level (default INFO)")
    a("--signing-key", type=Path, default=None, metavar="FILE",
      help="32-byte MAVLink 2 signing key (mode 600): sign every frame to the vehicle and accept only signed "
           "frames from it (an unsigned HEARTBEAT changes nothing; UDP links); docs/SECURITY.md")
    from comms.security.cli import add_field_args
    add_field_args(p)
    return p


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The flags, with ``--mission FILE``'s values where no flag was given (comms.missionargs)."""
    return parse_with_mission(build_parser(), argv, MISSION_KEYS)


def config_from_args(args: argparse.Namespace) -> AgentConfig:
    from .framing import frame_settings
    if args.prior is not None and args.scenario is not None:
        raise AgentConfigError("give --prior or --scenario, not both")
    if args.prior is not None:
        prior = args.prior
    elif args.scenario is not None:
        prior = args.scenario.with_name(args.scenario.stem + "_prior.npz")
    else:
        prior = default_prior_path()
    if not prior.is_file():
        raise AgentConfigError(f"prior {prior}: no such file")
    if not 1 <= args.sysid <= 255:
        raise AgentConfigError(f"--sysid must be in 1..255, got {args.sysid}")
    return AgentConfig(
        sysid=args.sysid, connect_url=args.connect or default_connect_url(args.sysid), prior_path=prior,
        out_dir=args.out, domain_m=tuple(args.domain), n_agents=args.agents, steps=args.steps,
        n_samples=args.n_samples, geofence_margin_m=args.fence_margin_m,
        dt_s=args.dt, takeoff_alt_m=args.takeoff_alt, end_action=args.end_action,
        zenoh_connect=tuple(args.zenoh_connect or ("tcp/127.0.0.1:7447",)),
        zenoh_listen=tuple(args.zenoh_listen or ("tcp/127.0.0.1:0",)), swarm=args.swarm,
        no_ai=args.no_ai, estimator=args.estimator, mlp_weights=args.mlp_weights, seed=args.seed, dry_run=args.dry_run,
        link_timeout_s=args.link_timeout_s, no_zenoh=args.no_zenoh, comm_loss=args.comm_loss,
        sensor=SensorConfig(url=args.sensor, latency_s=args.sensor_latency_s, time_base=args.sensor_time,
                            value_scale=args.sensor_scale, background=args.sensor_background,
                            no_readings_warn_s=args.no_readings_warn_s, require=args.require_sensor,
                            require_wait_s=args.require_sensor_wait_s),
        pause_timeout_s=args.pause_timeout_s, lockstep=args.lockstep,
        lockstep_period_s=args.lockstep_period_s, exchange_grace_s=args.exchange_grace_s,
        lockstep_watchdog_s=args.lockstep_watchdog_s, loop_rate_hz=args.loop_rate_hz,
        mission_frame=frame_settings(args.mission, args.mission_origin), fence=not args.no_fence,
        autopilot_fence_margin_m=args.autopilot_fence_margin_m, fence_action=args.fence_action)


def _sign_link(conn, key_path: Path, cfg: AgentConfig) -> bool:
    """Sign what the agent sends; on UDP links also gate what it receives through our verifier
    (True: then the vehicle's state may come from signed messages only)."""
    from comms.security import KeyMaterialError, LinkSigning, gate_mavutil, load_signing_key
    try:
        key = load_signing_key(key_path)
    except KeyMaterialError as exc:
        raise AgentConfigError(f"--signing-key: {exc}") from exc
    signing = LinkSigning(key, f"agent{cfg.sysid}")
    if cfg.connect_url.startswith("udp"):
        gate_mavutil(conn.conn, signing)
        return True
    signing.attach(conn.conn.mav)
    log.warning("agent %d: %s is not UDP: frames are signed but received frames are not verified",
                cfg.sysid, cfg.connect_url)
    return False


class _Stop(threading.Event):
    signum = 0
    reason = ""


def _block_signing(args, cfg):
    """Field mode with the kernel map: this agent's signer and the roster's verifier of kernel
    blocks (``comms.security.blocksign``); None otherwise. SecurityError on bad key material."""
    if not getattr(args, "field_profile", False) or cfg.estimator != "kernel":
        return None
    from comms.security.blocksign import BlockSigning
    return BlockSigning.from_key_dir(args.keys_dir, cfg.swarm, f"agent{cfg.sysid}", args.field_agents)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format=f"%(asctime)s agent{args.sysid} %(levelname)s %(name)s: %(message)s")
    stop = _Stop()

    def on_signal(signum, _frame):
        stop.signum, stop.reason = signum, signal.Signals(signum).name
        stop.set()
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    transport = conn = agent = signing = None
    try:
        cfg = config_from_args(args)
        from comms import ConfigError as CommsConfigError
        from .agent import Agent
        from .mavconn import MavConnection
        from .estimators import make_estimator
        estimator, method = make_estimator(cfg.no_ai, cfg.mlp_weights, cfg.seed, cfg.sysid, cfg.estimator)
        if not cfg.no_zenoh:
            from comms import ZenohConfig, ZenohTransport
            try:
                zc = ZenohConfig(listen_endpoints=cfg.zenoh_listen, connect_endpoints=cfg.zenoh_connect,
                                 swarm=cfg.swarm)
            except CommsConfigError as exc:
                raise AgentConfigError(f"zenoh: {exc}") from exc
            from comms.security import SecurityError, field_zenoh_config
            try:
                zc = field_zenoh_config(args, zc, f"agent{cfg.sysid}")
                signing = _block_signing(args, cfg)
            except SecurityError as exc:
                raise AgentConfigError(f"field profile: {exc}") from exc
            transport = ZenohTransport(zc, name=f"agent{cfg.sysid}")
        agent = Agent(cfg, estimator, method, transport, signing)
        try:
            conn = MavConnection(cfg.connect_url, cfg.sysid)
            if args.signing_key is not None and _sign_link(conn, args.signing_key, cfg):
                agent.link.require_signed_state()
        except LinkError as exc:
            agent.exit_reason = f"error: {exc}"
            agent.save(2)
            raise
        log.info("agent %d: %s, %d steps of %.2f s, link %s, zenoh %s%s", cfg.sysid, method, cfg.steps,
                 cfg.dt_s, cfg.connect_url, "off" if transport is None else ",".join(cfg.zenoh_connect),
                 ", lockstep" if cfg.lockstep else "")
        return agent.run(conn, stop)
    except (AgentConfigError, LinkError) as exc:
        sys.stderr.write(f"onboard: error: {exc}\n")
        return 2
    except OnboardError as exc:
        sys.stderr.write(f"onboard: error: {exc}\n")
        return 1
    finally:
        if agent is not None:
            agent.close()
        if conn is not None:
            conn.close()
        if transport is not None:
            transport.close()

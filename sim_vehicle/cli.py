"""Command line of ``python -m sim_vehicle``: flags -> one frozen ServerConfig."""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

import numpy as np

from comms.security import KeyMaterialError, load_signing_key
from sim_vehicle.world import QuadParams, SensorConfig, default_scenario_path, default_start_positions, load_field
from sim_vehicle.world.errors import WorldError

from .config import PortConfig, VehicleConfig, check_speedup
from .errors import ConfigError
from .geo import GeoOrigin
from .lockstep import LockstepConfig
from .simcore import SimConfig
from .server import ServerConfig


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, non-zero exit, no usage dump
        sys.stderr.write(f"sim_vehicle: error: {message} (see --help)\n")
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m sim_vehicle",
                description="SITL-style multi-vehicle simulator: N quadrotors speaking MAVLink 2 over UDP "
                            "like PX4 SITL, with a footprint gas sensor (GAS_FOOTPRINT messages).")
    a = p.add_argument
    a("--n", type=int, default=1, help="number of vehicles; vehicle i has sysid i+1 (default 1)")
    a("--field", type=Path, default=None, help="ground-truth field .npz (default: the shipped landfill scenario)")
    a("--speedup", type=float, default=1.0, help="sim time runs K times faster than wall time (default 1.0)")
    a("--duration-s", type=float, default=0.0, help="stop after this many seconds of sim time (default 0 = run until Ctrl-C)")
    a("--autopilot", choices=("px4", "ardupilot"), default="px4", help="flight-stack personality (default px4)")
    a("--seed", type=int, default=0, help="seed of the sensor and GPS noise streams (default 0)")
    g = p.add_argument_group("ports (vehicle i uses base + i; PX4 SITL defaults)")
    g.add_argument("--host", default="127.0.0.1", help="host to bind and send to (default 127.0.0.1)")
    g.add_argument("--api-out-base", type=int, default=14540, help="API link: vehicle i sends to this + i (default 14540)")
    g.add_argument("--api-in-base", type=int, default=14580, help="API link: vehicle i listens on this + i (default 14580)")
    g.add_argument("--gcs-out", type=int, default=14550, help="GCS link: every vehicle sends to this port (default 14550)")
    g.add_argument("--gcs-in-base", type=int, default=18570, help="GCS link: vehicle i listens on this + i (default 18570)")
    g.add_argument("--tcp-base", type=int, default=5760, help="ArduPilot only: vehicle i also serves MAVLink on TCP this + 10 i, one client (default 5760 like SITL; 0 = off)")
    g.add_argument("--port-offset", type=int, default=0, help="added to every port above (default 0)")
    g.add_argument("--control-port", type=int, default=0, help="UDP port of the JSON test-hook channel on --host (default 0 = off)")
    w = p.add_argument_group("world")
    w.add_argument("--start", choices=("scenario", "line", "grid"), default="scenario",
                   help="start positions: the scenario's list (falls back to line), a line along the south edge, or a grid (default scenario)")
    w.add_argument("--spacing-m", type=float, default=12.0, help="spacing of line/grid start positions in metres (default 12)")
    w.add_argument("--wind-speed-m-s", type=float, default=0.0, help="steady wind speed in m/s (default 0)")
    w.add_argument("--wind-from-deg", type=float, default=235.0, help="direction the wind blows from, degrees clockwise from north (default 235)")
    w.add_argument("--fence-margin-m", type=float, default=10.0, help="geofence = the field extent grown by this margin in metres (default 10; the survey area sits inside the fence as in a field setup)")
    w.add_argument("--physics-rate-hz", type=float, default=50.0, help="fixed physics rate in Hz of sim time (default 50)")
    w.add_argument("--max-speed-m-s", type=float, default=5.0, help="horizontal speed limit in m/s (default 5)")
    w.add_argument("--home-lat-deg", type=float, default=47.397742, help="latitude of the field origin (x=0, y=0) in degrees (default 47.397742)")
    w.add_argument("--home-lon-deg", type=float, default=8.545594, help="longitude of the field origin in degrees (default 8.545594)")
    w.add_argument("--home-alt-m", type=float, default=488.0, help="ground altitude of the field in metres AMSL (default 488)")
    s = p.add_argument_group("sensors and battery")
    s.add_argument("--sense-dt-s", type=float, default=0.2, help="gas-sensor frame period in seconds of sim time (default 0.2)")
    s.add_argument("--sensor-radius-m", type=float, default=10.0, help="footprint radius r_s in metres (default 10)")
    s.add_argument("--sensor-points", type=int, default=16, help="readings per footprint frame (default 16)")
    s.add_argument("--sensor-noise-rel", type=float, default=SensorConfig().noise_rel, help=f"additive sensor noise std in multiples of the uniform density (default {SensorConfig().noise_rel}, the world's sensor model)")
    s.add_argument("--sensor-noise-mult", type=float, default=SensorConfig().noise_mult, help=f"multiplicative sensor noise std, fraction of the value (default {SensorConfig().noise_mult})")
    s.add_argument("--sensor-on-gcs", action="store_true", help="also stream GAS_FOOTPRINT on the GCS link")
    s.add_argument("--gps-noise-m", type=float, default=0.0, help="std of the slowly varying position-estimate error in metres (default 0)")
    s.add_argument("--battery-mah", type=float, default=8000.0, help="battery capacity in mAh (default 8000: ~30 min of flight at 16 A)")
    s.add_argument("--ekf-wait-s", type=float, default=2.0, help="ArduPilot only: sim seconds until arming is allowed (default 2)")
    ls = p.add_argument_group("lockstep (docs/SIM_VEHICLE.md, 'Lockstep'; off = real-time pacing)")
    ls.add_argument("--lockstep", action="store_true",
                    help="advance sim time one period at a time, each once every attached agent answered the "
                         "period's end-of-period SYSTEM_TIME marker (vehicles without an agent never block)")
    ls.add_argument("--lockstep-period-s", type=float, default=None, metavar="S",
                    help=f"sim seconds per period, a whole number of physics ticks (default {LockstepConfig().period_s:g}, the agents' dt)")
    ls.add_argument("--lockstep-grace-s", type=float, default=None, metavar="S",
                    help=f"wall seconds an attached vehicle may take to answer before it is detached and its "
                         f"failsafes act in sim time (default {LockstepConfig().grace_s:g})")
    ls.add_argument("--lockstep-expect", type=int, default=None, metavar="N",
                    help="hold at T=0 until N vehicles are attached (default: all vehicles)")
    ls.add_argument("--lockstep-start-timeout-s", type=float, default=None, metavar="S",
                    help=f"wall seconds to hold at T=0 for --lockstep-expect, then start with whoever is attached "
                         f"(default {LockstepConfig().start_timeout_s:g})")
    k = p.add_argument_group("security (docs/SECURITY.md)")
    k.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                   help="32-byte MAVLink 2 signing key (mode 600, from `python -m comms keys init`): vehicles sign "
                        "what they send and drop unsigned commands and setpoints (HEARTBEAT, RADIO_STATUS allowed)")
    o = p.add_argument_group("logging")
    o.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"), help="log level (default INFO)")
    o.add_argument("--stats-period-s", type=float, default=10.0, help="wall seconds between sim/wall ratio log lines (default 10)")
    return p


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def start_positions(field, n: int, rule: str, spacing_m: float, scenario_starts: np.ndarray | None) -> np.ndarray:
    """(n, 2) start positions inside the field."""
    x0, x1, y0, y1 = field.extent
    k = np.arange(n)
    if rule == "scenario":
        if scenario_starts is not None and len(scenario_starts) >= n:
            pts = np.asarray(scenario_starts[:n], dtype=float)
        else:
            pts = default_start_positions(field, n)
    else:
        if rule == "grid":
            cols = max(1, math.ceil(math.sqrt(n)))
        else:  # line along the south edge, 15 m inside, wrapping to a new row when full
            cols = max(1, int((x1 - x0 - 30.0) // spacing_m) + 1)
        pts = np.column_stack([x0 + 15.0 + spacing_m * (k % cols), y0 + 15.0 + spacing_m * (k // cols)])
    if not field.contains(pts).all():
        raise ConfigError(f"--n {n} with --start {rule} --spacing-m {spacing_m:g}: start positions fall outside the field {list(field.extent)}")
    if n > 1:
        d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1) + np.eye(n) * 1e9
        if d.min() < 1.0:
            raise ConfigError(f"start positions closer than 1 m (--spacing-m {spacing_m:g} with --n {n})")
    return pts


def config_from_args(args: argparse.Namespace):
    """Validate parsed flags; return (ServerConfig, Field). Raises ConfigError naming the flag."""
    _check(1 <= args.n <= 250, f"--n must be in 1..250, got {args.n}")
    check_speedup(args.speedup)
    for flag, value in (("--physics-rate-hz", args.physics_rate_hz),
                        ("--sense-dt-s", args.sense_dt_s), ("--sensor-radius-m", args.sensor_radius_m),
                        ("--battery-mah", args.battery_mah), ("--spacing-m", args.spacing_m),
                        ("--max-speed-m-s", args.max_speed_m_s), ("--stats-period-s", args.stats_period_s)):
        _check(math.isfinite(value) and value > 0, f"{flag} must be a positive number, got {value}")
    for flag, value in (("--wind-speed-m-s", args.wind_speed_m_s), ("--sensor-noise-rel", args.sensor_noise_rel),
                        ("--sensor-noise-mult", args.sensor_noise_mult), ("--gps-noise-m", args.gps_noise_m),
                        ("--duration-s", args.duration_s), ("--ekf-wait-s", args.ekf_wait_s)):
        _check(math.isfinite(value) and value >= 0, f"{flag} must be a number >= 0, got {value}")
    _check(10 <= args.physics_rate_hz <= 1000, f"--physics-rate-hz must be in 10..1000, got {args.physics_rate_hz}")
    _check(args.sensor_points >= 1, f"--sensor-points must be >= 1, got {args.sensor_points}")
    _check(-90 <= args.home_lat_deg <= 90 and -180 <= args.home_lon_deg <= 180,
           f"--home-lat-deg/--home-lon-deg out of range: {args.home_lat_deg}, {args.home_lon_deg}")
    _check(math.isfinite(args.home_alt_m), "--home-alt-m must be finite")
    off = args.port_offset
    ports = PortConfig(host=args.host, api_out_base=args.api_out_base + off, api_in_base=args.api_in_base + off,
                       gcs_out=args.gcs_out + off, gcs_in_base=args.gcs_in_base + off,
                       tcp_base=(args.tcp_base + off) if (args.tcp_base and args.autopilot == "ardupilot") else 0)
    for flag, base in (("--api-out-base", ports.api_out_base), ("--api-in-base", ports.api_in_base),
                       ("--gcs-in-base", ports.gcs_in_base)):
        _check(1024 <= base and base + args.n - 1 <= 65535, f"{flag} (+offset) gives ports {base}..{base + args.n - 1}, outside 1024..65535")
    _check(ports.tcp_base == 0 or 1024 <= ports.tcp_base and ports.tcp(args.n - 1) <= 65535,
           f"--tcp-base (+offset) {ports.tcp_base} gives ports outside 1024..65535")
    _check(1024 <= ports.gcs_out <= 65535, f"--gcs-out (+offset) {ports.gcs_out} outside 1024..65535")
    listen = [ports.api_in(i) for i in range(args.n)] + [ports.gcs_in(i) for i in range(args.n)]
    _check(len(set(listen)) == len(listen), "API-in and GCS-in port ranges overlap")
    sends = {ports.api_out(i) for i in range(args.n)} | {ports.gcs_out}
    if sends & set(listen):
        logging.getLogger(__name__).warning(
            "some vehicles send to ports other vehicles listen on (%d overlaps; as with PX4 SITL beyond 40 "
            "vehicles): set --api-out-base/--api-in-base further apart", len(sends & set(listen)))
    _check(args.control_port == 0 or 1024 <= args.control_port <= 65535, f"--control-port {args.control_port} outside 1024..65535")
    path = args.field if args.field is not None else default_scenario_path()
    try:
        field = load_field(path)
        with np.load(path, allow_pickle=False) as z:
            starts = np.array(z["start_positions_m"]) if "start_positions_m" in z.files else None
    except WorldError as exc:
        raise ConfigError(f"--field {path}: {exc}") from exc
    except (OSError, ValueError) as exc:
        raise ConfigError(f"--field {path}: cannot read ({exc})") from exc
    pts = start_positions(field, args.n, args.start, args.spacing_m, starts)
    wind_dir = math.radians(args.wind_from_deg)
    wind = (-args.wind_speed_m_s * math.sin(wind_dir), -args.wind_speed_m_s * math.cos(wind_dir))
    sensor = SensorConfig(radius_m=args.sensor_radius_m, points_per_frame=args.sensor_points,
                          noise_rel=args.sensor_noise_rel, noise_mult=args.sensor_noise_mult)
    sim = SimConfig(physics_rate_hz=args.physics_rate_hz, wind_m_s=wind,
                    quad=QuadParams(max_speed_m_s=args.max_speed_m_s), sensor=sensor, seed=args.seed,
                    autopilot=args.autopilot)
    origin = GeoOrigin(args.home_lat_deg, args.home_lon_deg, args.home_alt_m)
    _check(math.isfinite(args.fence_margin_m) and args.fence_margin_m >= 0, f"--fence-margin-m must be >= 0, got {args.fence_margin_m}")
    gm = float(args.fence_margin_m)
    x0, x1, y0, y1 = (float(e) for e in field.extent)
    fence = (x0 - gm, x1 + gm, y0 - gm, y1 + gm)
    vehicles = tuple(
        VehicleConfig(sysid=i + 1, start_pos_m=(float(pts[i, 0]), float(pts[i, 1])),
                      fence_extent_m=fence, origin=origin,
                      uid=vehicle_uid(args.seed, i + 1), battery_capacity_mah=args.battery_mah,
                      sense_dt_s=args.sense_dt_s, sensor_radius_m=args.sensor_radius_m,
                      gps_noise_m=args.gps_noise_m, max_speed_m_s=args.max_speed_m_s,
                      sensor_on_gcs=args.sensor_on_gcs, ekf_wait_s=args.ekf_wait_s,
                      tcp_link=ports.tcp_base > 0)
        for i in range(args.n))
    signing_key = None
    if getattr(args, "signing_key", None) is not None:
        try:
            signing_key = load_signing_key(args.signing_key)
        except KeyMaterialError as exc:
            raise ConfigError(f"--signing-key: {exc}") from exc
        _check(ports.tcp_base == 0, "--signing-key: signing is not supported on the ArduPilot TCP link; add --tcp-base 0")
    cfg = ServerConfig(sim=sim, vehicles=vehicles, ports=ports, speedup=args.speedup,
                       duration_s=args.duration_s, stats_period_s=args.stats_period_s,
                       control_port=args.control_port, signing_key=signing_key,
                       lockstep=lockstep_from_args(args))
    return cfg, field


LOCKSTEP_FLAGS = (("--lockstep-period-s", "lockstep_period_s", "period_s"),
                  ("--lockstep-grace-s", "lockstep_grace_s", "grace_s"),
                  ("--lockstep-expect", "lockstep_expect", "expect"),
                  ("--lockstep-start-timeout-s", "lockstep_start_timeout_s", "start_timeout_s"))


def lockstep_from_args(args: argparse.Namespace) -> LockstepConfig | None:
    """The LockstepConfig of ``--lockstep`` and its flags (None without ``--lockstep``; a lockstep
    flag without it is an error). Raises ConfigError naming the flag."""
    given = {field: getattr(args, attr) for flag, attr, field in LOCKSTEP_FLAGS
             if getattr(args, attr, None) is not None}
    if not getattr(args, "lockstep", False):
        if given:
            flag = next(f for f, a, fld in LOCKSTEP_FLAGS if fld in given)
            raise ConfigError(f"{flag} needs --lockstep")
        return None
    cfg = LockstepConfig(**given)
    cfg.period_ticks(1.0 / args.physics_rate_hz)
    if cfg.expect is not None:
        _check(cfg.expect <= args.n, f"--lockstep-expect must be in 0..--n ({args.n}), got {cfg.expect}")
    return cfg


def vehicle_uid(seed: int, sysid: int) -> int:
    """A 64-bit UID unique per vehicle (and per seed): 'D2' + seed + sysid."""
    return (0x4432 << 48) | ((seed & 0xFFFFFFFF) << 16) | (sysid & 0xFFFF)

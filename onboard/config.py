"""The root configuration of one agent process (built from the CLI in ``onboard.cli`` only)."""
from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass
from pathlib import Path

from comms.argtypes import DEFAULT_ESTIMATOR, ESTIMATORS

from .errors import AgentConfigError
from .framing import FrameSettings
from .sensors.config import SensorConfig

__all__ = ["AgentConfig", "default_prior_path", "default_connect_url"]


def default_connect_url(sysid: int) -> str:
    """PX4 SITL API link of vehicle ``sysid``: the agent listens on 14540 + sysid − 1."""
    return f"udpin://127.0.0.1:{14540 + sysid - 1}"


def default_prior_path() -> Path:
    """The shipped landfill prior, found by its package-data location without importing the
    simulator package (onboard never imports sim_vehicle)."""
    spec = importlib.util.find_spec("sim_vehicle")
    if spec is None or not spec.submodule_search_locations:
        raise AgentConfigError("no --prior given and the shipped prior (package sim_vehicle) is not installed")
    path = Path(list(spec.submodule_search_locations)[0]) / "world" / "data" / "landfill_prior.npz"
    if not path.is_file():
        raise AgentConfigError(f"no --prior given and the shipped prior {path} is missing")
    return path


@dataclass(frozen=True)
class AgentConfig:
    """Everything one ``python -m onboard`` process runs with."""

    sysid: int
    """MAVLink system id of the vehicle (the agent is component 191 of it), 1..n_agents."""
    connect_url: str
    """MAVLink link: udpin://H:P, udpout://H:P, tcp://H:P or serial:///dev/ttyX:BAUD."""
    prior_path: Path
    """Prior map .npz (points (N, 2), weights (N,))."""
    out_dir: Path | None = None
    """Run folder written on every exit (None: none)."""
    domain_m: tuple[float, float, float, float] = (0.0, 200.0, 0.0, 200.0)
    """Mission area and geofence (xmin, xmax, ymin, ymax) in metres."""
    n_agents: int = 5
    """Team size N_a."""
    n_samples: int = 300
    """N_s: samples per agent map (D2ocConfig.n_samples)."""
    steps: int = 3000
    """Mission length M in D²OC steps."""
    dt_s: float = 0.2
    """Δt of vehicle time per step (s)."""
    takeoff_alt_m: float = 10.0
    """Mission altitude above home (m)."""
    end_action: str = "land"
    """After the last step: land, rtl or hold."""
    zenoh_connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    """Zenoh endpoints to connect to (seeds / routers), retried in the background."""
    zenoh_listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    """Zenoh listen endpoints (port 0: any free port)."""
    swarm: str = "sim"
    """Zenoh key namespace d2oc/<swarm>/."""
    no_ai: bool = False
    """Fly D²OC without the MLPs (empirical statistics)."""
    estimator: str = DEFAULT_ESTIMATOR
    """The map D²OC drives on: "kernel" (the default: the fused kernel map,
    ``onboard.kernel_policy``: method d2oc-ai-kernel with MLP-AdaptiveStd on its drive, d2oc-kernel
    with ``no_ai``) or "samples" (the paper's sample map; with the MLPs unless ``no_ai``)."""
    mlp_weights: Path | None = None
    """MLP-MeanVar weights file (default: the shipped one)."""
    seed: int = 0
    """Seed of the agent's random streams (MLP initialisation)."""
    dry_run: bool = False
    """Compute and log setpoints without arming or sending them."""
    link_timeout_s: float = 1.5
    """The agent's link watchdog: no heartbeat/position for this long (wall time) = link lost."""
    setpoint_rate_hz: float = 10.0
    """Setpoint stream rate in Hz of vehicle time (>= 5)."""
    status_rate_hz: float = 2.0
    """AgentStatusMsg rate in Hz of vehicle time."""
    geofence_margin_m: float = 5.0
    """Setpoints keep the vehicle this far inside the domain."""
    max_speed_m_s: float = 5.0
    """Horizontal setpoint limit (m/s): the paper's v_max."""
    no_zenoh: bool = False
    """Fly alone without any Zenoh session (tests, bench)."""
    comm_loss: float = 0.0
    """Emulated loss probability on received peer sample sets (comms.LossyTransport), 0 = none."""
    sensor: SensorConfig = SensorConfig()
    """Where the gas readings come from, their latency and the no-readings watchdog (onboard.sensors)."""
    pause_timeout_s: float = 180.0
    """Paused, held or link lost this long (wall s) without an operator command: end the run (exit 3)."""
    loop_rate_hz: float = 50.0
    """Real time: the most ticks per second of *vehicle* time-rate-scaled wall time: the loop lets
    datagrams gather for 1 / (rate x the vehicle clock's speed over wall time) between ticks (20 ms
    at 1x, 3.3 ms at 6x), so one tick takes a burst instead of one per datagram. Control is paced on
    vehicle time (5 Hz steps, 10 Hz setpoints), so 50 ticks per vehicle second loses nothing; a
    tick per datagram cost a 10-agent real-time swarm most of its CPU (docs/ONBOARD.md, "Loop")."""
    lockstep: bool = False
    """Lockstep with ``sim_vehicle --lockstep`` (docs/ONBOARD.md, "Lockstep"): tick only at the
    simulator's end-of-period markers, on vehicle time (link and sequence timers too, so the pause
    and link timeouts count vehicle seconds), answer each, wait for the peers' sets at exchanges."""
    lockstep_period_s: float | None = None
    """The simulator's lockstep period (s; None = ``dt_s``); ``dt_s`` must be a whole number of it."""
    exchange_grace_s: float = 1.0
    """Lockstep: wall seconds an exchange step waits for the live peers' sets of that step."""
    lockstep_watchdog_s: float = 15.0
    """Lockstep: no end-of-period marker for this long (wall s) = the simulator is gone: log and
    end the run (exit 3). The simulator re-sends an unanswered marker every 0.25 s."""
    mission_frame: FrameSettings | None = None
    """The mission frame (origin, area, checks; onboard.framing). None: the vehicle's local frame
    is the mission frame (a WARNING says the maps need one EKF origin for all vehicles)."""
    fence: bool = True
    """Upload the survey area plus ``autopilot_fence_margin_m`` as the autopilot's geofence before
    arming, read it back and enable it (``--no-fence``: benches only)."""
    autopilot_fence_margin_m: float = 10.0
    """The autopilot's fence lies this far outside the survey area (m). Setpoints already keep
    the vehicle ``geofence_margin_m`` (5 m) inside; 10 m more covers the braking distance from
    5 m/s (~8 m at the 10-degree tilt limit) and GPS error, so the fence never cuts into a normal
    mission and still stops a runaway within 10 m of the area."""
    fence_action: str = "hold"
    """What the autopilot does at its fence: hold (PX4 Hold, ArduPilot Brake), rtl or land."""
    fence_polygon_deg: tuple[tuple[float, float], ...] = ()
    """The survey polygon as (lat, lon) WGS84 degrees (the mission file's [area]); empty: the
    rectangle ``domain_m`` in the vehicle's local frame, placed through its HOME_POSITION."""

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise AgentConfigError(f"--sysid must be in 1..255, got {self.sysid}")
        if not 1 <= self.n_agents <= 255:
            raise AgentConfigError(f"--agents must be in 1..255, got {self.n_agents}")
        if self.sysid > self.n_agents:
            raise AgentConfigError(f"--sysid {self.sysid} exceeds --agents {self.n_agents} (one ledger slot per agent)")
        if self.steps < 1:
            raise AgentConfigError(f"--steps must be >= 1, got {self.steps}")
        if not 1 <= self.n_samples <= 100_000:
            raise AgentConfigError(f"--n-samples must be in 1..100000, got {self.n_samples}")
        if not 0.01 <= self.dt_s <= 10.0:
            raise AgentConfigError(f"--dt must be in 0.01..10 s, got {self.dt_s}")
        if not 0.5 <= self.takeoff_alt_m <= 120.0:
            raise AgentConfigError(f"--takeoff-alt must be in 0.5..120 m, got {self.takeoff_alt_m}")
        if self.estimator not in ESTIMATORS:
            raise AgentConfigError(f"--estimator must be one of {', '.join(ESTIMATORS)}, got {self.estimator!r}")
        if self.end_action not in ("land", "hold", "rtl"):
            raise AgentConfigError(f"--end-action must be land, hold or rtl, got {self.end_action!r}")
        x0, x1, y0, y1 = self.domain_m
        if not (x1 > x0 and y1 > y0):
            raise AgentConfigError(f"--domain needs X1 > X0 and Y1 > Y0, got {self.domain_m}")
        if not (math.isfinite(self.geofence_margin_m) and 0.0 <= self.geofence_margin_m < 0.5 * min(x1 - x0, y1 - y0)):
            raise AgentConfigError(f"--fence-margin-m must be in [0, half the domain's width), got {self.geofence_margin_m}")
        if self.setpoint_rate_hz < 5.0:
            raise AgentConfigError(f"setpoint rate must be >= 5 Hz, got {self.setpoint_rate_hz}")
        if not 0.0 <= self.comm_loss < 1.0:
            raise AgentConfigError(f"--comm-loss must be in [0, 1), got {self.comm_loss}")
        from .mavconn import parse_url
        parse_url(self.connect_url)  # AgentConfigError naming --connect when malformed
        if not self.link_timeout_s > 0:
            raise AgentConfigError(f"--link-timeout-s must be > 0, got {self.link_timeout_s}")
        if not 0.0 <= self.autopilot_fence_margin_m <= 1000.0:
            raise AgentConfigError(f"--fence-margin-m must be in 0..1000 m, got {self.autopilot_fence_margin_m}")
        if self.fence_action not in ("hold", "rtl", "land"):
            raise AgentConfigError(f"--fence-action must be hold, rtl or land, got {self.fence_action!r}")
        if self.fence_polygon_deg and len(self.fence_polygon_deg) < 3:
            raise AgentConfigError(f"fence polygon needs >= 3 vertices, got {len(self.fence_polygon_deg)}")
        if not 1.0 <= self.pause_timeout_s <= 86400.0:
            raise AgentConfigError(f"--pause-timeout-s must be in 1..86400 s, got {self.pause_timeout_s}")
        if not (math.isfinite(self.exchange_grace_s) and 0.0 <= self.exchange_grace_s <= 60.0):
            raise AgentConfigError(f"--exchange-grace-s must be in 0..60 s, got {self.exchange_grace_s}")
        if not (isinstance(self.loop_rate_hz, (int, float)) and math.isfinite(self.loop_rate_hz)
                and 10.0 <= self.loop_rate_hz <= 1000.0):
            raise AgentConfigError(f"--loop-rate-hz must be in 10..1000, got {self.loop_rate_hz}")
        if not (math.isfinite(self.lockstep_watchdog_s) and 1.0 <= self.lockstep_watchdog_s <= 3600.0):
            raise AgentConfigError(f"--lockstep-watchdog-s must be in 1..3600 s, got {self.lockstep_watchdog_s}")
        if self.lockstep_period_s is not None:
            ps = self.lockstep_period_s
            if not (math.isfinite(ps) and 0.001 <= ps <= self.dt_s + 1e-9):
                raise AgentConfigError(f"--lockstep-period-s must be in 0.001..--dt ({self.dt_s:g}) s, got {ps}")
        per_ms, dt_ms = self.lockstep_period_ms, round(self.dt_s * 1000.0)
        if self.lockstep and (abs(self.dt_s * 1000.0 - dt_ms) > 1e-6 or dt_ms % per_ms):
            raise AgentConfigError(f"--lockstep: --dt {self.dt_s:g} s must be a whole number of ms and of "
                                   f"lockstep periods ({per_ms} ms)")

    @property
    def lockstep_period_ms(self) -> int:
        """The lockstep period in whole milliseconds (markers are ``time_boot_ms`` multiples of it)."""
        return max(1, round(1000.0 * (self.lockstep_period_s or self.dt_s)))

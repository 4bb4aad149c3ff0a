"""The launcher's typed configuration: one frozen ``MissionConfig`` per launched mission, its
faults, and the port plan every process is started with. Validated here, once."""
from __future__ import annotations

import math

import re
from dataclasses import dataclass
from pathlib import Path

from comms.argtypes import DEFAULT_ESTIMATOR, ESTIMATORS
from sim_vehicle.config import check_speedup

from ..errors import ConfigError

__all__ = ["Fault", "MissionConfig", "MissionPorts", "parse_kill", "parse_outage"]

FAULT_KINDS = ("kill_agent", "link_outage")
LOCKSTEP_MIN_SPEEDUP = 0.5
"""The slowest held speedup the default wall-time bound allows a lockstep mission: a lockstep
clock runs as fast as the agents answer, so a shared, busy 2-core machine holds ~1x (measured:
5 d2oc-ai agents held about 1x with a load average of 14 from other jobs; see README)."""


@dataclass(frozen=True)
class Fault:
    """One injected fault; times in sim seconds since the mission start (first OFFBOARD)."""

    kind: str
    """``"kill_agent"`` (SIGKILL agent ``sysid``) or ``"link_outage"`` (vehicle ``sysid`` loses both links)."""
    sysid: int
    """Agent / vehicle the fault hits."""
    at_s: float
    """Mission time of the fault (s of sim time since the first OFFBOARD)."""
    duration_s: float = 0.0
    """Length of a link outage (s of sim time); 0 for a kill."""

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ConfigError(f"fault kind {self.kind!r}: expected one of {', '.join(FAULT_KINDS)}")


@dataclass(frozen=True)
class MissionPorts:
    """Every port of one mission, from the PX4 SITL defaults plus one offset (vehicle i: base + i - 1)."""

    offset: int = 0
    """Added to every MAVLink port."""

    @property
    def api_out(self) -> int:
        """Vehicle i sends its API link to api_out + i - 1 (the agent listens there)."""
        return 14540 + self.offset

    @property
    def api_in(self) -> int:
        """Vehicle i listens for its agent on api_in + i - 1."""
        return 14580 + self.offset

    @property
    def gcs_out(self) -> int:
        """Every vehicle sends its GCS link to this one port (the monitor)."""
        return 14550 + self.offset

    @property
    def gcs_in(self) -> int:
        """Vehicle i listens for the ground station on gcs_in + i - 1."""
        return 18570 + self.offset

    @property
    def control(self) -> int:
        """The simulator's JSON test-hook channel (link outages)."""
        return 14599 + self.offset


@dataclass(frozen=True)
class MissionConfig:
    """Root configuration of one launched mission."""

    out_dir: Path = Path("runs/mission")
    """Team run folder (agents' own folders under agents/, process logs under logs/)."""
    n: int = 5
    """Vehicles and agents."""
    speedup: float = 6.0
    """Real time: sim time runs this many times faster than wall time (the simulator's rule,
    ``check_speedup``). Lockstep: only the pace of the clock while no agent is attached (before the
    agents answer, after they all left); with agents attached the clock runs as fast as they answer."""
    lockstep: bool = True
    """Lockstep (``sim_vehicle --lockstep``, ``onboard --lockstep``): sim time advances one Δt at a
    time once every attached agent has answered; False = real-time pacing on wall time x speedup."""
    lockstep_grace_s: float = 2.0
    """Lockstep: wall seconds the simulator waits for a vehicle's answer before it detaches it."""
    exchange_grace_s: float = 1.0
    """Lockstep: wall seconds an agent waits for its peers' sample sets at an exchange step."""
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
    estimator: str = DEFAULT_ESTIMATOR
    """The agents' map: kernel (the default; method d2oc-ai-kernel: MLP-AdaptiveStd on the kernel
    drive; d2oc-kernel with ``ai`` False) or samples (the paper's sample map)."""
    comm_loss: float = 0.0
    """Packet loss probability on the agents' Zenoh gate (onboard --comm-loss)."""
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
    battery_mah: float | None = None
    """Each simulated vehicle's battery (sim_vehicle --battery-mah); None: the simulator's default
    (8000 mAh, ~30 min of flight: a longer mission meets the battery failsafes, as on PX4)."""
    auto_resume: bool = True
    """Act as the operator when an agent pauses after a failsafe (vehicle left OFFBOARD) while its
    vehicle and agent are up: send it RESUME (at most every ``resume_every_s`` of sim time)."""
    resume_every_s: float = 10.0
    """Sim seconds between automatic RESUMEs to the same agent."""
    secure_dir: Path | None = None
    """Key directory from ``python -m comms keys init`` (None = off): field mode for every process,
    signed MAVLink (sim, agents, GCS) and mTLS Zenoh with CN access control (docs/SECURITY.md)."""
    mission_path: Path | None = None
    """Mission file (absolute), passed on as ``--mission`` to the simulator and every agent
    (None: none); the launcher's own values above are passed explicitly and win there too."""

    @property
    def method(self) -> str:
        """The agents' method name: d2oc-ai-kernel or d2oc-kernel (``--no-ai``), d2oc-ai or d2oc
        (as ``onboard.estimators``)."""
        if self.estimator == "kernel":
            return "d2oc-ai-kernel" if self.ai else "d2oc-kernel"
        return "d2oc-ai" if self.ai else "d2oc"

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ConfigError(f"--n must be >= 1, got {self.n}")
        if self.steps < 1:
            raise ConfigError(f"--steps must be >= 1, got {self.steps}")
        if self.battery_mah is not None and not (math.isfinite(self.battery_mah) and self.battery_mah > 0):
            raise ConfigError(f"--battery-mah must be a positive number, got {self.battery_mah}")
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"--estimator must be one of {', '.join(ESTIMATORS)}, got {self.estimator!r}")
        if not (math.isfinite(self.takeoff_alt_m) and 0.5 <= self.takeoff_alt_m <= 120.0):
            raise ConfigError(f"--takeoff-alt must be in 0.5..120 m, got {self.takeoff_alt_m}")
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ConfigError(f"--dt must be a positive number of seconds, got {self.dt_s}")
        try:
            check_speedup(self.speedup)      # the simulator's rule, so the launcher refuses what it refuses
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
        for name in ("lockstep_grace_s", "exchange_grace_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"--{name[:-2].replace('_', '-')}-s must be a positive number of wall seconds, got {v}")
        if not 0.0 <= self.comm_loss < 1.0:
            raise ConfigError(f"--comm-loss must be in [0, 1), got {self.comm_loss}")
        for f in self.faults:
            if not 1 <= f.sysid <= self.n:
                raise ConfigError(f"fault on agent/vehicle {f.sysid}: only 1..{self.n} exist")

    @property
    def ports(self) -> MissionPorts:
        return MissionPorts(self.port_offset)

    @property
    def zenoh_endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    @property
    def mission_sim_s(self) -> float:
        """Nominal mission length in sim seconds (steps x dt)."""
        return self.steps * self.dt_s

    @property
    def wall_bound_s(self) -> float:
        """Wall-time bound of the whole run: ``timeout_s``, or 3 x the nominal duration + 120 s
        (lockstep: the nominal duration at ``LOCKSTEP_MIN_SPEEDUP``, + 120 s)."""
        if self.timeout_s:
            return self.timeout_s
        if self.lockstep:
            return self.mission_sim_s / LOCKSTEP_MIN_SPEEDUP + 120.0
        return 3.0 * self.mission_sim_s / self.speedup + 120.0

    @property
    def clock_name(self) -> str:
        return "lockstep" if self.lockstep else "real time"


_NUM = r"(\d+(?:\.\d*)?)"


def parse_kill(text: str) -> Fault:
    """``K@T`` -> kill agent K at mission time T s."""
    m = re.fullmatch(rf"(\d+)@{_NUM}", text.strip())
    if not m:
        raise ConfigError(f"--kill-agent {text!r}: expected K@T, e.g. 3@300 (agent 3 at 300 s)")
    return Fault("kill_agent", int(m.group(1)), float(m.group(2)))


def parse_outage(text: str) -> Fault:
    """``I@T+D`` -> vehicle I loses both MAVLink links at mission time T s for D s."""
    m = re.fullmatch(rf"(\d+)@{_NUM}\+{_NUM}", text.strip())
    if not m:
        raise ConfigError(f"--link-outage {text!r}: expected I@T+D, e.g. 2@200+15")
    return Fault("link_outage", int(m.group(1)), float(m.group(2)), float(m.group(3)))

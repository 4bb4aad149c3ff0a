"""The command line of every process a mission starts (pure: config in, argv out)."""
from __future__ import annotations

from pathlib import Path

from sim_vehicle.world import SensorConfig

from .config import MissionConfig

__all__ = ["agent_argv", "agent_name", "seed_argv", "sim_argv", "sim_lockstep_argv"]


def _mission(cfg: MissionConfig) -> list[str]:
    """``--mission FILE`` for the sim and the agents (their explicit flags from ``cfg`` win)."""
    return ["--mission", str(cfg.mission_path)] if cfg.mission_path is not None else []


def agent_name(sysid: int) -> str:
    """Name of agent ``sysid``'s process (its log is logs/<name>.log, its run folder agents/<name>)."""
    return f"agent{sysid}"


def seed_argv(py: str, cfg: MissionConfig, zenoh_sec: list[str]) -> list[str]:
    """The Zenoh seed every agent and the monitor connect to."""
    return [py, "-m", "comms", "seed", "--listen", cfg.zenoh_endpoint, *zenoh_sec]


def sim_argv(py: str, cfg: MissionConfig, field_path: str, signing: list[str]) -> list[str]:
    """``python -m sim_vehicle`` with N vehicles on the mission's ports and the harness's sensor."""
    p = cfg.ports
    sens = SensorConfig()    # the in-process harness's sensor (Table 1), not the CLI's defaults
    return [py, "-m", "sim_vehicle", "--n", str(cfg.n), "--speedup", str(cfg.speedup),
            "--field", field_path, "--seed", str(cfg.seed),
            "--sensor-radius-m", str(sens.radius_m), "--sensor-points", str(sens.points_per_frame),
            "--sensor-noise-rel", str(sens.noise_rel), "--sensor-noise-mult", str(sens.noise_mult),
            "--api-out-base", str(p.api_out), "--api-in-base", str(p.api_in),
            "--gcs-out", str(p.gcs_out), "--gcs-in-base", str(p.gcs_in),
            "--control-port", str(p.control), "--log-level", "WARNING", *sim_lockstep_argv(cfg), *signing, *_mission(cfg),
            *(["--battery-mah", str(cfg.battery_mah)] if cfg.battery_mah is not None else [])]


def sim_lockstep_argv(cfg: MissionConfig) -> list[str]:
    """The simulator's lockstep flags (docs/SIM_VEHICLE.md): one period per agent step, every
    vehicle expected attached, the launcher's grace; [] in real time."""
    if not cfg.lockstep:
        return []
    return ["--lockstep", "--lockstep-period-s", str(cfg.dt_s), "--lockstep-expect", str(cfg.n),
            "--lockstep-grace-s", str(cfg.lockstep_grace_s)]


def agent_argv(py: str, cfg: MissionConfig, sysid: int, prior_path: str, out_dir: Path,
               signing: list[str], zenoh_sec: list[str]) -> list[str]:
    """``python -m onboard`` for agent ``sysid``, listening to its vehicle's API link."""
    argv = [py, "-m", "onboard", "--sysid", str(sysid),
            "--connect", f"udpin://127.0.0.1:{cfg.ports.api_out + sysid - 1}",
            "--prior", prior_path, "--agents", str(cfg.n), "--steps", str(cfg.steps),
            "--dt", str(cfg.dt_s), "--takeoff-alt", str(cfg.takeoff_alt_m),
            "--zenoh-connect", cfg.zenoh_endpoint, "--swarm", cfg.swarm, "--seed", str(cfg.seed),
            "--out", str(Path(out_dir) / "agents" / agent_name(sysid)), "--log-level", "WARNING",
            *signing, *zenoh_sec, *_mission(cfg)]
    if not cfg.ai:
        argv.append("--no-ai")
    argv += ["--estimator", cfg.estimator]
    if cfg.comm_loss > 0:
        argv += ["--comm-loss", str(cfg.comm_loss)]
    if cfg.lockstep:
        argv += ["--lockstep", "--exchange-grace-s", str(cfg.exchange_grace_s)]
    return argv

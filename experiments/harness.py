"""The in-process mission: the world + a team of N ``onboard.mission.Mission`` in one loop, no sockets.

Per step: every vehicle senses at its TRUE position (``sim_vehicle.world`` sensor), the team
(``experiments.team``: each agent's Mission with its method's policy, exchanging over the
in-memory bus) computes velocity commands from the agents' position estimates and the frames,
and the world integrates the quadrotor physics for Δt. W2 of the team map and of the coverage are evaluated
every ``eval_every_steps`` on the 4 m grid, the finals on the 2 m grid.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
from tqdm import tqdm

from onboard.core import D2ocConfig, Readings
from runfolder import team_map
from sim_vehicle.world import (FootprintSensor, QuadParams, Scenario, SensorConfig, initial_state,
                               step_quad)
from sim_vehicle.world.metrics import grid_measure, lloyd_floor, w2

from .team import MissionContext, Team, make_team

__all__ = ["MissionConfig", "MissionResult", "run_mission", "coverage_points"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MissionConfig:
    """One in-process mission."""

    method: str = "d2oc"
    """Method name (static, d2oc, d2oc-ai, baselines; ``experiments.team.method_names``)."""
    n_agents: int = 5
    """Number of agents (N_a)."""
    steps: int = 3000
    """Control steps to run (M = 3000 for the paper's 600 s at Δt = 0.2 s)."""
    seed: int = 0
    """Seed of every random stream (sensor noise, methods, loss)."""
    eval_every_steps: int = 150
    """Steps between W2 evaluations of the time series (0 = no time series)."""
    eval_cell_m: float = 4.0
    """Grid of the time-series W2 (m)."""
    final_cell_m: float = 2.0
    """Grid of the final W2 figures (m)."""
    evaluate: bool = True
    """Compute metrics (off for pure speed benchmarks)."""
    agent_w2: bool = True
    """Also each agent's own final W2 (one exact solve per agent; ``compare`` turns it off)."""
    gps_noise_m: float = 0.0
    """Std of the agents' position-estimate error (m)."""
    comm_loss: float = 0.0
    """Random loss probability on the in-memory exchange."""
    wind_m_s: tuple[float, float] = (0.0, 0.0)
    """Steady wind acting on the vehicles (m/s east, north)."""
    d2oc: D2ocConfig = field(default_factory=D2ocConfig)
    sensor: SensorConfig = field(default_factory=lambda: SensorConfig())
    quad: QuadParams = field(default_factory=QuadParams)
    options: dict = field(default_factory=dict)
    """Method-specific options (e.g. the MLP weights file)."""


@dataclass
class MissionResult:
    config: MissionConfig
    trajectories_m: np.ndarray
    """(N_a, K+1, 2) true positions from the start through every step."""
    maps: list[tuple[np.ndarray, np.ndarray]]
    times_s: list[float]
    w2_map_series: list[float]
    w2_coverage_series: list[float]
    w2_map_final: float | None
    w2_coverage_final: float | None
    w2_agents_final: list[float]
    w2_prior: float | None
    w2_floor: float | None
    wall_s: float
    step_wall_s: float
    extras: dict
    metrics_wall_s: float = 0.0
    sample_sets: list | None = None
    """The agents' final D²OC sample sets, for methods whose maps they are (D²OC methods and the
    baselines on the common estimator); None otherwise. Diagnostics only, never serialized."""
    step_errors: int = 0
    """Agent steps whose policy raised (held with a zero command); 0 in a sound mission."""

    def bytes_per_agent_s(self) -> dict[str, float]:
        """Payload bytes each agent published on the in-memory exchange per second of mission
        time, per topic (the team's ``exchange_bytes``; empty for a method without an exchange)."""
        xb = self.extras.get("exchange_bytes", {}) if isinstance(self.extras, dict) else {}
        agent_s = max(self.config.steps, 1) * self.config.d2oc.dt_s * self.config.n_agents
        return {k: v / agent_s for k, v in xb.items()}


def coverage_points(traj: np.ndarray, upto: int, max_points: int = 1500) -> np.ndarray:
    """The team's time-averaged trajectory measure up to step ``upto`` (steps 1..upto), evenly
    subsampled in time to at most ``max_points`` equal-weight points."""
    pts = traj[:, 1:upto + 1, :].reshape(-1, 2) if upto > 0 else traj[:, :1, :].reshape(-1, 2)
    if len(pts) > max_points:
        idx = np.linspace(0, len(pts) - 1, max_points).round().astype(int)
        pts = pts[idx]
    return pts


_PRIOR_W2: dict[tuple, float] = {}


def _prior_w2(points_m: np.ndarray, weights: np.ndarray, fld, cell_m: float) -> float:
    """The prior's W2 on the final grid, solved once per (prior, field, grid) in a process: it is
    the same for every method and seed of a sweep. (Not an ``lru_cache`` on bytes like
    ``metrics.lloyd_floor``: rebuilding the field from its bytes renormalizes it, and the value
    then differs in the last digit from the uncached solve.)"""
    key = (np.asarray(points_m, float).tobytes(), np.asarray(weights, float).tobytes(),
           fld.density.tobytes(), tuple(fld.extent), float(cell_m))
    v = _PRIOR_W2.get(key)
    if v is None:
        if len(_PRIOR_W2) >= 16:
            _PRIOR_W2.clear()
        v = _PRIOR_W2[key] = w2(points_m, weights, grid_measure(fld, cell_m))
    return v


Observer = Callable[[int, list, Team], None]
"""Called after the team's command of step k with that step's frames and the team."""


def run_mission(mc: MissionConfig, scenario: Scenario, progress: bool = False,
                observer: Observer | None = None) -> MissionResult:
    """One mission of ``mc.steps`` steps on ``scenario``; ``observer`` sees every step."""
    cfg = mc.d2oc
    if mc.steps < 0:
        raise ValueError(f"steps must be >= 0, got {mc.steps}")
    if mc.n_agents < 1 or mc.n_agents > len(scenario.start_positions_m):
        raise ValueError(f"n_agents must be in 1..{len(scenario.start_positions_m)}, got {mc.n_agents}")
    if cfg.n_agents != mc.n_agents:
        cfg = replace(cfg, n_agents=mc.n_agents)
        mc = replace(mc, d2oc=cfg)
    n = mc.n_agents
    fld = scenario.field
    starts = scenario.start_positions_m[:n]
    truth_pts = truth_w = None
    if mc.method == "d2oc-known":
        g = grid_measure(fld, 4.0)
        truth_pts, truth_w = g.points_m, g.masses
    ctx = MissionContext(cfg=cfg, prior_points_m=scenario.prior.points_m,
                         prior_weights=scenario.prior.weights, start_positions_m=starts,
                         seed=mc.seed, comm_loss=mc.comm_loss, truth_points_m=truth_pts,
                         truth_weights=truth_w, options=dict(mc.options))
    team = make_team(mc.method, ctx, mc.steps)
    sensor = FootprintSensor(mc.sensor)
    sens_rng = [np.random.default_rng([mc.seed, 1, i]) for i in range(n)]
    gps_rng = np.random.default_rng([mc.seed, 2])
    state = initial_state(starts)
    traj = np.zeros((n, mc.steps + 1, 2))
    traj[:, 0] = starts
    wind = np.asarray(mc.wind_m_s, float)
    t0 = time.perf_counter()
    metrics_s = 0.0
    truth4 = grid_measure(fld, mc.eval_cell_m) if mc.evaluate else None
    times, w2m, w2c = [], [], []

    def evaluate(k: int) -> None:
        nonlocal metrics_s
        tm = time.perf_counter()
        p, w = team_map(team.maps())
        times.append(k * cfg.dt_s)
        w2m.append(w2(p, w, truth4))
        cov = coverage_points(traj, k)
        w2c.append(w2(cov, np.ones(len(cov)), truth4))
        metrics_s += time.perf_counter() - tm

    bar = None
    if progress:
        bar = tqdm(total=mc.steps, desc=f"{mc.method} seed {mc.seed}", unit="step", leave=False)
    step_s = 0.0
    for k in range(mc.steps):
        if mc.evaluate and mc.eval_every_steps and k % mc.eval_every_steps == 0:
            evaluate(k)
        true_xy = state.pos_m[:, :2]
        est_xy = true_xy + (gps_rng.normal(0, mc.gps_noise_m, true_xy.shape) if mc.gps_noise_m else 0)
        frames = []
        for i in range(n):
            fr = sensor.read(true_xy[i], fld, sens_rng[i])
            frames.append(Readings(est_xy[i] + fr.offsets_m, fr.values))
        ts = time.perf_counter()
        cmds = team.command(k, k * cfg.dt_s, est_xy, state.vel_m_s[:, :2], frames)
        step_s += time.perf_counter() - ts
        if observer is not None:
            observer(k, frames, team)
        cmd3 = np.column_stack([cmds, np.zeros(n)])
        state = step_quad(state, cmd3, mc.quad, cfg.dt_s, wind)
        traj[:, k + 1] = state.pos_m[:, :2]
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    maps = team.maps()
    w2_final = w2_cov = w2_prior = floor = None
    w2_agents: list[float] = []
    if mc.evaluate:
        if mc.eval_every_steps:
            evaluate(mc.steps)
        tm = time.perf_counter()
        truth2 = grid_measure(fld, mc.final_cell_m)
        p, w = team_map(maps)
        w2_final = w2(p, w, truth2)
        cov = coverage_points(traj, mc.steps)
        w2_cov = w2(cov, np.ones(len(cov)), truth2)
        if mc.agent_w2:
            w2_agents = [w2(m[0], m[1], truth2) for m in maps]
        w2_prior = _prior_w2(scenario.prior.points_m, scenario.prior.weights, fld, mc.final_cell_m)
        floor = lloyd_floor(fld, cfg.n_samples, mc.final_cell_m).w2_m
        metrics_s += time.perf_counter() - tm
    wall = time.perf_counter() - t0
    return MissionResult(config=mc, trajectories_m=traj, maps=maps, times_s=times,
                         w2_map_series=w2m, w2_coverage_series=w2c, w2_map_final=w2_final,
                         w2_coverage_final=w2_cov, w2_agents_final=w2_agents, w2_prior=w2_prior,
                         w2_floor=floor, wall_s=wall, step_wall_s=step_s, extras=team.extras(),
                         metrics_wall_s=metrics_s, sample_sets=team.sample_sets(),
                         step_errors=team.step_errors)

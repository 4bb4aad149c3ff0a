"""Typed configuration of the D²OC engine; the defaults are the paper's Table 1.

Values not in the paper (association radius, support radius, merge period, ...) are our
interpretations; docs/ALGORITHM.md gives the reason for each.
"""
from __future__ import annotations

import math

from dataclasses import dataclass, fields

from .errors import ConfigError

__all__ = ["D2ocConfig"]


@dataclass(frozen=True)
class D2ocConfig:
    """Parameters of one agent's D²OC loop (all agents of a team share them)."""

    domain_m: tuple[float, float, float, float] = (0.0, 200.0, 0.0, 200.0)
    """Mission area (xmin, xmax, ymin, ymax) in metres (x east, y north)."""
    n_samples: int = 300
    """N_s: size of each agent's sample set after a merge."""
    dt_s: float = 0.2
    """Δt: control / sampling interval (s)."""
    n_agents: int = 5
    """N_a: team size; agent sysids are 1..n_agents (one ledger column each)."""
    t_op_s: float = 600.0
    """T_op: operation time (s); M = T_op / Δt steps."""
    sense_radius_m: float = 10.0
    """r_s: sensing radius (m)."""
    comm_radius_m: float = 20.0
    """r_c: communication radius (m)."""
    create_threshold: float = 1e-5
    """Birth threshold on a reading (density per m²)."""
    drop_threshold: float = 2e-6
    """Death threshold on a sample's measured mean (density per m²), at the footprint centre."""
    c1: float = 1.0
    """Weight of the measured variance in the importance score φ."""
    c2: float = 1.0
    """Weight of the virtual variance in φ."""
    beta: float = 1.0
    """β: trade-off between distance and uncertainty in Stage B's priority r_j."""
    horizon: int = 5
    """H: prediction horizon (steps) of the receding-horizon law."""
    input_weight: float = 0.01
    """R = input_weight · I: control weight of Theorem 1."""
    max_speed_m_s: float = 5.0
    """Commanded horizontal speed limit (m/s)."""
    max_tilt_deg: float = 10.0
    """Tilt limit (deg); bounds the commanded acceleration to g·tan(tilt)."""
    max_tilt_rate_deg_s: float = 30.0
    """Tilt-rate limit (deg/s); bounds the change of commanded acceleration per step."""
    sensor_noise_rel: float = 0.15
    """The agent's knowledge of its sensor: noise std / uniform density."""
    prior_var_rel: float = 1.0
    """Belief variance (relative units²) of a prior sample that has never been measured."""
    assoc_radius_m: float = 3.0
    """A reading updates the nearest sample within this radius; else it may give birth."""
    dedupe_radius_m: float = 2.0
    """Stage C unifies samples of different sets closer than this."""
    support_radius_m: float = 10.0
    """A sample represents at most the area within this radius (map-weight area estimate)."""
    area_cell_m: float = 4.0
    """Grid cell of the area estimate (m)."""
    min_obs_for_death: int = 3
    """Readings a sample needs before the death rule may remove it."""
    birth_buffer: float = 0.1
    """Births may exceed N_s by this fraction before the set is thinned back to N_s."""
    merge_period_steps: int = 5
    """Stage C runs every this many steps (peers publish at the same period)."""
    merge_thin_excess: bool = False
    """Stage C: when True, a merged set at most ``birth_buffer`` · N_s over N_s is thinned by its
    closest pairs (as after births; cheaper) and only a larger excess gets farthest-point
    downsampling. False (the paper's rule, the default: on tuning seeds 100-101 thinning mapped
    worse with d2oc-ai, docs/COMPARISON.md "Session 10"): farthest-point on every merge."""
    min_distance_m: float = 0.5
    """Distance floor in the score φ/‖p−q‖ (avoids division by zero)."""

    def __post_init__(self) -> None:
        x0, x1, y0, y1 = self.domain_m
        if not (x1 > x0 and y1 > y0):
            raise ConfigError(f"domain_m must have xmax > xmin and ymax > ymin, got {self.domain_m}")
        positive = ["n_samples", "dt_s", "n_agents", "t_op_s", "sense_radius_m", "comm_radius_m",
                    "create_threshold", "horizon", "input_weight", "max_speed_m_s", "max_tilt_deg",
                    "max_tilt_rate_deg_s", "assoc_radius_m", "support_radius_m", "area_cell_m",
                    "merge_period_steps", "min_distance_m", "dedupe_radius_m"]
        for name in positive:
            v = getattr(self, name)
            if not v > 0:
                raise ConfigError(f"{name} must be positive, got {v!r}")
        for name in ["drop_threshold", "c1", "c2", "beta", "sensor_noise_rel", "prior_var_rel",
                     "birth_buffer", "min_obs_for_death"]:
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be non-negative, got {getattr(self, name)!r}")
        if self.drop_threshold >= self.create_threshold:
            raise ConfigError("drop_threshold must be below create_threshold")
        if self.steps_total < 1:
            raise ConfigError("t_op_s / dt_s must give at least one step")

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @property
    def steps_total(self) -> int:
        """M = T_op / Δt."""
        return int(round(self.t_op_s / self.dt_s))

    @property
    def area_m2(self) -> float:
        x0, x1, y0, y1 = self.domain_m
        return (x1 - x0) * (y1 - y0)

    @property
    def uniform_density(self) -> float:
        """Density per m² of the uniform distribution over the domain (the relative unit)."""
        return 1.0 / self.area_m2

    @property
    def create_rel(self) -> float:
        return self.create_threshold / self.uniform_density

    @property
    def drop_rel(self) -> float:
        return self.drop_threshold / self.uniform_density

    @property
    def mass_budget(self) -> float:
        """α = 1 / (M · N_a): coverage mass one agent consumes per step (team total 1)."""
        return 1.0 / (self.steps_total * self.n_agents)

    @property
    def max_accel_m_s2(self) -> float:
        return 9.80665 * math.tan(math.radians(self.max_tilt_deg))

    @property
    def max_jerk_m_s3(self) -> float:
        """Bound on the change of commanded acceleration implied by the tilt-rate limit
        (small-angle: d(g·tanθ)/dt ≈ g·θ̇)."""
        return 9.80665 * math.radians(self.max_tilt_rate_deg_s)

"""Linearized quadrotor with velocity, tilt and tilt-rate limits, vectorized over N vehicles.

Horizontal motion: a PI velocity loop asks for an acceleration, which the vehicle realizes by
tilting (a = g·tan θ per axis); the tilt vector is limited in magnitude (``max_tilt_deg``) and in
rate (``max_tilt_rate_deg_s``); linear drag acts on the air-relative velocity (so wind pushes the
vehicle and the integrator leans into it). Vertical motion: first-order tracking of a climb-rate
command, limited in both directions; the ground is z = 0. The function :func:`step_quad` is pure:
``update(state, input, params, dt)`` in the python-control sense.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = ["QuadParams", "QuadState", "step_quad", "initial_state"]

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class QuadParams:
    """Limits and gains of the linearized quadrotor (paper Table 1 defaults)."""

    max_speed_m_s: float = 5.0
    """Horizontal speed limit (m/s)."""
    max_tilt_deg: float = 10.0
    """Tilt limit (degrees from level)."""
    max_tilt_rate_deg_s: float = 30.0
    """Tilt rate limit (degrees per second)."""
    max_climb_m_s: float = 3.0
    """Climb rate limit (m/s)."""
    max_descent_m_s: float = 1.5
    """Descent rate limit (m/s)."""
    vel_kp_1_s: float = 2.5
    """Proportional gain of the horizontal velocity loop (1/s)."""
    vel_ki_1_s2: float = 0.8
    """Integral gain of the horizontal velocity loop (1/s²)."""
    drag_1_s: float = 0.15
    """Linear drag coefficient on air-relative velocity (1/s)."""
    climb_tau_s: float = 0.4
    """Time constant of the climb-rate response (s)."""
    substep_s: float = 0.02
    """Internal integration step (s); every call is split into steps no longer than this."""


@dataclass(frozen=True)
class QuadState:
    """State of N vehicles (arrays are never mutated in place)."""

    pos_m: np.ndarray
    """(N, 3) east, north, up position (m)."""
    vel_m_s: np.ndarray
    """(N, 3) east, north, up velocity (m/s)."""
    tilt_rad: np.ndarray
    """(N, 2) tilt producing east / north acceleration (rad)."""
    vel_int_m_s: np.ndarray
    """(N, 2) integral of the horizontal velocity error (m)."""

    @property
    def n(self) -> int:
        return self.pos_m.shape[0]


def initial_state(pos_m: np.ndarray) -> QuadState:
    """Vehicles at rest at the given (N, 2) or (N, 3) positions."""
    p = np.asarray(pos_m, dtype=float)
    if p.ndim == 1:
        p = p[None, :]
    if p.shape[1] == 2:
        p = np.column_stack([p, np.zeros(len(p))])
    n = len(p)
    return QuadState(p.copy(), np.zeros((n, 3)), np.zeros((n, 2)), np.zeros((n, 2)))


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """Each row of ``v`` scaled down to norm ``limit`` where it is longer."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    scale = np.where(n > limit, limit / np.maximum(n, 1e-12), 1.0)
    return v * scale


class _Inputs(NamedTuple):
    """What one call of :func:`step_quad` feeds its substep loop."""
    cmd_h: np.ndarray
    cmd_z: np.ndarray
    wind: np.ndarray
    fly: np.ndarray
    max_tilt: float
    max_rate: float
    max_acc: float
    n_sub: int
    h: float


def _inputs(n: int, cmd_vel_m_s: np.ndarray, params: QuadParams, dt_s: float,
            wind_m_s: np.ndarray | None, airborne: np.ndarray | None) -> _Inputs:
    """Validate ``dt_s``; limit the commands (non-finite ones as zero); the wind and airborne
    masks per vehicle; the tilt and acceleration limits; the substeps (contiguous float64)."""
    if dt_s < 0 or not np.isfinite(dt_s):
        raise ValueError(f"dt_s must be finite and non-negative, got {dt_s}")
    cmd = np.asarray(cmd_vel_m_s, dtype=float).reshape(n, 3)
    cmd = np.where(np.isfinite(cmd), cmd, 0.0)
    cmd_h = _clip_norm(cmd[:, :2], params.max_speed_m_s)
    cmd_z = np.clip(cmd[:, 2], -params.max_descent_m_s, params.max_climb_m_s)
    wind = np.zeros((n, 2)) if wind_m_s is None else np.broadcast_to(
        np.asarray(wind_m_s, dtype=float), (n, 2))
    fly = np.ones(n, bool) if airborne is None else np.asarray(airborne, bool)
    max_tilt = np.deg2rad(params.max_tilt_deg)
    n_sub = max(1, int(np.ceil(dt_s / params.substep_s - 1e-9)))
    return _Inputs(np.ascontiguousarray(cmd_h), np.ascontiguousarray(cmd_z), np.ascontiguousarray(wind),
                   np.ascontiguousarray(fly), float(max_tilt), float(np.deg2rad(params.max_tilt_rate_deg_s)),
                   float(GRAVITY_M_S2 * np.tan(max_tilt)), n_sub, dt_s / n_sub)


def step_quad(state: QuadState, cmd_vel_m_s: np.ndarray, params: QuadParams, dt_s: float,
              wind_m_s: np.ndarray | None = None, airborne: np.ndarray | None = None) -> QuadState:
    """Advance N vehicles by ``dt_s`` under velocity commands (N, 3) east/north/up.

    ``airborne`` (N,) bool, when given, freezes the horizontal motion of vehicles on the ground.
    Non-finite commands are treated as zero (a physics model must never produce NaN).

    Per substep and vehicle: the PI velocity loop asks for an acceleration (clipped to the tilt's;
    the integrator holds while saturated), realized by a tilt limited in magnitude and rate; drag
    on the air-relative velocity; first-order climb; the ground at z = 0. The loop is compiled
    (``quadrotor_loops.integrate``) and gives what the numpy loop before it gave, to the bit.
    """
    x = _inputs(state.n, cmd_vel_m_s, params, dt_s, wind_m_s, airborne)
    pos, vel = (np.array(a, dtype=np.float64, order="C") for a in (state.pos_m, state.vel_m_s))
    tilt, vint = (np.array(a, dtype=np.float64, order="C") for a in (state.tilt_rad, state.vel_int_m_s))
    from .quadrotor_loops import integrate
    integrate(pos, vel, tilt, vint, x.cmd_h, x.cmd_z, x.wind, x.fly, x.n_sub, float(x.h),
              float(params.vel_kp_1_s), float(params.vel_ki_1_s2), float(params.drag_1_s),
              float(params.climb_tau_s), x.max_acc, x.max_tilt, x.max_rate,
              float(params.max_climb_m_s), float(params.max_descent_m_s), GRAVITY_M_S2)
    return QuadState(pos, vel, tilt, vint)

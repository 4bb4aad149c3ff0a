"""The quadrotor's numpy step as it was before its substep loop was compiled (session 16), kept
verbatim as the reference ``tests/world/test_quadrotor_loops.py`` holds ``step_quad`` to, bit for
bit. Not used by the stack."""
from __future__ import annotations

import numpy as np

from sim_vehicle.world.quadrotor import GRAVITY_M_S2, QuadParams, QuadState


def _clip_norm(v: np.ndarray, limit: float | np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    lim = np.asarray(limit, dtype=float)
    if lim.ndim == 1:
        lim = lim[:, None]
    scale = np.where(n > lim, lim / np.maximum(n, 1e-12), 1.0)
    return v * scale


def reference_step_quad(state: QuadState, cmd_vel_m_s: np.ndarray, params: QuadParams, dt_s: float,
              wind_m_s: np.ndarray | None = None, airborne: np.ndarray | None = None) -> QuadState:
    """Advance N vehicles by ``dt_s`` under velocity commands (N, 3) east/north/up.

    ``airborne`` (N,) bool, when given, freezes the horizontal motion of vehicles on the ground.
    Non-finite commands are treated as zero (a physics model must never produce NaN).
    """
    if dt_s < 0 or not np.isfinite(dt_s):
        raise ValueError(f"dt_s must be finite and non-negative, got {dt_s}")
    cmd = np.asarray(cmd_vel_m_s, dtype=float).reshape(state.n, 3)
    cmd = np.where(np.isfinite(cmd), cmd, 0.0)
    cmd_h = _clip_norm(cmd[:, :2], params.max_speed_m_s)
    cmd_z = np.clip(cmd[:, 2], -params.max_descent_m_s, params.max_climb_m_s)
    wind = np.zeros((state.n, 2)) if wind_m_s is None else np.broadcast_to(
        np.asarray(wind_m_s, dtype=float), (state.n, 2))
    fly = np.ones(state.n, bool) if airborne is None else np.asarray(airborne, bool)
    max_tilt = np.deg2rad(params.max_tilt_deg)
    max_rate = np.deg2rad(params.max_tilt_rate_deg_s)
    max_acc = GRAVITY_M_S2 * np.tan(max_tilt)
    pos, vel = state.pos_m.copy(), state.vel_m_s.copy()
    tilt, vint = state.tilt_rad.copy(), state.vel_int_m_s.copy()
    n_sub = max(1, int(np.ceil(dt_s / params.substep_s - 1e-9)))
    h = dt_s / n_sub
    for _ in range(n_sub):
        err = cmd_h - vel[:, :2]
        a_des = params.vel_kp_1_s * err + params.vel_ki_1_s2 * vint
        a_des = _clip_norm(a_des, max_acc)
        # anti-windup: integrate only while not saturated in tilt
        sat = np.linalg.norm(a_des, axis=1) >= max_acc * 0.999
        vint = vint + np.where(sat[:, None], 0.0, err * h)
        tilt_des = np.arctan(a_des / GRAVITY_M_S2)
        tilt_des = _clip_norm(tilt_des, max_tilt)
        dtilt = _clip_norm(tilt_des - tilt, max_rate * h)
        tilt = _clip_norm(tilt + dtilt, max_tilt)
        acc = GRAVITY_M_S2 * np.tan(tilt) - params.drag_1_s * (vel[:, :2] - wind)
        v_new = vel[:, :2] + acc * h
        v_new = np.where(fly[:, None], v_new, 0.0)
        pos[:, :2] += 0.5 * (vel[:, :2] + v_new) * h
        vel[:, :2] = v_new
        vz = vel[:, 2] + (cmd_z - vel[:, 2]) * (h / params.climb_tau_s)
        vz = np.clip(vz, -params.max_descent_m_s, params.max_climb_m_s)
        z = pos[:, 2] + vz * h
        grounded = z <= 0.0
        pos[:, 2] = np.where(grounded, 0.0, z)
        vel[:, 2] = np.where(grounded & (vz < 0), 0.0, vz)
    tilt = np.where(fly[:, None], tilt, 0.0)
    vint = np.where(fly[:, None], vint, 0.0)
    return QuadState(pos, vel, tilt, vint)

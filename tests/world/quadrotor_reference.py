"""The quadrotor's numpy substep loop as it was before it was compiled (session 16), verbatim, so
that ``tests/world/test_quadrotor_loops.py`` can hold ``step_quad`` to it, bit for bit. Its inputs
come from ``quadrotor._inputs``, which ``step_quad`` uses too (that part was not compiled). Not
used by the stack."""
from __future__ import annotations

import numpy as np

from sim_vehicle.world.quadrotor import GRAVITY_M_S2, QuadParams, QuadState, _clip_norm, _inputs


def reference_step_quad(state: QuadState, cmd_vel_m_s: np.ndarray, params: QuadParams, dt_s: float,
                        wind_m_s: np.ndarray | None = None, airborne: np.ndarray | None = None) -> QuadState:
    x = _inputs(state.n, cmd_vel_m_s, params, dt_s, wind_m_s, airborne)
    cmd_h, cmd_z, wind, fly, h = x.cmd_h, x.cmd_z, x.wind, x.fly, x.h
    max_tilt, max_rate, max_acc = x.max_tilt, x.max_rate, x.max_acc
    pos, vel = state.pos_m.copy(), state.vel_m_s.copy()
    tilt, vint = state.tilt_rad.copy(), state.vel_int_m_s.copy()
    for _ in range(x.n_sub):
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

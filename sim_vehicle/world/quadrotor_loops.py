"""The quadrotor's substep loop, compiled (numba): :func:`integrate` advances every vehicle by
``n_sub`` substeps in place.

Why compiled: ``step_quad`` made ~25 numpy calls of a few vehicles each per substep, so a 0.2 s
step of the in-process harness (10 substeps) cost ~0.9 ms, and a simulator tick ~0.14 ms. This
computes what that numpy code computed, to the bit (``tests/world/test_quadrotor_loops.py`` holds
it to that code, kept as ``tests/world/quadrotor_reference.py``): the same float64 expressions in
the same order per element, norms as x² + y² then the square root (numpy's two-element reduce),
and ``tan``/``atan`` from the C library, which numpy's match on machines without AVX-512 (its
SVML versions there may differ in the last bit, and the test would say so).

Compiled on first use and cached beside this file (``cache=True``); ``scripts/install.sh``
compiles it once with the agents' loops.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["integrate", "warm"]


@njit(cache=True, inline="always")
def _scale(x: float, y: float, lim: float) -> float:
    """``quadrotor._clip_norm``'s factor for one vector: lim / max(|v|, 1e-12) when |v| > lim."""
    n = math.sqrt(x * x + y * y)
    return lim / max(n, 1e-12) if n > lim else 1.0


@njit(cache=True)
def integrate(pos, vel, tilt, vint, cmd_h, cmd_z, wind, fly, n_sub, h, kp, ki, drag, tau,
              max_acc, max_tilt, max_rate, max_climb, max_desc, g) -> None:
    """``n_sub`` substeps of length ``h`` for every vehicle, in place on ``pos``, ``vel``,
    ``tilt`` and ``vint``; then the tilt and integrator of grounded vehicles zeroed."""
    n = pos.shape[0]
    lim_rate = max_rate * h
    k_z = h / tau
    for _ in range(n_sub):
        for i in range(n):
            err0 = cmd_h[i, 0] - vel[i, 0]
            err1 = cmd_h[i, 1] - vel[i, 1]
            a0 = kp * err0 + ki * vint[i, 0]
            a1 = kp * err1 + ki * vint[i, 1]
            s = _scale(a0, a1, max_acc)
            a0 = a0 * s
            a1 = a1 * s
            # anti-windup: integrate only while not saturated in tilt
            if math.sqrt(a0 * a0 + a1 * a1) >= max_acc * 0.999:
                vint[i, 0] = vint[i, 0] + 0.0
                vint[i, 1] = vint[i, 1] + 0.0
            else:
                vint[i, 0] = vint[i, 0] + err0 * h
                vint[i, 1] = vint[i, 1] + err1 * h
            td0 = math.atan(a0 / g)
            td1 = math.atan(a1 / g)
            s = _scale(td0, td1, max_tilt)
            td0 = td0 * s
            td1 = td1 * s
            d0 = td0 - tilt[i, 0]
            d1 = td1 - tilt[i, 1]
            s = _scale(d0, d1, lim_rate)
            t0 = tilt[i, 0] + d0 * s
            t1 = tilt[i, 1] + d1 * s
            s = _scale(t0, t1, max_tilt)
            t0 = t0 * s
            t1 = t1 * s
            tilt[i, 0] = t0
            tilt[i, 1] = t1
            acc0 = g * math.tan(t0) - drag * (vel[i, 0] - wind[i, 0])
            acc1 = g * math.tan(t1) - drag * (vel[i, 1] - wind[i, 1])
            v0 = vel[i, 0] + acc0 * h
            v1 = vel[i, 1] + acc1 * h
            if not fly[i]:
                v0 = 0.0
                v1 = 0.0
            pos[i, 0] = pos[i, 0] + 0.5 * (vel[i, 0] + v0) * h
            pos[i, 1] = pos[i, 1] + 0.5 * (vel[i, 1] + v1) * h
            vel[i, 0] = v0
            vel[i, 1] = v1
            vz = vel[i, 2] + (cmd_z[i] - vel[i, 2]) * k_z
            vz = min(max(vz, -max_desc), max_climb)
            z = pos[i, 2] + vz * h
            grounded = z <= 0.0
            pos[i, 2] = 0.0 if grounded else z
            vel[i, 2] = 0.0 if grounded and vz < 0 else vz
    for i in range(n):
        if not fly[i]:
            tilt[i, 0] = 0.0
            tilt[i, 1] = 0.0
            vint[i, 0] = 0.0
            vint[i, 1] = 0.0


def warm() -> None:
    """Compile (or load from numba's cache) the loop now, not inside the first physics tick."""
    z = np.zeros((1, 3))
    integrate(z.copy(), z.copy(), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1),
              np.zeros((1, 2)), np.ones(1, np.bool_), 1, 0.02, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0,
              1.0, 1.0, 9.80665)

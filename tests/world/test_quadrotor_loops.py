"""``step_quad`` with its compiled substep loop (``quadrotor_loops.integrate``) against the numpy
step it replaced (``quadrotor_reference``), to the bit: every state array, sign bits included."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from quadrotor_reference import reference_step_quad
from sim_vehicle.world.quadrotor import QuadParams, QuadState, initial_state, step_quad


def _same(a: QuadState, b: QuadState) -> None:
    for name in ("pos_m", "vel_m_s", "tilt_rad", "vel_int_m_s"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and x.dtype == y.dtype == np.float64, name
        assert np.array_equal(x.view(np.uint64), y.view(np.uint64)), name


def _random_state(rng, n: int) -> QuadState:
    pos = np.column_stack([rng.uniform(-50, 250, (n, 2)), rng.choice([0.0, 0.01, 5.0, 30.0], n)])
    vel = rng.normal(0, 3, (n, 3))
    tilt = rng.normal(0, 0.15, (n, 2))
    vint = rng.normal(0, 1, (n, 2))
    return QuadState(pos, vel, tilt, vint)


PARAMS = [QuadParams(), QuadParams(max_tilt_deg=35.0, max_tilt_rate_deg_s=200.0, drag_1_s=0.4),
          QuadParams(substep_s=0.005, vel_ki_1_s2=0.0), QuadParams(max_speed_m_s=12.0, climb_tau_s=0.1)]


@pytest.mark.parametrize("p", range(len(PARAMS)))
def test_step_quad_is_the_numpy_step_to_the_bit(p):
    params = PARAMS[p]
    rng = np.random.default_rng(p)
    for _ in range(300):
        n = int(rng.integers(1, 8))
        st = _random_state(rng, n)
        cmd = rng.normal(0, 6, (n, 3))
        cmd[rng.random((n, 3)) < 0.05] = rng.choice([np.nan, np.inf, -np.inf, 0.0, -0.0])
        dt = float(rng.choice([0.0, 0.005, 0.02, 0.05, 0.2, 0.37]))
        wind = None if rng.random() < 0.3 else rng.normal(0, 3, 2)
        air = None if rng.random() < 0.3 else rng.random(n) < 0.7
        _same(step_quad(st, cmd, params, dt, wind, air), reference_step_quad(st, cmd, params, dt, wind, air))


def test_a_flight_from_the_ground_is_the_numpy_flight_to_the_bit():
    """Take-off, climb, cruise against wind, descent onto the ground: 600 steps in sequence."""
    rng = np.random.default_rng(9)
    a = b = initial_state(np.array([[10.0, 20.0, 0.0], [50.0, 50.0, 0.0], [80.0, 10.0, 0.0]]))
    for k in range(600):
        up = 2.0 if k < 100 else (-1.5 if k > 300 else 0.0)
        cmd = np.column_stack([rng.normal(0, 4, 3), rng.normal(0, 4, 3), np.full(3, up)])
        air = a.pos_m[:, 2] > 0.02
        a = step_quad(a, cmd, QuadParams(), 0.02, np.array([2.0, -1.0]), air)
        b = reference_step_quad(b, cmd, QuadParams(), 0.02, np.array([2.0, -1.0]), air)
        _same(a, b)
    assert (a.pos_m[:, 2] == 0.0).all()  # it came down


def test_step_quad_leaves_its_input_state_unchanged():
    rng = np.random.default_rng(3)
    st = _random_state(rng, 4)
    before = [x.copy() for x in (st.pos_m, st.vel_m_s, st.tilt_rad, st.vel_int_m_s)]
    step_quad(st, np.ones((4, 3)), replace(QuadParams()), 0.2)
    for x, y in zip(before, (st.pos_m, st.vel_m_s, st.tilt_rad, st.vel_int_m_s)):
        assert np.array_equal(x, y)

"""Flight behaviours shared by both personalities: position control, battery (pure helpers)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

POS_GAIN_XY_1_S = 1.0
"""Proportional gain of the position loop, horizontal (1/s)."""
POS_GAIN_Z_1_S = 1.2
"""Proportional gain of the position loop, vertical (1/s)."""


def clip_velocity(v: np.ndarray, max_xy_m_s: float, max_up_m_s: float, max_dn_m_s: float) -> np.ndarray:
    out = np.array(v, dtype=float)
    h = math.hypot(out[0], out[1])
    if h > max_xy_m_s > 0:
        out[:2] *= max_xy_m_s / h
    out[2] = min(max(out[2], -max_dn_m_s), max_up_m_s)
    return out


_GAINS = (POS_GAIN_XY_1_S, POS_GAIN_XY_1_S, POS_GAIN_Z_1_S)
_BIG = float(np.finfo(np.float64).max)


def _finite(x: float) -> float:
    """``np.nan_to_num`` of one value: NaN as 0, ±inf as ±the largest float."""
    if x != x:
        return 0.0
    if x == math.inf:
        return _BIG
    if x == -math.inf:
        return -_BIG
    return x


def track(target_pos: np.ndarray, ff_vel: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Per-axis velocity command: P on the position target (NaN = none) plus feed-forward
    velocity (NaN = none); an axis with neither gets zero velocity. (Per axis in plain Python:
    the physics loop calls it for every vehicle and tick, and the numpy version spent ~5 µs in
    ``nan_to_num`` alone; the same float64 operations, so the same bits: tested.)"""
    out = [0.0, 0.0, 0.0]
    for i in range(3):
        t = float(target_pos[i])
        f = float(ff_vel[i])
        p_term = 0.0 if t != t else _GAINS[i] * (_finite(t) - float(pos[i]))
        v_term = 0.0 if f != f else _finite(f)
        out[i] = p_term + v_term
    return np.array(out)


@dataclass
class Battery:
    """A simple battery: coulomb counting and a linear voltage curve (mutable, owned by one vehicle)."""

    capacity_mah: float
    n_cells: int = 4
    v_charged: float = 4.05
    v_empty: float = 3.5
    used_mah: float = 0.0
    current_a: float = 0.0
    warning_level: int = 0
    """0 none, 1 low, 2 critical, 3 emergency."""

    @property
    def remaining(self) -> float:
        return min(1.0, max(0.0, 1.0 - self.used_mah / self.capacity_mah))

    @property
    def voltage_v(self) -> float:
        return self.n_cells * (self.v_empty + (self.v_charged - self.v_empty) * self.remaining)

    def drain(self, current_a: float, dt_s: float) -> None:
        self.current_a = current_a
        self.used_mah += current_a * dt_s / 3.6

    def time_remaining_s(self) -> float:
        if self.current_a <= 0:
            return math.inf
        return (self.capacity_mah - self.used_mah) * 3.6 / self.current_a

    def level_for(self, low: float, crit: float, emerg: float) -> int:
        r = self.remaining
        return 3 if r <= emerg else 2 if r <= crit else 1 if r <= low else 0

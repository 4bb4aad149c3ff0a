"""The last check before a setpoint leaves the agent (pure): finite, within limits, inside the fence.

``safe_velocity`` turns the D²OC command (east, north) and the altitude target into a 3-D velocity
(x east, y north, z up) that is always finite, never faster than the limits, and never carries
the vehicle out of the geofence: per axis, the speed toward an edge of the domain shrunk by
``margin_m`` is at most sqrt(2·a·d) for the distance d left (a = ``brake_accel_m_s2``, below the
vehicle's tilt-limited deceleration), so the vehicle can always stop before the margin; beyond the
margin the component points back inside (reaching it in ``lookahead_s``). Altitude is held by a
P-loop on vz.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SetpointLimits", "SetpointCheck", "safe_velocity", "hover_velocity"]


@dataclass(frozen=True)
class SetpointLimits:
    """Limits every setpoint is held to."""

    domain_m: tuple[float, float, float, float] = (0.0, 200.0, 0.0, 200.0)
    """Geofence (xmin, xmax, ymin, ymax) in metres: the mission domain."""
    margin_m: float = 5.0
    """Keep this far inside the domain edge."""
    lookahead_s: float = 1.0
    """Beyond the margin, head back to it within this long."""
    brake_accel_m_s2: float = 1.0
    """Deceleration the fence plans with (the vehicle manages g·tan 10° ≈ 1.7 m/s²; the rest
    covers its response lag)."""
    max_speed_m_s: float = 5.0
    """Horizontal speed limit (m/s)."""
    max_climb_m_s: float = 1.5
    """Upward speed limit of the altitude loop (m/s)."""
    max_descent_m_s: float = 1.0
    """Downward speed limit of the altitude loop (m/s)."""
    alt_gain_1_s: float = 0.8
    """P gain of the altitude loop (1/s): vz = gain · (alt_target − alt)."""


@dataclass(frozen=True)
class SetpointCheck:
    vel_m_s: np.ndarray
    """(3,) x east, y north, z up (m/s)."""
    non_finite: bool = False
    """The command was not finite and was replaced by zero."""
    speed_limited: bool = False
    fenced: bool = False
    """The geofence cut a component."""


def hover_velocity(pos_m: np.ndarray, alt_target_m: float, lim: SetpointLimits) -> np.ndarray:
    """Hold position horizontally (zero velocity) and the altitude target vertically."""
    return safe_velocity(np.zeros(2), pos_m, alt_target_m, lim).vel_m_s


def safe_velocity(cmd_xy_m_s, pos_m, alt_target_m: float, lim: SetpointLimits) -> SetpointCheck:
    cmd = np.asarray(cmd_xy_m_s, dtype=float).reshape(-1)[:2]
    pos = np.asarray(pos_m, dtype=float).reshape(-1)
    non_finite = not np.all(np.isfinite(cmd))
    v = np.zeros(2) if non_finite else cmd.copy()
    speed_limited = False
    sp = math.hypot(v[0], v[1])
    if sp > lim.max_speed_m_s:
        v *= lim.max_speed_m_s / sp
        speed_limited = True
    fenced = False
    if np.all(np.isfinite(pos[:2])):
        x0, x1, y0, y1 = lim.domain_m
        m, la, a = lim.margin_m, lim.lookahead_s, lim.brake_accel_m_s2
        for i, (lo, hi) in enumerate(((x0 + m, x1 - m), (y0 + m, y1 - m))):
            up = _toward_limit(hi - pos[i], a, la)     # largest allowed velocity toward hi
            down = _toward_limit(pos[i] - lo, a, la)   # largest allowed speed toward lo
            if v[i] > up:
                v[i] = up
                fenced = True
            elif v[i] < -down:
                v[i] = -down
                fenced = True
        sp = math.hypot(v[0], v[1])
        if sp > lim.max_speed_m_s:
            v *= lim.max_speed_m_s / sp
    else:
        v[:] = 0.0
        non_finite = True
    z = pos[2] if len(pos) > 2 and math.isfinite(pos[2]) else math.nan
    vz = 0.0 if not math.isfinite(z) else lim.alt_gain_1_s * (alt_target_m - z)
    vz = min(lim.max_climb_m_s, max(-lim.max_descent_m_s, vz))
    out = np.array([v[0], v[1], vz])
    if not np.all(np.isfinite(out)):  # belt and braces: nothing non-finite ever leaves
        out = np.zeros(3)
        non_finite = True
    return SetpointCheck(out, non_finite, speed_limited, fenced)


def _toward_limit(d_m: float, a_m_s2: float, lookahead_s: float) -> float:
    """Velocity bound toward an edge d_m away: sqrt(2·a·d) inside, −overshoot/lookahead beyond."""
    if d_m >= 0:
        return math.sqrt(2.0 * a_m_s2 * d_m)
    return d_m / lookahead_s

"""Validate SET_POSITION_TARGET_LOCAL_NED into a per-axis setpoint in the field frame (ENU)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import RejectedMessage

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_LOCAL_OFFSET_NED = 7
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_OFFSET_NED = 9

IGNORE_PX, IGNORE_PY, IGNORE_PZ = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AX, IGNORE_AY, IGNORE_AZ = 64, 128, 256
FORCE_SET = 512
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048

MAX_SETPOINT_SPEED_M_S = 50.0
"""Velocity components beyond this are rejected as garbage (the vehicle limit is far lower)."""
MAX_SETPOINT_DISTANCE_M = 10_000.0
"""Position components farther than this from the origin are rejected."""


@dataclass(frozen=True)
class Setpoint:
    """An accepted offboard setpoint, per axis, in the field frame (x east, y north, z up)."""

    pos_m: np.ndarray
    """(3,) target position; NaN on axes without a position target."""
    vel_m_s: np.ndarray
    """(3,) target (or feed-forward) velocity; NaN on axes without one."""
    yaw_rad: float
    """Target heading (rad, 0 = north, clockwise), NaN if not given."""
    yaw_rate_rad_s: float
    """Target yaw rate (rad/s), NaN if not given."""


def parse_local_ned(msg, pos_m: np.ndarray, yaw_rad: float) -> Setpoint:
    """Turn a SET_POSITION_TARGET_LOCAL_NED into a Setpoint, or raise RejectedMessage.

    ``pos_m`` / ``yaw_rad`` are the vehicle's current position estimate and heading, used for
    offset and body frames.
    """
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    if frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_OFFSET_NED, MAV_FRAME_BODY_NED,
                     MAV_FRAME_BODY_OFFSET_NED):
        raise RejectedMessage(f"setpoint frame {frame} not supported")
    if mask & FORCE_SET:
        raise RejectedMessage("force setpoints not supported")
    use_p = [not (mask & b) for b in (IGNORE_PX, IGNORE_PY, IGNORE_PZ)]
    use_v = [not (mask & b) for b in (IGNORE_VX, IGNORE_VY, IGNORE_VZ)]
    use_a = [not (mask & b) for b in (IGNORE_AX, IGNORE_AY, IGNORE_AZ)]
    use_yaw = not (mask & IGNORE_YAW)
    use_yaw_rate = not (mask & IGNORE_YAW_RATE)
    if any(use_a[i] and not (use_p[i] or use_v[i]) for i in range(3)):
        raise RejectedMessage(f"acceleration-only setpoints not supported (type_mask 0x{mask:04X})")
    if not (any(use_p) or any(use_v)):
        raise RejectedMessage(f"setpoint without position or velocity (type_mask 0x{mask:04X})")
    p_ned = (msg.x, msg.y, msg.z)
    v_ned = (msg.vx, msg.vy, msg.vz)
    for i in range(3):
        if use_p[i] and not (math.isfinite(p_ned[i]) and abs(p_ned[i]) <= MAX_SETPOINT_DISTANCE_M):
            raise RejectedMessage(f"setpoint position {'xyz'[i]}={p_ned[i]} not finite or out of range")
        if use_v[i] and not (math.isfinite(v_ned[i]) and abs(v_ned[i]) <= MAX_SETPOINT_SPEED_M_S):
            raise RejectedMessage(f"setpoint velocity v{'xyz'[i]}={v_ned[i]} not finite or out of range")
    if use_yaw and not (math.isfinite(msg.yaw) and abs(msg.yaw) <= 4 * math.pi):
        raise RejectedMessage(f"setpoint yaw={msg.yaw} not finite or out of range")
    if use_yaw_rate and not (math.isfinite(msg.yaw_rate) and abs(msg.yaw_rate) <= 20.0):
        raise RejectedMessage(f"setpoint yaw_rate={msg.yaw_rate} not finite or out of range")
    # NED -> ENU (x east = NED y, y north = NED x, z up = -NED z)
    p = np.array([p_ned[1], p_ned[0], -p_ned[2]], dtype=float)
    v = np.array([v_ned[1], v_ned[0], -v_ned[2]], dtype=float)
    up = np.array([use_p[1], use_p[0], use_p[2]])
    uv = np.array([use_v[1], use_v[0], use_v[2]])
    if frame in (MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED):
        # body frame: x forward, y right -> rotate by heading (yaw from north, clockwise)
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        fwd, right = p_ned[0], p_ned[1]
        p[:2] = [fwd * s + right * c, fwd * c - right * s]
        fwd, right = v_ned[0], v_ned[1]
        v[:2] = [fwd * s + right * c, fwd * c - right * s]
        if up[0] != up[1] or uv[0] != uv[1]:
            raise RejectedMessage("body-frame setpoints need both horizontal axes")
    if frame != MAV_FRAME_LOCAL_NED:
        p = p + pos_m  # offsets from the current position
    p = np.where(up, p, np.nan)
    v = np.where(uv, v, np.nan)
    return Setpoint(pos_m=p, vel_m_s=v,
                    yaw_rad=float(msg.yaw) if use_yaw else math.nan,
                    yaw_rate_rad_s=float(msg.yaw_rate) if use_yaw_rate else math.nan)


MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6


class _LocalView:
    """SET_POSITION_TARGET_GLOBAL_INT seen as a LOCAL_NED setpoint (positions converted)."""

    def __init__(self, msg, x_north: float, y_east: float, z_down: float):
        self.type_mask, self.coordinate_frame = msg.type_mask, MAV_FRAME_LOCAL_NED
        self.x, self.y, self.z = x_north, y_east, z_down
        self.vx, self.vy, self.vz = msg.vx, msg.vy, msg.vz
        self.yaw, self.yaw_rate = msg.yaw, msg.yaw_rate


def parse_global_int(msg, origin, pos_m: np.ndarray, yaw_rad: float) -> Setpoint:
    """SET_POSITION_TARGET_GLOBAL_INT (frames GLOBAL_INT 5: alt AMSL, GLOBAL_RELATIVE_ALT_INT 6:
    alt above home) -> Setpoint in the field frame, or raise RejectedMessage."""
    frame = int(msg.coordinate_frame)
    if frame not in (MAV_FRAME_GLOBAL_INT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        raise RejectedMessage(f"global setpoint frame {frame} not supported")
    lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
    if not (abs(lat) <= 90 and abs(lon) <= 180 and math.isfinite(msg.alt)):
        raise RejectedMessage(f"global setpoint lat/lon/alt {lat}, {lon}, {msg.alt} invalid")
    x, y, z = origin.to_local(lat, lon, msg.alt if frame == MAV_FRAME_GLOBAL_INT else msg.alt + origin.alt_m)
    return parse_local_ned(_LocalView(msg, y, x, -z), pos_m, yaw_rad)

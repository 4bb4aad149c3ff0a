"""Flight-mode and landed-state names from HEARTBEAT / EXTENDED_SYS_STATE fields (PX4, ArduCopter).

The numbers come from the MAVLink contract (``comms.mavlink``); this module only names them the
way QGroundControl shows them.
"""
from __future__ import annotations

from comms.mavlink import (ARDU_GUIDED, ArduCopterMode, Px4AutoSubMode, Px4MainMode, enum_name,
                           px4_mode_parts)
from comms.mavlink.enums import (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_GENERIC,
                                 MAV_AUTOPILOT_PX4, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)

__all__ = ["mode_name", "landed_state_name", "is_offboard"]


def _named(enum_cls, value: int) -> str | None:
    try:
        return enum_cls(value).name
    except ValueError:
        return None


def mode_name(autopilot: int, base_mode: int, custom_mode: int) -> str:
    """Human mode name as QGroundControl shows it (e.g. ``AUTO.LOITER``, ``OFFBOARD``, ``GUIDED``)."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return "UNKNOWN" if autopilot == MAV_AUTOPILOT_GENERIC else f"BASE_{base_mode & 0x7F:02x}"
    if autopilot == MAV_AUTOPILOT_PX4:
        main, sub = px4_mode_parts(custom_mode)
        if main == Px4MainMode.AUTO:
            return f"AUTO.{_named(Px4AutoSubMode, sub) or str(sub)}"
        return _named(Px4MainMode, main) or f"MODE{main}"
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return _named(ArduCopterMode, custom_mode) or f"MODE{custom_mode}"
    return f"MODE{custom_mode}"


def is_offboard(autopilot: int, custom_mode: int) -> bool:
    """True while the vehicle flies on the companion computer's setpoints (PX4 OFFBOARD, Ardu GUIDED)."""
    if autopilot == MAV_AUTOPILOT_PX4:
        return px4_mode_parts(custom_mode)[0] == Px4MainMode.OFFBOARD
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return custom_mode == ARDU_GUIDED
    return False


def landed_state_name(code: int) -> str:
    """MAV_LANDED_STATE name without its prefix (``ON_GROUND``), ``STATE<n>`` when unknown."""
    return enum_name("MAV_LANDED_STATE", int(code)) or f"STATE{code}"

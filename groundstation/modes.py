"""Flight-mode and landed-state names from HEARTBEAT / EXTENDED_SYS_STATE fields (PX4, ArduCopter)."""
from __future__ import annotations

__all__ = ["mode_name", "landed_state_name", "is_offboard", "PX4_MAIN", "PX4_AUTO_SUB", "ARDU_COPTER"]

PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
            7: "STABILIZED", 8: "RATTITUDE", 9: "TERMINATION"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                8: "FOLLOW", 9: "PRECLAND"}
ARDU_COPTER = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
               6: "RTL", 7: "CIRCLE", 9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS",
               21: "SMART_RTL"}
LANDED = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}
_PX4 = 12
_ARDU = 3


def mode_name(autopilot: int, base_mode: int, custom_mode: int) -> str:
    """Human mode name as QGroundControl shows it (e.g. ``AUTO.LOITER``, ``OFFBOARD``, ``GUIDED``)."""
    if not base_mode & 1:  # custom mode not enabled
        return "UNKNOWN" if autopilot == 0 else f"BASE_{base_mode & 0x7F:02x}"
    if autopilot == _PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        name = PX4_MAIN.get(main, f"MODE{main}")
        if main == 4:
            return f"AUTO.{PX4_AUTO_SUB.get(sub, str(sub))}"
        return name
    if autopilot == _ARDU:
        return ARDU_COPTER.get(custom_mode, f"MODE{custom_mode}")
    return f"MODE{custom_mode}"


def is_offboard(autopilot: int, custom_mode: int) -> bool:
    """True while the vehicle flies on the companion computer's setpoints (PX4 OFFBOARD, Ardu GUIDED)."""
    if autopilot == _PX4:
        return (custom_mode >> 16) & 0xFF == 6
    if autopilot == _ARDU:
        return custom_mode == 4
    return False


def landed_state_name(code: int) -> str:
    return LANDED.get(int(code), f"STATE{code}")

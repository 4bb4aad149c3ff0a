"""What the simulated vehicles do in each flight mode, and how the two personalities number them.

The numbers are the MAVLink contract's (``comms.mavlink.modes``); this module only maps them to
the personality-neutral ``FlightMode`` the simulator executes.
"""

from __future__ import annotations

from enum import Enum

from comms.mavlink import ArduCopterMode, Px4AutoSubMode, Px4MainMode, px4_custom_mode, px4_mode_parts


class FlightMode(Enum):
    """Personality-neutral flight behaviour the simulator executes."""

    MANUAL = "MANUAL"  # no RC in simulation: behaves like position hold in the air
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    READY = "READY"
    TAKEOFF = "TAKEOFF"
    HOLD = "HOLD"
    MISSION = "MISSION"
    RTL = "RTL"
    LAND = "LAND"
    OFFBOARD = "OFFBOARD"  # PX4 OFFBOARD / ArduPilot GUIDED
    BRAKE = "BRAKE"


# --- PX4: custom_mode = (main << 16) | (sub << 24) -------------------------------------------
_MAIN, _SUB = Px4MainMode, Px4AutoSubMode
_PX4_TO_MODE = {
    (_MAIN.MANUAL, 0): FlightMode.MANUAL,
    (_MAIN.ALTCTL, 0): FlightMode.ALTCTL,
    (_MAIN.POSCTL, 0): FlightMode.POSCTL,
    (_MAIN.AUTO, _SUB.READY): FlightMode.READY,
    (_MAIN.AUTO, _SUB.TAKEOFF): FlightMode.TAKEOFF,
    (_MAIN.AUTO, _SUB.LOITER): FlightMode.HOLD,
    (_MAIN.AUTO, _SUB.MISSION): FlightMode.MISSION,
    (_MAIN.AUTO, _SUB.RTL): FlightMode.RTL,
    (_MAIN.AUTO, _SUB.LAND): FlightMode.LAND,
    (_MAIN.OFFBOARD, 0): FlightMode.OFFBOARD,
}
_MODE_TO_PX4 = {v: k for k, v in _PX4_TO_MODE.items()}
_MODE_TO_PX4[FlightMode.BRAKE] = (_MAIN.AUTO, _SUB.LOITER)


def px4_mode_custom(mode: FlightMode) -> int:
    """PX4 HEARTBEAT custom_mode of ``mode``."""
    return px4_custom_mode(*_MODE_TO_PX4[mode])


def px4_mode_from_parts(main: int, sub: int) -> FlightMode | None:
    """Mode for DO_SET_MODE param2 (main) / param3 (sub); AUTO without sub means LOITER."""
    if main == _MAIN.AUTO and sub == 0:
        sub = _SUB.LOITER
    if main != _MAIN.AUTO:
        sub = 0
    return _PX4_TO_MODE.get((main, sub))


def px4_mode_from_custom(custom_mode: int) -> FlightMode | None:
    return px4_mode_from_parts(*px4_mode_parts(custom_mode))


# --- ArduPilot Copter: custom_mode = mode number ------------------------------------------------
_ARDU_TO_MODE = {
    ArduCopterMode.STABILIZE: FlightMode.MANUAL,
    ArduCopterMode.ALT_HOLD: FlightMode.ALTCTL,
    ArduCopterMode.AUTO: FlightMode.MISSION,
    ArduCopterMode.GUIDED: FlightMode.OFFBOARD,
    ArduCopterMode.LOITER: FlightMode.HOLD,
    ArduCopterMode.RTL: FlightMode.RTL,
    ArduCopterMode.LAND: FlightMode.LAND,
    ArduCopterMode.POSHOLD: FlightMode.POSCTL,
    ArduCopterMode.BRAKE: FlightMode.BRAKE,
}
_MODE_TO_ARDU = {v: k for k, v in _ARDU_TO_MODE.items()}
_MODE_TO_ARDU[FlightMode.TAKEOFF] = ArduCopterMode.GUIDED  # GUIDED takeoff
_MODE_TO_ARDU[FlightMode.READY] = ArduCopterMode.STABILIZE


def ardu_custom_mode(mode: FlightMode) -> int:
    return int(_MODE_TO_ARDU[mode])


def ardu_mode_from_number(number: int) -> FlightMode | None:
    return _ARDU_TO_MODE.get(number)

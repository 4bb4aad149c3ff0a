"""Flight-mode numbers of the two personalities (PX4 and ArduPilot Copter)."""

from __future__ import annotations

from enum import Enum

# --- PX4: custom_mode = (main << 16) | (sub << 24) -------------------------------------------
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7

PX4_SUB_READY = 1
PX4_SUB_TAKEOFF = 2
PX4_SUB_LOITER = 3
PX4_SUB_MISSION = 4
PX4_SUB_RTL = 5
PX4_SUB_LAND = 6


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


_PX4_TO_MODE = {
    (PX4_MAIN_MANUAL, 0): FlightMode.MANUAL,
    (PX4_MAIN_ALTCTL, 0): FlightMode.ALTCTL,
    (PX4_MAIN_POSCTL, 0): FlightMode.POSCTL,
    (PX4_MAIN_AUTO, PX4_SUB_READY): FlightMode.READY,
    (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF): FlightMode.TAKEOFF,
    (PX4_MAIN_AUTO, PX4_SUB_LOITER): FlightMode.HOLD,
    (PX4_MAIN_AUTO, PX4_SUB_MISSION): FlightMode.MISSION,
    (PX4_MAIN_AUTO, PX4_SUB_RTL): FlightMode.RTL,
    (PX4_MAIN_AUTO, PX4_SUB_LAND): FlightMode.LAND,
    (PX4_MAIN_OFFBOARD, 0): FlightMode.OFFBOARD,
}
_MODE_TO_PX4 = {v: k for k, v in _PX4_TO_MODE.items()}
_MODE_TO_PX4[FlightMode.BRAKE] = (PX4_MAIN_AUTO, PX4_SUB_LOITER)


def px4_custom_mode(mode: FlightMode) -> int:
    main, sub = _MODE_TO_PX4[mode]
    return (main << 16) | (sub << 24)


def px4_mode_from_parts(main: int, sub: int) -> FlightMode | None:
    """Mode for DO_SET_MODE param2 (main) / param3 (sub); AUTO without sub means LOITER."""
    if main == PX4_MAIN_AUTO and sub == 0:
        sub = PX4_SUB_LOITER
    if main != PX4_MAIN_AUTO:
        sub = 0
    return _PX4_TO_MODE.get((main, sub))


def px4_mode_from_custom(custom_mode: int) -> FlightMode | None:
    return px4_mode_from_parts((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


# --- ArduPilot Copter: custom_mode = mode number ------------------------------------------------
ARDU_STABILIZE = 0
ARDU_ALT_HOLD = 2
ARDU_AUTO = 3
ARDU_GUIDED = 4
ARDU_LOITER = 5
ARDU_RTL = 6
ARDU_LAND = 9
ARDU_POSHOLD = 16
ARDU_BRAKE = 17

_ARDU_TO_MODE = {
    ARDU_STABILIZE: FlightMode.MANUAL,
    ARDU_ALT_HOLD: FlightMode.ALTCTL,
    ARDU_AUTO: FlightMode.MISSION,
    ARDU_GUIDED: FlightMode.OFFBOARD,
    ARDU_LOITER: FlightMode.HOLD,
    ARDU_RTL: FlightMode.RTL,
    ARDU_LAND: FlightMode.LAND,
    ARDU_POSHOLD: FlightMode.POSCTL,
    ARDU_BRAKE: FlightMode.BRAKE,
}
_MODE_TO_ARDU = {v: k for k, v in _ARDU_TO_MODE.items()}
_MODE_TO_ARDU[FlightMode.TAKEOFF] = ARDU_GUIDED  # GUIDED takeoff
_MODE_TO_ARDU[FlightMode.READY] = ARDU_STABILIZE


def ardu_custom_mode(mode: FlightMode) -> int:
    return _MODE_TO_ARDU[mode]


def ardu_mode_from_number(number: int) -> FlightMode | None:
    return _ARDU_TO_MODE.get(number)

"""Flight-mode numbers of the two flight stacks, once (DESIGN.md §5).

PX4 (HEARTBEAT autopilot 12): ``custom_mode = (main << 16) | (sub << 24)``; the sub mode is only
meaningful under AUTO. Values as in PX4's ``px4_custom_mode.h``.
ArduPilot Copter (autopilot 3): ``custom_mode`` is the mode number (ArduCopter ``mode.h``).
pymavlink's common dialect carries neither table, so it is written here and everybody
(the simulator, the agent's flight stacks, the ground station's names) imports it.
"""
from __future__ import annotations

from enum import IntEnum

__all__ = ["Px4MainMode", "Px4AutoSubMode", "ArduCopterMode", "px4_custom_mode", "px4_mode_parts",
           "PX4_AUTO_LOITER", "PX4_OFFBOARD", "ARDU_GUIDED", "ARDU_LOITER"]


class Px4MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE_*."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8
    SIMPLE = 9
    TERMINATION = 10


class Px4AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO_* (sub modes of AUTO)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    """PX4's "Hold"."""
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW = 8
    PRECLAND = 9
    VTOL_TAKEOFF = 10


class ArduCopterMode(IntEnum):
    """ArduCopter flight-mode numbers (HEARTBEAT custom_mode)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT / SET_MODE custom_mode of a PX4 (main, sub) pair."""
    return (int(main) << 16) | (int(sub) << 24)


def px4_mode_parts(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF


PX4_OFFBOARD = px4_custom_mode(Px4MainMode.OFFBOARD)
"""custom_mode of PX4 OFFBOARD."""
PX4_AUTO_LOITER = px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
"""custom_mode of PX4 AUTO.LOITER (Hold)."""
ARDU_GUIDED = int(ArduCopterMode.GUIDED)
"""custom_mode of ArduCopter GUIDED (the companion computer's mode)."""
ARDU_LOITER = int(ArduCopterMode.LOITER)
"""custom_mode of ArduCopter LOITER (its hold)."""

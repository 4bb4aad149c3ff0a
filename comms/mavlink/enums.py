"""MAVLink enum values the stack uses, taken from pymavlink's generated ``common`` dialect.

Nobody in the tree types these numbers by hand: import them from here (or ``comms.mavlink``).
pymavlink's ``common`` module is the same common.xml our own dialect (``comms.dialect``)
includes, so the values are the ones on the wire; it is used here because it imports in a
fraction of the time of the full generated dialect.
"""
from __future__ import annotations

from pymavlink.dialects.v20 import common as _common
from pymavlink.dialects.v20.common import (  # noqa: F401  (re-exported)
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_GENERIC,
    MAV_AUTOPILOT_INVALID,
    MAV_AUTOPILOT_PX4,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_LOITER_UNLIM,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_COMP_ID_AUTOPILOT1,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_FRAME_LOCAL_NED,
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_LANDING,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_LANDED_STATE_TAKEOFF,
    MAV_LANDED_STATE_UNDEFINED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_IN_PROGRESS,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    MAV_SEVERITY_CRITICAL,
    MAV_SEVERITY_EMERGENCY,
    MAV_SEVERITY_INFO,
    MAV_SEVERITY_NOTICE,
    MAV_SEVERITY_WARNING,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    MAV_SYS_STATUS_SENSOR_GPS,
    MAV_TYPE_GCS,
    MAV_TYPE_GENERIC,
    MAV_TYPE_ONBOARD_CONTROLLER,
    MAV_TYPE_QUADROTOR,
)

__all__ = [
    "MAV_AUTOPILOT_ARDUPILOTMEGA", "MAV_AUTOPILOT_GENERIC", "MAV_AUTOPILOT_INVALID", "MAV_AUTOPILOT_PX4",
    "MAV_CMD_COMPONENT_ARM_DISARM", "MAV_CMD_DO_SET_MODE", "MAV_CMD_NAV_LAND", "MAV_CMD_NAV_LOITER_UNLIM",
    "MAV_CMD_NAV_RETURN_TO_LAUNCH", "MAV_CMD_NAV_TAKEOFF", "MAV_CMD_REQUEST_MESSAGE",
    "MAV_CMD_SET_MESSAGE_INTERVAL", "MAV_COMP_ID_AUTOPILOT1", "MAV_COMP_ID_ONBOARD_COMPUTER",
    "MAV_FRAME_LOCAL_NED",
    "MAV_LANDED_STATE_IN_AIR", "MAV_LANDED_STATE_LANDING", "MAV_LANDED_STATE_ON_GROUND",
    "MAV_LANDED_STATE_TAKEOFF", "MAV_LANDED_STATE_UNDEFINED", "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED",
    "MAV_MODE_FLAG_SAFETY_ARMED", "MAV_RESULT_ACCEPTED", "MAV_RESULT_DENIED", "MAV_RESULT_FAILED",
    "MAV_RESULT_IN_PROGRESS", "MAV_RESULT_TEMPORARILY_REJECTED", "MAV_RESULT_UNSUPPORTED",
    "MAV_SEVERITY_CRITICAL", "MAV_SEVERITY_EMERGENCY", "MAV_SEVERITY_INFO", "MAV_SEVERITY_NOTICE",
    "MAV_SEVERITY_WARNING", "MAV_STATE_ACTIVE", "MAV_STATE_CRITICAL", "MAV_STATE_STANDBY",
    "MAV_SYS_STATUS_SENSOR_GPS", "MAV_TYPE_GCS", "MAV_TYPE_GENERIC", "MAV_TYPE_ONBOARD_CONTROLLER",
    "MAV_TYPE_QUADROTOR", "enum_name",
]


def enum_name(enum: str, value: int) -> str | None:
    """pymavlink's name of ``value`` in ``enum`` without the enum prefix, e.g.
    ``enum_name("MAV_LANDED_STATE", 1) == "ON_GROUND"``; None for a value the enum lacks."""
    entries = _common.enums.get(enum, {})
    entry = entries.get(int(value))
    if entry is None or entry.name.endswith("_ENUM_END"):
        return None
    return entry.name[len(enum) + 1:] if entry.name.startswith(enum + "_") else entry.name

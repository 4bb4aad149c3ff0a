"""The two flight stacks the agent flies, as data: mode numbers, arming/takeoff rules, timeouts.

Chosen from the ``autopilot`` field of the vehicle's HEARTBEAT (DESIGN §5): 12 = PX4
(OFFBOARD), 3 = ArduPilot Copter (GUIDED). Everything stack-specific the flight sequence needs
is here, so the sequence itself is written once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from comms.mavlink import ArduCopterMode, Px4AutoSubMode, Px4MainMode, px4_mode_parts
from comms.mavlink.enums import MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4

from .errors import UnsupportedAutopilot

__all__ = ["FlightStack", "PX4", "ARDUPILOT", "stack_for"]

# the modes the flight sequence uses, by its names; the numbers are comms.mavlink's
_M, _S = Px4MainMode, Px4AutoSubMode
_PX4 = {"manual": (_M.MANUAL, 0), "altctl": (_M.ALTCTL, 0), "posctl": (_M.POSCTL, 0),
        "ready": (_M.AUTO, _S.READY), "takeoff": (_M.AUTO, _S.TAKEOFF), "hold": (_M.AUTO, _S.LOITER),
        "mission": (_M.AUTO, _S.MISSION), "rtl": (_M.AUTO, _S.RTL), "land": (_M.AUTO, _S.LAND),
        "offboard": (_M.OFFBOARD, 0)}
_ARDU = {m.name.lower(): m for m in (ArduCopterMode.STABILIZE, ArduCopterMode.ALT_HOLD,
                                     ArduCopterMode.AUTO, ArduCopterMode.GUIDED, ArduCopterMode.LOITER,
                                     ArduCopterMode.RTL, ArduCopterMode.LAND, ArduCopterMode.POSHOLD,
                                     ArduCopterMode.BRAKE)}


@dataclass(frozen=True)
class FlightStack:
    """What differs between PX4 and ArduPilot for the agent."""

    name: str
    """"px4" or "ardupilot"."""
    autopilot: int
    """MAV_AUTOPILOT value in the vehicle's HEARTBEAT."""
    offboard_mode: str
    """Mode the D²OC loop flies in (PX4 OFFBOARD, ArduPilot GUIDED)."""
    hold_mode: str
    """Mode used for HOLD / the 'hold' end action (PX4 Hold, ArduPilot LOITER)."""
    guided_before_arm: bool
    """ArduPilot: switch to GUIDED before arming and taking off (GUIDED takeoff)."""
    takeoff_alt_param: str | None
    """Parameter NAV_TAKEOFF uses when it carries no altitude (PX4 MIS_TAKEOFF_ALT)."""
    takeoff_alt_in_command: bool
    """ArduPilot: NAV_TAKEOFF param7 is the altitude above home; PX4: NaN (use the parameter)."""
    setpoint_timeout_param: str
    """Vehicle parameter holding its setpoint timeout (PX4 COM_OF_LOSS_T, ArduPilot GUID_TIMEOUT)."""
    default_setpoint_timeout_s: float
    """Assumed setpoint timeout when the parameter cannot be read (s)."""
    needs_stream_requests: bool
    """ArduPilot: a new link gets only heartbeats until it asks for streams."""

    def mode_of(self, custom_mode: int) -> str:
        """Name of a HEARTBEAT custom_mode ("unknown(N)" when not known)."""
        if self.autopilot == MAV_AUTOPILOT_PX4:
            main, sub = px4_mode_parts(custom_mode)
            for name, (m, s) in _PX4.items():
                if m == main and (s == sub or (main != _M.AUTO and s == 0)):
                    return name
            return f"unknown({main}/{sub})"
        for name, number in _ARDU.items():
            if number == custom_mode:
                return name
        return f"unknown({custom_mode})"

    def do_set_mode_params(self, mode: str) -> list[float]:
        """The seven COMMAND_LONG params of MAV_CMD_DO_SET_MODE (176) for ``mode``."""
        if self.autopilot == MAV_AUTOPILOT_PX4:
            main, sub = _PX4[mode]
            return [1.0, float(main), float(sub), 0.0, 0.0, 0.0, 0.0]
        return [1.0, float(_ARDU[mode]), 0.0, 0.0, 0.0, 0.0, 0.0]

    def takeoff_params(self, alt_m: float) -> list[float]:
        """The seven params of MAV_CMD_NAV_TAKEOFF (22)."""
        nan = math.nan
        if self.takeoff_alt_in_command:
            return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(alt_m)]
        return [nan, 0.0, 0.0, nan, nan, nan, nan]

    def end_mode(self, action: str) -> str:
        """Mode of an end action ('land', 'rtl', 'hold')."""
        return {"land": "land", "rtl": "rtl", "hold": self.hold_mode}[action]


PX4 = FlightStack(name="px4", autopilot=MAV_AUTOPILOT_PX4, offboard_mode="offboard",
                  hold_mode="hold", guided_before_arm=False, takeoff_alt_param="MIS_TAKEOFF_ALT",
                  takeoff_alt_in_command=False, setpoint_timeout_param="COM_OF_LOSS_T",
                  default_setpoint_timeout_s=1.0, needs_stream_requests=False)
ARDUPILOT = FlightStack(name="ardupilot", autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
                        offboard_mode="guided", hold_mode="loiter", guided_before_arm=True,
                        takeoff_alt_param=None, takeoff_alt_in_command=True,
                        setpoint_timeout_param="GUID_TIMEOUT", default_setpoint_timeout_s=3.0,
                        needs_stream_requests=True)


def stack_for(autopilot: int) -> FlightStack:
    """The stack of a HEARTBEAT autopilot value; UnsupportedAutopilot otherwise."""
    if autopilot == MAV_AUTOPILOT_PX4:
        return PX4
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    raise UnsupportedAutopilot(f"vehicle HEARTBEAT autopilot {autopilot} is neither PX4 "
                               f"({MAV_AUTOPILOT_PX4}) nor ArduPilot ({MAV_AUTOPILOT_ARDUPILOTMEGA})")

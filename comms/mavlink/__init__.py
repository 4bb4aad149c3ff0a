"""The MAVLink contract, once: flight-mode tables, the robust decoder, enum values.

The dialect itself (common.xml plus our GAS_FOOTPRINT sensor message) is ``comms.dialect``;
everything else a MAVLink user of this stack needs that is not in pymavlink lives here:

- ``modes``: PX4 main/sub and ArduCopter mode numbers (``Px4MainMode``, ``Px4AutoSubMode``,
  ``ArduCopterMode``, ``px4_custom_mode``, ``px4_mode_parts``);
- ``decoder``: ``MavDecoder`` (bytes in, good messages out, ``DecodeStats`` counters);
- ``enums``: the MAV_* values we use, from pymavlink's common dialect (``enum_name`` for names).
"""
from __future__ import annotations

from . import enums
from .decoder import DecodeStats, MavDecoder, bad_data_reason
from .enums import enum_name
from .modes import (ARDU_GUIDED, ARDU_LOITER, PX4_AUTO_LOITER, PX4_OFFBOARD, ArduCopterMode,
                    Px4AutoSubMode, Px4MainMode, px4_custom_mode, px4_mode_parts)

__all__ = ["enums", "DecodeStats", "MavDecoder", "bad_data_reason", "enum_name", "ArduCopterMode",
           "Px4AutoSubMode", "Px4MainMode", "px4_custom_mode", "px4_mode_parts", "PX4_OFFBOARD",
           "PX4_AUTO_LOITER", "ARDU_GUIDED", "ARDU_LOITER"]

"""Constants and small types shared by the vehicle state machine modules."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from comms.dialect import load_mavlink

from .telemetry import BUILDERS

mavlink = load_mavlink()

LINKS = ("api", "gcs")
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
SEV_EMERGENCY, SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 0, 2, 4, 5, 6
GROUND_Z_M = 0.02
FORCE_MAGIC = 21196

# message-id -> telemetry stream name (for SET_MESSAGE_INTERVAL / REQUEST_MESSAGE)
STREAM_IDS = {getattr(mavlink, f"MAVLINK_MSG_ID_{name}"): name for name in BUILDERS}
GAS_FOOTPRINT_STREAM = "GAS_FOOTPRINT"
STREAM_IDS[mavlink.MAVLINK_MSG_ID_GAS_FOOTPRINT] = GAS_FOOTPRINT_STREAM


@dataclass(frozen=True)
class Out:
    """A message the vehicle wants to send; ``link`` None means every link."""

    link: str | None
    msg: Any


SensorFn = Callable[[np.ndarray], Any]
"""Reads the gas sensor at a TRUE position (3,); returns an object with offsets_m and values."""

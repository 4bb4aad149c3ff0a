"""Constants and small types shared by the vehicle state machine modules (imports none of them)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from comms.dialect import load_mavlink

mavlink = load_mavlink()

LINKS = ("api", "gcs")
GROUND_Z_M = 0.02
FORCE_MAGIC = 21196
"""COMPONENT_ARM_DISARM param2 that forces arming/disarming (PX4 and ArduPilot)."""


@dataclass(frozen=True)
class Out:
    """A message the vehicle wants to send; ``link`` None means every link."""

    link: str | None
    msg: Any


SensorFn = Callable[[np.ndarray], Any]
"""Reads the gas sensor at a TRUE position (3,); returns an object with offsets_m and values."""

"""What every sensor adapter hands the agent: frames of readings in the agent's terms.

A ``SensorFrame`` is one measurement instant in **vehicle time** (the mission clock, seconds since
the vehicle booted) with K readings: either offsets from the vehicle's position at that instant
(the footprint payload: K points around the vehicle; a point sensor: one reading at offset 0), or
positions already placed in the mission frame (a replayed log that carries them). Values are in
the D²OC core's unit (density per m², as ``onboard.core.Readings``).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["SensorFrame", "SensorAdapter", "BadLines"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SensorFrame:
    t_s: float
    """Vehicle time of the measurement (s), before the configured latency is subtracted."""
    values: np.ndarray
    """(K,) readings (density per m², after the adapter's calibration)."""
    offsets_m: np.ndarray
    """(K, 2) east, north offsets from the vehicle position at ``t_s`` (m)."""
    positions_m: np.ndarray | None = None
    """(K, 2) positions already placed in the mission frame (m); None = place by the history."""


class SensorAdapter(Protocol):
    """One source of gas readings. ``read`` never blocks and never raises on bad input."""

    kind: str
    """"footprint", "udp", "serial" or "replay" (the summary and the logs name it)."""
    placement: str
    """How frames are placed on the position history: "nearest" (the footprint frames, as
    before the adapters existed) or "interpolate" (time-stamped point readings)."""

    def stream_requests(self) -> dict[int, float]:
        """MAVLink streams (message id -> Hz) this adapter needs from the vehicle."""
        ...

    def read(self, vehicle_time_s: float) -> list[SensorFrame]:
        """Frames that arrived since the last call, in vehicle time."""
        ...

    def close(self) -> None: ...


class BadLines:
    """Counts rejected input per kind; logs the first of each kind as one warning line."""

    def __init__(self, source: str, sysid: int):
        self.source = source
        self.sysid = sysid
        self.counts: dict[str, int] = {}

    def bad(self, kind: str, line: bytes | str, detail: str = "") -> None:
        n = self.counts.get(kind, 0) + 1
        self.counts[kind] = n
        if n == 1:
            text = line if isinstance(line, str) else line.decode("ascii", "replace")
            text = text.strip()[:80]
            log.warning("agent %d: sensor %s: bad line (%s%s): %r; further %s lines are counted, not logged",
                        self.sysid, self.source, kind, f": {detail}" if detail else "", text, kind)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

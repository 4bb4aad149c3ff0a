"""The simulator's gas payload: GAS_FOOTPRINT frames reassembled by the vehicle link.

Behaviour as before the adapters: at each D²OC step the newest complete frame is used (older
ones are discarded) and placed at the nearest position of the history, plus its offsets.
"""
from __future__ import annotations

import numpy as np

from comms.dialect import GAS_FOOTPRINT_ID

from ..link import VehicleLink
from .base import SensorFrame

__all__ = ["FootprintAdapter", "GAS_FOOTPRINT_ID"]



class FootprintAdapter:
    kind = "footprint"
    placement = "nearest"

    def __init__(self, link: VehicleLink, rate_hz: float):
        self.link = link
        self.rate_hz = float(rate_hz)

    def stream_requests(self) -> dict[int, float]:
        return {GAS_FOOTPRINT_ID: self.rate_hz}

    def read(self, vehicle_time_s: float) -> list[SensorFrame]:
        frame = self.link.take_frame()  # the newest complete frame; older ones are discarded
        if frame is None:
            return []
        return [SensorFrame(frame.time_usec / 1e6, np.asarray(frame.values, float),
                            np.asarray(frame.offsets_m, float).reshape(-1, 2))]

    def close(self) -> None:
        pass

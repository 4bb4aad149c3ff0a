"""Gas sensor adapters: where the agent's readings come from (docs/ONBOARD.md, "Sensors").

``SensorConfig`` (``--sensor`` and friends) picks one adapter: the simulator's GAS_FOOTPRINT
stream (``FootprintAdapter``), a line-protocol point / open-path sensor over UDP or serial
(``LineSensorAdapter``), or a CSV replay (``ReplayAdapter``). ``SensorFeed`` places their
time-stamped readings on the vehicle's position history and watches for silence.
"""
from .base import BadLines, SensorAdapter, SensorFrame
from .config import SensorConfig, SensorUrl, parse_sensor_url
from .feed import SensorFeed, make_adapter
from .footprint import GAS_FOOTPRINT_ID, FootprintAdapter
from .history import PositionHistory
from .lines import LineError, LineSensorAdapter, SerialLineSource, UdpLineSource, parse_line
from .replay import ReplayAdapter

__all__ = ["BadLines", "SensorAdapter", "SensorFrame", "SensorConfig", "SensorUrl", "parse_sensor_url",
           "SensorFeed", "make_adapter", "GAS_FOOTPRINT_ID", "FootprintAdapter", "PositionHistory",
           "LineError", "LineSensorAdapter", "SerialLineSource", "UdpLineSource", "parse_line",
           "ReplayAdapter"]

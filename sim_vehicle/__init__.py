"""sim_vehicle: the simulated world and a SITL-style multi-vehicle MAVLink simulator.

Light to import: the configuration names load eagerly; the MAVLink state machines, the server
and the runner load on first use (they pull in the generated dialect module and asyncio).
"""

from __future__ import annotations

import importlib
from typing import Any

from .config import PortConfig, VehicleConfig
from .errors import ConfigError, ParamError, RejectedMessage, SimVehicleError
from .geo import GeoOrigin
from .modes import FlightMode

_LAZY = {
    "SimConfig": ".simcore", "SimCore": ".simcore",
    "ServerConfig": ".server", "SimServer": ".server",
    "ServerThread": ".runner",
    "Px4Vehicle": ".px4", "ArduVehicle": ".ardupilot",
    "VehicleEndpoint": ".endpoint", "Out": ".endpoint",
    "control_request": ".control",
    "build_parser": ".cli", "config_from_args": ".cli",
}

__all__ = ["PortConfig", "VehicleConfig", "GeoOrigin", "FlightMode", "ConfigError", "ParamError",
           "RejectedMessage", "SimVehicleError", *_LAZY]


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'sim_vehicle' has no attribute {name!r}")
    return getattr(importlib.import_module(mod, __name__), name)

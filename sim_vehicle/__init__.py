"""sim_vehicle: the simulated world and a SITL-style multi-vehicle MAVLink simulator.

Light to import (the world harness imports ``sim_vehicle.world`` without paying for MAVLink): the
package re-exports its configuration names only. The MAVLink machinery is imported from its
modules: ``sim_vehicle.simcore`` (SimConfig, SimCore), ``sim_vehicle.server`` (ServerConfig,
SimServer), ``sim_vehicle.runner`` (ServerThread), ``sim_vehicle.px4`` / ``sim_vehicle.ardupilot``
(the personalities), ``sim_vehicle.control`` (control_request), ``sim_vehicle.cli``,
``sim_vehicle.lockstep`` (LockstepClock; LockstepConfig is re-exported here).
"""

from __future__ import annotations

from .config import PortConfig, VehicleConfig
from .errors import ConfigError, ParamError, RejectedMessage, SimVehicleError
from .geo import GeoOrigin
from .lockstep import LockstepConfig

__all__ = ["PortConfig", "VehicleConfig", "GeoOrigin", "ConfigError", "ParamError",
           "RejectedMessage", "SimVehicleError", "LockstepConfig"]

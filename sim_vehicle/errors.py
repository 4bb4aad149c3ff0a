"""Errors of the simulator server and its MAVLink endpoints (subclass built-ins)."""


class SimVehicleError(Exception):
    """Base class of sim_vehicle's errors (outside the world module)."""


class ConfigError(SimVehicleError, ValueError):
    """A configuration value (CLI flag, option) is invalid; the message names the option."""


class ParamError(SimVehicleError, ValueError):
    """A PARAM_SET names an unknown parameter or carries an invalid value."""


class RejectedMessage(SimVehicleError, ValueError):
    """An incoming MAVLink message was rejected (wrong target, non-finite or out-of-range)."""

"""Errors of the ground station (subclass the built-in categories)."""
from __future__ import annotations

__all__ = ["GroundStationError", "ConfigError", "RecordingError", "CommandError", "LaunchError", "KernelGridError"]


class GroundStationError(Exception):
    """Base class of every ground-station error."""


class ConfigError(GroundStationError, ValueError):
    """A bad option or configuration value (names the option)."""


class RecordingError(GroundStationError, ValueError):
    """A recording (.tlog / zenoh log) is malformed or missing."""


class CommandError(GroundStationError, ValueError):
    """An operator command that cannot be sent (unknown action, unknown vehicle)."""


class LaunchError(GroundStationError, RuntimeError):
    """A process of the mission could not be started or failed."""


class KernelGridError(GroundStationError, ValueError):
    """A kernel-statistics message on another cell grid than the ground station's (another area or cell size)."""

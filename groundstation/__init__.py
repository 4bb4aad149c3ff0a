"""groundstation: swarm monitor, recorder, replay and mission launcher (the report is ``runs.report``).

Importing the package is light (no sockets, no aiohttp, no matplotlib); the parts load on use:
``groundstation.monitor.Monitor``, ``groundstation.state.SwarmState``, ``groundstation.recorder``,
``groundstation.replay.Replayer``, ``groundstation.mission``.
"""
from __future__ import annotations

from .errors import CommandError, ConfigError, GroundStationError, LaunchError, RecordingError

__all__ = ["CommandError", "ConfigError", "GroundStationError", "LaunchError", "RecordingError",
           "Monitor", "MonitorConfig", "SwarmState", "StateConfig", "TlogWriter", "ZenohLogWriter"]

_LAZY = {"Monitor": "monitor", "MonitorConfig": "monitor", "SwarmState": "state",
         "StateConfig": "state", "TlogWriter": "recorder", "ZenohLogWriter": "recorder"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'groundstation' has no attribute {name!r}")

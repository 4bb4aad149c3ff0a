"""groundstation: swarm monitor, recorder, report and mission launcher.

Importing the package is light (no sockets, no aiohttp, no matplotlib): it holds the error
classes; import the parts from their modules: ``groundstation.monitor.Monitor``,
``groundstation.state.SwarmState``, ``groundstation.recorder``, ``groundstation.replay.Replayer``,
``groundstation.report``, the launcher ``groundstation.mission.launch_mission`` and its parts in
``groundstation.launch``.
"""
from __future__ import annotations

from .errors import CommandError, ConfigError, GroundStationError, LaunchError, RecordingError

__all__ = ["CommandError", "ConfigError", "GroundStationError", "LaunchError", "RecordingError"]

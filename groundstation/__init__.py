"""groundstation: swarm monitor, recorder, replay and mission launcher (the report is ``runfolder.report``).

Importing the package is light (no sockets, no aiohttp, no matplotlib): it holds the error
classes; import the parts from their modules: ``groundstation.monitor.Monitor``,
``groundstation.state.SwarmState``, ``groundstation.recorder``, ``groundstation.replay.Replayer``,
the launcher ``groundstation.mission.launch_mission`` and its parts in
``groundstation.launch``.
"""
from __future__ import annotations

from .errors import CommandError, ConfigError, GroundStationError, LaunchError, RecordingError

__all__ = ["CommandError", "ConfigError", "GroundStationError", "LaunchError", "RecordingError"]

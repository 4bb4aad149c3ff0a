"""The sensor configuration of one agent (validated where defined; built from the CLI flags)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from ..errors import AgentConfigError

__all__ = ["SensorConfig", "SensorUrl", "parse_sensor_url", "TIME_BASES"]

TIME_BASES = ("vehicle", "sensor")


@dataclass(frozen=True)
class SensorUrl:
    kind: str
    """footprint, udp, serial or replay."""
    host: str = ""
    port: int = 0
    path: str = ""
    baud: int = 0


def parse_sensor_url(url: str) -> SensorUrl:
    """``footprint`` | ``udp://HOST:PORT`` (listen) | ``serial:///dev/ttyX[:BAUD]`` | ``replay:FILE.csv``."""
    u = url.strip()
    if u == "footprint":
        return SensorUrl("footprint")
    if u.startswith("udp://"):
        host, sep, port = u[len("udp://"):].rpartition(":")
        if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise AgentConfigError(f"--sensor {url!r}: udp needs udp://HOST:PORT (port 0..65535)")
        return SensorUrl("udp", host=host or "0.0.0.0", port=int(port))
    if u.startswith("serial://"):
        rest = u[len("serial://"):]
        path, sep, baud = rest.rpartition(":")
        if not sep or not baud.isdigit():
            path, baud = rest, "0"
        if not path.startswith("/"):
            raise AgentConfigError(f"--sensor {url!r}: serial needs serial:///dev/ttyX[:BAUD]")
        return SensorUrl("serial", path=path, baud=int(baud))
    if u.startswith("replay:"):
        path = u[len("replay:"):]
        path = path[2:] if path.startswith("//") else path
        if not path:
            raise AgentConfigError(f"--sensor {url!r}: replay needs replay:FILE.csv")
        return SensorUrl("replay", path=path)
    raise AgentConfigError(f"--sensor {url!r}: use footprint, udp://HOST:PORT, serial:///dev/ttyX[:BAUD] "
                           "or replay:FILE.csv")


@dataclass(frozen=True)
class SensorConfig:
    """Where the gas readings come from and how they are timed, calibrated and watched."""

    url: str = "footprint"
    """``footprint`` (the simulator's GAS_FOOTPRINT stream), ``udp://HOST:PORT`` (listen for a
    line-protocol sensor), ``serial:///dev/ttyX[:BAUD]`` or ``replay:FILE.csv``."""
    latency_s: float = 0.0
    """The sensor's own delay (s): a reading stamped t measured the air at the vehicle position
    of t − latency_s (inlet tube, analyser response). Subtracted before placing."""
    time_base: str = "vehicle"
    """What the readings' stamps count: ``vehicle`` = vehicle time (s since its boot; the
    simulator, a logger synced from SYSTEM_TIME); ``sensor`` = the sensor's own clock, mapped to
    vehicle time by the smallest (arrival − stamp) seen (a replay: aligned at its first row)."""
    value_scale: float = 1.0
    """Line and replay sensors: value = value_scale · (reading − background)."""
    background: float = 0.0
    """Line and replay sensors: ambient level subtracted (e.g. 1.9 ppm of methane); values below it
    become 0."""
    no_readings_warn_s: float = 10.0
    """No reading for this long (vehicle time) = the loud warning (log, STATUSTEXT, status)."""
    require: bool = False
    """``--require-sensor``: do not arm without readings; return home when they stop in flight."""
    require_wait_s: float = 30.0
    """With ``require``: wait this long (vehicle time) for the first readings before refusing to arm."""
    history_s: float = 30.0
    """Position history kept for placing readings (s of vehicle time)."""
    max_batch: int = 256
    """At most this many point readings go into one D²OC step (the newest; older are counted)."""

    def __post_init__(self) -> None:
        parse_sensor_url(self.url)
        if self.time_base not in TIME_BASES:
            raise AgentConfigError(f"--sensor-time must be one of {TIME_BASES}, got {self.time_base!r}")
        for name in ("latency_s", "value_scale", "background", "no_readings_warn_s", "require_wait_s",
                     "history_s"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise AgentConfigError(f"sensor {name} must be finite, got {v}")
        if not 0.0 <= self.latency_s <= 30.0:
            raise AgentConfigError(f"--sensor-latency-s must be in 0..30 s, got {self.latency_s}")
        if self.value_scale <= 0:
            raise AgentConfigError(f"sensor value_scale must be > 0, got {self.value_scale}")
        if self.no_readings_warn_s <= 0:
            raise AgentConfigError(f"--no-readings-warn-s must be > 0, got {self.no_readings_warn_s}")
        if self.require_wait_s < 0:
            raise AgentConfigError(f"sensor require_wait_s must be >= 0, got {self.require_wait_s}")
        if self.history_s < self.latency_s + 2.0:
            raise AgentConfigError(f"sensor history_s ({self.history_s}) must cover the latency + 2 s")
        if self.max_batch < 1:
            raise AgentConfigError(f"sensor max_batch must be >= 1, got {self.max_batch}")
        u = parse_sensor_url(self.url)
        if u.kind == "replay" and not Path(u.path).is_file():
            raise AgentConfigError(f"--sensor {self.url}: no such file")

    @property
    def parsed(self) -> SensorUrl:
        return parse_sensor_url(self.url)

"""The landing watch: after every agent has exited, make sure every vehicle ends on the ground.

A pure state machine fed (wall time, whether the agents are done, landed states): no socket, no
clock of its own. It answers what to do (send LAND to these vehicles, log this) and whether the
mission is over::

    FLYING --agents done--> LANDING --all ON_GROUND for settle_s--> LANDED
                               \\--deadline_s after the agents finished--> GAVE_UP
"""
from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass

from pymavlink import mavutil

__all__ = ["LandingConfig", "LandingDecision", "LandingPhase", "LandingWatch", "ON_GROUND"]

ON_GROUND = mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND


class LandingPhase(enum.Enum):
    FLYING = "flying"
    """Agents still running: their flight sequences land their vehicles."""
    LANDING = "landing"
    """Every agent exited; waiting for every vehicle to report ON_GROUND."""
    LANDED = "landed"
    """Every vehicle reported ON_GROUND for ``settle_s``: the mission is over."""
    GAVE_UP = "gave_up"
    """Not every vehicle reported ON_GROUND within ``deadline_s``: the mission is over anyway."""


@dataclass(frozen=True)
class LandingConfig:
    deadline_s: float
    """Wall seconds after the agents finished before the launcher stops waiting for ON_GROUND."""
    settle_s: float = 0.5
    """Wall seconds every vehicle must keep reporting ON_GROUND before the mission counts as landed."""

    @classmethod
    def for_speedup(cls, speedup: float) -> "LandingConfig":
        """60 s of wall time plus 120 s of sim time (a landing from altitude, slowly)."""
        return cls(deadline_s=60.0 + 120.0 / speedup)


@dataclass(frozen=True)
class LandingDecision:
    """What one update asks of the launcher."""

    land: tuple[int, ...] = ()
    """Vehicles to send LAND (agents gone, vehicle not on the ground: e.g. a killed agent's)."""
    events: tuple[tuple[str, str], ...] = ()
    """(level, text) events for the mission log."""


class LandingWatch:
    def __init__(self, cfg: LandingConfig) -> None:
        self.cfg = cfg
        self.phase = LandingPhase.FLYING
        self.agents_done_at_s: float | None = None
        self._all_down_since_s: float | None = None

    @property
    def over(self) -> bool:
        return self.phase in (LandingPhase.LANDED, LandingPhase.GAVE_UP)

    def update(self, now_s: float, agents_done: bool, landed: Mapping[int, int]) -> LandingDecision:
        """Feed one observation: wall time, whether every agent has exited, sysid -> landed state."""
        if self.over or (self.phase is LandingPhase.FLYING and not agents_done):
            return LandingDecision()
        land: tuple[int, ...] = ()
        events: list[tuple[str, str]] = []
        if self.phase is LandingPhase.FLYING:
            self.phase, self.agents_done_at_s = LandingPhase.LANDING, now_s
            land = tuple(s for s, state in sorted(landed.items()) if state != ON_GROUND)
            if land:
                events.append(("warning", f"agents done; vehicles {list(land)} still in the air: "
                                          "LAND sent by the ground station"))
        all_down = bool(landed) and all(state == ON_GROUND for state in landed.values())
        if not all_down:
            self._all_down_since_s = None
        elif self._all_down_since_s is None:
            self._all_down_since_s = now_s
        if all_down and now_s - self._all_down_since_s > self.cfg.settle_s:
            self.phase = LandingPhase.LANDED
            events.append(("info", "every vehicle on the ground"))
        elif now_s - self.agents_done_at_s > self.cfg.deadline_s:
            self.phase = LandingPhase.GAVE_UP
            events.append(("warning", "vehicles did not all report ON_GROUND in time after the agents finished"))
        return LandingDecision(land, tuple(events))

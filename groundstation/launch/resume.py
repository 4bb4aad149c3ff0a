"""Auto-resume: the launcher plays the operator for agents paused by a failsafe (pure pacing)."""
from __future__ import annotations

from collections.abc import Container

from .telemetry import Sample

__all__ = ["AutoResume"]


class AutoResume:
    """Which paused agents get a RESUME now: at most one per agent every ``every_s`` of sim time."""

    def __init__(self, every_s: float) -> None:
        self.every_s = every_s
        self._last_s: dict[int, float] = {}

    def due(self, sample: Sample, running: Container[int]) -> list[tuple[int, str]]:
        """(sysid, vehicle mode) of every paused agent whose process is ``running`` and whose last
        RESUME is at least ``every_s`` of sim time old."""
        out = []
        for s, mode in sorted(sample.paused.items()):
            if s not in running or sample.sim_time_s - self._last_s.get(s, -1e9) < self.every_s:
                continue
            self._last_s[s] = sample.sim_time_s
            out.append((s, mode))
        return out

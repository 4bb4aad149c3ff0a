"""The launcher's progress line (pure) and its pacing."""
from __future__ import annotations

from .telemetry import Sample

__all__ = ["Every", "progress_line"]


def progress_line(wall_s: float, sample: Sample, steps_total: int, n_agents: int) -> str:
    """``[mission] wall | sim | mission t | steps min-max/M | agents up | team W2``."""
    t_mis = sample.mission_time_s or 0.0
    steps = f"{min(sample.steps)}-{max(sample.steps)}/{steps_total}" if sample.steps else "-"
    w2 = "-" if sample.w2_team_m is None else f"{sample.w2_team_m:.2f} m"
    return (f"[mission] wall {wall_s:6.1f} s | sim {sample.sim_time_s:7.1f} s | mission t {t_mis:6.1f} s | "
            f"steps {steps} | agents up {sample.agents_up}/{n_agents} | team W2 {w2}")


class Every:
    """True at the first ``due(now)`` and then once per ``period_s`` of the given clock."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._next_s: float | None = None

    def due(self, now_s: float) -> bool:
        if self._next_s is not None and now_s < self._next_s:
            return False
        self._next_s = now_s + self.period_s
        return True

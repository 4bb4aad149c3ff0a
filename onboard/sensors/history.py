"""A bounded ring buffer of the vehicle's own position estimates in vehicle time (pure)."""
from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["PositionHistory"]


class PositionHistory:
    """(t, position) pairs from telemetry, oldest first; at most ``maxlen`` entries."""

    def __init__(self, maxlen: int):
        if maxlen < 2:
            raise ValueError(f"PositionHistory needs maxlen >= 2, got {maxlen}")
        self._t: deque[float] = deque(maxlen=maxlen)
        self._p: deque[np.ndarray] = deque(maxlen=maxlen)

    def __len__(self) -> int:
        return len(self._t)

    def add(self, t_s: float, pos_m: np.ndarray) -> None:
        """Append a position; a time that goes back (vehicle reboot) restarts the history."""
        if self._t and t_s <= self._t[-1]:
            if t_s == self._t[-1]:
                return
            self._t.clear()
            self._p.clear()
        self._t.append(float(t_s))
        self._p.append(np.array(pos_m, dtype=float))

    @property
    def oldest_s(self) -> float | None:
        return self._t[0] if self._t else None

    @property
    def newest_s(self) -> float | None:
        return self._t[-1] if self._t else None

    def nearest(self, t_s: float) -> np.ndarray | None:
        """The entry closest in time (the footprint placement of the agent before the adapters)."""
        if not self._t:
            return None
        ts = np.fromiter(self._t, float, len(self._t))
        return self._p[int(np.argmin(np.abs(ts - t_s)))].copy()

    def interpolate(self, t_s: float) -> np.ndarray | None:
        """Linear interpolation between the two entries around ``t_s``; None outside the history."""
        ts = self._t
        if not ts or t_s < ts[0] or t_s > ts[-1]:
            return None
        i = len(ts) - 1
        while i > 0 and ts[i - 1] > t_s:  # readings are recent: scan from the newest
            i -= 1
        if i == 0 or ts[i] == t_s:
            return self._p[i].copy()
        t0, t1 = ts[i - 1], ts[i]
        a = (t_s - t0) / (t1 - t0)
        return (1.0 - a) * self._p[i - 1] + a * self._p[i]

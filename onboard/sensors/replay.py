"""Readings replayed from a CSV log (bench tests, ground checks, re-flying a logged sensor).

The file has a header row naming its columns: ``t_s`` and ``value`` (or ``ppm``) are required,
``x_m`` and ``y_m`` (east, north in the mission frame) are optional. Rows with positions are used
where they were logged; rows without are placed on this vehicle's position history like a live
point sensor. Lines starting with ``#`` are comments. With ``time_base`` ``vehicle`` the rows are
released when vehicle time reaches ``t_s``; with ``sensor`` the log is shifted so that its first
row is released at the first vehicle time the adapter sees. Bad rows are counted, never fatal.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import AgentConfigError
from .base import BadLines, SensorFrame
from .config import SensorConfig

__all__ = ["ReplayAdapter", "MAX_REPLAY_ROWS"]

MAX_REPLAY_ROWS = 2_000_000


class ReplayAdapter:
    kind = "replay"
    placement = "interpolate"

    def __init__(self, cfg: SensorConfig, sysid: int):
        self.cfg = cfg
        path = Path(cfg.parsed.path)
        self.bad = BadLines(f"replay:{path}", sysid)
        self.rows = self._load(path)
        self._i = 0
        self._shift_s: float | None = 0.0 if cfg.time_base == "vehicle" else None

    def _load(self, path: Path) -> list[tuple[float, float, float, float]]:
        try:
            text = path.read_text(encoding="ascii", errors="replace")
        except OSError as exc:
            raise AgentConfigError(f"--sensor replay:{path}: unreadable ({exc.strerror})") from exc
        lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        if not lines:
            raise AgentConfigError(f"--sensor replay:{path}: no header row")
        cols = [c.strip().lower() for c in lines[0].split(",")]
        vcol = "value" if "value" in cols else "ppm"
        if "t_s" not in cols or vcol not in cols:
            raise AgentConfigError(f"--sensor replay:{path}: header {lines[0]!r} needs t_s and value (or ppm)")
        it, iv = cols.index("t_s"), cols.index(vcol)
        ix, iy = (cols.index("x_m"), cols.index("y_m")) if {"x_m", "y_m"} <= set(cols) else (-1, -1)
        rows = []
        for ln in lines[1:MAX_REPLAY_ROWS + 1]:
            f = ln.split(",")
            if len(f) != len(cols):
                self.bad.bad("fields", ln, f"{len(f)} fields, header has {len(cols)}")
                continue
            try:
                t, v = float(f[it]), float(f[iv])
                x, y = (float(f[ix]), float(f[iy])) if ix >= 0 and f[ix].strip() else (math.nan, math.nan)
            except ValueError:
                self.bad.bad("number", ln)
                continue
            if not (math.isfinite(t) and math.isfinite(v)) or t < 0:
                self.bad.bad("not_finite", ln)
                continue
            if rows and t < rows[-1][0]:
                self.bad.bad("time_not_increasing", ln)
                continue
            rows.append((t, v, x, y))
        if not rows:
            raise AgentConfigError(f"--sensor replay:{path}: no valid rows")
        return rows

    def stream_requests(self) -> dict[int, float]:
        return {}

    def read(self, vehicle_time_s: float) -> list[SensorFrame]:
        if vehicle_time_s < 0:
            return []
        if self._shift_s is None:
            self._shift_s = vehicle_time_s - self.rows[0][0]
        out = []
        while self._i < len(self.rows) and self.rows[self._i][0] + self._shift_s <= vehicle_time_s:
            t, v, x, y = self.rows[self._i]
            self._i += 1
            val = np.array([max(0.0, self.cfg.value_scale * (v - self.cfg.background))])
            pos = None if math.isnan(x) else np.array([[x, y]])
            out.append(SensorFrame(t + self._shift_s, val, np.zeros((1, 2)), pos))
        return out

    @property
    def finished(self) -> bool:
        return self._i >= len(self.rows)

    def close(self) -> None:
        pass

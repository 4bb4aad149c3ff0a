"""The lockstep clock as a pure state machine (no sockets, no clock: wall time is passed in).

The rule (docs/SIM_VEHICLE.md, "Lockstep"): sim time advances one period at a time. At the end
of period k (vehicle time T_k = k x period) every vehicle sends the marker
``SYSTEM_TIME{time_boot_ms: T_k}`` as the period's last message on its API (and TCP) link. A
vehicle is *attached* once its link brings back a SYSTEM_TIME whose ``time_boot_ms`` equals a
period end already announced (any of the last ``RECENT_MARKERS``); the clock advances past T_k
only when every attached vehicle has answered T_k. At the start it holds at T = 0 until
``expect`` vehicles are attached or ``start_timeout_s`` of wall time has passed. A vehicle that
has not answered within ``grace_s`` of wall time since T_k was first announced is detached
(the clock goes on without it); its next answer re-attaches it. While waiting the driver
re-sends the marker every ``resend_s``.

The driver (``server.SimServer``'s lockstep task, or an in-memory harness) feeds
``marker_sent``, ``answer`` and ``detach_due`` and asks ``may_advance``, ``resend_due`` and
``next_deadline_s``.
"""

from __future__ import annotations

import math
import numbers
from collections import OrderedDict
from dataclasses import dataclass

from comms.mavlink.lockstep import is_period_end_ms, marker_ms

from .errors import ConfigError

RECENT_MARKERS = 8
"""An answer for any of this many most recent announced period ends attaches a vehicle."""


def is_period_end(time_boot_ms: int, period_s: float) -> bool:
    """True when ``time_boot_ms`` is a multiple of the period (comms.mavlink.lockstep's rule, for a
    period given in seconds)."""
    return is_period_end_ms(time_boot_ms, int(round(period_s * 1000.0)))


def ticks_per_period(period_s: float, physics_dt_s: float) -> int:
    """``period_s`` in physics ticks; ConfigError unless it is a whole number >= 1 of them."""
    ticks = period_s / physics_dt_s
    n = int(round(ticks))
    if n < 1 or abs(ticks - n) > 1e-6:
        raise ConfigError(f"--lockstep-period-s {period_s:g} must be a whole number of physics "
                          f"ticks ({physics_dt_s:g} s each)")
    return n


@dataclass(frozen=True)
class LockstepConfig:
    """Settings of the lockstep clock (``ServerConfig.lockstep``; None there = real-time clock)."""

    period_s: float = 0.2
    """Sim time per lockstep period (s); a whole number of physics ticks (the agents' dt)."""
    grace_s: float = 2.0
    """Wall seconds an attached vehicle may take to answer before it is detached."""
    expect: int | None = None
    """Vehicles that must attach before the clock starts (None = all vehicles)."""
    start_timeout_s: float = 60.0
    """Wall seconds the clock holds at T = 0 waiting for ``expect`` vehicles, then starts anyway."""
    resend_s: float = 0.25
    """Wall seconds between re-sends of an unanswered marker (UDP may drop it)."""

    def __post_init__(self) -> None:
        for flag, value in (("--lockstep-period-s", self.period_s), ("--lockstep-grace-s", self.grace_s),
                            ("lockstep resend_s", self.resend_s)):
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{flag} must be a positive number, got {value!r}")
        if not (isinstance(self.start_timeout_s, numbers.Real) and math.isfinite(self.start_timeout_s)
                and self.start_timeout_s >= 0):
            raise ConfigError(f"--lockstep-start-timeout-s must be a number >= 0, got {self.start_timeout_s!r}")
        if self.expect is not None and not (isinstance(self.expect, int) and self.expect >= 0):
            raise ConfigError(f"--lockstep-expect must be an integer >= 0, got {self.expect!r}")

    def period_ticks(self, physics_dt_s: float) -> int:
        """The period in physics ticks; ConfigError unless it is a whole number >= 1 of them."""
        return ticks_per_period(self.period_s, physics_dt_s)

    def expected(self, n_vehicles: int) -> int:
        """How many attached vehicles start the clock (``expect`` capped at the vehicle count)."""
        return n_vehicles if self.expect is None else min(self.expect, n_vehicles)


class LockstepClock:
    """Attach/answer/detach bookkeeping of the lockstep clock for ``n_vehicles`` vehicles."""

    def __init__(self, cfg: LockstepConfig, n_vehicles: int, start_wall_s: float):
        self.cfg = cfg
        self.n = int(n_vehicles)
        self.start_wall_s = float(start_wall_s)
        self.started = False
        """False while the clock holds at T = 0 for the start."""
        self.current_ms: int | None = None
        """time_boot_ms of the period end announced last (the one being waited for)."""
        self.announced_wall_s = math.nan
        """Wall time the current marker was first sent."""
        self.last_sent_wall_s = math.nan
        self.attached: set[int] = set()
        self.answered: set[int] = set()
        """Vehicles that answered the current marker (attached or not)."""
        self._recent: OrderedDict[int, None] = OrderedDict()
        self._ever_attached: set[int] = set()
        self._attach_wall_s: dict[int, float] = {}
        self._waited_this_period = False
        self.counters = {"attaches": 0, "detaches": 0, "reattaches": 0, "waits": 0, "resends": 0,
                         "periods": 0, "stale_answers": 0}
        """attaches: first attachments; reattaches: after a detach; waits: periods the clock had
        to wait for an answer; resends: marker re-sends; periods: markers announced after T = 0;
        stale_answers: answers naming no recent period end."""

    # ------------------------------------------------------------------ events
    def marker_sent(self, ms: int, wall_s: float) -> None:
        """The marker for period end ``ms`` went out on every vehicle's link at ``wall_s`` (a new
        period end starts a new wait; the same one again is a re-send)."""
        if ms == self.current_ms:
            self.last_sent_wall_s = wall_s
            self.counters["resends"] += 1
            return
        if self.current_ms is not None:
            self.counters["periods"] += 1
        self.current_ms = ms
        self.announced_wall_s = self.last_sent_wall_s = wall_s
        self.answered = set()
        self._waited_this_period = False
        self._recent[ms] = None
        while len(self._recent) > RECENT_MARKERS:
            self._recent.popitem(last=False)

    def answer(self, index: int, ms: int, wall_s: float) -> str | None:
        """Vehicle ``index``'s link received SYSTEM_TIME with ``time_boot_ms`` ``ms``.

        Returns 'attached' or 'reattached' when this answer attached the vehicle, else None.
        """
        if not 0 <= index < self.n:
            raise IndexError(f"vehicle index {index} outside 0..{self.n - 1}")
        if ms not in self._recent:
            self.counters["stale_answers"] += 1
            return None
        if ms == self.current_ms:
            self.answered.add(index)
        if index in self.attached:
            return None
        self.attached.add(index)
        self._attach_wall_s[index] = wall_s
        if index in self._ever_attached:
            self.counters["reattaches"] += 1
            return "reattached"
        self._ever_attached.add(index)
        self.counters["attaches"] += 1
        return "attached"

    def detach_due(self, wall_s: float) -> list[int]:
        """Detach (and return, in index order) every attached vehicle that has not answered the
        current marker within ``grace_s`` of its first announcement (or of the vehicle's own
        attachment, if later). Never during the start hold."""
        if not self.started or self.current_ms is None:
            return []
        late = [i for i in sorted(self.attached - self.answered) if wall_s >= self._deadline_s(i)]
        for i in late:
            self.attached.discard(i)
        self.counters["detaches"] += len(late)
        return late

    def _deadline_s(self, index: int) -> float:
        return max(self.announced_wall_s, self._attach_wall_s.get(index, -math.inf)) + self.cfg.grace_s

    # ------------------------------------------------------------------ questions
    def start_due(self, wall_s: float) -> bool:
        """True when the start hold ends now (sets ``started``); reports the transition once."""
        if self.started:
            return False
        if (len(self.attached) >= self.cfg.expected(self.n)
                or wall_s - self.start_wall_s >= self.cfg.start_timeout_s):
            self.started = True
            return True
        return False

    def may_advance(self, wall_s: float) -> bool:
        """May the driver step the next period now? (Starts the clock when the hold ends; counts a
        wait when an attached vehicle's answer is still missing.)"""
        if not self.started:
            self.start_due(wall_s)
            if not self.started:
                return False
        if self.current_ms is None:
            return False
        ok = self.attached <= self.answered
        if not ok and not self._waited_this_period:
            self._waited_this_period = True
            self.counters["waits"] += 1
        return ok

    def paced(self) -> bool:
        """True when no vehicle is attached after the start: the driver paces on wall time."""
        return self.started and not self.attached

    def missing(self) -> list[int]:
        """Attached vehicles that have not answered the current marker yet."""
        return sorted(self.attached - self.answered)

    def resend_due(self, wall_s: float) -> bool:
        """Should the driver send the current marker again now?"""
        return self.current_ms is not None and wall_s - self.last_sent_wall_s >= self.cfg.resend_s

    def next_deadline_s(self, wall_s: float) -> float:
        """Wall time of the next event the driver must act on even without an answer: a re-send,
        a detach or the end of the start hold."""
        times = []
        if self.current_ms is not None:
            times.append(self.last_sent_wall_s + self.cfg.resend_s)
            if self.started:
                times.extend(self._deadline_s(i) for i in self.attached - self.answered)
        if not self.started:
            times.append(self.start_wall_s + self.cfg.start_timeout_s)
        return min(times) if times else wall_s + self.cfg.resend_s

    def snapshot(self) -> dict:
        """JSON-friendly state (indices, not sysids)."""
        return {"started": self.started, "current_ms": self.current_ms,
                "attached": sorted(self.attached), "missing": self.missing(), **self.counters}

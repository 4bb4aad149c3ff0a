"""The UDP server's lockstep clock task: a thin driver of ``LockstepClock`` and ``SimCore``.

Used instead of the real-time clock when ``ServerConfig.lockstep`` is set (docs/SIM_VEHICLE.md,
"Lockstep"). It never sleeps a fixed time in the hot path: after announcing T_k it waits on an
``asyncio.Event`` that the receive path sets for every accepted datagram, with a timeout at the
clock's next deadline (re-send, detach, end of the start hold). Messages that arrive while the
clock stands at T_k are handled at sim time T_k in arrival order (``SimCore.handle_inbox``);
the next period is stepped once every attached vehicle has answered, and everything it produced
is flushed at once, the marker last.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import TYPE_CHECKING, Any

from .lockstep import LockstepClock, LockstepConfig
from .simcore import MARKER_LINKS

if TYPE_CHECKING:  # pragma: no cover
    from .server import SimServer

log = logging.getLogger(__name__)


class LockstepTask:
    """Owns the lockstep clock of one ``SimServer``."""

    def __init__(self, server: "SimServer", cfg: LockstepConfig):
        self.server = server
        self.cfg = cfg
        self.n = len(server.cfg.vehicles)
        self.clock = LockstepClock(cfg, self.n, time.monotonic())
        self.wake: asyncio.Event | None = None
        self.started_wall_s = math.nan
        self.started_sim_s = 0.0

    # ------------------------------------------------------------------ receive path
    def on_message(self, index: int, link: str, msg) -> None:
        """Called by the server for every accepted incoming message (before it is queued)."""
        if link not in MARKER_LINKS or msg.get_type() != "SYSTEM_TIME":
            return
        event = self.clock.answer(index, int(msg.time_boot_ms), time.monotonic())
        if event is not None:
            log.info("lockstep: vehicle sysid %d %s (answer for T=%.3f s, clock at T=%.3f s)",
                     self.server.cfg.vehicles[index].sysid, event, msg.time_boot_ms / 1000.0,
                     self.server.core.now_s)

    def kick(self) -> None:
        """Wake the clock task (the receive path calls this after queuing messages)."""
        if self.wake is not None:
            self.wake.set()

    # ------------------------------------------------------------------ the task
    async def run(self) -> None:
        srv, core, clk = self.server, self.server.core, self.clock
        self.wake = asyncio.Event()
        period_s = self.cfg.period_s
        core.period_ticks(period_s)  # validated in ServerConfig; fail loudly if driven otherwise
        speedup = srv.cfg.speedup
        end_s = srv.cfg.duration_s or math.inf
        clk.start_wall_s = time.monotonic()
        self._announce(core.queue_markers())
        log.info("lockstep: holding at T=0 until %d of %d vehicles attach (or %.0f s)",
                 self.cfg.expected(self.n), self.n, self.cfg.start_timeout_s)
        anchor: tuple[float, float] | None = None  # (wall, sim) of wall-clock pacing
        while True:
            self.wake.clear()
            self._drain()
            now = time.monotonic()
            for i in clk.detach_due(now):
                log.warning("lockstep: vehicle sysid %d detached: no answer for T=%.3f s within %.1f s "
                            "of wall time; the clock goes on without it", srv.cfg.vehicles[i].sysid,
                            core.now_s, self.cfg.grace_s)
            was_started = clk.started
            if clk.may_advance(now):
                if not was_started:
                    self._log_start()
                if clk.paced():  # nobody attached: run on wall time x speedup, as in real time
                    if anchor is None:
                        anchor = (now, core.now_s)
                    due = anchor[0] + (core.now_s + period_s - anchor[1]) / speedup
                    if now < due:
                        await self._wait(due - now)
                        continue
                    if now - due > 1.0:  # more than 1 s of wall behind: hold the rate
                        anchor = (now, core.now_s)
                else:
                    anchor = None
                self._announce(core.step_period(period_s))
                if core.now_s >= end_s - 1e-9:
                    log.info("sim_vehicle: reached %.1f s of sim time (lockstep)", core.now_s)
                    srv.stop()
                    return
                await asyncio.sleep(0)  # let the receive path run before the next question
                continue
            if clk.resend_due(now):
                self._announce(core.queue_markers())
            await self._wait(clk.next_deadline_s(now) - time.monotonic())

    def _announce(self, ms: int) -> None:
        """Flush what the vehicles queued (the marker last) and tell the clock."""
        self.server._flush_all()
        self.clock.marker_sent(ms, time.monotonic())

    def _drain(self) -> None:
        """Handle every queued message at the current sim time (arrival order per vehicle)."""
        srv, core = self.server, self.server.core
        for i, box in enumerate(srv.inboxes):
            if box:
                items = list(box)
                box.clear()
                core.handle_inbox(i, items)
                srv._flush_vehicle(i)

    async def _wait(self, timeout_s: float) -> None:
        if timeout_s <= 0:
            await asyncio.sleep(0)
            return
        try:
            await asyncio.wait_for(self.wake.wait(), timeout_s)
        except asyncio.TimeoutError:
            pass

    def _log_start(self) -> None:
        srv, clk = self.server, self.clock
        self.started_wall_s = time.monotonic()
        self.started_sim_s = srv.core.now_s
        sysids = [srv.cfg.vehicles[i].sysid for i in sorted(clk.attached)]
        want = self.cfg.expected(self.n)
        level = logging.INFO if len(sysids) >= want else logging.WARNING
        log.log(level, "lockstep: clock starts with %d of %d expected vehicles attached %s%s",
                len(sysids), want, sysids,
                "" if len(sysids) >= want else f" after the {self.cfg.start_timeout_s:g} s start timeout")

    # ------------------------------------------------------------------ status
    def status(self) -> dict[str, Any]:
        srv, clk = self.server, self.clock
        sysid = [v.sysid for v in srv.cfg.vehicles]
        wall = time.monotonic() - self.started_wall_s if clk.started else 0.0
        held = (srv.core.now_s - self.started_sim_s) / wall if wall > 0 else 0.0
        return {"on": True, "period_s": self.cfg.period_s, "grace_s": self.cfg.grace_s,
                "started": clk.started, "attached": [sysid[i] for i in sorted(clk.attached)],
                "waiting_for": [sysid[i] for i in clk.missing()],
                "sim_wall_ratio": held, **{k: v for k, v in clk.counters.items()}}

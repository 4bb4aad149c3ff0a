"""What the launcher learns from the simulator's control channel (``status``) while a mission flies:
which vehicles the lockstep clock has attached and detached, and every vehicle mode change with its
exact sim time (``mode_since_s``). ``SimWatch`` is pure: it is fed status replies and answers
events; the launcher polls and logs.

A detach is the lockstep clock giving up on a vehicle whose agent did not answer within the grace
(docs/SIM_VEHICLE.md, "Lockstep"); from then on that vehicle's autopilot acts on sim time exactly
as in real time (offboard loss after COM_OF_LOSS_T, its failsafe action), which is the mode change
that follows.
"""
from __future__ import annotations

import math
import re
from collections.abc import Collection
from dataclasses import dataclass, field

__all__ = ["SimEvent", "SimWatch", "attached_sysids"]


@dataclass(frozen=True)
class SimEvent:
    """One thing the simulator's status says happened."""

    kind: str
    """``"detached"``, ``"reattached"``, ``"attached"``, ``"released"`` or ``"mode"``."""
    sysid: int
    sim_time_s: float
    """Vehicle time of the event (exact for a mode change, the poll's sim time for (de)tachment)."""
    text: str
    level: str = "info"
    modes: tuple[str, str] | None = None
    """(from, to) of a mode change."""


def attached_sysids(status: dict) -> set[int] | None:
    """Sysids the lockstep clock has attached, from a ``status`` reply (its ``lockstep`` block:
    ``{"on": true, "attached": [sysid, ...], ...}``); None when the simulator runs in real time."""
    ls = status.get("lockstep")
    if not isinstance(ls, dict) or not ls.get("on"):
        return None
    return {int(s) for s in ls.get("attached", [])}


@dataclass
class SimWatch:
    """Diffs successive ``status`` replies into ``SimEvent``s."""

    grace_s: float = 2.0
    """The lockstep grace the simulator was started with (for the detach text)."""
    attached: set[int] = field(default_factory=set)
    modes: dict[int, tuple[str, float]] = field(default_factory=dict)
    """sysid -> (mode name, sim time it was entered)."""
    history: list[SimEvent] = field(default_factory=list)
    lockstep_status: dict | None = None
    """The last ``lockstep`` block of the status (counters for the summary)."""

    def observe(self, status: dict, finished: Collection[int] = ()) -> list[SimEvent]:
        """Feed one ``status`` reply; returns the events it shows (also kept in ``history``).
        ``finished``: vehicles whose agent has ended its run on its own (their detach is the end of
        the run, kind ``"released"``, not a fault)."""
        t = float(status.get("sim_time_s", math.nan))
        events: list[SimEvent] = []
        att = attached_sysids(status)
        if att is not None:
            self.lockstep_status = dict(status.get("lockstep") or {})
            for s in sorted(self.attached - att):
                if s in finished:
                    events.append(SimEvent("released", s, t, f"vehicle {s} left the lockstep clock (its agent "
                                                             "finished)"))
                    continue
                events.append(SimEvent("detached", s, t, f"vehicle {s} detached by the lockstep clock (no answer "
                                                         f"from its agent within {self.grace_s:g} s of wall time)",
                                       "warning"))
            for s in sorted(att - self.attached):
                ever = any(e.sysid == s and e.kind == "detached" for e in self.history + events)
                kind = "reattached" if ever else "attached"
                events.append(SimEvent(kind, s, t, f"vehicle {s} {kind} to the lockstep clock"))
            self.attached = att
        for v in status.get("vehicles") or []:
            s, mode = int(v["sysid"]), str(v.get("mode"))
            since = float(v.get("mode_since_s", t))
            old = self.modes.get(s)
            if old is not None and old[0] != mode:
                events.append(SimEvent("mode", s, since, f"vehicle {s} mode {old[0]} -> {mode} at sim time {since:.1f} s",
                                       modes=(old[0], mode)))
            self.modes[s] = (mode, since)
        self.history += events
        return events

    def detached_ever(self) -> list[int]:
        return sorted({e.sysid for e in self.history if e.kind == "detached"})

    def modes_since(self, sysid: int, sim_time_s: float) -> list[SimEvent]:
        """Mode changes of ``sysid`` entered at or after ``sim_time_s`` (what its autopilot did)."""
        return [e for e in self.history if e.sysid == sysid and e.kind == "mode" and e.sim_time_s >= sim_time_s - 1e-6]


_KILLED = re.compile(r"^fault: agent (\d+) killed")
_DETACH_LOG = re.compile(r"lockstep: vehicle sysid (\d+) detached: no answer for T=([0-9.]+) s")
"""The simulator's WARNING line of a detach (docs/SIM_VEHICLE.md): the period end it waited on."""


def detach_times_from_log(text: str) -> dict[int, list[float]]:
    """sysid -> vehicle times (s) of the period ends at which the lockstep clock detached it, from
    the simulator's log; the exact times the status poll only sees afterwards."""
    out: dict[int, list[float]] = {}
    for m in _DETACH_LOG.finditer(text):
        out.setdefault(int(m.group(1)), []).append(float(m.group(2)))
    return out


def outcome_lines(watch: SimWatch, launcher_events: list[dict], agents: dict[str, dict], steps_total: int,
                  t0_sim_s: float | None, detach_log: dict[int, list[float]] | None = None) -> list[str]:
    """What happened to the swarm, one line per fact in sim-time order, times in mission time (sim
    seconds since the first OFFBOARD): the faults done, which vehicle the lockstep clock detached
    (at the period end it waited on, from ``detach_log`` when the simulator's log names it, else
    when the status poll saw it), what the autopilot of a killed or detached agent's vehicle did
    until its agent answered again (its failsafe, in sim time), then who finished.
    ``launcher_events`` carry vehicle times (not yet shifted to mission time)."""
    t0 = t0_sim_s or 0.0

    def mt(t: float | None) -> str:
        return "?" if t is None or not math.isfinite(t) else f"{t - t0:.1f} s"

    items: list[tuple[float, int, str]] = []
    lost: dict[int, float] = {}                    # sysid -> vehicle time its agent was lost
    for e in launcher_events:
        text = str(e.get("text", ""))
        t = e.get("sim_time_s")
        if text.startswith("fault: "):
            items.append((math.inf if t is None else float(t), 0, text[len("fault: "):]))
            m = _KILLED.match(text)
            if m and t is not None:
                lost.setdefault(int(m.group(1)), float(t))
    logged = {s: list(ts) for s, ts in (detach_log or {}).items()}
    back: dict[int, float] = {}
    for s in watch.detached_ever():
        seen = [e for e in watch.history if e.sysid == s and e.kind == "detached"]
        exact = logged.get(s, [])
        t_det = exact[0] if exact else seen[0].sim_time_s
        how = "at the period end it waited on" if exact else "seen by the status poll"
        items.append((t_det, 1, f"vehicle {s} detached by the lockstep clock at mission time {mt(t_det)} ({how}; "
                                f"no answer within {watch.grace_s:g} s of wall time): the swarm went on without it"))
        lost[s] = min(lost.get(s, math.inf), t_det)
        re_att = [e for e in watch.history if e.sysid == s and e.kind == "reattached" and e.sim_time_s >= t_det]
        if re_att:
            back[s] = re_att[0].sim_time_s
            items.append((back[s], 3, f"vehicle {s} re-attached (its agent answered again), seen at mission time "
                                      f"{mt(back[s])}"))
    for s, t_lost in sorted(lost.items()):
        modes = [e for e in watch.modes_since(s, t_lost) if e.sim_time_s <= back.get(s, math.inf)]
        if not modes:
            items.append((t_lost, 2, f"vehicle {s}: no mode change seen after its agent was lost"))
        for k, e in enumerate(modes):
            mode_from, mode_to = e.modes
            what = "its offboard-loss failsafe" if k == 0 and mode_from == "OFFBOARD" else "then"
            items.append((e.sim_time_s, 2, f"vehicle {s}: {mode_from} -> {mode_to} at mission time "
                                           f"{mt(e.sim_time_s)} ({what}, in sim time)"))
    lines = [text for _, _, text in sorted(items, key=lambda x: (x[0], x[1]))]
    done = sorted(k for k, a in agents.items() if a.get("steps_done") == steps_total and a.get("exit_code") == 0)
    if done:
        lines.append(f"{', '.join(done)} finished all {steps_total} steps (exit code 0)")
    for k in sorted(k for k in agents if k not in done):
        a = agents[k]
        lines.append(f"{k} did not finish: {a.get('steps_done', '?')}/{steps_total} steps, exit code {a.get('exit_code')}")
    return lines

"""Fault injection on mission time: which faults fall due (pure), what doing one says, and how the
summary describes them. The actions themselves (SIGKILL an agent, drop a vehicle's links) are
passed in, so the schedule is tested without processes or sockets."""
from __future__ import annotations

from collections.abc import Callable, Iterable

from .config import Fault

__all__ = ["FaultSchedule", "apply_fault", "fault_summary"]


class FaultSchedule:
    """The faults not yet done, in mission-time order."""

    def __init__(self, faults: Iterable[Fault]) -> None:
        self._pending = sorted(faults, key=lambda f: f.at_s)

    @property
    def pending(self) -> tuple[Fault, ...]:
        return tuple(self._pending)

    def due(self, mission_time_s: float | None) -> list[Fault]:
        """Remove and return every fault at or before ``mission_time_s`` (None: not started, none due)."""
        if mission_time_s is None:
            return []
        n = 0
        while n < len(self._pending) and self._pending[n].at_s <= mission_time_s:
            n += 1
        due, self._pending = self._pending[:n], self._pending[n:]
        return due


KillAgent = Callable[[int], bool]
"""SIGKILL agent ``sysid``; False if it had already exited."""
DropLink = Callable[[int, float], "str | None"]
"""Cut vehicle ``sysid``'s API and GCS links for ``duration_s``; None on success, else the error."""


def apply_fault(fault: Fault, mission_time_s: float, kill_agent: KillAgent, drop_link: DropLink) -> str | None:
    """Do ``fault`` through the given actions; the event text, or None when there is nothing to say
    (the agent to kill had already exited)."""
    if fault.kind == "kill_agent":
        if not kill_agent(fault.sysid):
            return None
        return f"fault: agent {fault.sysid} killed (SIGKILL) at mission time {mission_time_s:.1f} s"
    error = drop_link(fault.sysid, fault.duration_s)
    return (f"fault: vehicle {fault.sysid} link outage (api+gcs) for {fault.duration_s:g} s "
            f"at mission time {mission_time_s:.1f} s" + ("" if error is None else f" FAILED: {error}"))


def fault_summary(faults: Iterable[Fault], comm_loss: float) -> dict[str, str]:
    """The summary's ``faults`` block: one line per injected fault."""
    out: dict[str, str] = {}
    if comm_loss:
        out["comm_loss"] = f"{comm_loss:g} packet loss on every agent's Zenoh gate"
    for f in faults:
        out[f"{f.kind} {f.sysid}"] = (f"at mission time {f.at_s:g} s"
                                      + (f" for {f.duration_s:g} s" if f.kind == "link_outage" else ""))
    return out

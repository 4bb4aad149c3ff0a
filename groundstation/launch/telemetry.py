"""What the launcher reads from the ground station each tick (``Sample``, taken under the state's
lock in one place) and the mission clock it keeps from those samples (start, end, speedup held).
The pure parts (landing watch, faults, progress line, auto-resume) are fed ``Sample``s."""
from __future__ import annotations

from dataclasses import dataclass, field

from comms import FlightState

__all__ = ["MissionClock", "Sample", "sample_state"]


@dataclass(frozen=True)
class Sample:
    """The ground station's view of the swarm at one moment."""

    sim_time_s: float
    """Latest vehicle (sim) time heard."""
    first_offboard_s: float | None = None
    """Vehicle time of the first trajectory point of any vehicle (first OFFBOARD); None before."""
    landed: dict[int, int] = field(default_factory=dict)
    """Vehicle sysid -> MAV_LANDED_STATE from EXTENDED_SYS_STATE (0 = not heard yet)."""
    agents_up: int = 0
    """Agents whose Zenoh presence is alive."""
    steps: tuple[int, ...] = ()
    """Mission step of every agent that has reported a status."""
    w2_team_m: float | None = None
    """Latest team-map W2 the scorer computed (m); None before the first."""
    paused: dict[int, str] = field(default_factory=dict)
    """Agents paused by a failsafe with steps left, alive, whose vehicle is heard: sysid -> vehicle mode."""

    @property
    def mission_time_s(self) -> float | None:
        """Sim seconds since the first OFFBOARD, None before the mission starts."""
        return None if self.first_offboard_s is None else self.sim_time_s - self.first_offboard_s


def sample_state(st) -> Sample:
    """Read a ``groundstation.state.SwarmState`` into a ``Sample`` (holds its lock once, briefly)."""
    with st.lock:
        starts = [v.traj[0][0] for v in st.vehicles.values() if v.traj]
        paused = {s: st.vehicles[s].mode for s, a in st.agents.items()
                  if a.alive and a.status is not None and a.status.flight_state == FlightState.FAILSAFE
                  and a.status.mission_step < a.status.steps_total
                  and s in st.vehicles and not st.vehicles[s].stale}
        return Sample(sim_time_s=st.sim_time_s, first_offboard_s=min(starts) if starts else None,
                      landed={s: v.landed_state for s, v in st.vehicles.items()},
                      agents_up=sum(1 for a in st.agents.values() if a.alive),
                      steps=tuple(a.status.mission_step for a in st.agents.values() if a.status is not None),
                      w2_team_m=next((v for v in reversed(st.series["w2_map"]) if v is not None), None),
                      paused=paused)


@dataclass
class MissionClock:
    """Wall and sim time at the mission's start (first OFFBOARD) and end (every agent exited)."""

    start_wall_s: float | None = None
    start_sim_s: float | None = None
    end_wall_s: float | None = None
    end_sim_s: float | None = None
    _observed_sim_s: float | None = None

    @property
    def started(self) -> bool:
        return self.start_wall_s is not None

    def observe(self, now_wall_s: float, sample: Sample) -> bool:
        """Note the start from ``sample``; True exactly once, when the mission is first seen started.

        ``start_sim_s`` is the vehicles' own first OFFBOARD, the origin of mission time (the fault
        clock and the events use it too); the speedup pairs the wall time of this observation
        with the sim time seen at it, since the telemetry can lag the first OFFBOARD."""
        if self.started or sample.first_offboard_s is None:
            return False
        self.start_wall_s, self.start_sim_s = now_wall_s, sample.first_offboard_s
        self._observed_sim_s = sample.sim_time_s
        return True

    def mark_end(self, now_wall_s: float, sim_time_s: float) -> None:
        """The mission ended now (the first call counts; before a start, nothing to end)."""
        if self.started and self.end_wall_s is None:
            self.end_wall_s, self.end_sim_s = now_wall_s, sim_time_s

    @property
    def mission_wall_s(self) -> float | None:
        if self.start_wall_s is None or self.end_wall_s is None:
            return None
        return self.end_wall_s - self.start_wall_s

    @property
    def speedup_held(self) -> float | None:
        """Sim seconds per wall second between start and end."""
        w = self.mission_wall_s
        if w is None or w <= 0:
            return None
        return (self.end_sim_s - self._observed_sim_s) / w

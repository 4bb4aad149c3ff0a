"""The parts of the mission launcher (``python -m groundstation mission``), each readable and
tested alone; ``groundstation.mission.launch_mission`` wires them.

- ``config``: ``MissionConfig`` (validated once, here), ``Fault``, the port plan, the fault parsers;
- ``argv``: the command line of every process (pure);
- ``supervisor``: start, poll, kill and bounded stop of the child processes, Ctrl-C;
- ``telemetry``: the per-tick ``Sample`` read from the ground station, the ``MissionClock``;
- ``faults``: the ``FaultSchedule`` on mission time and what doing a fault says (pure);
- ``landing``: the ``LandingWatch`` state machine (pure);
- ``resume``: ``AutoResume`` pacing (pure);
- ``progress``: the progress line (pure);
- ``simwatch``: the simulator's status diffed into events: lockstep detaches, mode changes (pure).
"""
from __future__ import annotations

from .argv import agent_argv, agent_name, seed_argv, sim_argv
from .config import Fault, MissionConfig, MissionPorts, parse_kill, parse_outage
from .faults import FaultSchedule, apply_fault, fault_summary
from .landing import ON_GROUND, LandingConfig, LandingDecision, LandingPhase, LandingWatch
from .progress import Every, progress_line
from .resume import AutoResume
from .simwatch import SimEvent, SimWatch, detach_times_from_log, outcome_lines
from .supervisor import Child, Supervisor, wait_port
from .telemetry import MissionClock, Sample, sample_state

__all__ = ["AutoResume", "Child", "Every", "Fault", "FaultSchedule", "LandingConfig", "LandingDecision",
           "LandingPhase", "LandingWatch", "MissionClock", "MissionConfig", "MissionPorts", "ON_GROUND", "Sample",
           "SimEvent", "SimWatch", "Supervisor", "agent_argv", "agent_name", "apply_fault", "detach_times_from_log",
           "fault_summary", "outcome_lines", "parse_kill", "parse_outage", "progress_line", "sample_state",
           "seed_argv", "sim_argv", "wait_port"]

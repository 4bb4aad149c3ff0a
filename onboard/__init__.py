"""onboard: the per-drone agent. ``onboard.core`` is the pure D²OC engine shared by both harnesses.

The agent process is ``python -m onboard`` (docs/ONBOARD.md). Its parts load lazily so that
``import onboard.core`` (the in-process harness) pulls in neither pymavlink nor zenoh nor torch:
``Agent`` (the loop), ``AgentConfig``, ``VehicleLink`` / ``LinkConfig`` (the MAVLink link state
machine), ``FlightSequence`` / ``FlightConfig`` / ``Phase`` (the flight sequence), ``Mission``,
``MavConnection`` (the pymavlink adapter), ``safe_velocity`` / ``SetpointLimits``, ``PX4`` /
``ARDUPILOT`` / ``stack_for``.
"""
from __future__ import annotations

_LAZY = {
    "Agent": "agent", "Connection": "agent", "AgentConfig": "config",
    "default_prior_path": "config", "default_connect_url": "config",
    "VehicleLink": "link", "LinkConfig": "link", "VehicleState": "link",
    "FlightSequence": "flight", "FlightConfig": "flight", "Phase": "flight",
    "Mission": "mission", "MavConnection": "mavconn", "parse_url": "mavconn",
    "safe_velocity": "setpoint", "SetpointLimits": "setpoint",
    "PX4": "stacks", "ARDUPILOT": "stacks", "FlightStack": "stacks", "stack_for": "stacks",
    "make_scoring": "scoring_select",
    "OnboardError": "errors", "AgentConfigError": "errors", "LinkError": "errors",
    "UnsupportedAutopilot": "errors",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'onboard' has no attribute {name!r}")

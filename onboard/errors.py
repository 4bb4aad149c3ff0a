"""Errors of the onboard agent (subclassing the built-in categories)."""
from __future__ import annotations

__all__ = ["OnboardError", "AgentConfigError", "LinkError", "UnsupportedAutopilot"]


class OnboardError(Exception):
    """Base of the agent's own errors."""


class AgentConfigError(OnboardError, ValueError):
    """A bad CLI value or configuration field (the message names it)."""


class LinkError(OnboardError, ConnectionError):
    """The MAVLink connection could not be opened or failed."""


class UnsupportedAutopilot(OnboardError, ValueError):
    """The vehicle's HEARTBEAT names a flight stack the agent cannot fly."""

"""Errors of the simulated world (subclass built-ins so callers can catch broadly)."""


class WorldError(Exception):
    """Base class of the world's errors."""


class FieldFileError(WorldError, ValueError):
    """A ground-truth field or prior file is missing, unreadable or violates the .npz contract."""


class ScenarioError(WorldError, ValueError):
    """A scenario (field + prior + start positions) is inconsistent."""

"""Errors of the D²OC core."""


class CoreError(Exception):
    """Base class of the core's errors."""


class ConfigError(CoreError, ValueError):
    """A configuration value is out of range or inconsistent."""


class SampleSetError(CoreError, ValueError):
    """A sample set violates its invariants (shapes, finiteness, non-negativity, mass)."""

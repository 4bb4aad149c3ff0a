"""Errors of the experiments harness."""


class ExperimentError(Exception):
    """Base class."""


class UnknownMethodError(ExperimentError, ValueError):
    """A method name that no policy is registered under."""

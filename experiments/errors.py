"""Errors of the experiments harness."""


class ExperimentError(Exception):
    """Base class."""


class UnknownMethodError(ExperimentError, ValueError):
    """A method name that no method is registered under (``experiments.team.register``)."""

"""Errors of the MLP module (each subclasses a built-in category)."""


class MlpError(Exception):
    """Base class of the MLP module's errors."""


class WeightsFileError(MlpError, ValueError):
    """A weights file that is missing, unreadable, corrupt or does not match this code."""


class FeatureError(MlpError, ValueError):
    """Inputs a feature vector cannot be built from (wrong shapes, non-finite values)."""

"""Errors of the run-folder room; each subclasses a built-in so callers may catch ``ValueError``."""
from __future__ import annotations

__all__ = ["RunFolderError", "SummaryError"]


class RunFolderError(ValueError):
    """A run folder is missing a file or holds malformed content."""


class SummaryError(RunFolderError):
    """A run summary has an unknown or missing key, a value of the wrong type, or an unknown
    schema version."""

"""Errors of comms.security; each subclasses a built-in category (and comms.errors.CommsError)."""

from __future__ import annotations

from ..errors import CommsError

__all__ = ["FieldProfileError", "KeyMaterialError", "SecurityError"]


class SecurityError(CommsError):
    """Base class of the security errors."""


class KeyMaterialError(SecurityError, ValueError):
    """Key material is missing, unreadable, of the wrong size/format, or has unsafe file modes."""


class FieldProfileError(SecurityError, ValueError):
    """A configuration is open (not fit for the field); the message names the offending setting."""

"""Fixtures for tests/groundstation (defined in gs_helpers.py so test modules can import its helpers by a unique name)."""
from gs_helpers import *  # noqa: F401,F403

"""Fixtures for tests/onboard (defined in onboard_helpers.py so test modules can import its helpers by a unique name)."""
from onboard_helpers import *  # noqa: F401,F403

"""Test dependencies that must be present: a missing one fails the run with a clear message
instead of skipping quietly (mavsdk, ray, playwright and Debian's chromium are in the ``test``
extra / the CI image). Import by this unique name; pytest puts tests/ on the path."""
from __future__ import annotations

import importlib
import os
from types import ModuleType

__all__ = ["CHROMIUM", "MissingTestDependency", "require_module", "require_chromium"]

CHROMIUM = "/usr/bin/chromium"


class MissingTestDependency(ImportError):
    """A test dependency is not installed (the run fails; it does not skip)."""


def require_module(name: str, why: str) -> ModuleType:
    """``import name`` or raise with what to install."""
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        raise MissingTestDependency(
            f"test dependency {name!r} is missing ({why}): pip install -e '.[test]'") from exc


def require_chromium() -> str:
    """The Debian chromium binary Playwright drives (and the playwright package), or raise."""
    require_module("playwright.sync_api", "the dashboard browser tests")
    if not os.access(CHROMIUM, os.X_OK):
        raise MissingTestDependency(f"test dependency {CHROMIUM} is missing (the dashboard browser tests): "
                                    "apt-get install chromium")
    return CHROMIUM

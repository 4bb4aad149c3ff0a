"""The suite's pytest-xdist groups (used by tests/conftest.py; import by this unique name, pytest
puts tests/ on the path): the tests that start processes or open sockets run one after another
within their package; packages and the in-process tests spread over workers.

Each package's tests use their own fixed loopback ports (vehicle UDP ports, the simulator's
control port, Zenoh TCP and HTTP ports; the ranges are in each package's helpers: comms
17400-17499, onboard 34540+ and 17500-17599, groundstation 44540+ and 17600-17699, security
54540+ and 17700-17789, sim_vehicle the DESIGN ports + 10000 and up), so two tests of one package
must never run at once, while two packages may. The README's test command runs two workers with
``--dist loadgroup``; ``-n 0`` runs everything in one process.
"""
from __future__ import annotations

from pathlib import Path

_NET_DIRS = {"comms", "groundstation", "onboard", "security", "sim_vehicle"}
"""Every test here starts processes or opens sockets (or shares those tests' helpers)."""

_NET_FILES = {"test_cli_bad_input.py"}
"""Test files elsewhere that do (its real-process cases open ports). Tests that only run a
``python -c`` or an ``experiments`` command as a subprocess, or a local Ray instance (dynamic
ports), stay out of the group."""

_ROOT = Path(__file__).parent


def net_group(path: Path) -> str | None:
    """The xdist group of a test file that starts processes or opens sockets (its package, or
    the file at the top level), else None."""
    rel = path.relative_to(_ROOT)
    if len(rel.parts) > 1 and rel.parts[0] in _NET_DIRS:
        return f"net-{rel.parts[0]}"
    return f"net-{rel.stem}" if rel.name in _NET_FILES else None

"""The suite's xdist groups (tests/suitegroups.py): a test file that opens sockets or starts
long-lived processes must sit in a group, or two such tests could run at once on one port."""
from __future__ import annotations

import re
from pathlib import Path

from suitegroups import net_group

_ROOT = Path(__file__).parent
_NETWORKED = re.compile(r"\bPopen\b|\bsocket\.|ZenohTransport|udpin://|udpout://|tcp/127\.0\.0\.1|\bprocs\b")
"""Signs of a test that binds ports or starts processes that do (a ``subprocess.run`` of
``python -c`` or an ``experiments`` command does neither, and Ray picks its own ports)."""


def test_every_networked_test_file_is_in_a_group():
    loose = [str(p.relative_to(_ROOT)) for p in sorted(_ROOT.rglob("test_*.py"))
             if net_group(p) is None and p.name != Path(__file__).name and _NETWORKED.search(p.read_text())]
    assert loose == [], f"open sockets or start processes but run beside anything: {loose} (tests/suitegroups.py)"


def test_groups_are_per_package_and_the_rest_is_free():
    assert net_group(_ROOT / "onboard" / "test_e2e.py") == "net-onboard"
    assert net_group(_ROOT / "security" / "sub" / "test_x.py") == "net-security"
    assert net_group(_ROOT / "test_cli_bad_input.py") == "net-test_cli_bad_input"
    assert net_group(_ROOT / "core" / "test_stages.py") is None
    assert net_group(_ROOT / "test_suite_groups.py") is None

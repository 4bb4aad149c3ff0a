"""Suite-wide collection rule: each test that starts processes or opens sockets joins its
package's pytest-xdist group (tests/suitegroups.py says why)."""
from __future__ import annotations

from pathlib import Path

import pytest

from suitegroups import net_group


def pytest_collection_modifyitems(config, items):
    for item in items:
        group = net_group(Path(item.fspath))
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))

"""Shared fixtures of the security tests (one key directory per session).

Not a conftest.py on purpose: other test folders do ``from conftest import ...``, and a second
conftest module on the path can shadow theirs when folders are collected together. Test modules
here import the fixtures by name: ``from security_fixtures import keydir``.
"""

from __future__ import annotations

import pytest

from comms.security.keygen import init_keys


@pytest.fixture(scope="session")
def keydir(tmp_path_factory):
    d = tmp_path_factory.mktemp("keys")
    init_keys(d, (1, 2, 3, 4, 5))
    return d


@pytest.fixture(scope="session")
def other_ca_keydir(tmp_path_factory):
    d = tmp_path_factory.mktemp("otherkeys")
    init_keys(d, (1, 2), ca_name="someone else's CA")
    return d

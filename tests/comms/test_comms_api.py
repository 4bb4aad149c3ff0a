"""The package facade: light import, every public name resolves, configs reject unknown fields."""

from __future__ import annotations

import subprocess
import sys

import pytest

import comms


def test_import_is_light():
    code = "import sys, comms; print('zenoh' in sys.modules, 'torch' in sys.modules, 'socket' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    zenoh_loaded, torch_loaded, _ = out.stdout.split()
    assert zenoh_loaded == "False" and torch_loaded == "False"


def test_every_public_name_resolves():
    for name in comms.__all__:
        assert getattr(comms, name) is not None, name
    with pytest.raises(AttributeError):
        comms.NoSuchThing  # noqa: B018


def test_configs_reject_unknown_fields():
    with pytest.raises(TypeError):
        comms.DecodeLimits(extent=(0, 1, 0, 1))  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        comms.ZenohConfig(multicast=True)  # type: ignore[call-arg]
    with pytest.raises(ValueError):
        comms.DecodeLimits(extent_m=(0, 0, 0, 1))
    with pytest.raises(ValueError):
        comms.DecodeLimits(margin_m=float("nan"))
